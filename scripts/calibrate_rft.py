"""Calibrate the RFT medium scale factor zeta (and the saturation length) from DEM.

A flat steel box plate (``--plate`` side, 20 mm thick) is pushed straight down at set
speeds through a small settled DEM bed of this project's grain (the default scene's: 30 mm
soft soybeans), driven with given poses through the coupling's ``MachineContact`` (no
MuJoCo). The DEM vertical force F(z) on the plate is fitted with the RFT prediction for the
same box mesh, the same kernel as the ``rft`` effect (zeta = 1): least squares in zeta for
each saturation length lambda on a grid, best lambda kept. Writes a JSON that RFT scenes
read (``grain.calibration``; default ``scenes/rft_calibration.json``).

    GRAINDRILL_CACHE=/tmp/x python scripts/calibrate_rft.py --out scenes/rft_calibration.json
"""

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np


def box_mesh(hx: float, hy: float, hz: float) -> tuple[np.ndarray, np.ndarray]:
    """Closed box, outward faces (vertex index = 4x + 2y + z)."""
    v = np.array([[x, y, z] for x in (-hx, hx) for y in (-hy, hy) for z in (-hz, hz)], dtype=float)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], dtype=np.int32)
    return v, f


def dem_push(bed, params, plate: float, speed: float, depth_max: float, surface: float, every: int = 20) -> np.ndarray:
    """DEM: push the plate down at ``speed`` from just above the surface; rows (depth of the
    plate's lower face m, grain force z N), averaged over ``every`` steps."""
    import warp as wp

    from graindrill.coupling.machine_contact import MachineContact
    from graindrill.grain.solver import DemSolver
    from graindrill.grain.state import GrainState, scalar_type

    v, f = box_mesh(0.5 * plate, 0.5 * plate, 0.01)
    table = params.table()
    state = GrainState.from_numpy(bed.x, bed.radius, density=table.materials[0].density, v=bed.v, w=bed.w,
                                  material=bed.material, precision=params.precision, device="cpu")
    mc = MachineContact([{"vertices": v, "faces": f, "body": 1, "material": table.index("steel")}], 2,
                        len(bed.x), scalar_type(params.precision), "cpu")
    solver = DemSolver(DemSolver.Config(precision=params.precision, device="cpu", dt_safety=params.dt_safety), table,
                       params.make_bin(), state, providers=[mc])
    solver.import_history(state, bed.history)
    dt = solver.dt
    b = state.twin()
    z0 = surface + 0.01 + 0.005  # lower face 5 mm above the surface
    steps = int(math.ceil((depth_max + 0.005) / speed / dt))
    rows, acc = [], 0.0
    for k in range(steps):
        zc = z0 - speed * k * dt
        mc.set_poses(np.array([[0, 0, 0], [0, 0, zc]]), np.array([[1, 0, 0, 0], [1, 0, 0, 0]]),
                     np.array([[0, 0, 0], [0, 0, -speed]]), np.zeros((2, 3)), np.zeros((2, 3)), dt)
        mc.tau = 0.0
        src, dst = (state, b) if k % 2 == 0 else (b, state)
        solver.step(src, dst, dt)
        acc += mc.take_wrench()[1, 2]
        if (k + 1) % every == 0:
            rows.append((surface - (zc - 0.01), acc / every))
            acc = 0.0
    wp.synchronize()
    return np.array(rows)


def rft_unit_force(plate: float, depths: np.ndarray, lam: float, v_eps: float = 1e-3) -> np.ndarray:
    """RFT vertical force (N) on the same box at lower-face depths, zeta = 1 Pa/m, same kernel."""
    from graindrill.rft.effect import Elements, RftWrench, triangles

    v, f = box_mesh(0.5 * plate, 0.5 * plate, 0.01)
    c, n, a = triangles(v, f.astype(np.int64))
    el = Elements(c, n, a, np.ones(len(a), np.int32))
    k = RftWrench(el, 2, "cpu", 0.0, 1.0, lam, v_eps, 0.1)
    out = []
    for d in depths:
        xpos = np.array([[0, 0, 0], [0, 0, -d + 0.01]])
        w, _ = k.compute(xpos, np.tile(np.eye(3), (2, 1, 1)), np.array([[0, 0, 0], [0, 0, -0.1]]), np.zeros((2, 3)), xpos)
        out.append(w[1, 2])
    return np.array(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="scenes/rft_calibration.json")
    ap.add_argument("--plate", type=float, default=0.12, help="plate side, m")
    ap.add_argument("--speeds", type=float, nargs="+", default=[0.05, 0.2], help="push speeds, m/s")
    ap.add_argument("--depth", type=float, default=0.16, help="deepest lower-face depth, m")
    args = ap.parse_args()
    from graindrill.grain.bed import BedParams, load_or_make_bed
    from graindrill.rft.effect import surface_of
    from graindrill.warp_setup import init_warp

    init_warp("cpu")
    params = BedParams(bin="box", size=(0.36, 0.36), diameter=0.03, height=0.3, shear_modulus=3.04e6, seed=1)
    t0 = time.perf_counter()
    bed = load_or_make_bed(params)
    surface = surface_of(bed)
    runs = {}
    for s in args.speeds:
        runs[s] = dem_push(bed, params, args.plate, s, args.depth, surface)
        print(f"speed {s} m/s: {len(runs[s])} samples, F(z_max) = {runs[s][-1, 1]:.1f} N", flush=True)
    data = np.concatenate([r[r[:, 0] > 0.02] for r in runs.values()])  # skip the first grain layer
    best = None
    for lam in [0.0, *np.geomspace(0.05, 2.0, 24)]:
        u = rft_unit_force(args.plate, data[:, 0], lam)
        zeta = float(data[:, 1] @ u / (u @ u))
        res = float(np.sqrt(np.mean((data[:, 1] - zeta * u) ** 2)))
        if best is None or res < best[2] - 1e-9:
            best = (lam, zeta, res)
    lam, zeta, res = best
    u0 = rft_unit_force(args.plate, data[:, 0], 0.0)
    zeta0 = float(data[:, 1] @ u0 / (u0 @ u0))
    out = {"zeta_pa_per_m": zeta, "saturation_length_m": lam, "rms_residual_n": res, "zeta_no_saturation_pa_per_m": zeta0,
           "plate_m": [args.plate, args.plate, 0.02], "speeds_mps": args.speeds, "depth_max_m": args.depth,
           "per_speed_zeta_no_saturation": {str(s): float(r[r[:, 0] > 0.02, 1] @ rft_unit_force(args.plate, r[r[:, 0] > 0.02, 0], 0.0)
                                                          / np.sum(rft_unit_force(args.plate, r[r[:, 0] > 0.02, 0], 0.0) ** 2))
                                            for s, r in runs.items()},
           "bed": {"bin": params.bin, "size_m": list(params.size), "height_m": params.height, "diameter_m": params.diameter,
                   "shear_modulus_pa": params.shear_modulus, "n_particles": int(len(bed.x)), "surface_m": surface,
                   "note": "the default scene's grain (30 mm, 1 % shear modulus) in a 0.36 m box"},
           "samples": {str(s): r.round(5).tolist() for s, r in runs.items()}, "wall_s": time.perf_counter() - t0}
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps({k: out[k] for k in ("zeta_pa_per_m", "saturation_length_m", "rms_residual_n", "zeta_no_saturation_pa_per_m",
                                          "per_speed_zeta_no_saturation", "wall_s")}))


if __name__ == "__main__":
    main()

"""Benchmark batched worlds (graindrill.coupling.batch) against sequential runs of the same worlds.

    python scripts/bench_batch.py                                  # CPU: small beds, writes docs/bench/bench_batch_cpu.json
    python scripts/bench_batch.py --device cuda --json OUT.json    # GPU: ~1e5 grains per world, 0.2 s simulated

World ``w`` is the full machine buried nose-down 0.06 m deep in a 0.5 m cylinder filled to
0.95 m with a loose cubic lattice of grains (spacing 1.122 d, no overlaps; not settled: a
benchmark, not a physics run), shear modulus x 0.01; worlds differ in screw speed (180 + 20 w
rpm) and, every other world, blade height (15 / 8 mm: another MuJoCo model and other contact
meshes). Sequential time for N worlds: the sum of the first N worlds' ``Simulation.run`` wall
times; batched: the wall time of :func:`~graindrill.coupling.batch.run_worlds` on N worlds
(MuJoCo C, one MjData per world; the grain of all N in one solver). Both write the usual
outputs per world and exclude set-up (bed load, machine clearance, solver build: reported
apart) and run the same guards (the dem effect's grain guard off on both sides, as a batch has
none; the solver and contact checks on); kernels are compiled (and on CUDA the substep graphs captured) by a short warm-up run
of each kind first.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("WARP_CACHE_PATH", str(Path(__file__).resolve().parent.parent / ".warpcache"))

import numpy as np  # noqa: E402

#: per device: (grain diameter m, simulated seconds)
DEFAULTS = {"cpu": (0.04, 0.1), "cuda": (0.011, 0.2)}


def lattice_cylinder(path: Path, diameter: float, radius: float = 0.25, height: float = 0.95, seed: int = 0) -> int:
    """Write a loose cubic lattice of grains (d +- 10 %) filling a cylinder of ``radius`` to
    ``height`` (m) as an npz for ``grain.particles``; returns the particle count."""
    a = 1.122 * diameter  # > the largest diameter 1.1 d: no overlaps
    g = np.arange(-radius + 0.6 * a, radius - 0.6 * a + 1e-12, a)
    gz = np.arange(0.6 * a, height, a)
    X, Y, Z = np.meshgrid(g, g, gz, indexing="ij")
    x = np.stack([X.ravel(), Y.ravel(), Z.ravel()], 1)
    x = x[np.hypot(x[:, 0], x[:, 1]) < radius - 0.6 * a]
    rng = np.random.default_rng(seed)
    r = 0.5 * diameter * (1.0 + 0.1 * rng.uniform(-1.0, 1.0, len(x)))
    np.savez(path, x=x, radius=r)
    return len(x)


def scene(world: int, particles: Path, diameter: float, duration: float, device: str):
    """World ``world``'s scene (see the module docstring)."""
    from graindrill.scene import scene_from_dict

    rpm = 180.0 + 20.0 * world
    return scene_from_dict({
        "name": f"bench-batch-w{world}", "duration": duration, "pose": {"pitch_deg": -90.0, "depth": 0.06},
        "machine": {"blade_height": 0.015 if world % 2 == 0 else 0.008},
        "rotors": {"screws": {"rpm": rpm, "start": 0.0}, "conveyor": {"rpm": 420.0, "start": 0.0}},
        "physics": {"timestep": 2e-4, "device": device, "backend": "mujoco_c"}, "output": {"interval": 0.01},
        "effects": {"grain": "dem"},
        "grain": {"diameter": diameter, "bin": "cylinder", "size": [0.5, 0.5], "height": 0.95, "shear_modulus_scale": 0.01,
                  "particles": str(particles)}})


def run_sequential(worlds: int, args: argparse.Namespace, tmp: Path, duration: float) -> list[dict]:
    """Each world alone; per world its run wall time and set-up time, s."""
    from graindrill.simulation import Simulation

    out = []
    for w in range(worlds):
        t0 = time.perf_counter()
        sim = Simulation(scene(w, tmp / "bed.npz", args.diameter, duration, args.device))
        setup = time.perf_counter() - t0
        s = sim.run(tmp / f"seq{w}", progress=False)
        out.append({"world": w, "run_s": s["wall_s"], "setup_s": setup, "n_particles": s["n_particles"], "steps": s["steps"],
                    "substeps": s["grain_substeps"]})
        print(f"  sequential world {w}: {s['wall_s']:.2f} s ({s['n_particles']} grains, {s['steps']} steps)", flush=True)
    return out


def run_batched(worlds: int, args: argparse.Namespace, tmp: Path, duration: float) -> dict:
    """``worlds`` worlds as one batch: run wall time and set-up time, s."""
    from graindrill.coupling.batch import run_worlds
    from graindrill.simulation import Simulation

    t0 = time.perf_counter()
    sims = [Simulation(scene(w, tmp / "bed.npz", args.diameter, duration, args.device)) for w in range(worlds)]
    build = time.perf_counter() - t0
    summaries = run_worlds(sims, [tmp / f"bat{worlds}_{w}" for w in range(worlds)])
    s = summaries[0]
    return {"run_s": s["wall_s"], "setup_s": build + s["batch_setup_s"], "n_particles": s["batch"]["n_particles_batch"]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cpu", help="warp device: cpu or cuda (default cpu)")
    p.add_argument("--worlds", default="1,2,4,8", help="comma-separated world counts (default 1,2,4,8)")
    p.add_argument("--diameter", type=float, default=None, help="grain diameter, m (default 0.04 on cpu, 0.011 on cuda: ~1e5 grains)")
    p.add_argument("--sim-time", type=float, default=None, help="simulated seconds per run (default 0.1 on cpu, 0.2 on cuda)")
    p.add_argument("--json", default=None, help="output JSON (default docs/bench/bench_batch_<device>.json)")
    args = p.parse_args(argv)
    from graindrill.warp_setup import init_warp

    wp = init_warp(args.device)
    dev = wp.get_device(args.device)
    kind = "cuda" if dev.is_cuda else "cpu"
    d0, t0 = DEFAULTS[kind]
    args.diameter = args.diameter or d0
    duration = args.sim_time or t0
    counts = sorted({int(c) for c in args.worlds.split(",")})
    if counts[0] < 1:
        raise SystemExit("--worlds: counts >= 1")
    tmp = Path(tempfile.mkdtemp(prefix="bench_batch_"))
    n_bed = lattice_cylinder(tmp / "bed.npz", args.diameter)
    print(f"device {dev} ({dev.name}), {n_bed} grains per bed before clearing the machine, d = {args.diameter} m, "
          f"{duration} s simulated", flush=True)
    t_w = time.perf_counter()
    run_sequential(1, args, tmp, 0.002)  # warm-up: compile, capture
    run_batched(2, args, tmp, 0.002)
    warm = time.perf_counter() - t_w
    print(f"warm-up {warm:.1f} s", flush=True)
    seq = run_sequential(counts[-1], args, tmp, duration)
    rows = []
    for n in counts:
        b = run_batched(n, args, tmp, duration)
        s_run = sum(r["run_s"] for r in seq[:n])
        rows.append({"nworld": n, "sequential_s": s_run, "batched_s": b["run_s"], "speedup": s_run / b["run_s"],
                     "sequential_setup_s": sum(r["setup_s"] for r in seq[:n]), "batched_setup_s": b["setup_s"],
                     "n_particles_total": b["n_particles"]})
        print(f"  N = {n}: sequential {s_run:.2f} s, batched {b['run_s']:.2f} s, speed-up {s_run / b['run_s']:.2f}", flush=True)
    print("\n| N worlds | grains (all worlds) | sequential (s) | batched (s) | speed-up |\n| --- | --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['nworld']} | {r['n_particles_total']} | {r['sequential_s']:.2f} | {r['batched_s']:.2f} | {r['speedup']:.2f} |")
    result = {"device": str(dev), "name": dev.name, "host": f"{platform.machine()} {platform.processor() or platform.system()}",
              "diameter_m": args.diameter, "sim_s": duration, "timestep_s": 2e-4, "grains_per_bed": n_bed,
              "steps": seq[0]["steps"], "grain_substeps": seq[0]["substeps"], "warmup_s": warm,
              "sequential": seq, "results": rows, "python": sys.version.split()[0]}
    path = Path(args.json) if args.json else Path(__file__).resolve().parent.parent / "docs" / "bench" / f"bench_batch_{kind}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""graindrill against LAMMPS GRANULAR on the same settled soybean bed, CPU.

    python scripts/bench_vs_lammps.py --json docs/bench/vs_lammps_cpu.json

(Run it without an outer ``flock``: it takes ``--lock`` itself, shared while it prepares,
exclusive around each timed run.) Each bed is ``lattice_bed`` (6 mm soybeans, spread
``--spread``) in a steel box, settled ``--settle-steps`` at 1 g in graindrill with velocities
zeroed afterwards (as in scripts/bench_grain.py), which gives about 5-6 contacts per particle.
The same positions then start every timed run, with no tangential history, in:

- graindrill: ``DemSolver`` on the CPU, float32, with 1 and 2 threads when
  ``DemSolver.Config`` has a ``threads`` field (the JSON says when it had none);
- LAMMPS: the ``lmp`` binary of the PyPI wheel, serial and under ``mpiexec -n 2``,
  ``pair_style granular`` with the matching ``hertz/material`` / ``coeff_restitution`` /
  ``mindlin`` / ``rolling sds`` coefficients (scripts/lammps_granular.py), ``fix wall/gran
  granular`` box walls, float64 (LAMMPS has no float32 granular path).

Same dt (0.2 Rayleigh times), skin (0.1 diameters, rebuild when a particle moved half of it),
gravity and step count. Each configuration is timed ``--repeats`` times, interleaved; the table
gives medians in particle-steps/s and ratios from this one run. Each repeat also records
``cpu_per_wall`` (CPU seconds of the timed process and its threads or ranks over wall seconds:
about 1 per thread or rank when nothing else competes for the cores; LAMMPS' includes its
set-up and ``mpiexec``) and the 1-minute load average, so a run disturbed by a process that
ignores the lock shows. Without LAMMPS it says so and times graindrill only (exit 0).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import fcntl
import json
import os
import platform
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
os.environ.setdefault("WARP_CACHE_PATH", str(Path(__file__).resolve().parent.parent / ".warpcache"))

import numpy as np  # noqa: E402
import warp as wp  # noqa: E402

import lammps_granular as lg  # noqa: E402
from graindrill.grain.bed import lattice_bed  # noqa: E402
from graindrill.grain.materials import SOYBEAN, SOYBEAN_SOYBEAN, SOYBEAN_STEEL, STEEL, soybean_table  # noqa: E402
from graindrill.grain.solver import DemSolver  # noqa: E402
from graindrill.grain.state import GrainState  # noqa: E402

#: default timed steps per size
STEPS = {10_000: 5000, 100_000: 2000}

MODEL_DIFFERENCES = [
    "friction cap: graindrill mu max(F_n, 0), LAMMPS mu |F_n| (differs only while damping makes F_n tensile)",
    "rolling: graindrill constant torque mu_r max(F_n,0) R_i (EDEM type A, implicit); LAMMPS rolling sds "
    f"(spring {lg.K_ROLL:g} N/m, dashpot {lg.GAMMA_ROLL:g} kg/s, slider torque R* mu_roll |F_n| with mu_roll = mu_r R_i/R*)",
    "twisting: neither engine (LAMMPS twisting none)",
    "contact lever: graindrill uses the centre-to-contact distance (R_i - delta/2, R_i - delta at a wall) for the contact-point "
    "velocity and the torque; LAMMPS the radius for the velocity and R_i - delta/2 (pairs) or R_i (walls, this version) for the "
    "torque: an O(delta/R) difference",
    "precision: graindrill float32, LAMMPS float64",
    "integrator: graindrill semi-implicit Euler, LAMMPS velocity Verlet (fix nve/sphere): the same position sequence",
    "walls: LAMMPS fix wall/gran takes one (E, nu) for both sides; solved so that E_eff, G_eff equal graindrill's soybean-steel E*, G*",
    "neighbours: graindrill slot lists in Morton order with touching pairs first; "
    "LAMMPS half list (newton on), binned, atom sort every 1000 steps",
]


@contextlib.contextmanager
def cpu_lock(path: str | None, exclusive: bool):
    """Hold ``flock`` on ``path`` (shared or exclusive) for the block; no-op when None."""
    if not path:
        yield
        return
    with open(path, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def has_threads() -> bool:
    """Whether ``DemSolver.Config`` has the ``threads`` field (issue 26 items 1-2)."""
    return "threads" in {f.name for f in dataclasses.fields(DemSolver.Config)}


def settled_bed(n: int, args: argparse.Namespace) -> tuple[np.ndarray, np.ndarray, object, dict]:
    """Positions (pid order), radii, bin and info of a lattice bed settled in graindrill."""
    x, r, box = lattice_bed(n, spread=args.spread, seed=args.seed)
    table = soybean_table()
    s = GrainState.from_numpy(x, r, density=SOYBEAN.density, precision="float32", device="cpu")
    sol = DemSolver(DemSolver.Config(skin=args.skin, max_neighbors=args.max_neighbors), table, box, s)
    t0 = time.perf_counter()
    cur = sol.simulate(s, s.twin(), args.settle_steps)
    d = cur.to_numpy()
    return d["x"], d["radius"], box, {"settle_steps": args.settle_steps, "settle_seconds": time.perf_counter() - t0,
                                      "dt": sol.dt, "skin_m": sol.skin, "contacts_after_settle": sol.stats()["mean_contacts"]}


def time_graindrill(x, r, box, steps: int, threads: int | None, args) -> dict:
    """One timed run of ``steps`` from the settled positions (fresh solver, zero velocity)."""
    table = soybean_table()
    extra = {"threads": threads} if threads is not None else {}
    with cpu_lock(args.inner_lock, False):  # set-up and warm-up under the shared lock (never nest it with the exclusive one)
        s = GrainState.from_numpy(x, r, density=SOYBEAN.density, precision="float32", device="cpu")
        sol = DemSolver(DemSolver.Config(skin=args.skin, max_neighbors=args.max_neighbors, **extra), table, box, s)
        a, b = s, s.twin()
        a = sol.simulate(a, b, 2)  # compile / first rebuild outside the timing (even: the result is in a)
    st0 = sol.stats()
    with cpu_lock(args.inner_lock, True):
        t1, c1 = time.perf_counter(), time.process_time()
        sol.simulate(a, b, steps)
        sec, cpu = time.perf_counter() - t1, time.process_time() - c1
        load = os.getloadavg()[0]
    st = sol.stats()
    return {"seconds": sec, "rate": len(x) * steps / sec, "contacts": st["mean_contacts"],
            "rebuilds": st["rebuilds"] - st0["rebuilds"], "dt": sol.dt, "cpu_per_wall": cpu / sec, "loadavg_1min": load}


def write_lammps_inputs(folder: Path, x, r, box, dt: float, skin: float, steps: int) -> Path:
    """Data file and input script of the bed run; returns the input script's path."""
    lo, hi = box.bounds()
    pad = 2.0 * float(r.max())
    data = [
        "graindrill settled bed", "", f"{len(x)} atoms", "1 atom types",
        f"{float(lo[0] - pad):.17g} {float(hi[0] + pad):.17g} xlo xhi", f"{float(lo[1] - pad):.17g} {float(hi[1] + pad):.17g} ylo yhi",
        f"{float(lo[2] - pad):.17g} {float(hi[2] + 4 * pad):.17g} zlo zhi", "", "Atoms # sphere", "",
    ]
    data += [f"{i + 1} 1 {2 * r[i]:.17g} {SOYBEAN.density:.17g} " + " ".join(f"{c:.17g}" for c in x[i]) for i in range(len(x))]
    (folder / "bed.data").write_text("\n".join(data) + "\n")
    wall = lg.pair_coeffs(SOYBEAN, STEEL, SOYBEAN_STEEL, wall=True)
    script = [
        "units si", "atom_style sphere", "boundary f f f", "comm_modify vel yes", f"read_data {folder / 'bed.data'}",
        "pair_style granular", f"pair_coeff * * {lg.pair_coeffs(SOYBEAN, SOYBEAN, SOYBEAN_SOYBEAN, wall=False)}",
        f"fix wx all wall/gran granular {wall} xplane {float(lo[0]):.17g} {float(hi[0]):.17g}",
        f"fix wy all wall/gran granular {wall} yplane {float(lo[1]):.17g} {float(hi[1]):.17g}",
        f"fix wz all wall/gran granular {wall} zplane {float(lo[2]):.17g} NULL",
        "fix g all gravity 9.8 vector 0 0 -1", "fix nve all nve/sphere",
        f"neighbor {float(skin):.17g} bin", "neigh_modify delay 0 every 1 check yes", f"timestep {float(dt):.17g}",
        "compute cc all contact/atom", "compute cm all reduce ave c_cc",
        "thermo_style custom step atoms c_cm", f"thermo {steps}", "run 2", f"run {steps}",
    ]
    path = folder / "in.bed"
    path.write_text("\n".join(script) + "\n")
    return path


def time_lammps(inp: Path, ranks: int, status: dict, args) -> dict:
    """One LAMMPS run (``ranks`` MPI ranks); its timed run's ``Loop time`` and contact count."""
    cmd = [status["lmp"], "-in", str(inp), "-log", "none", "-nocite"]
    if ranks > 1:
        cmd = [status["mpiexec"], "-n", str(ranks)] + cmd
    with cpu_lock(args.inner_lock, True):
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        p = subprocess.run(cmd, capture_output=True, text=True, env=lg.lammps_env(), timeout=3600)
        wall = time.perf_counter() - t0
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        load = os.getloadavg()[0]
    if p.returncode:
        raise RuntimeError(f"LAMMPS failed ({' '.join(cmd)}):\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}")
    loops = re.findall(r"Loop time of ([\d.eE+-]+) on (\d+) procs for (\d+) steps with (\d+) atoms", p.stdout)
    sec, procs, steps, atoms = loops[-1]
    rows = re.findall(r"^\s*(\d+)\s+(\d+)\s+([\d.eE+-]+)\s*$", p.stdout, re.M)
    nb = re.findall(r"Neighbor list builds = (\d+)", p.stdout)
    cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)  # whole process (set-up included), all ranks
    return {"seconds": float(sec), "rate": int(atoms) * int(steps) / float(sec), "contacts": float(rows[-1][2]),
            "atoms": int(atoms), "procs": int(procs), "rebuilds": int(nb[-1]) if nb else None,
            "cpu_per_wall": cpu / wall, "loadavg_1min": load}


def machine() -> dict:
    cpu = "unknown"
    with contextlib.suppress(OSError):
        m = re.search(r"model name\s*:\s*(.*)", Path("/proc/cpuinfo").read_text())
        cpu = m.group(1).strip() if m else cpu
    return {"cpu": cpu, "cores": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version(),
            "warp": wp.config.version}


def print_table(results: list[dict]) -> None:
    print()
    print(f"{'n':>7} {'config':>22} {'steps':>6} {'contacts':>8} {'p-steps/s':>10} {'vs LAMMPS 1':>11} {'vs graindrill 1':>15}")
    for row in results:
        g1 = next(q for q in results if q["n"] == row["n"] and q["config"].startswith("graindrill 1 "))
        vs = f"{row['vs_lammps_serial']:.3f}" if row["vs_lammps_serial"] else "-"
        vs_g = row["median_particle_steps_per_s"] / g1["median_particle_steps_per_s"]
        print(f"{row['n']:>7} {row['config']:>22} {row['steps']:>6} {row['contacts_per_particle']:>8.2f} "
              f"{row['median_particle_steps_per_s']:>10.3e} {vs:>11} {vs_g:>15.3f}")
    print("\nModel differences (graindrill vs LAMMPS):")
    for d in MODEL_DIFFERENCES:
        print(f"  - {d}")


def markdown_table(data: dict) -> str:
    """The docs table (docs/lammps.md) of a JSON written by this script."""
    lines = ["| n | configuration | steps | contacts / particle | particle-steps/s (median) | repeats | "
             "vs LAMMPS serial (ratio of medians) | same-repeat ratios | CPU / wall |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in data["results"]:
        vs = f"{r['vs_lammps_serial']:.2f}" if r["vs_lammps_serial"] else "-"
        same = "-"
        ref = next((q for q in data["results"] if q["n"] == r["n"] and q["config"] == "LAMMPS 1 rank"), None)
        if ref is not None:
            same = ", ".join(f"{a / b:.2f}" for a, b in zip(r["rates"], ref["rates"]))
        cpu = ", ".join(f"{c:.2f}" for c in r["cpu_per_wall"])
        lines.append(f"| {r['n']:,} | {r['config']} | {r['steps']} | {r['contacts_per_particle']:.2f} | "
                     f"{r['median_particle_steps_per_s']:.3g} | {len(r['rates'])} | {vs} | {same} | {cpu} |")
    return "\n".join(lines)


def write_json(args, mach: dict, status: dict, threads_field: bool, reps: list[int], results: list[dict]) -> None:
    out = {
        "machine": mach, "lammps": status, "threads_field": threads_field,
        "threads_note": None if threads_field else "DemSolver.Config had no 'threads' field: graindrill ran on one thread only",
        "repeats": reps, "spread": args.spread, "precision": {"graindrill": "float32", "lammps": "float64"},
        "model_differences": MODEL_DIFFERENCES, "results": results,
        "coefficients": {"pair": lg.pair_coeffs(SOYBEAN, SOYBEAN, SOYBEAN_SOYBEAN, wall=False),
                         "wall": lg.pair_coeffs(SOYBEAN, STEEL, SOYBEAN_STEEL, wall=True)},
    }
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=2))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="10000,100000", help="comma-separated particle counts")
    ap.add_argument("--steps", type=int, default=0, help="timed steps (default: 5000 at 1e4, 2000 at 1e5)")
    ap.add_argument("--repeats", default="3", help="timed repeats per configuration: one count, or one per size")
    ap.add_argument("--settle-steps", type=int, default=400)
    ap.add_argument("--spread", type=float, default=0.0, help="diameter spread of the lattice bed (0: all 6 mm)")
    ap.add_argument("--skin", type=float, default=0.1, help="neighbour skin, fraction of the largest diameter")
    ap.add_argument("--max-neighbors", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", default="1,2", help="graindrill thread counts (used when Config has 'threads')")
    ap.add_argument("--ranks", default="1,2", help="LAMMPS MPI rank counts")
    ap.add_argument("--lock", default="/tmp/cpu.lock", help="flock file (exclusive around each timed run); 'none' to skip")
    ap.add_argument("--hold", choices=("run", "repeat"), default="run",
                    help="exclusive lock around each timed run, or around each repeat's runs together (fewer waits on a busy machine)")
    ap.add_argument("--no-lammps", action="store_true", help="time graindrill only, as if LAMMPS were absent")
    ap.add_argument("--json", default=None)
    ap.add_argument("--test", action="store_true", help="tiny fast run (for the test suite)")
    ap.add_argument("--markdown", default=None, help="print the docs table of this JSON and exit")
    args = ap.parse_args(argv)
    if args.markdown:
        print(markdown_table(json.loads(Path(args.markdown).read_text())))
        return 0
    args.lock = None if args.lock in ("", "none") else args.lock
    block_lock = args.lock if args.hold == "repeat" else None
    args.inner_lock = None if args.hold == "repeat" else args.lock
    if hasattr(wp.config, "log_level"):
        wp.config.log_level = 40
    wp.init()
    sizes = [int(float(v)) for v in args.sizes.split(",")]
    reps = [int(v) for v in str(args.repeats).split(",")]
    if args.test:
        sizes, args.steps, reps, args.settle_steps = [300], 20, [1], 40
    if len(reps) not in (1, len(sizes)):
        raise SystemExit(f"--repeats: give one count or one per size ({len(sizes)})")
    reps = reps * len(sizes) if len(reps) == 1 else reps
    status = {"available": False, "reason": "--no-lammps given"} if args.no_lammps else lg.lammps_status()
    use_lammps = bool(status.get("available") and status.get("lmp"))
    if not use_lammps:
        print(f"LAMMPS not available ({status.get('reason', 'no lmp binary')}): timing graindrill only. "
              "Install steps: docs/lammps.md")
    ranks = [int(v) for v in args.ranks.split(",")] if use_lammps else []
    if use_lammps and not (status.get("mpi") and status.get("mpiexec")):
        print(f"LAMMPS has no MPI here ({status.get('mpi_library')}, mpiexec {status.get('mpiexec')}): serial only")
        ranks = [k for k in ranks if k == 1]
    threads_field = has_threads()
    threads: list[int | None] = [int(v) for v in args.threads.split(",")] if threads_field else [None]
    if not threads_field:
        print("DemSolver.Config has no 'threads' field: graindrill runs on one thread only")
    configs = [("graindrill", t) for t in threads] + [("lammps", k) for k in ranks]
    mach = machine()
    print(f"CPU: {mach['cpu']}, {mach['cores']} cores; warp {mach['warp']}; LAMMPS {status.get('version')}")
    results = []
    for n, n_rep in zip(sizes, reps):
        steps = args.steps or STEPS.get(n, 2000)
        with cpu_lock(args.lock, False):
            x, r, box, info = settled_bed(n, args)
        runs: dict[str, list[dict]] = {}
        with tempfile.TemporaryDirectory() as tmp:
            inp = write_lammps_inputs(Path(tmp), x, r, box, info["dt"], info["skin_m"], steps) if use_lammps else None
            for rep in range(n_rep):
                with cpu_lock(block_lock, True):  # --hold repeat: one exclusive hold for all configurations of a repeat
                    for engine, k in configs:
                        name = f"graindrill {k or 1} thread{'s' if (k or 1) > 1 else ''}" if engine == "graindrill" else \
                            f"LAMMPS {k} rank{'s' if k > 1 else ''}"
                        if engine == "graindrill":
                            row = time_graindrill(x, r, box, steps, k, args)
                        else:
                            row = time_lammps(inp, k, status, args)
                        runs.setdefault(name, []).append(row)
                        print(f"  n {n} repeat {rep}: {name:22s} {row['rate']:.3e} p-steps/s, contacts {row['contacts']:.2f}, "
                              f"rebuilds {row['rebuilds']}, cpu/wall {row['cpu_per_wall']:.2f}, load {row['loadavg_1min']:.2f}", flush=True)
        base = statistics.median(v["rate"] for v in runs["LAMMPS 1 rank"]) if "LAMMPS 1 rank" in runs else None
        for name, rows in runs.items():
            med = statistics.median(v["rate"] for v in rows)
            results.append({
                "n": n, "config": name, "steps": steps, "median_particle_steps_per_s": med,
                "rates": [v["rate"] for v in rows], "contacts_per_particle": statistics.median(v["contacts"] for v in rows),
                "rebuilds_during_timing": [v["rebuilds"] for v in rows], "vs_lammps_serial": med / base if base else None,
                "cpu_per_wall": [v["cpu_per_wall"] for v in rows], "loadavg_1min": [v["loadavg_1min"] for v in rows],
                "dt": info["dt"], "skin_m": info["skin_m"], "settle": info,
            })
        if args.json:
            write_json(args, mach, status, threads_field, reps, results)
    print_table(results)
    return 0


if __name__ == "__main__":
    sys.exit(main())

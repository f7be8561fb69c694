"""Benchmark the `rft` grain model: accuracy against the step, wall time and real-time factor.

    python scripts/bench_rft.py --json docs/bench/bench_rft_cpu.json

Runs ``scenes/default_rft.toml`` (the reference run's machine, pose and schedule: 3.27 s,
300 rpm screws, its 10 ms output rows) for each configuration: the full-Jacobian implicit step
(the default, 2 ms) at 0.25 ... 2.5 ms (the largest allowed), with the turning blades left out of the
Jacobian (the earlier default), the diagonal step (MuJoCo-Warp's) and the
explicit one. Each configuration runs ``--repeat`` times (this CPU is shared: the
wall time varies by up to 1.5 times from run to run); the table gives the fastest and the
median wall time, the real-time factor of the fastest (simulated / wall; outputs included,
start-up excluded), the grain model's share, and displacement, slip and mean screw motor
torque over the second half with their errors against the first row (0.25 ms, the reference).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from pathlib import Path
from tempfile import TemporaryDirectory

import numpy as np

from graindrill.outputs import read_timeseries
from graindrill.scene import load_scene
from graindrill.simulation import Simulation

#: (label, step s, overrides)
CONFIGS = [
    ("full 0.25 ms (reference)", 2.5e-4, []),
    ("full 0.5 ms", 5e-4, []),
    ("full 1 ms", 1e-3, []),
    ("full 2 ms (default)", 2e-3, []),
    ("full 2.5 ms (the largest allowed)", 2.5e-3, []),
    ("full 2 ms, blades left out of the Jacobian (jacobian_speed 0.2)", 2e-3, ["grain.jacobian_speed=0.2"]),
    ("diagonal 0.5 ms (the earlier default)", 5e-4, ['grain.jacobian="diagonal"']),
    ("explicit 0.125 ms", 1.25e-4, ["grain.implicit=false"]),
]


def run(dt: float, overrides: list[str], device: str, repeat: int) -> dict:
    walls, summary, ts = [], None, None
    for _ in range(repeat):
        scene = load_scene("default_rft", [f"physics.timestep={dt}", f'physics.device="{device}"', *overrides])
        sim = Simulation(scene)
        with TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            summary = sim.run(Path(tmp), progress=False)
            walls.append(time.perf_counter() - t0)
            ts = {k: np.asarray(v) for k, v in read_timeseries(Path(tmp) / "timeseries.csv").items()}
    late = ts["t"] > 0.5 * summary["sim_s"]
    torque = float(np.mean([ts[f"screw{i}_torque"][late] for i in range(1, 5)]))
    best = min(walls)
    return {"timestep_s": dt, "overrides": overrides, "wall_s_best": best, "wall_s_median": statistics.median(walls),
            "repeats": repeat, "sim_s": summary["sim_s"], "real_time_factor": summary["sim_s"] / best,
            "step_us": 1e6 * best / summary["steps"], "grain_share": summary["grain_seconds"] / walls[-1],
            "displacement_m": summary["displacement_m"], "mean_slip": summary["mean_slip"], "screw_torque_nm": torque,
            "elements": summary["rft_elements"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--repeat", type=int, default=3, help="runs per configuration (the fastest is reported)")
    ap.add_argument("--only", nargs="+", default=None, help="labels (substrings) of the configurations to run")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    configs = [c for c in CONFIGS if args.only is None or any(o in c[0] for o in args.only)]
    rows = []
    for label, dt, over in configs:
        r = run(dt, over, args.device, 1 if dt < 1e-3 else args.repeat)
        r["config"] = label
        rows.append(r)
        print(f"{label}: {r['wall_s_best']:.2f} s, RTF {r['real_time_factor']:.2f}, displacement {r['displacement_m']:.5f} m", flush=True)
    ref = rows[0]
    print("| configuration | step ms | elements | wall s (best / median) | real-time factor | us per step | grain share | "
          "displacement m (error) | slip (error) | screw torque N m (error) |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        r["error"] = {k: r[k] / ref[k] - 1.0 for k in ("displacement_m", "screw_torque_nm")}
        r["error"]["mean_slip"] = r["mean_slip"] - ref["mean_slip"]
        e = r["error"]
        print(f"| {r['config']} | {1e3 * r['timestep_s']:g} | {r['elements']} | {r['wall_s_best']:.2f} / {r['wall_s_median']:.2f} | "
              f"{r['real_time_factor']:.2f} | {r['step_us']:.0f} | {100 * r['grain_share']:.0f} % | "
              f"{r['displacement_m']:.4f} ({100 * e['displacement_m']:+.1f} %) | {r['mean_slip']:.4f} ({e['mean_slip']:+.4f}) | "
              f"{r['screw_torque_nm']:.2f} ({100 * e['screw_torque_nm']:+.1f} %) |")
    if args.json:
        Path(args.json).write_text(json.dumps({"device": args.device, "machine": platform.processor() or platform.machine(),
                                               "reference": ref["config"], "rows": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

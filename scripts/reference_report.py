"""Table of drilling runs against the paper (spec section 6), from the runs' summary.json files.

    python scripts/reference_report.py out/gpu/reference out/gpu/sweep_180 out/gpu/sweep_240 --md docs/reference.md

Each run directory holds the ``summary.json`` (and ``timeseries.csv``, for the mean screw
motor torque over the driven period) that ``graindrill run`` wrote. The paper's
values: mean speed 0.0086 / 0.0182 / 0.030 m/s and slip 98 / 96.94 / 95.9 % at 180 / 240 /
300 rpm; 95 mm of advance in the 3 s of the reference run.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from graindrill.outputs import read_timeseries

PAPER = {180: (0.0086, 0.98), 240: (0.0182, 0.9694), 300: (0.030, 0.959)}
PAPER_DISPLACEMENT_300 = 0.095


def screw_torque(run: Path, start: float) -> float:
    """Mean |motor torque| of the four screws after ``start`` (s), N m (nan without a timeseries)."""
    path = run / "timeseries.csv"
    if not path.exists():
        return float("nan")
    cols = read_timeseries(path)
    keep = [k for k, t in enumerate(cols["t"]) if t >= start]
    vals = [abs(cols[f"screw{i}_torque"][k]) for k in keep for i in range(1, 5)]
    return sum(vals) / len(vals) if vals else float("nan")


def row(run: Path) -> dict:
    s = json.loads((run / "summary.json").read_text())
    cfg = json.loads((run / "scene.json").read_text()) if (run / "scene.json").exists() else {}
    rpm = cfg.get("rotors", {}).get("screws", {}).get("rpm")
    model = cfg.get("effects", {}).get("grain", "?")
    return {"run": run.name, "rpm": rpm, "model": model, "screw_torque_nm": screw_torque(run, float(s.get("drive_start_s") or 0.0)),
            **{k: s.get(k) for k in ("displacement_m", "mean_speed_mps", "mean_slip", "wall_s", "sim_s", "real_time_factor",
                                     "n_particles", "device", "complete", "grain_dt_s", "grain_substeps")}}


def table(rows: list[dict], card: str) -> str:
    out = [f"Runs on {card}.", "",
           "| run | grain | screw rpm | displacement m (paper) | mean speed m/s (paper) | slip (paper) | screw torque N m "
           "| particles | wall s | simulated s | real-time factor |",
           "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in rows:
        rpm = r["rpm"]
        pv, ps = PAPER.get(int(rpm), (None, None)) if rpm else (None, None)
        partial = r["complete"] is False  # stopped (time limit, guard) before the scene's end: its displacement covers less time
        pd = " (partial run)" if partial else (f" ({PAPER_DISPLACEMENT_300})" if rpm == 300 else "")
        rtf = r["real_time_factor"] if r["real_time_factor"] is not None else r["sim_s"] / r["wall_s"]
        out.append(f"| {r['run']} | {r['model']} | {rpm} | {r['displacement_m']:.4f}{pd} | {r['mean_speed_mps']:.4f} ({pv}) | "
                   f"{r['mean_slip']:.3f} ({ps}) | {r['screw_torque_nm']:.1f} | {r['n_particles']} | {r['wall_s']:.1f} | "
                   f"{r['sim_s']:.2f} | {rtf:.3g} |")
    if any(r["complete"] is False for r in rows):
        out += ["", "A partial run stopped before the scene's end (time limit or guard): its speed and slip are over the "
                "driven time it reached, and its displacement is not comparable with the paper's 95 mm in 3 s."]
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--card", default="(card not recorded)")
    ap.add_argument("--md", default=None)
    args = ap.parse_args(argv)
    rows = [row(Path(r)) for r in args.runs]
    text = table(rows, args.card)
    print(text)
    if args.md:
        Path(args.md).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())

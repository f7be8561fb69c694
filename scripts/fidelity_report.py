"""Writes docs/fidelity.json (and prints its table) from run folders and traction-rig records.

    python scripts/fidelity_report.py --runs out/ref300 out/ref240 ... [--rig out/traction/traction.json ...]
        [--device "NVIDIA H200"] [--json docs/fidelity.json] [--merge]
        [--speed-png docs/fidelity_speed.png --labels "open front" "sealed nose"]
        [--rpm-png docs/fidelity_rpm.png --series "RFT=rft_g3,rft_g4,rft_g5" "DEM 10 mm=..."]
    python scripts/fidelity_report.py --window 0.30 0.40 --runs out/a out/b   # means over one window, JSON; no record written

``--merge`` keeps the runs and rig records already in the JSON (a run of the same name is replaced).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from graindrill.fidelity import build, plot_rpm, plot_speeds, table, window_means


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", nargs="*", default=[], help="run folders (each with summary.json and scene.json)")
    p.add_argument("--rig", nargs="*", default=[], help="traction.json files of graindrill traction")
    p.add_argument("--device", default=None, help="device name to record (default: the summary's device)")
    p.add_argument("--json", default="docs/fidelity.json", help="output JSON (default: docs/fidelity.json)")
    p.add_argument("--merge", action="store_true", help="keep the records already in the JSON")
    p.add_argument("--speed-png", default=None, help="also plot the runs' axial speed against time since the rotors started")
    p.add_argument("--labels", nargs="*", default=None, help="legend labels of --runs for --speed-png (default: folder names)")
    p.add_argument("--rpm-png", default=None, help="also plot speed against rpm for the --series (from the written JSON)")
    p.add_argument("--series", nargs="*", default=[], help="LABEL=run1,run2,... : the runs of one line of --rpm-png")
    p.add_argument("--window", nargs=2, type=float, default=None, metavar=("T0", "T1"),
                   help="only print each --runs folder's means over T0 <= t <= T1 (s) as JSON lines (run or rig-point folders)")
    a = p.parse_args()
    if a.window is not None:
        if not a.runs or a.window[1] < a.window[0]:
            p.error("--window T0 T1 needs T0 <= T1 and at least one --runs folder")
        for r in a.runs:
            try:
                print(json.dumps(window_means(Path(r), *a.window)))
            except (OSError, ValueError) as e:
                p.error(str(e))
        return
    series = []
    for s in a.series:
        label, sep, names = s.partition("=")
        if not sep or not names:
            p.error(f"--series: {s!r} is not LABEL=run1,run2,...")
        series.append((label, names.split(",")))
    if a.rpm_png and not series:
        p.error("--rpm-png needs at least one --series LABEL=run1,run2,...")
    if a.labels is not None and len(a.labels) != len(a.runs):
        p.error(f"--labels: {len(a.labels)} given, one per run folder ({len(a.runs)}) needed")
    rec = build([Path(r) for r in a.runs], [Path(r) for r in a.rig], a.device)
    out = Path(a.json)
    if a.merge and out.is_file():
        old = json.loads(out.read_text())
        names = {r["name"] for r in rec["runs"]}
        rec["runs"] = [r for r in old.get("runs", []) if r["name"] not in names] + rec["runs"]
        srcs = {r["source"] for r in rec["rig"]}
        rec["rig"] = [r for r in old.get("rig", []) if r["source"] not in srcs] + rec["rig"]
    out.write_text(json.dumps(rec, indent=1) + "\n")
    print(table(rec))
    print(f"wrote {out}")
    if a.speed_png:
        plot_speeds([Path(r) for r in a.runs], Path(a.speed_png), a.labels)
        print(f"wrote {a.speed_png}")
    if a.rpm_png:
        try:
            plot_rpm(rec, Path(a.rpm_png), series)
        except KeyError as e:
            p.error(str(e.args[0]))
        print(f"wrote {a.rpm_png}")


if __name__ == "__main__":
    main()

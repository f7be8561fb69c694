"""Run the stability suite (tests/stability) and write its table to docs/stability.md.

    python scripts/stability_report.py                 # cheap versions, CPU (-m "not gpu": the default run's and the slow ones)
    python scripts/stability_report.py --device cuda   # cheap versions + the full ones (-m gpu) on the GPU
    python scripts/stability_report.py --device cuda --full-only --out docs/stability_gpu.md

Each test records (case, bound, measured, pass) through ``stab.bound``; this script collects
the records, names the card (or CPU) it ran on, and writes the Markdown table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return f"{line.split(':', 1)[1].strip()} ({os.cpu_count()} cores visible; warp CPU kernels use one)"
    except OSError:
        pass
    return f"{platform.processor() or platform.machine()} ({os.cpu_count()} cores)"


def gpu_name() -> str:
    try:
        out = subprocess.run(["nvidia-smi", "--query-gpu=name,memory.total,driver_version", "--format=csv,noheader"],
                             capture_output=True, text=True, timeout=30).stdout.strip()
        if out:
            return out.splitlines()[0]
    except (OSError, subprocess.SubprocessError):
        pass
    return "a CUDA device (nvidia-smi not found)"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="cuda: also run the full (-m gpu) versions there")
    ap.add_argument("--out", default=str(ROOT / "docs" / "stability.md"))
    ap.add_argument("--cache", default=None, help="bed cache kept between runs (default: a fresh one per run)")
    ap.add_argument("--full-only", action="store_true", help="with --device cuda: only the full (-m gpu) cases (a GPU machine "
                    "whose warp has no CPU compiler cannot run the cheap CPU ones)")
    ap.add_argument("--card", default=None, help="the GPU's name (default: nvidia-smi's; give it with --record)")
    ap.add_argument("--log", default=None, help="with --record: the pytest log of that run (for its summary line)")
    ap.add_argument("-k", default=None, help="only the tests matching this pytest -k expression")
    ap.add_argument("--record", default=None, help="format this JSON-lines record of an earlier run (GRAINDRILL_STABILITY_RECORD) "
                    "instead of running the suite")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        record = Path(tmp) / "record.jsonl"
        env = dict(os.environ, GRAINDRILL_STABILITY_RECORD=str(record), GRAINDRILL_STABILITY_DEVICE=args.device)
        env.setdefault("WARP_CACHE_PATH", str(ROOT / ".warpcache"))
        if args.cache:
            env["GRAINDRILL_STABILITY_CACHE"] = args.cache
        marks = ("gpu" if args.full_only else "gpu or not gpu") if args.device == "cuda" else "not gpu"
        cmd = [sys.executable, "-m", "pytest", str(ROOT / "tests" / "stability"), "-q", "-m", marks, "-p", "no:cacheprovider",
               "-o", "addopts=-ra"]  # one process (no xdist workers): the record's rows keep the tests' order
        if args.k:
            cmd += ["-k", args.k]
        t0 = time.time()
        if args.record:
            record = Path(args.record)
            text = Path(args.log).read_text() if args.log else "(from the record of a full pytest run) passed"
            failed = " failed" in text or " error" in text
            proc = subprocess.CompletedProcess(cmd, int(failed), text, "")
        else:
            proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
        wall = time.time() - t0
        rows = [json.loads(line) for line in record.read_text().splitlines()] if record.exists() else []
    tail = [line for line in proc.stdout.splitlines() if " passed" in line or " failed" in line or " error" in line]
    card = cpu_name()
    if args.device == "cuda":
        card = (args.card or gpu_name()) + (" (full cases only)" if args.full_only else " (full cases); cheap cases on " + cpu_name())
    lines = ["# Stability suite", "",
             f"Ran on: **{card}**, {time.strftime('%Y-%m-%d')}; "
             + ("full cases on CUDA." if args.device == "cuda" else "full (`-m gpu`) cases not run: they need `--device cuda`."),
             f"Command: `python scripts/stability_report.py --device {args.device}` (pytest `-m \"{marks}\"`), "
             f"{wall:.0f} s wall; pytest: {tail[-1].strip('= ') if tail else 'no summary (see its output)'}.", "",
             "Cases of issue 7 and the hard cases of issue 23 (see `tests/stability/`; each test's docstring states the set-up "
             "and why the bound).",
             "Cheap versions: coarse soft grain (30-40 mm, G/100-G/3.3) around the short machine, on the CPU; "
             "`(full)`: finer, stiffer grain, the spec machine, longer runs, on the GPU.", "",
             "| case | bound | measured | pass |", "| --- | --- | --- | --- |"]
    for r in rows:
        case = r["case"].replace("|", "\\|")
        lines.append(f"| {case} | {r['bound']} | {r['measured']:.4g} | {'yes' if r['pass'] else '**no**'} |")
    if args.device == "cpu" and not args.record:  # the GPU-only (full) cases by name: marked gpu, not run on this machine
        gpu = subprocess.run([sys.executable, "-m", "pytest", str(ROOT / "tests" / "stability"), "--collect-only", "-q", "-m", "gpu",
                              "-p", "no:cacheprovider"], cwd=ROOT, env=env, capture_output=True, text=True)
        ids = [line.split("tests/stability/", 1)[-1] for line in gpu.stdout.splitlines() if "::" in line]
        if ids:
            lines += ["", f"Not run here ({len(ids)} GPU-only full cases, marked `gpu`; run them with "
                      "`python scripts/stability_report.py --device cuda` on a CUDA machine):", ""]
            lines += [f"- `{i}`" for i in ids]
    if proc.returncode != 0:
        lines += ["", "pytest failed; its last lines:", "", "```", *proc.stdout.splitlines()[-25:], "```"]
    Path(args.out).write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out} ({len(rows)} bounds, pytest exit {proc.returncode})")
    return proc.returncode


if __name__ == "__main__":
    sys.exit(main())

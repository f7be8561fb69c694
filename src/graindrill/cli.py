"""Command line: ``graindrill run | bed | scene-reference``.

Bad input prints one line naming the field, its value and what is allowed, and exits
with status 2 (no traceback). A run stopped by a guard exits with status 3; an
interrupted run (Ctrl-C) exits with 130 after closing its outputs.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from graindrill.errors import InputError, SimulationError


def _run(args: argparse.Namespace) -> int:
    from graindrill.scene import load_scene

    scene = load_scene(args.scene, args.set or [])
    from graindrill.effects import check_available

    check_available(scene, args.scene)
    from graindrill.simulation import Simulation

    out = Path(args.out) if args.out else Path(scene.output.dir or Path("out") / scene.name)
    sim = Simulation(scene)
    summary = sim.run(out, progress=not args.quiet)
    print(json.dumps({k: summary[k] for k in ("sim_s", "wall_s", "displacement_m", "mean_speed_mps", "mean_slip", "n_particles")}))
    print(f"wrote {out / 'timeseries.csv'} and {out / 'summary.json'}")
    return 0


def _bed(argv: list[str]) -> int:
    try:
        from graindrill.grain.bed import bed_command
    except ImportError:
        raise InputError("command", "bed", "a command this version implements (the grain engine is not installed)") from None
    return bed_command(argv)


def _scene_reference(args: argparse.Namespace) -> int:
    from graindrill.coupling.effect import GrainConfig
    from graindrill.fields import describe
    from graindrill.scene import Scene
    from graindrill.schedule import Schedule

    rows = [r for r in describe(Scene) if r[0] != "grain"] + [("rotors.<rotor>." + r[0], *r[1:]) for r in describe(Schedule)]
    rows += [("grain." + r[0], *r[1:]) for r in describe(GrainConfig)]
    print("| key | default | unit | allowed | meaning |")
    print("| --- | --- | --- | --- | --- |")
    for key, default, unit, allowed, doc in rows:
        print(f"| `{key}` | `{default}` | {unit} | {allowed} | {doc} |")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="graindrill", description="Simulator of the drill-in granary grain condition detector")
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a scene headless, writing timeseries.csv and summary.json")
    run.add_argument("scene", nargs="?", default=None, help="scene file or name in scenes/ (default: scenes/default.toml)")
    run.add_argument("--out", default=None, help="output directory (default: out/<scene name>)")
    run.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scene key, e.g. rotors.screws.rpm=240")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.set_defaults(func=_run)
    sub.add_parser("bed", help="pour and settle a grain bed into the cache (see graindrill bed --help)", add_help=False)
    ref = sub.add_parser("scene-reference", help="print the scene file reference as a Markdown table")
    ref.set_defaults(func=_scene_reference)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if argv[:1] == ["bed"]:
            return _bed(argv[1:])
        args = build_parser().parse_args(argv)
        return args.func(args)
    except InputError as exc:
        print(f"graindrill: error: {exc}", file=sys.stderr)
        return 2
    except SimulationError as exc:
        print(f"graindrill: run stopped: {exc}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print("graindrill: interrupted; outputs written so far are valid", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())

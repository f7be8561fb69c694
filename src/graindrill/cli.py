"""Command line: ``graindrill run | bed | view | scene-reference | experiment``.

Bad input prints one line naming the field, its value and what is allowed, and exits
with status 2 (no traceback). A run stopped by a guard exits with status 3; an
interrupted run (Ctrl-C, or SIGTERM from ``timeout`` or a batch scheduler) exits with 130
after closing its outputs (``summary.json`` then says ``"complete": false``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from graindrill.errors import InputError, SimulationError


def _run(args: argparse.Namespace) -> int:
    from graindrill.scene import load_scene

    sets = list(args.set or [])
    if args.rrd:  # --rrd FILE: the recording effect on, writing FILE
        sets += ["effects.recording=true", "recording.file=" + json.dumps(str(args.rrd))]
    if args.threads is not None:  # --threads N: physics.threads (checked with the scene's other keys)
        sets += ["physics.threads=" + args.threads]
    scene = load_scene(args.scene, sets)
    from graindrill.effects import check_available

    check_available(scene, args.scene)
    from graindrill.simulation import Simulation

    out = Path(args.out) if args.out else Path(scene.output.dir or Path("out") / scene.name)
    sim = Simulation(scene)
    summary = sim.run(out, progress=not args.quiet)
    print(json.dumps({k: summary[k] for k in ("sim_s", "wall_s", "displacement_m", "mean_speed_mps", "mean_slip", "n_particles")}))
    print(f"wrote {out / 'timeseries.csv'} and {out / 'summary.json'}")
    if summary.get("recording_file"):
        print(f"wrote {summary['recording_file']} (graindrill view {summary['recording_file']})")
    return 0


def _has_display() -> bool:
    """Whether a viewer window can open here (macOS and Windows: always; elsewhere X11 or Wayland)."""
    import os

    return sys.platform in ("darwin", "win32") or bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def _view(args: argparse.Namespace) -> int:
    import shutil
    import subprocess

    path = Path(args.file)
    if not path.is_file():
        raise InputError("file", str(path), "an existing .rrd file (graindrill run --rrd FILE writes one)")
    exe = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    cmd = [exe, str(path)] if Path(exe).is_file() else [sys.executable, "-m", "rerun", str(path)]
    if args.print_only or not _has_display():
        from importlib.metadata import version

        sdk = version("rerun-sdk")  # a dependency; the viewer must match the SDK that wrote the file
        print(f"no display here; open the recording on a machine with one: rerun {path}  "
              f"(pip install rerun-sdk=={'.'.join(sdk.split('.')[:2])}.*), or drag the file into https://app.rerun.io/version/{sdk}")
        return 0
    subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    print(f"opened {path} in the Rerun viewer ({' '.join(cmd)})")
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
    run.add_argument("--rrd", default=None, metavar="FILE", help="also write a Rerun recording to FILE (turns effects.recording on)")
    run.add_argument("--threads", default=None, metavar="N", help="CPU threads for the grain kernels (sets physics.threads; "
                     "default: all cores)")
    run.set_defaults(func=_run)
    view = sub.add_parser("view", help="open a Rerun recording (.rrd) in the viewer, or say how to")
    view.add_argument("file", help="the .rrd file")
    view.add_argument("--print", dest="print_only", action="store_true", help="only print how to open it")
    view.set_defaults(func=_view)
    sub.add_parser("bed", help="pour and settle a grain bed into the cache (see graindrill bed --help)", add_help=False)
    sub.add_parser("experiment", help="the study's experiments: single-factor, steering, report (see graindrill experiment --help)",
                   add_help=False)
    ref = sub.add_parser("scene-reference", help="print the scene file reference as a Markdown table")
    ref.set_defaults(func=_scene_reference)
    return p


def _terminate(signum: int, frame: object) -> None:
    raise KeyboardInterrupt  # closes the outputs as Ctrl-C does


def main(argv: list[str] | None = None) -> int:
    import signal

    argv = list(sys.argv[1:] if argv is None else argv)
    if signal.getsignal(signal.SIGTERM) == signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _terminate)
    try:
        if argv[:1] == ["bed"]:
            return _bed(argv[1:])
        if argv[:1] == ["experiment"]:
            from graindrill.experiments.cli import experiment_command

            return experiment_command(argv[1:])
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

"""A/B of the grain-machine contact kernel's band rejects on a coupled run's state.

    python scripts/bench_machine_contact.py default --start 0.4 --json out/bench_machine_contact.json

Runs the scene to ``--start`` (simulated s; the drive starts at 0.27 s), then launches the
grain-machine contact kernel (:class:`graindrill.coupling.machine_contact.MachineContact`) on
that state with three settings of its rejects before the mesh query
(:mod:`graindrill.coupling.band_reject`):

- ``bands``: as built (the radial band of every part and the band about each blade's sheet);
- ``radial``: the radial band only (every part treated as a plain mesh);
- ``none``: no band reject (the kernel as it was before them: box test, then the mesh query).

First, from one saved state, one launch of each setting: every output (per-particle forces,
torques and rolling terms, the bodies' wrench sums, the history slots, the guard flags) must
equal ``none``'s bit for bit, since a skipped query is one that finds no contact. Then each
setting is timed over ``--launches`` launches, the settings alternating over ``--reps``
repetitions (median per setting). Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import warp as wp

from graindrill.coupling.machine_contact import FLAG_CONTACTS
from graindrill.scene import load_scene
from graindrill.simulation import Simulation

SETTINGS = ("bands", "radial", "none")


def written(mc: Any, st: Any) -> tuple[Any, ...]:
    """Every array the contact kernel writes (the guard flags last)."""
    return st.force_ext, st.torque_ext, st.roll_ext, mc.body_force, mc.body_torque, mc.slot_part, mc.slot_spring, mc.flags


def outputs(mc: Any, st: Any) -> list[np.ndarray]:
    """Host copies of everything the contact kernel writes."""
    return [a.numpy().copy() for a in written(mc, st)]


def restore(mc: Any, st: Any, saved: list[np.ndarray]) -> None:
    for a, v in zip(written(mc, st), saved):
        a.assign(v)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--start", type=float, default=0.4, help="simulated time (s) to run to first")
    ap.add_argument("--launches", type=int, default=50)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    if args.launches < 1 or args.reps < 1:
        raise SystemExit("--launches and --reps must be >= 1")
    sim = Simulation(load_scene(args.scene, args.set))
    grain = next((e for e in sim.effects if e.name == "grain.dem"), None)
    if grain is None:
        raise SystemExit(f"scene {args.scene!r} has no dem grain effect (effects.grain = \"dem\")")
    t0 = time.perf_counter()
    while sim.time < args.start - 1e-12:
        sim.step()
    reach_s = time.perf_counter() - t0
    mc, st, solver, dt = grain.contact, grain.state, grain.solver, grain.dt
    band0 = mc.part_band.numpy().copy()
    radial = band0.copy()
    radial[:, 2] = 0.0  # lead 0: no blade, the radial band only
    off = radial.copy()
    off[:, 5], off[:, 6] = -1.0e3, 1.0e3  # radial band (-1 km, 1 km): never rejects
    records = {"bands": band0, "radial": radial, "none": off}

    def use(setting: str) -> None:
        mc.part_band.assign(records[setting])

    saved = outputs(mc, st)
    result: dict[str, Any] = {"scene": args.scene, "overrides": args.set, "start_s": sim.time, "particles": st.n,
                              "parts": mc.n_parts, "substeps": grain.substeps, "device": str(mc.device), "reach_wall_s": reach_s}
    got = {}
    for s in SETTINGS:
        use(s)
        restore(mc, st, saved)
        mc.apply(solver, st, dt)
        wp.synchronize_device(mc.device)
        got[s] = outputs(mc, st)
    result["identical"] = {s: bool(all(np.array_equal(a, b) for a, b in zip(got[s], got["none"]))) for s in SETTINGS}
    result["contacts"] = int(got["none"][-1][FLAG_CONTACTS] - saved[-1][FLAG_CONTACTS])  # world 0, one launch
    times: dict[str, list[float]] = {s: [] for s in SETTINGS}
    for _ in range(args.reps):
        for s in SETTINGS:
            use(s)
            restore(mc, st, saved)
            wp.synchronize_device(mc.device)
            t = time.perf_counter()
            for _ in range(args.launches):
                mc.apply(solver, st, dt)
            wp.synchronize_device(mc.device)
            times[s].append((time.perf_counter() - t) / args.launches)
    use("bands")
    restore(mc, st, saved)
    med = {s: statistics.median(v) for s, v in times.items()}
    result["ms_per_launch"] = {s: 1e3 * v for s, v in med.items()}
    result["ms_per_launch_all"] = {s: [1e3 * x for x in v] for s, v in times.items()}
    result["speedup_vs_none"] = {s: med["none"] / med[s] for s in SETTINGS}
    print(f"{st.n} particles, {mc.n_parts} parts, t = {sim.time:.3f} s, {result['contacts']} contacts, device {mc.device}")
    print(f"{'setting':<8} {'ms per launch':>14} {'per MuJoCo step':>16} {'x vs none':>10} {'identical':>10}")
    for s in SETTINGS:
        print(f"{s:<8} {1e3 * med[s]:14.3f} {1e3 * med[s] * grain.substeps:16.3f} {result['speedup_vs_none'][s]:10.2f} "
              f"{str(result['identical'][s]):>10}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0 if all(result["identical"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())

"""Roll out a policy on a graindrill dm-control task; optionally write a Rerun recording.

    graindrill task DOMAIN [--policy random|scripted] [--grain dem|rft]
        [--grain-diameter M] [--time-limit S] [--seed N] [--episodes N] [--rrd FILE] [--test]

(also ``python scripts/task_rollout.py DOMAIN ...`` from a checkout). DOMAIN is ``drill``,
``steer`` or ``survey``. ``--policy random`` draws each action uniformly over the action
spec (the five speed targets within the motors' limit); ``--policy scripted`` runs the
task's scripted controller (``scripts/task_<domain>.py`` run that by default). ``--rrd
FILE`` records every episode (machine, grain, every time series of ``graindrill run`` plus
the task's reward, at each control step; the ``episode`` timeline tells them apart).
``--test``: a small, coarse bed and a short episode (seconds of wall time on a laptop CPU).
Prints one JSON line per episode: return, steps, simulated and wall seconds, the task's
result, and ``physics_error`` where the state became invalid and ended the episode.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from graindrill.errors import InputError

TEST_BED = {"grain": {"size": [0.4, 0.4], "height": 0.85, "shear_modulus_scale": 0.03}}
FAST_SENSORS = {"temperature_tau": 0.02, "co2_tau": 0.02, "humidity_tau": 0.02, "sample_interval": 0.01}


def scripted_policy(domain: str) -> Callable[[Any, Any], np.ndarray]:
    """The task's scripted controller as ``policy(physics, task) -> action``."""
    from graindrill.tasks import drill, steer, survey

    if domain == "drill":
        return drill.scripted_action
    if domain == "steer":
        return steer.scripted_action
    return survey.ScriptedSurvey(dwell=0.05 if FAST else None)


FAST = False


def task_args(domain: str, args: argparse.Namespace) -> dict[str, Any]:
    """Task keyword arguments from the command line (``--test`` shrinks the bed and the goal)."""
    kw: dict[str, Any] = {"random": args.seed, "grain_diameter": args.grain_diameter, "rrd": args.rrd}
    overrides: dict[str, Any] = {}
    if args.time_limit is not None:
        kw["time_limit"] = args.time_limit
    if args.test:
        if args.grain == "dem":
            overrides.update(TEST_BED)
        kw.update(grain_diameter=0.045, settle_time=0.1)
        kw.setdefault("time_limit", 0.4 if domain == "survey" else 0.3)
        if domain == "drill":
            kw["advance"] = (0.02, 0.03)
        elif domain == "steer":
            kw["turn_deg"] = (8.0, 10.0)
        else:
            overrides["sensors"] = FAST_SENSORS
            kw.update(n_points=2, spacing=(0.012, 0.015), capture_radius=0.008, jitter=0.003)
    kw["scene_overrides"] = overrides
    return kw


def result(domain: str, env: Any) -> dict[str, Any]:
    """What the episode achieved, in the task's own terms."""
    p, t = env.physics, env.task
    if domain == "drill":
        return {"depth_m": p.depth(), "start_depth_m": t.start_depth, "target_depth_m": t.target_depth,
                "power_fraction": p.motor_power_fraction()}
    if domain == "steer":
        return {"error_deg": math.degrees(t.error(p)), "start_error_deg": math.degrees(t.start_error)}
    return {"reports": [None if r is None else {"score": r["score"], "reading": r["reading"].tolist(),
                                                 "truth": r["truth"].tolist(), "time_s": r["time"]} for r in t.reports]}


def build_parser(domain: str | None = None, default_policy: str = "random", prog: str | None = None) -> argparse.ArgumentParser:
    """The rollout's options (``domain`` given: no DOMAIN argument)."""
    ap = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    if domain is None:
        ap.add_argument("domain", choices=("drill", "steer", "survey"), help="the task")
    ap.add_argument("--policy", choices=("random", "scripted"), default=default_policy,
                    help="uniform random speed targets, or the task's scripted controller")
    ap.add_argument("--grain", choices=("dem", "rft"), default="dem", help="grain model: the DEM bed or resistive force theory")
    ap.add_argument("--grain-diameter", type=float, default=0.03, metavar="M", help="DEM grain diameter, m (the task's resolution)")
    ap.add_argument("--time-limit", type=float, default=None, metavar="S", help="episode length, s (None: the task's, 3 s; survey 200 s)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the task (goals, sensor noise) and of the random policy")
    ap.add_argument("--episodes", type=int, default=1, metavar="N", help="episodes to roll out")
    ap.add_argument("--rrd", default=None, metavar="FILE", help="write a Rerun recording of every episode to this .rrd file")
    ap.add_argument("--test", action="store_true", help="small coarse bed, short episode (seconds of wall time)")
    return ap


def main(domain: str | None = None, default_policy: str = "random", argv: list[str] | None = None, prog: str | None = None) -> int:
    args = build_parser(domain, default_policy, prog).parse_args(argv)
    if args.episodes < 1:
        raise InputError("--episodes", args.episodes, "an integer >= 1")
    if args.time_limit is not None and not args.time_limit > 0:
        raise InputError("--time-limit", args.time_limit, "> 0 s")
    domain = domain or args.domain
    global FAST
    FAST = args.test
    from graindrill.tasks import load

    env = load(domain, args.grain, task_kwargs=task_args(domain, args))
    spec = env.action_spec()
    rng = np.random.default_rng(args.seed)
    for episode in range(args.episodes):
        policy = scripted_policy(domain) if args.policy == "scripted" else None
        t0 = time.perf_counter()
        ts = env.reset()
        total, steps = 0.0, 0
        while not ts.last():
            a = policy(env.physics, env.task) if policy is not None else rng.uniform(spec.minimum, spec.maximum)
            ts = env.step(a)
            total += ts.reward
            steps += 1
            rec = env.physics.sim.effect("recording")
            if rec is not None and rec.rec is not None:  # the task's reward beside graindrill's series
                import rerun as rr

                rec.rec.log("timeseries/task/reward", rr.Scalars(float(ts.reward)))
        out = {"domain": domain, "grain": args.grain, "policy": args.policy, "episode": episode, "return": total,
               "steps": steps, "sim_s": env.physics.time(), "wall_s": time.perf_counter() - t0, **result(domain, env)}
        if env.physics.failure is not None:
            out["physics_error"] = env.physics.failure
        print(json.dumps(out), flush=True)
    env.physics.close()
    if args.rrd:
        print(f"wrote {args.rrd}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

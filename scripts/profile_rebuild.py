"""Per-kernel CUDA timing of forced neighbour rebuilds and of one coupled substep on a scene's bed.

    python scripts/profile_rebuild.py reference --set physics.device="cuda" ... --rebuilds 5
"""

from __future__ import annotations

import argparse
import sys
import time

from graindrill.scene import load_scene
from graindrill.simulation import Simulation


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene")
    ap.add_argument("--set", action="append", default=[])
    ap.add_argument("--rebuilds", type=int, default=5)
    args = ap.parse_args(argv)
    sim = Simulation(load_scene(args.scene, args.set))
    grain = next(e for e in sim.effects if e.name == "grain.dem")
    wp, sol, dev = grain.wp, grain.solver, grain.solver.device
    for _ in range(3):
        sim.step()
    wp.synchronize_device(dev)
    for label, fn in (("rebuild", lambda: sol._rebuild(grain.state, grain.state_b)), ("substeps", grain.driver._substeps)):
        wp.synchronize_device(dev)
        t = time.perf_counter()
        wp.timing_begin(cuda_filter=wp.TIMING_ALL)
        for _ in range(args.rebuilds):
            fn()
        wp.synchronize_device(dev)
        res = wp.timing_end()
        wall = (time.perf_counter() - t) / args.rebuilds
        agg: dict[str, list[float]] = {}
        for r in res:
            agg.setdefault(r.name, [0.0, 0])
            agg[r.name][0] += r.elapsed
            agg[r.name][1] += 1
        print(f"== {label}: {wall * 1e3:.3f} ms wall each ({sol.n} particles)")
        for name, (ms, c) in sorted(agg.items(), key=lambda kv: -kv[1][0])[:14]:
            print(f"  {ms / args.rebuilds:9.3f} ms  x{c // args.rebuilds:<3d} {name[:90]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

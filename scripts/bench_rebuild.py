"""Neighbour-list rebuild cost on a settled lattice bed: each rebuild kernel timed, and the
list build against an older ``neighbors.py`` (A/B, same arrays, lists and flags compared).

    python scripts/bench_rebuild.py --device cuda --n 1000000 [--old-neighbors OLD.py] --json out/rebuild.json

The bed (``lattice_bed``, 6 mm +-10 %) settles for ``--settle`` steps so that pairs touch; then
``--repeat`` forced rebuilds are timed (wall, synchronised) with warp's per-launch timing
(CUDA events on CUDA), next to the same number of plain steps. With ``--old-neighbors`` the
old module's ``build`` kernel runs on the same inputs, and the two lists (count, neighbour
ids, mask, carried springs, reference positions) and flags (overflow, largest count needed)
must agree exactly.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import time
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--settle", type=int, default=300)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--skin", type=float, default=0.1)
    ap.add_argument("--max-neighbors", type=int, default=20, help="slots per particle (small: A/B under overflow)")
    ap.add_argument("--old-neighbors", default=None)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    from graindrill.warp_setup import init_warp

    wp = init_warp(args.device)
    from graindrill.grain.bed import lattice_bed
    from graindrill.grain.materials import soybean_table
    from graindrill.grain.solver import DemSolver
    from graindrill.grain.state import GrainState

    x, r, box = lattice_bed(args.n, spread=0.1, seed=1)
    table = soybean_table()
    a = GrainState.from_numpy(x, r, density=table.materials[0].density, device=args.device)
    b = a.twin()
    sol = DemSolver(DemSolver.Config(device=args.device, skin=args.skin, max_neighbors=args.max_neighbors), table, box, a)
    sol.raise_on_overflow = args.max_neighbors >= 20  # a small capacity overflows on purpose
    a = sol.simulate(a, b, args.settle)
    b = a.twin() if a is not b else b
    dev = sol.device
    old = None
    if args.old_neighbors:
        spec = importlib.util.spec_from_file_location("old_neighbors", args.old_neighbors)
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        old = mod.kernels(sol.scalar)
    nl = sol.nl
    result: dict = {"device": str(dev), "n": sol.n, "skin": args.skin, "kernels_ms": {}}
    if dev.is_cuda:
        result["card"] = dev.name

    def timed(fn, label):
        wp.synchronize_device(dev)
        wp.timing_begin()
        t = time.perf_counter()
        for _ in range(args.repeat):
            fn()
        wp.synchronize_device(dev)
        wall = (time.perf_counter() - t) / args.repeat
        res = wp.timing_end()
        agg: dict[str, float] = {}
        for rr in res:
            agg[rr.name] = agg.get(rr.name, 0.0) + rr.elapsed / args.repeat
        result[label + "_ms"] = wall * 1e3
        result["kernels_ms"][label] = agg
        print(f"== {label}: {wall * 1e3:.3f} ms each ({sol.n} particles)")
        for name, ms in sorted(agg.items(), key=lambda kv: -kv[1])[:12]:
            print(f"  {ms:9.3f} ms  {name[:80]}")

    timed(lambda: sol._rebuild(a, b), "rebuild")

    def step():
        sol.step(a, b)
        sol.step(b, a)

    timed(step, "two_steps")
    if old is not None:  # A/B of the build kernel on the inputs of the last rebuild
        gl = sol.vec3(*[float(c) for c in sol.grid.lower])
        inv_cell = sol.scalar(1.0 / sol.grid.cell)
        dims = wp.vec3i(*sol.grid.dims)
        shape = (nl.capacity, max(nl.n, 1))
        outs = {}
        for tag, kn in (("old", old), ("new", sol.kn)):
            o = [wp.zeros(nl.n, dtype=wp.int32, device=dev), wp.zeros(shape, dtype=wp.int32, device=dev),
                 wp.zeros(nl.n, dtype=wp.int32, device=dev), wp.zeros(shape, dtype=sol.vec3, device=dev),
                 wp.zeros(nl.n, dtype=sol.vec3, device=dev), wp.zeros(4, dtype=wp.int32, device=dev)]
            lead = [0] if kn.build.adj.args[0].label == "offset" else []  # kernels since the CPU threads take an offset
            launch = lambda kn=kn, o=o, lead=lead: wp.launch(kn.build, nl.n, inputs=lead + [  # noqa: E731
                a.x, a.radius, 1, nl.ids, nl.keys, gl, inv_cell, dims, nl.cell_start, nl.cell_end, sol.scalar(sol.skin),
                nl.capacity, 1, nl.count, nl.nbr, nl.mask, nl.spring], outputs=o, device=dev)
            launch()
            wp.synchronize_device(dev)
            t = time.perf_counter()
            for _ in range(args.repeat):
                launch()
            wp.synchronize_device(dev)
            result[f"build_{tag}_ms"] = (time.perf_counter() - t) / args.repeat * 1e3
            for f in o[5:]:
                f.zero_()
            launch()  # once more on zeroed flags: overflow and largest count needed compared as well
            cnt, nb, m, sp = (o[0].numpy(), o[1].numpy(), o[2].numpy(), o[3].numpy())
            keep = np.arange(nl.capacity)[:, None] < cnt[None, :]
            bits = ((m[None, :] >> np.arange(nl.capacity)[:, None]) & 1).astype(bool) & keep
            flags = o[5].numpy()
            outs[tag] = (cnt, np.where(keep, nb, -1), m, np.where(bits[..., None], sp, 0.0), flags[1:3], o[4].numpy())
        same = all(np.array_equal(u, v) for u, v in zip(outs["old"], outs["new"]))
        result["lists_identical"] = bool(same)
        result["mean_neighbors"] = float(outs["new"][0].mean())
        result["overflow"], result["max_needed"] = (int(v) for v in outs["new"][4])
        print(f"build kernel: old {result['build_old_ms']:.3f} ms, new {result['build_new_ms']:.3f} ms "
              f"(x{result['build_old_ms'] / result['build_new_ms']:.2f}); lists identical: {same}; "
              f"{result['mean_neighbors']:.2f} neighbours per particle")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Cell list, sort by cell, and the persistent per-particle neighbour list with history.

Layout (slot-major, so that thread ``i`` reading slot ``s`` is coalesced across a warp):

- ``count[i]``: neighbours of ``i`` (all ``j`` with |x_i - x_j| < r_i + r_j + skin at the
  last rebuild), at most ``capacity`` (<= 32);
- ``nbr[s, i]``: index of neighbour ``s`` of ``i``; ``spring[s, i]``: the tangential spring of
  that pair (in the canonical orientation: as seen from the lower-index particle, so both
  copies of a pair are bit-identical); ``mask[i]`` bit ``s``: the pair touched last step
  (the spring is only read when the bit is set).

Rebuild (when some particle moved more than half the skin since the last one, flag set by
the step kernel): Morton keys of grid cells -> radix sort -> optional reorder of all particle
arrays and of the old list (ids remapped, springs negated where the canonical orientation
flips) -> cell ranges -> new list, carrying springs over by matching neighbour ids.
Pairs that do not fit are counted in ``flags[1]`` (and the largest count needed in
``flags[2]``); the solver raises :class:`~graindrill.errors.SimulationError` on any.
"""

import functools
import math
from types import SimpleNamespace
from typing import Any

import numpy as np
import warp as wp

from graindrill.errors import InputError

MAX_CAPACITY = 32


def overflow_fix(needed: int) -> str:
    """What to change after a neighbour-list overflow where a particle needed ``needed`` slots."""
    if needed <= MAX_CAPACITY:
        return f"raise grain.max_neighbors to {needed} or more (<= {MAX_CAPACITY}), or lower grain.skin"
    return (f"a particle needs {needed} slots, more than the most a list holds ({MAX_CAPACITY}): the grain overlaps too much; "
            "raise grain.shear_modulus_scale (stiffer grain) or lower grain.skin")
MAX_DIM = 1024  # cells per axis (10-bit Morton coordinates)
FLAG_OVERFLOW, FLAG_MAX_NEEDED, FLAG_REBUILDS = 1, 2, 3
#: how the build kernel's atomics combine each flag (graindrill.parallel.Partial folds per-thread copies so)
FLAG_OPS = ("add", "add", "max", "add")


@wp.func
def _spread(v: int):
    v = (v | (v << 16)) & 0x030000FF
    v = (v | (v << 8)) & 0x0300F00F
    v = (v | (v << 4)) & 0x030C30C3
    v = (v | (v << 2)) & 0x09249249
    return v


@wp.func
def _compact(v: int):
    v = v & 0x09249249
    v = (v | (v >> 2)) & 0x030C30C3
    v = (v | (v >> 4)) & 0x0300F00F
    v = (v | (v >> 8)) & 0x030000FF
    v = (v | (v >> 16)) & 0x000003FF
    return v


@wp.func
def _axis_cell(c: Any, lo: Any, inv_cell: Any, nc: int):
    f = wp.clamp((c - lo) * inv_cell, type(c)(-1.0), type(c)(1025.0))
    return wp.clamp(int(wp.floor(f)), 0, nc - 1)


@functools.cache
def kernels(scalar: Any) -> SimpleNamespace:
    """The neighbour kernels for one scalar type (float32 or float64)."""
    vec3 = wp.types.vector(3, scalar)

    @wp.func
    def cell_of(x: vec3, lower: vec3, inv_cell: scalar, dims: wp.vec3i):
        return wp.vec3i(
            _axis_cell(x[0], lower[0], inv_cell, dims[0]),
            _axis_cell(x[1], lower[1], inv_cell, dims[1]),
            _axis_cell(x[2], lower[2], inv_cell, dims[2]),
        )

    @wp.kernel(module="unique", enable_backward=False)
    def cell_keys(
        offset: int,
        x_in: wp.array(dtype=vec3),
        lower: vec3,
        inv_cell: scalar,
        dims: wp.vec3i,
        keys_out: wp.array(dtype=wp.int32),
        ids_out: wp.array(dtype=wp.int32),
    ):
        i = wp.tid() + offset
        c = cell_of(x_in[i], lower, inv_cell, dims)
        keys_out[i] = _spread(c[0]) | (_spread(c[1]) << 1) | (_spread(c[2]) << 2)
        ids_out[i] = i

    @wp.kernel(module="unique", enable_backward=False)
    def inverse(offset: int, perm_in: wp.array(dtype=wp.int32), inv_out: wp.array(dtype=wp.int32)):
        k = wp.tid() + offset
        inv_out[perm_in[k]] = k

    @wp.kernel(module="unique", enable_backward=False)
    def gather_vec3(offset: int, perm_in: wp.array(dtype=wp.int32), a_in: wp.array(dtype=vec3), a_out: wp.array(dtype=vec3)):
        k = wp.tid() + offset
        a_out[k] = a_in[perm_in[k]]

    @wp.kernel(module="unique", enable_backward=False)
    def gather_scalar(offset: int, perm_in: wp.array(dtype=wp.int32), a_in: wp.array(dtype=scalar), a_out: wp.array(dtype=scalar)):
        k = wp.tid() + offset
        a_out[k] = a_in[perm_in[k]]

    @wp.kernel(module="unique", enable_backward=False)
    def gather_int(offset: int, perm_in: wp.array(dtype=wp.int32), a_in: wp.array(dtype=wp.int32), a_out: wp.array(dtype=wp.int32)):
        k = wp.tid() + offset
        a_out[k] = a_in[perm_in[k]]

    @wp.kernel(module="unique", enable_backward=False)
    def gather_rows(offset: int, rows: int, perm_in: wp.array(dtype=wp.int32), a_in: wp.array2d(dtype=vec3),
                    a_out: wp.array2d(dtype=vec3)):
        k = wp.tid() + offset
        p = perm_in[k]
        for s in range(rows):
            a_out[s, k] = a_in[s, p]

    @wp.kernel(module="unique", enable_backward=False)
    def permute_list(
        offset: int,
        reorder: int,
        perm_in: wp.array(dtype=wp.int32),
        inv_in: wp.array(dtype=wp.int32),
        count_in: wp.array(dtype=wp.int32),
        nbr_in: wp.array2d(dtype=wp.int32),
        mask_in: wp.array(dtype=wp.int32),
        spring_in: wp.array2d(dtype=vec3),
        count_out: wp.array(dtype=wp.int32),
        nbr_out: wp.array2d(dtype=wp.int32),
        mask_out: wp.array(dtype=wp.int32),
        spring_out: wp.array2d(dtype=vec3),
    ):
        k = wp.tid() + offset
        p = k
        if reorder != 0:
            p = perm_in[k]
        c = count_in[p]
        m = mask_in[p]
        count_out[k] = c
        mask_out[k] = m
        for s in range(c):
            jo = nbr_in[s, p]
            jn = jo
            if reorder != 0:
                jn = inv_in[jo]
            nbr_out[s, k] = jn
            if (m & (1 << s)) != 0:
                sp = spring_in[s, p]
                if (p < jo) != (k < jn):
                    sp = -sp
                spring_out[s, k] = sp

    @wp.kernel(module="unique", enable_backward=False)
    def cell_ranges(
        offset: int, keys_in: wp.array(dtype=wp.int32), n: int,
        dims: wp.vec3i, start_out: wp.array(dtype=wp.int32), end_out: wp.array(dtype=wp.int32)
    ):
        k = wp.tid() + offset
        key = keys_in[k]
        lin = (_compact(key >> 2) * dims[1] + _compact(key >> 1)) * dims[0] + _compact(key)
        if k == 0:
            start_out[lin] = k
        elif keys_in[k - 1] != key:
            start_out[lin] = k
        if k == n - 1:
            end_out[lin] = k + 1
        elif keys_in[k + 1] != key:
            end_out[lin] = k + 1

    @wp.kernel(module="unique", enable_backward=False)
    def build(
        offset: int,
        x_in: wp.array(dtype=vec3),
        radius_in: wp.array(dtype=scalar),
        reordered: int,
        ids_in: wp.array(dtype=wp.int32),
        keys_in: wp.array(dtype=wp.int32),
        lower: vec3,
        inv_cell: scalar,
        dims: wp.vec3i,
        start_in: wp.array(dtype=wp.int32),
        end_in: wp.array(dtype=wp.int32),
        skin: scalar,
        capacity: int,
        touch_first: int,
        old_count_in: wp.array(dtype=wp.int32),
        old_nbr_in: wp.array2d(dtype=wp.int32),
        old_mask_in: wp.array(dtype=wp.int32),
        old_spring_in: wp.array2d(dtype=vec3),
        count_out: wp.array(dtype=wp.int32),
        nbr_out: wp.array2d(dtype=wp.int32),
        mask_out: wp.array(dtype=wp.int32),
        spring_out: wp.array2d(dtype=vec3),
        xref_out: wp.array(dtype=vec3),
        flags_out: wp.array(dtype=wp.int32),
    ):
        i = wp.tid() + offset
        xi = x_in[i]
        ri = radius_in[i]
        c = cell_of(xi, lower, inv_cell, dims)
        n_old = old_count_in[i]
        m_old = old_mask_in[i]
        # one sweep over the 27 cells; with touch_first the touching pairs fill the slots from the
        # front and the others from the back (in reverse), then the back block is moved behind the
        # front one in discovery order: the list of two sweeps (touching first) at the cost of one
        n_t = int(0)  # noqa: UP018 (warp: a typed, mutable loop variable) listed at the front
        n_b = int(0)  # noqa: UP018 listed at the back
        cnt = int(0)  # noqa: UP018 all found (> capacity: overflow)
        for dz in range(-1, 2):
            cz = c[2] + dz
            if cz < 0 or cz >= dims[2]:
                continue
            for dy in range(-1, 2):
                cy = c[1] + dy
                if cy < 0 or cy >= dims[1]:
                    continue
                for dx in range(-1, 2):
                    cx = c[0] + dx
                    if cx < 0 or cx >= dims[0]:
                        continue
                    lin = (cz * dims[1] + cy) * dims[0] + cx
                    st = start_in[lin]
                    if st < 0:
                        continue
                    key = _spread(cx) | (_spread(cy) << 1) | (_spread(cz) << 2)
                    if keys_in[st] != key:
                        continue  # stale entry: the cell is empty now
                    for k in range(st, end_in[lin]):
                        j = k
                        if reordered == 0:
                            j = ids_in[k]
                        if j == i:
                            continue
                        d = x_in[j] - xi
                        rsum = ri + radius_in[j]
                        reach = rsum + skin
                        d2 = wp.dot(d, d)
                        if d2 < reach * reach:
                            touching = touch_first == 0 or d2 < rsum * rsum
                            if n_t + n_b == capacity and touching and n_b > 0:
                                n_b -= 1  # full: a touching pair evicts the latest other one (as two sweeps keep them)
                            if n_t + n_b < capacity:
                                if touching:
                                    nbr_out[n_t, i] = j
                                    n_t += 1
                                else:
                                    nbr_out[capacity - 1 - n_b, i] = j
                                    n_b += 1
                            cnt += 1
        if n_b > 0:  # the back block, slots [capacity - n_b, capacity) in reverse, to [n_t, n_t + n_b) in order
            lo = capacity - n_b
            for q in range(n_b // 2):  # reverse it in place
                a = lo + q
                b = capacity - 1 - q
                ja = nbr_out[a, i]
                nbr_out[a, i] = nbr_out[b, i]
                nbr_out[b, i] = ja
            for q in range(n_b):  # shift it down (each destination below its source: ascending is safe)
                nbr_out[n_t + q, i] = nbr_out[lo + q, i]
        # carry the springs of the pairs that touched: each old touching neighbour looked up in the new list
        n_new = n_t + n_b
        mask = int(0)  # noqa: UP018 (warp: a typed, mutable loop variable)
        if m_old != 0:
            for so in range(n_old):
                if (m_old & (1 << so)) != 0:
                    jo = old_nbr_in[so, i]
                    for s in range(n_new):
                        if nbr_out[s, i] == jo:
                            spring_out[s, i] = old_spring_in[so, i]
                            mask = mask | (1 << s)
                            break
        if cnt > capacity:
            wp.atomic_add(flags_out, FLAG_OVERFLOW, cnt - capacity)
        if cnt > flags_out[FLAG_MAX_NEEDED]:  # a plain read first: most threads skip the contended atomic
            wp.atomic_max(flags_out, FLAG_MAX_NEEDED, cnt)
        count_out[i] = wp.min(cnt, capacity)
        mask_out[i] = mask
        xref_out[i] = xi
        if i == 0:
            wp.atomic_add(flags_out, FLAG_REBUILDS, 1)

    return SimpleNamespace(**{k: v for k, v in locals().items() if isinstance(v, wp.Kernel)})


class Grid:
    """A uniform grid over ``[lower, upper]`` with cubic cells of at least ``cell`` m.

    Positions outside are clamped into the boundary cells (still correct, only slower).
    """

    def __init__(self, lower: np.ndarray, upper: np.ndarray, cell: float, max_cells: int):
        lower = np.asarray(lower, dtype=np.float64)
        upper = np.asarray(upper, dtype=np.float64)
        ext = np.maximum(upper - lower, cell)
        while True:
            dims = np.maximum(np.ceil(ext / cell).astype(np.int64), 1)
            if dims.max() <= MAX_DIM and int(np.prod(dims)) <= max_cells:
                break
            cell *= 1.1
        self.lower, self.cell, self.dims = lower, float(cell), tuple(int(d) for d in dims)
        self.n_cells = int(np.prod(dims))


class NeighborList:
    """Persistent neighbour lists (current and previous) and the cell-list scratch."""

    def __init__(self, n: int, capacity: int, vec3: Any, device: Any):
        if not 1 <= capacity <= MAX_CAPACITY:
            raise InputError("grain.max_neighbors", capacity, f"[1, {MAX_CAPACITY}]")
        self.n, self.capacity, self.device = n, capacity, device
        z = dict(device=device)
        shape = (capacity, max(n, 1))
        self.count = wp.zeros(n, dtype=wp.int32, **z)
        self.mask = wp.zeros(n, dtype=wp.int32, **z)
        self.nbr = wp.zeros(shape, dtype=wp.int32, **z)
        self.spring = wp.zeros(shape, dtype=vec3, **z)
        self.old_count = wp.zeros(n, dtype=wp.int32, **z)
        self.old_mask = wp.zeros(n, dtype=wp.int32, **z)
        self.old_nbr = wp.zeros(shape, dtype=wp.int32, **z)
        self.old_spring = wp.zeros(shape, dtype=vec3, **z)
        self.x_ref = wp.zeros(n, dtype=vec3, **z)
        self.keys = wp.zeros(2 * n, dtype=wp.int32, **z)
        self.ids = wp.zeros(2 * n, dtype=wp.int32, **z)
        self.inv = wp.zeros(n, dtype=wp.int32, **z)
        self.flags = wp.zeros(4, dtype=wp.int32, **z)
        self.rebuild = wp.ones(1, dtype=wp.int32, **z)  # the step kernel sets it; 1 = rebuild before next step
        self.cell_start = None
        self.cell_end = None

    def set_grid(self, grid: Grid) -> None:
        self.grid = grid
        self.cell_start = wp.full(grid.n_cells, -1, dtype=wp.int32, device=self.device)
        self.cell_end = wp.zeros(grid.n_cells, dtype=wp.int32, device=self.device)

    def bytes(self) -> int:
        """Device memory held, bytes."""
        arrs = [self.count, self.mask, self.nbr, self.spring, self.old_count, self.old_mask, self.old_nbr, self.old_spring, self.x_ref]
        arrs += [self.keys, self.ids, self.inv, self.cell_start, self.cell_end]
        return int(sum(a.capacity for a in arrs if a is not None))

    def stats(self) -> dict[str, int]:
        """Host read of the flags: overflowed pairs, largest count needed, rebuilds so far."""
        f = self.flags.numpy()
        return {"overflow": int(f[FLAG_OVERFLOW]), "max_needed": int(f[FLAG_MAX_NEEDED]), "rebuilds": int(f[FLAG_REBUILDS])}

    def pairs(self) -> np.ndarray:
        """(M, 2) int array of listed pairs (i, j) in current indices (host, for tests)."""
        c = self.count.numpy()
        nb = self.nbr.numpy()
        rows = [(i, nb[s, i]) for i in range(self.n) for s in range(c[i])]
        return np.array(rows, dtype=np.int64).reshape(-1, 2)


def cell_size(max_radius: float, skin: float) -> float:
    """Smallest cell that holds every interacting pair in adjacent cells, m."""
    return 2.0 * max_radius + skin + 1e-9 * max(1.0, math.fabs(max_radius))


def export_history(nl: NeighborList, wall_mask: wp.array, wall_spring: wp.array, pid: wp.array) -> dict[str, np.ndarray]:
    """Tangential springs of touching pairs and walls, keyed by permanent ids (host arrays).

    Returns ``pairs`` (M, 2) pids (a < b), ``pair_spring`` (M, 3) as seen from ``a``,
    ``walls`` (W, 2) (pid, wall index) and ``wall_spring`` (W, 3). Vectorised (no Python
    loop over particles), so million-particle beds export in seconds.
    """
    cnt, nb, mk = nl.count.numpy(), nl.nbr.numpy(), nl.mask.numpy().view(np.uint32).astype(np.int64)
    sp = nl.spring.numpy().astype(np.float64)
    pids = pid.numpy().astype(np.int64)
    n = nl.n
    slot = np.arange(nb.shape[0])[:, None]
    i = np.broadcast_to(np.arange(n)[None, :], (nb.shape[0], n))
    j = nb[:, :n].astype(np.int64)
    valid = (slot < cnt[None, :n]) & (((mk[None, :n] >> slot) & 1) == 1)
    jj = np.where(valid, j, 0)
    sel = valid & (pids[i] < pids[jj])
    si, sj = i[sel], jj[sel]
    springs = sp[:, :n][sel]
    springs = np.where((si < sj)[:, None], springs, -springs)
    wm = wall_mask.numpy().view(np.uint32).astype(np.int64)[:n]
    ws = wall_spring.numpy().astype(np.float64)
    k = np.arange(ws.shape[0])[:, None]
    wsel = ((wm[None, :] >> k) & 1) == 1
    wi = np.broadcast_to(np.arange(n)[None, :], wsel.shape)[wsel]
    wk = np.broadcast_to(k, wsel.shape)[wsel]
    return {
        "pairs": np.stack([pids[si], pids[sj]], axis=1).reshape(-1, 2),
        "pair_spring": springs.reshape(-1, 3),
        "walls": np.stack([pids[wi], wk], axis=1).reshape(-1, 2),
        "wall_spring": ws[:, :n][wsel].reshape(-1, 3),
    }


def import_history(nl: NeighborList, wall_mask: wp.array, wall_spring: wp.array, pid: wp.array, h: dict[str, np.ndarray]) -> None:
    """Load springs saved by :func:`export_history`; the next rebuild carries them over by id.

    Each pair goes into the next free slot of both particles (in pair order); pairs past a
    particle's capacity are dropped (the rebuild then starts them with a zero spring)."""
    pids = pid.numpy()
    n = nl.n
    index = np.empty(len(pids), dtype=np.int64)
    index[pids] = np.arange(len(pids))
    cap = nl.capacity
    pairs = np.asarray(h["pairs"], dtype=np.int64).reshape(-1, 2)
    spring = np.asarray(h["pair_spring"], dtype=np.float64).reshape(-1, 3)
    ia, ib = index[pairs[:, 0]], index[pairs[:, 1]]
    canon = np.where((ia < ib)[:, None], spring, -spring)
    own = np.concatenate([ia, ib])
    other = np.concatenate([ib, ia])
    spr = np.concatenate([canon, canon])
    order = np.argsort(own, kind="stable")
    own, other, spr = own[order], other[order], spr[order]
    start = np.searchsorted(own, own, side="left")
    rank = np.arange(len(own)) - start
    ok = rank < cap
    own, other, spr, rank = own[ok], other[ok], spr[ok], rank[ok]
    cnt = np.bincount(own, minlength=n).astype(np.int32)[:n]
    nb = np.zeros((cap, max(n, 1)), dtype=np.int32)
    sp = np.zeros((cap, max(n, 1), 3), dtype=np.float64)
    mk = np.zeros(n, dtype=np.int64)
    nb[rank, own] = other
    sp[rank, own] = spr
    np.bitwise_or.at(mk, own, np.left_shift(1, rank))
    wm = np.zeros(n, dtype=np.int64)
    ws = np.zeros(wall_spring.shape + (3,), dtype=np.float64)
    walls = np.asarray(h["walls"], dtype=np.int64).reshape(-1, 2)
    wsp = np.asarray(h["wall_spring"], dtype=np.float64).reshape(-1, 3)
    keep = walls[:, 1] < ws.shape[0]
    walls, wsp = walls[keep], wsp[keep]
    wi = index[walls[:, 0]]
    np.bitwise_or.at(wm, wi, np.left_shift(1, walls[:, 1]))
    ws[walls[:, 1], wi] = wsp
    fdt = np.float32 if nl.spring.dtype._wp_scalar_type_ == wp.float32 else np.float64
    nl.count.assign(cnt)
    nl.nbr.assign(nb)
    nl.mask.assign(mk.astype(np.uint32).view(np.int32))
    nl.spring.assign(sp.astype(fdt))
    wall_mask.assign(wm.astype(np.uint32).view(np.int32))
    wall_spring.assign(ws.astype(fdt))
    nl.rebuild.fill_(1)

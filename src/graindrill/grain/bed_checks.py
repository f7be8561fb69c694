"""Checks made before a bed is poured: the device, the bin against the grain size, and the
particle count and memory against the machine's (so a huge bed is refused at once, with the
estimate and the key to change, rather than failing with ``MemoryError`` minutes later)."""

from __future__ import annotations

import math
import os
from typing import TYPE_CHECKING

from graindrill.errors import InputError

if TYPE_CHECKING:
    from graindrill.grain.bed import BedParams

#: the narrowest bin side, in largest particle diameters (the packing read-out samples 2 mean
#: diameters in from every wall; a bin a few grains across is no bed)
MIN_BIN_DIAMETERS = 4.0
#: at most this fraction of the machine's memory (host RAM, or the GPU's) may be asked for
MEMORY_FRACTION = 0.8
#: particle ids are int32 in the kernels
MAX_PARTICLES = 2**31 - 1


def estimated_count(params: BedParams) -> float:
    """Particle count of a bed (float, so that a huge bin does not overflow or allocate)."""
    if params.count is not None:
        return float(params.count)
    v_mean = math.pi / 6.0 * params.diameter**3 * (1.0 + params.spread**2)
    return 0.6 * params.make_bin().floor_area() * float(params.height) / v_mean


def bytes_per_particle(precision: str = "float32", max_neighbors: int = 20) -> int:
    """Memory of one particle while pouring, bytes: two states (x, v, w, radius, mass, inertia,
    ids), the double-buffered neighbour list (index + tangential spring per slot), the cell sort
    and the host copies (float64 x, v, w, radius; the exported history)."""
    s = 8 if precision == "float64" else 4
    state = 2 * (9 * s + 3 * s + 3 * 4)
    lists = 2 * max_neighbors * (4 + 3 * s) + 6 * 4
    host = 10 * 8 + 4 + max_neighbors // 2 * (2 * 8 + 3 * 8)
    return state + lists + host + 64


def memory_limit(device: str) -> tuple[float, str]:
    """Bytes a bed may use on ``device`` and where that figure comes from."""
    if device.startswith("cuda"):
        import warp as wp

        dev = wp.get_device(device)
        total = float(getattr(dev, "total_memory", 0) or 0)
        if total > 0:
            return MEMORY_FRACTION * total, f"{MEMORY_FRACTION:.0%} of {dev.name}'s {total / 2**30:.1f} GiB"
    try:
        total = float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):  # pragma: no cover
        total = 16.0 * 2**30
    return MEMORY_FRACTION * total, f"{MEMORY_FRACTION:.0%} of this machine's {total / 2**30:.1f} GiB"


def check_device(device: str, prefix: str) -> None:
    """``device`` is cpu or a CUDA device warp can see."""
    field = "bed.device" if prefix == "bed." else "physics.device"
    if device != "cpu" and device != "cuda" and not device.startswith("cuda:"):
        raise InputError(field, device, "cpu, cuda or cuda:N")
    if device.startswith("cuda"):
        from graindrill.warp_setup import init_warp

        wp = init_warp("cpu")
        if not wp.is_cuda_available():
            raise InputError(field, device, "'cpu' on this machine (warp sees no CUDA device)")
        if device.startswith("cuda:"):
            k = device.split(":", 1)[1]
            if not k.isdigit() or int(k) >= wp.get_cuda_device_count():
                raise InputError(field, device, f"cuda or cuda:N with N < {wp.get_cuda_device_count()}")


def check_pour(params: BedParams, device: str = "cpu", prefix: str = "bed.", max_neighbors: int = 20) -> None:
    """Refuse a bed that cannot be poured here, before any allocation (keys named with ``prefix``)."""
    check_device(device, prefix)
    dmax = params.diameter * (1.0 + params.spread)
    w, d = params.size
    narrow = w if params.bin == "cylinder" else min(w, d)
    if narrow < MIN_BIN_DIAMETERS * dmax:
        raise InputError(prefix + "diameter", params.diameter,
                         f"at most {narrow / (MIN_BIN_DIAMETERS * (1.0 + params.spread)):.4g} m in this bin "
                         f"(its narrowest side, {narrow:g} m, must hold {MIN_BIN_DIAMETERS:g} of the largest grains); "
                         f"or widen {prefix}size")
    n = estimated_count(params)
    key = prefix + ("count" if params.count is not None else "height")
    value = params.count if params.count is not None else params.height
    if n > MAX_PARTICLES:
        raise InputError(key, value, f"a bed of at most {MAX_PARTICLES:,} particles (this one would hold {n:.3g}); "
                                     f"lower {key} or {prefix}size, or raise {prefix}diameter")
    need = n * bytes_per_particle(params.precision, max_neighbors)
    limit, what = memory_limit(device)
    if need > limit:
        raise InputError(key, value, f"a bed that fits in memory: {n:.3g} particles need about {need / 2**30:.3g} GiB, "
                                     f"more than {what}; lower {key} or {prefix}size, or raise {prefix}diameter")

"""Particle files (``grain.particles``): read and check them before anything is built.

A file is either a bed written by ``graindrill bed --out`` (read as it is, history included)
or bare arrays: ``x`` (N,3) m, ``radius`` (N,) or a scalar, m, optional ``v``, ``w`` (N,3)
m/s and rad/s, ``material`` (N,) integer indices into the material table. Every defect is
one :class:`~graindrill.errors.InputError` naming ``grain.particles``: not an npz file, wrong
shapes, non-finite or non-positive values, material indices out of range, and particles that
overlap by more than half of ``guards.max_overlap`` of the smaller radius (the overlap guard's bound) (coincident centres included), which
no time step could integrate.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from graindrill.errors import InputError

FIELD = "grain.particles"
#: default guards.max_overlap (a scene passes its own)
LOAD_MAX_OVERLAP = 1.0
#: a start may overlap by at most this fraction of guards.max_overlap (pair overlap (r_i + r_j - d) /
#: min(r_i, r_j)); a settled bed of the default soft grain overlaps by about 0.03
START_FRACTION = 0.5


def pair_overlaps(x: np.ndarray, radius: np.ndarray) -> tuple[float, int, int]:
    """Largest overlap of any two spheres as a fraction of the smaller radius, and the pair
    (indices; -1 when no two touch). Cell list of side ``2 max(radius)``, half stencil: O(N log N)."""
    n = len(x)
    if n < 2:
        return 0.0, -1, -1
    h = 2.0 * float(radius.max())
    lo = x.min(axis=0)
    cell = np.floor((x - lo) / h).astype(np.int64)
    dims = cell.max(axis=0) + 2

    def key(c: np.ndarray) -> np.ndarray:
        return (c[:, 0] * dims[1] + c[:, 1]) * dims[2] + c[:, 2]

    keys = key(cell)
    order = np.argsort(keys, kind="stable")
    sk = keys[order]
    best, bi, bj = 0.0, -1, -1
    offsets = np.stack(np.meshgrid(*[np.arange(-1, 2)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    for off in offsets:
        k = key(cell + off)
        start, end = np.searchsorted(sk, k, "left"), np.searchsorted(sk, k, "right")
        for j in range(int((end - start).max(initial=0))):
            idx = start + j
            ok = idx < end
            other = order[np.where(ok, idx, 0)]
            ok &= other > np.arange(n)  # each pair once
            if not ok.any():
                continue
            i = np.flatnonzero(ok)
            o = other[i]
            dist = np.linalg.norm(x[i] - x[o], axis=1)
            ov = (radius[i] + radius[o] - dist) / np.minimum(radius[i], radius[o])
            m = int(np.argmax(ov))
            if ov[m] > best:
                best, bi, bj = float(ov[m]), int(i[m]), int(o[m])
    return best, bi, bj


def _array(z: Any, name: str, path: str, dtype: Any) -> np.ndarray:
    try:
        a = np.asarray(z[name])
        return a.astype(dtype)
    except (ValueError, TypeError) as exc:
        raise InputError(FIELD, path, f"a numeric array '{name}' ({exc})") from None


def load_particles(path: str, params: Any, n_materials: int, max_overlap: float = LOAD_MAX_OVERLAP) -> Any:
    """A :class:`~graindrill.grain.bed.Bed` from a particle file, checked (see the module doc)."""
    import zipfile

    from graindrill.grain.bed import Bed
    from graindrill.grain.bed_cache import BedFileError, load_bed

    file = Path(path)
    if not file.is_file():
        raise InputError(FIELD, path, "an existing .npz file")
    try:
        z = np.load(file, allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise InputError(FIELD, path, f"an npz file (numpy.savez) ({type(exc).__name__})") from None
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise InputError(FIELD, path, "an npz file (numpy.savez) with arrays x and radius, not a single .npy array")
    try:
        with z:
            if "meta" in z.files:
                try:
                    bed = load_bed(file)
                except BedFileError as exc:
                    raise InputError(FIELD, path, f"a sound bed file ({exc.reason})") from None
                x, radius, v, w, material, history, info = bed.x, bed.radius, bed.v, bed.w, bed.material, bed.history, bed.info
            else:
                if "x" not in z.files or "radius" not in z.files:
                    raise InputError(FIELD, path, "an npz file with arrays x (N,3) and radius (N,)")
                x = _array(z, "x", path, np.float64)
                if x.ndim != 2 or x.shape[1] != 3:
                    raise InputError(FIELD, path, f"x of shape (N,3), not {x.shape}")
                n = len(x)
                radius = _array(z, "radius", path, np.float64)
                if radius.ndim == 0:
                    radius = np.full(n, float(radius))
                if radius.shape != (n,):
                    raise InputError(FIELD, path, f"radius of shape ({n},) or a scalar, not {radius.shape}")
                vw = {}
                for name in ("v", "w"):
                    vw[name] = _array(z, name, path, np.float64) if name in z.files else np.zeros((n, 3))
                    if vw[name].shape != (n, 3):
                        raise InputError(FIELD, path, f"{name} of shape ({n},3), not {vw[name].shape}")
                v, w = vw["v"], vw["w"]
                if "material" in z.files:
                    mat = np.asarray(z["material"])
                    if mat.shape != (n,) or not (np.issubdtype(mat.dtype, np.integer) or
                                                 (np.issubdtype(mat.dtype, np.floating) and np.all(mat == np.round(mat)))):
                        raise InputError(FIELD, path, f"material: ({n},) integer indices, not {mat.shape} {mat.dtype}")
                    material = mat.astype(np.int32)
                else:
                    material = np.zeros(n, np.int32)
                history = {"pairs": np.zeros((0, 2), np.int64), "pair_spring": np.zeros((0, 3)),
                           "walls": np.zeros((0, 2), np.int64), "wall_spring": np.zeros((0, 3))}
                info = {"n": n, "source": str(file), "cached": False}
    except InputError:
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise InputError(FIELD, path, f"a readable npz file ({type(exc).__name__}: {exc})") from None
    for name, a in (("x", x), ("radius", radius), ("v", v), ("w", w)):
        if not np.all(np.isfinite(a)):
            raise InputError(FIELD, path, f"finite values in {name} (entry {int(np.flatnonzero(~np.isfinite(a.ravel()))[0])} is not)")
    if np.any(radius <= 0.0):
        raise InputError(FIELD, path, f"radius > 0 m (particle {int(np.flatnonzero(radius <= 0)[0])} has {radius[radius <= 0][0]:g})")
    if len(material) and (material.min() < 0 or material.max() >= n_materials):
        bad = int(np.flatnonzero((material < 0) | (material >= n_materials))[0])
        raise InputError(FIELD, path, f"material indices in [0, {n_materials - 1}] (particle {bad} has {int(material[bad])})")
    ov, i, j = pair_overlaps(x, radius)
    bound = START_FRACTION * max_overlap
    if ov > bound:
        raise InputError(FIELD, path, f"particles that overlap by at most {bound:g} of the smaller radius (half of "
                                      f"guards.max_overlap = {max_overlap:g}); particles {i} and {j} overlap by {ov:.3g} (centres "
                                      f"{np.linalg.norm(x[i] - x[j]):.3g} m apart): separate them, or pour a bed "
                                      "(graindrill bed --out FILE)")
    return Bed(params, x, v, w, radius, material, history, info)

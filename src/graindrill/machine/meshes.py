"""Triangle-mesh primitives for the machine's solids, and exact mesh integrals.

Every mesh here is a closed, consistently oriented surface: vertices ``(n, 3)`` float64 in
metres (in whatever frame the caller's numbers are in), faces ``(m, 3)`` int32, counter-
clockwise seen from outside so that face normals point out of the material and the
divergence-theorem volume is positive.

- :func:`revolve`: a solid of revolution about +x from a meridian profile in ``(x, r)``.
- :func:`hex_boundary`: the boundary of a structured hexahedral block (used for the
  thick helicoid blade, :func:`helicoid_solid`).
- :func:`weld`, :func:`merge`: vertex welding and concatenation.
- :func:`is_watertight`, :func:`mesh_volume`, :func:`mesh_mass_properties` (divergence
  theorem, exact for the polyhedron), :func:`mesh_signed_distance` (brute-force closest
  point + generalized winding number: the reference the grain coupling is tested against).
"""

from __future__ import annotations

import math

import numpy as np

Mesh = tuple[np.ndarray, np.ndarray]


def _finish(v: np.ndarray, f: np.ndarray) -> Mesh:
    """Return float64/int32 arrays with faces flipped so the enclosed volume is positive."""
    v = np.ascontiguousarray(v, dtype=np.float64)
    f = np.ascontiguousarray(f, dtype=np.int32)
    if mesh_volume(v, f) < 0.0:
        f = np.ascontiguousarray(f[:, ::-1])
    return v, f


def _quads(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Split quads (a, b, c, d) (counter-clockwise) into triangles (a, b, c), (a, c, d)."""
    a, b, c, d = (np.ravel(t) for t in (a, b, c, d))
    return np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


def revolve(profile: np.ndarray, segments: int, *, closed: bool = False) -> Mesh:
    """Surface of revolution about the +x axis.

    ``profile``: ``(k, 2)`` points ``(x, r)`` of the meridian section, metres. Open profile
    (``closed=False``): the first and last points lie on the axis (``r == 0``) and become
    poles, all others have ``r > 0``; the result is a closed genus-0 surface (solid
    cylinder, cup, ogive shell). Closed loop (``closed=True``): all ``r > 0``; the result is
    a torus-like closed surface (a tube). ``segments`` vertices per ring, the first at
    azimuth 0 (+y), azimuth measured from +y towards +z. Ring vertices lie on the exact
    surface (the mesh is inscribed).
    """
    prof = np.asarray(profile, dtype=np.float64)
    n = int(segments)
    if n < 3:
        raise ValueError("segments must be >= 3")
    if closed:
        rings, poles = prof, None
    else:
        if prof[0, 1] != 0.0 or prof[-1, 1] != 0.0:
            raise ValueError("an open profile must start and end on the axis (r = 0)")
        rings, poles = prof[1:-1], (prof[0], prof[-1])
    if np.any(rings[:, 1] <= 0.0):
        raise ValueError("profile points other than the poles need r > 0")
    th = 2.0 * math.pi * np.arange(n) / n
    x = np.repeat(rings[:, 0], n)
    r = np.repeat(rings[:, 1], n)
    t = np.tile(th, len(rings))
    verts = [np.stack([x, r * np.cos(t), r * np.sin(t)], 1)]
    nr = len(rings)
    k = np.arange(n)
    k1 = (k + 1) % n
    faces = []
    pairs = [(j, j + 1) for j in range(nr - 1)] + ([(nr - 1, 0)] if closed else [])
    for j0, j1 in pairs:
        faces.append(_quads(j0 * n + k, j0 * n + k1, j1 * n + k1, j1 * n + k))
    if poles is not None:
        p0, p1 = nr * n, nr * n + 1
        verts.append(np.array([[poles[0][0], 0.0, 0.0], [poles[1][0], 0.0, 0.0]]))
        faces.append(np.stack([np.full(n, p0), k1, k], 1))
        last = (nr - 1) * n
        faces.append(np.stack([np.full(n, p1), last + k, last + k1], 1))
    return _finish(np.concatenate(verts), np.concatenate(faces))


def hex_boundary(points: np.ndarray) -> Mesh:
    """Boundary of a structured block ``points[s, k, i]``, shape ``(2, nk + 1, ni + 1, 3)``.

    The block is the image of the parameter box ``{0, 1} x [0, nk] x [0, ni]``; its six
    faces are triangulated on the grid and oriented outwards (the orientation of the map is
    detected from the volume sign).
    """
    p = np.asarray(points, dtype=np.float64)
    _, nk1, ni1, _ = p.shape
    idx = np.arange(2 * nk1 * ni1).reshape(2, nk1, ni1)
    k, i = np.meshgrid(np.arange(nk1 - 1), np.arange(ni1 - 1), indexing="ij")
    top = idx[1]
    faces = [_quads(top[k, i], top[k + 1, i], top[k + 1, i + 1], top[k, i + 1])]
    bot = idx[0]
    faces.append(_quads(bot[k, i], bot[k, i + 1], bot[k + 1, i + 1], bot[k + 1, i]))
    ii = np.arange(ni1 - 1)
    K = nk1 - 1
    faces.append(_quads(idx[0, K, ii], idx[0, K, ii + 1], idx[1, K, ii + 1], idx[1, K, ii]))
    faces.append(_quads(idx[0, 0, ii], idx[1, 0, ii], idx[1, 0, ii + 1], idx[0, 0, ii + 1]))
    kk = np.arange(nk1 - 1)
    Imax = ni1 - 1
    faces.append(_quads(idx[0, kk, Imax], idx[1, kk, Imax], idx[1, kk + 1, Imax], idx[0, kk + 1, Imax]))
    faces.append(_quads(idx[0, kk, 0], idx[0, kk + 1, 0], idx[1, kk + 1, 0], idx[1, kk, 0]))
    return _finish(p.reshape(-1, 3), np.concatenate(faces))


def helicoid_solid(
    r_in: float,
    r_out: float,
    x0: float,
    lead: float,
    turns: float,
    hand: int,
    thickness: float,
    *,
    theta0: float = 0.0,
    segments_per_turn: int = 64,
    radial: int = 2,
) -> Mesh:
    """Thick helicoid blade about +x, closed into a solid.

    Mid-surface: ``x = x0 + lead * phi / (2 pi)``, azimuth ``theta = theta0 + hand * phi``
    (from +y towards +z), ``phi`` in ``[0, 2 pi turns]``, ``r`` in ``[r_in, r_out]``. The solid
    spans ``x +- thickness / 2`` (axial thickness), so its volume is exactly
    ``thickness * turns * pi * (r_out**2 - r_in**2)``. ``hand`` +1: right hand (x advances
    with theta), -1: left hand.
    """
    nk = max(2, int(math.ceil(turns * segments_per_turn)))
    phi = np.linspace(0.0, 2.0 * math.pi * turns, nk + 1)
    r = np.linspace(r_in, r_out, radial + 1)
    th = theta0 + hand * phi
    xc = x0 + lead * phi / (2.0 * math.pi)
    pts = np.empty((2, nk + 1, radial + 1, 3))
    for s, dx in enumerate((-0.5 * thickness, 0.5 * thickness)):
        pts[s, :, :, 0] = (xc + dx)[:, None]
        pts[s, :, :, 1] = np.cos(th)[:, None] * r[None, :]
        pts[s, :, :, 2] = np.sin(th)[:, None] * r[None, :]
    return hex_boundary(pts)


def weld(vertices: np.ndarray, faces: np.ndarray, tol: float = 1e-9) -> Mesh:
    """Merge vertices closer than about ``tol`` (same cell of a ``tol`` grid); drop faces
    that become degenerate and vertices no face uses."""
    v = np.asarray(vertices, dtype=np.float64)
    key = np.round(v / tol).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    f = inverse.reshape(-1)[np.asarray(faces)]
    ok = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    f = f[ok]
    used, f2 = np.unique(f, return_inverse=True)
    return np.ascontiguousarray(v[first][used]), np.ascontiguousarray(f2.reshape(-1, 3), dtype=np.int32)


def merge(meshes: list[Mesh]) -> Mesh:
    """Concatenate meshes (no welding)."""
    vs, fs, off = [], [], 0
    for v, f in meshes:
        vs.append(v)
        fs.append(np.asarray(f) + off)
        off += len(v)
    return np.concatenate(vs), np.concatenate(fs).astype(np.int32)


def is_watertight(vertices: np.ndarray, faces: np.ndarray) -> bool:
    """True if every edge is shared by exactly two faces with opposite orientation.

    Equivalently: no degenerate face, every directed edge occurs once, and its reverse occurs
    too. Also false if a face index is out of range.
    """
    f = np.asarray(faces, dtype=np.int64)
    nv = len(vertices)
    if f.size == 0 or f.min() < 0 or f.max() >= nv:
        return False
    if np.any((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])):
        return False
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    fwd = e[:, 0] * nv + e[:, 1]
    rev = e[:, 1] * nv + e[:, 0]
    if len(np.unique(fwd)) != len(fwd):
        return False
    return bool(np.array_equal(np.sort(fwd), np.sort(rev)))


def mesh_volume(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Signed enclosed volume, m3 (divergence theorem; positive for outward faces)."""
    v = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0)


def mesh_moments(vertices: np.ndarray, faces: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Exact moments of the enclosed polyhedron: volume V (m3), ``int p dV`` (3,) and
    ``int p p^T dV`` (3, 3), about the frame origin (sum of signed tetrahedra)."""
    v = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    det = np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2]))
    vol = det.sum() / 6.0
    s = v.sum(axis=1)
    first = (det[:, None] * s).sum(0) / 24.0
    second = np.einsum("t,tki,tkj->ij", det, v, v) + np.einsum("t,ti,tj->ij", det, s, s)
    return float(vol), first, second / 120.0


def mesh_mass_properties(vertices: np.ndarray, faces: np.ndarray, density: float) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass (kg), centre of mass (3,) and inertia tensor about the frame origin (3, 3), kg m2,
    of the solid polyhedron at uniform ``density`` (kg/m3)."""
    vol, first, second = mesh_moments(vertices, faces)
    mass = density * vol
    com = first / vol
    inertia = density * (np.trace(second) * np.eye(3) - second)
    return mass, com, inertia


def mesh_inertia(vertices: np.ndarray, faces: np.ndarray, density: float = 1.0) -> np.ndarray:
    """Inertia tensor (3, 3) about the centre of mass, kg m2, at uniform ``density``."""
    mass, com, inertia = mesh_mass_properties(vertices, faces, density)
    return inertia - mass * (com @ com * np.eye(3) - np.outer(com, com))


def closest_point_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Closest points on triangles (a, b, c) to points p (all broadcastable (..., 3));
    Ericson's region test, vectorized."""
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("...i,...i", ab, ap)
    d2 = np.einsum("...i,...i", ac, ap)
    bp = p - b
    d3 = np.einsum("...i,...i", ab, bp)
    d4 = np.einsum("...i,...i", ac, bp)
    cp = p - c
    d5 = np.einsum("...i,...i", ab, cp)
    d6 = np.einsum("...i,...i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        den = 1.0 / (va + vb + vc)
        v = vb * den
        w = vc * den
        out = a + ab * v[..., None] + ac * w[..., None]
        # edge regions
        vab = d1 / (d1 - d3)
        m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        out = np.where(m[..., None], a + ab * vab[..., None], out)
        wac = d2 / (d2 - d6)
        m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        out = np.where(m[..., None], a + ac * wac[..., None], out)
        wbc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        m = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
        out = np.where(m[..., None], b + (c - b) * wbc[..., None], out)
    # vertex regions
    out = np.where(((d1 <= 0) & (d2 <= 0))[..., None], a, out)
    out = np.where(((d3 >= 0) & (d4 <= d3))[..., None], b, out)
    out = np.where(((d6 >= 0) & (d5 <= d6))[..., None], c, out)
    return out


def winding_number(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Generalized winding number of a closed mesh at points (n, 3): 1 inside, 0 outside."""
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]
    pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
    out = np.empty(len(pts))
    step = max(1, 500_000 // max(1, len(tri)))
    for s in range(0, len(pts), step):
        q = tri[None] - pts[s : s + step, None, None, :]
        a, b, c = q[..., 0, :], q[..., 1, :], q[..., 2, :]
        la, lb, lc = (np.linalg.norm(t, axis=-1) for t in (a, b, c))
        num = np.einsum("...i,...i", a, np.cross(b, c))
        den = la * lb * lc + np.einsum("...i,...i", a, b) * lc + np.einsum("...i,...i", a, c) * lb + np.einsum("...i,...i", b, c) * la
        out[s : s + step] = np.arctan2(num, den).sum(-1) / (2.0 * math.pi)
    return out


def mesh_signed_distance(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Brute-force signed distance (m, negative inside) and outward unit normal (n, 3) of a
    closed mesh at points (n, 3). The normal is the unit vector from the closest surface
    point towards the point (flipped inside), or the face normal for points on the surface.
    O(points x faces): a reference, not a fast path."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces)
    tri = v[f]
    pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    dist = np.empty(len(pts))
    normal = np.empty((len(pts), 3))
    step = max(1, 500_000 // max(1, len(tri)))
    for s in range(0, len(pts), step):
        p = pts[s : s + step, None, :]
        q = closest_point_on_triangles(p, tri[None, :, 0], tri[None, :, 1], tri[None, :, 2])
        d2 = ((q - p) ** 2).sum(-1)
        j = np.argmin(d2, axis=1)
        rows = np.arange(len(j))
        qc = q[rows, j]
        dist[s : s + step] = np.sqrt(d2[rows, j])
        diff = pts[s : s + step] - qc
        nrm = np.linalg.norm(diff, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            normal[s : s + step] = np.where((nrm > 1e-12)[:, None], diff / nrm[:, None], fn[j])
    inside = winding_number(v, f, pts) > 0.5
    dist = np.where(inside, -dist, dist)
    normal = np.where(inside[:, None] & (dist < -1e-12)[:, None], -normal, normal)
    return dist, normal

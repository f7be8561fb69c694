"""Exact meridian profiles of the solids of revolution (drum, nose, shell, conveyor core).

A profile is a chain of pieces (:class:`Seg` line segments and :class:`Arc` circular arcs)
in the meridian half-plane ``(x, r)``, ``r >= 0``, of a body frame (x: the body's axis).
Open chains start and end on the axis; closed chains (tubes) return to their start. From
the same pieces come: the mesh (:func:`sample` + :func:`graindrill.machine.meshes.revolve`),
the exact volume / mass properties (:func:`revolved_moments`, Green's theorem with
Gauss-Legendre quadrature along each piece: exact for segments, ~1e-15 relative for arcs)
and the exact signed distance (:func:`signed_distance`).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

_GL_X, _GL_W = np.polynomial.legendre.leggauss(24)
_GL_T = 0.5 * (_GL_X + 1.0)
_GL_W = 0.5 * _GL_W


@dataclasses.dataclass(frozen=True)
class Seg:
    """Line segment from ``p0`` to ``p1`` (x, r), m. ``refine``: subdivide to ``max_edge`` when
    meshing (False for walls that grain cannot reach, e.g. inside a sealed drum)."""

    p0: tuple[float, float]
    p1: tuple[float, float]
    refine: bool = True

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Points (x, r) and dx/dt at parameters t in [0, 1]."""
        (x0, r0), (x1, r1) = self.p0, self.p1
        return x0 + (x1 - x0) * t, r0 + (r1 - r0) * t, np.full_like(t, x1 - x0)

    def reversed(self) -> Seg:
        return Seg(self.p1, self.p0, self.refine)

    def mirrored(self) -> Seg:
        return Seg((self.p0[0], -self.p0[1]), (self.p1[0], -self.p1[1]), self.refine)


@dataclasses.dataclass(frozen=True)
class Arc:
    """Circular arc: centre (x, r), radius (m), from angle ``a0`` to ``a1`` (rad, measured from
    +x towards +r; either direction)."""

    center: tuple[float, float]
    radius: float
    a0: float
    a1: float

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        a = self.a0 + (self.a1 - self.a0) * t
        cx, cr = self.center
        return cx + self.radius * np.cos(a), cr + self.radius * np.sin(a), -self.radius * np.sin(a) * (self.a1 - self.a0)

    @property
    def p0(self) -> tuple[float, float]:
        return (self.center[0] + self.radius * math.cos(self.a0), self.center[1] + self.radius * math.sin(self.a0))

    @property
    def p1(self) -> tuple[float, float]:
        return (self.center[0] + self.radius * math.cos(self.a1), self.center[1] + self.radius * math.sin(self.a1))

    def reversed(self) -> Arc:
        return Arc(self.center, self.radius, self.a1, self.a0)

    def mirrored(self) -> Arc:
        return Arc((self.center[0], -self.center[1]), self.radius, -self.a0, -self.a1)


Piece = Seg | Arc


def sample(pieces: tuple[Piece, ...], max_edge: float, arc_segments: int, closed: bool = False) -> np.ndarray:
    """Profile points (k, 2) for meshing: segments split to at most ``max_edge`` (if
    ``refine``), arcs into ``arc_segments`` equal angles. Shared joints appear once; for a
    closed chain the start point is not repeated at the end."""
    pts = [np.array([pieces[0].p0])]
    for pc in pieces:
        if isinstance(pc, Seg):
            length = math.dist(pc.p0, pc.p1)
            n = max(1, math.ceil(length / max_edge - 1e-9)) if pc.refine else 1
        else:
            n = max(1, int(arc_segments))
        t = np.arange(1, n + 1) / n
        x, r, _ = pc.at(t)
        pts.append(np.stack([x, r], 1))
    out = np.concatenate(pts)
    out[np.abs(out[:, 1]) < 1e-15, 1] = 0.0
    return out[:-1] if closed else out


def revolved_moments(pieces: tuple[Piece, ...]) -> tuple[float, float, float, float]:
    """Exact integrals over the solid of revolution (unit density): volume ``V`` (m3),
    ``int x dV``, ``int x^2 dV`` and ``int r^2 dV`` (= ``int (y^2 + z^2) dV``).

    Green's theorem on the meridian region D: ``int_D g dA = -oint G dx`` with
    ``G = int_0^r g dr``; an open chain is closed along the axis where ``G = 0``. Sign is
    fixed so that V > 0 whatever the chain's direction.
    """
    acc = np.zeros(4)
    for pc in pieces:
        x, r, dx = pc.at(_GL_T)
        g = np.stack([r**2 / 2.0, x * r**2 / 2.0, x**2 * r**2 / 2.0, r**4 / 4.0])
        acc -= (g * dx * _GL_W).sum(axis=1)
    acc *= 2.0 * math.pi
    if acc[0] < 0.0:
        acc = -acc
    return float(acc[0]), float(acc[1]), float(acc[2]), float(acc[3])


def full_loop(pieces: tuple[Piece, ...], closed: bool) -> tuple[Piece, ...]:
    """Closed counter-clockwise loop in the full (x, r) plane: an open chain followed by its
    mirror image (so the axis is interior, not a boundary), or the closed chain itself."""
    loop = tuple(pieces) if closed else tuple(pieces) + tuple(p.mirrored() for p in reversed([q.reversed() for q in pieces]))
    pts = np.concatenate([np.stack(pc.at(np.linspace(0.0, 1.0, 9)[:-1])[:2], 1) for pc in loop])
    area = 0.5 * np.sum(pts[:, 0] * np.roll(pts[:, 1], -1) - np.roll(pts[:, 0], -1) * pts[:, 1])
    if area < 0.0:
        loop = tuple(p.reversed() for p in reversed(loop))
    return loop


def _closest_on_piece(pc: Piece, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest points q (n, 2) on a piece, where (0 interior, 1 start, 2 end), and the
    outward normal (n, 2) there for a counter-clockwise loop."""
    if isinstance(pc, Seg):
        a, b = np.array(pc.p0), np.array(pc.p1)
        d = b - a
        t = np.clip(((p - a) @ d) / (d @ d), 0.0, 1.0)
        q = a + t[:, None] * d
        tang = np.broadcast_to(d / np.linalg.norm(d), p.shape)
        where = np.where(t <= 0.0, 1, np.where(t >= 1.0, 2, 0))
    else:
        c = np.array(pc.center)
        v = p - c
        ang = np.arctan2(v[:, 1], v[:, 0])
        sweep = pc.a1 - pc.a0
        sgn = 1.0 if sweep >= 0 else -1.0
        u = np.mod((ang - pc.a0) * sgn, 2.0 * math.pi)
        inside = (u <= abs(sweep)) & (np.hypot(v[:, 0], v[:, 1]) > 1e-15)
        # outside the sweep: nearer end
        e0, e1 = np.array(pc.p0), np.array(pc.p1)
        near0 = ((p - e0) ** 2).sum(1) <= ((p - e1) ** 2).sum(1)
        a = np.where(inside, ang, np.where(near0, pc.a0, pc.a1))
        q = c + pc.radius * np.stack([np.cos(a), np.sin(a)], 1)
        tang = sgn * np.stack([-np.sin(a), np.cos(a)], 1)
        where = np.where(inside, 0, np.where(near0, 1, 2))
    normal = np.stack([tang[:, 1], -tang[:, 0]], 1)
    return q, where, normal


def _end_normals(pc: Piece) -> tuple[np.ndarray, np.ndarray]:
    """Outward normals at the start and end of a piece (counter-clockwise loop)."""
    out = []
    for t in (0.0, 1.0):
        if isinstance(pc, Seg):
            d = np.subtract(pc.p1, pc.p0)
            tang = d / np.linalg.norm(d)
        else:
            a = pc.a0 + (pc.a1 - pc.a0) * t
            tang = math.copysign(1.0, pc.a1 - pc.a0) * np.array([-math.sin(a), math.cos(a)])
        out.append(np.array([tang[1], -tang[0]]))
    return out[0], out[1]


def signed_distance_2d(loop: tuple[Piece, ...], p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact signed distance (negative inside) from points p (n, 2) to a closed
    counter-clockwise loop, and the outward unit normal (n, 2) of the distance field.
    Sign by the closest feature's normal; at a joint, by the sum of both pieces' normals."""
    p = np.atleast_2d(np.asarray(p, dtype=np.float64))
    ends = [_end_normals(pc) for pc in loop]
    m = len(loop)
    best_d = np.full(len(p), np.inf)
    best_q = np.zeros_like(p)
    best_n = np.zeros_like(p)
    for j, pc in enumerate(loop):
        q, where, nrm = _closest_on_piece(pc, p)
        v_start = ends[j][0] + ends[(j - 1) % m][1]
        v_end = ends[j][1] + ends[(j + 1) % m][0]
        nrm = np.where((where == 1)[:, None], v_start, np.where((where == 2)[:, None], v_end, nrm))
        d = np.hypot(*(p - q).T)
        better = d < best_d
        best_d = np.where(better, d, best_d)
        best_q[better] = q[better]
        best_n[better] = nrm[better]
    diff = p - best_q
    sign = np.where((diff * best_n).sum(1) < 0.0, -1.0, 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        grad = np.where(
            (best_d > 1e-12)[:, None], sign[:, None] * diff / best_d[:, None], best_n / np.linalg.norm(best_n, axis=1, keepdims=True)
        )
    return sign * best_d, grad


def signed_distance(loop: tuple[Piece, ...], points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact signed distance (m, negative inside) and outward unit normal (n, 3) of the solid
    of revolution about +x whose meridian loop is ``loop`` (from :func:`full_loop`), at 3-D
    points (n, 3) in the body frame."""
    pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
    rho = np.hypot(pts[:, 1], pts[:, 2])
    d, n2 = signed_distance_2d(loop, np.stack([pts[:, 0], rho], 1))
    safe = rho > 1e-12
    with np.errstate(invalid="ignore", divide="ignore"):
        cy = np.where(safe, pts[:, 1] / rho, 1.0)
        cz = np.where(safe, pts[:, 2] / rho, 0.0)
    return d, np.stack([n2[:, 0], n2[:, 1] * cy, n2[:, 1] * cz], 1)

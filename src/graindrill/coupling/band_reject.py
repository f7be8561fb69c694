"""Cheap, conservative rejects of a machine part before its mesh query (see :mod:`.machine_contact`).

Body frame: x the body axis, azimuth ``theta = atan2(z, y)``, radius ``rho = |(y, z)|`` (m).

**Radial band** (every part): the part's float32 mesh lies in ``rho_lo <= rho <= rho_hi``, with
``rho_hi`` the largest vertex radius (the cylinder is convex, so it holds every face) and
``rho_lo`` the smallest distance of a face's (y, z) projection from the axis (0 where one
covers it). The mesh's inside lies in the band too: a point at ``rho < rho_lo`` reaches infinity
along x without meeting the mesh. A ball of radius ``r`` can touch the part only if
``rho_lo - r <= rho <= rho_hi + r``; this removes the corners of a drum's or tube's bounding box.

**Helicoid sheet** (a blade, :class:`graindrill.machine.geometry.Helix`, whose box covers the
whole screw cylinder): the helix coordinate

    g(P) = x - x0 - c (theta - theta0),   c = hand * lead / (2 pi)   (m),

is well defined modulo ``lead`` (a turn of theta changes it by ``lead``), and the exact solid is
``dist(g, lead Z) <= t/2`` (for ``phi`` outside the blade's range the sheet ends: the test only
over-covers there). For a point ``Q = sum l_m V_m`` of a mesh face, ``g(Q) = sum l_m g(V_m) +
c (sum l_m theta_m - theta(Q))`` (one branch of theta over the face); the second term is the
error of linear interpolation of ``theta(y, z)``, whose Hessian has norm ``1 / rho^2``, so
Taylor about ``Q`` (``sum l_m (V_m - Q) = 0``) bounds it by ``R_enc^2 / (2 rho_T^2)``, ``R_enc``
the radius of the smallest circle holding the projected face, ``rho_T`` its distance from the
axis. The mesh surface thus lies in

    S = {rho_lo <= rho <= rho_hi,  dist(g, lead Z) <= w},
    w = max over faces of (max_m |g(V_m) - k lead| + |c| R_enc^2 / (2 rho_T^2)),

computed here from the float32 vertices (their rounding included), and a point outside ``S``
is outside the mesh solid too (a radial ray at constant g leads from it out of the band).

A ball of radius ``r`` about ``P`` (rho, theta) meeting ``S`` at ``Q`` has ``rho_Q >= m =
max(rho_lo, rho - r)``; with ``s`` the distance of their (y, z) projections,
``s^2 = (rho - rho_Q)^2 + 4 rho rho_Q sin^2(dtheta/2)`` and ``asin u <= u / sqrt(1 - u^2)`` give
``|dtheta| <= s / rho_e``, ``rho_e^2 = rho m - r^2 / 4``, so ``|g(Q) - g(P)| <= sqrt(r^2 - s^2) +
|c| s / rho_e <= r sqrt(1 + c^2 / rho_e^2)`` (Cauchy-Schwarz). The ball misses the mesh and its
inside when ``dist(g(P), lead Z) > w + r sqrt(1 + c^2 / rho_e^2)``; no reject where
``rho_e^2 <= 0`` (near the axis). :data:`ALLOWANCE` widens every bound for the rounding of the
test itself (float32: coordinates of O(1 m), a few ulp ~ 1e-7 m) and of the kernel's distance.
A skipped query is one that would have found no contact, so results are unchanged bit for bit.
"""

import math
from typing import Any

import numpy as np
import warp as wp

BAND_WIDTH = 7  # per-part record: x0, theta0, lead, c, w, rho_lo, rho_hi (lead 0: not a blade, the radial band only)
ALLOWANCE = wp.constant(1.0e-5)  # m, added to r and to the half-width (rounding of the test and of the kernel's distance)


@wp.func
def band_clear(local: Any, r: Any, h: Any):
    """True when the ball of radius ``r`` (m) about the body-frame point ``local`` (m) cannot
    touch the part with record ``h`` (:func:`part_record`): outside its radial band (any part),
    or, for a blade (lead ``h[2] > 0``), outside the band about its sheet. No mesh query needed then."""
    rho = wp.sqrt(local[1] * local[1] + local[2] * local[2])
    allowance = type(r)(ALLOWANCE)
    rr = r + allowance
    if rho < h[5] - rr or rho > h[6] + rr:
        return True
    if h[2] <= type(r)(0.0):
        return False
    m = wp.max(h[5], rho - rr)
    re2 = rho * m - type(r)(0.25) * rr * rr
    if re2 <= type(r)(0.0):
        return False
    g = local[0] - h[0] - h[3] * (wp.atan2(local[2], local[1]) - h[1])
    g = g - h[2] * wp.floor(g / h[2] + type(r)(0.5))  # folded to [-lead/2, lead/2]
    return wp.abs(g) > h[4] + allowance + rr * wp.sqrt(type(r)(1.0) + h[3] * h[3] / re2)


def _enclosing_radius(p: np.ndarray) -> np.ndarray:
    """Radius of the smallest circle holding each planar triangle ``p`` (F, 3, 2), m."""
    e = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 1], p[:, 0] - p[:, 2]], axis=1)
    e2 = np.sort((e**2).sum(-1), axis=1)
    la, lb, lc = np.sqrt(e2).T
    area2 = np.abs(e[:, 0, 0] * e[:, 2, 1] - e[:, 0, 1] * e[:, 2, 0])  # twice the area
    obtuse = e2[:, 2] >= e2[:, 0] + e2[:, 1]  # right, obtuse or degenerate: half the longest edge
    with np.errstate(divide="ignore", invalid="ignore"):
        circ = la * lb * lc / (2.0 * area2)
    return np.where(obtuse, 0.5 * lc, circ)


def _axis_distance(p: np.ndarray) -> np.ndarray:
    """Distance of each planar triangle ``p`` (F, 3, 2) from the origin, m (the origin must lie outside)."""
    out = np.full(len(p), np.inf)
    for i in range(3):
        a, b = p[:, i], p[:, (i + 1) % 3]
        ab = b - a
        den = (ab**2).sum(-1)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(den > 0.0, np.clip(-(a * ab).sum(-1) / den, 0.0, 1.0), 0.0)
        out = np.minimum(out, np.linalg.norm(a + ab * t[:, None], axis=1))
    return out


def part_record(vertices: np.ndarray, faces: np.ndarray, helix: Any = None) -> np.ndarray:
    """The per-part record (:data:`BAND_WIDTH` floats, m and rad) of a part's float32 mesh
    (``vertices`` (V, 3), ``faces`` (F, 3), body frame): ``x0, theta0, lead, c = hand lead / 2 pi``
    and the half-width ``w`` of the band about the sheet that holds the mesh (for a helicoid,
    ``helix`` its :class:`~graindrill.machine.geometry.Helix`; zeros otherwise) and the radial band
    ``rho_lo, rho_hi`` of the mesh about the body x axis (see the module docstring). ``rho_lo``
    is 0 where a face reaches the axis."""
    tri = np.asarray(vertices, dtype=np.float32).astype(np.float64)[np.asarray(faces)]
    p = tri[..., 1:]
    edge = p[:, [1, 2, 0]] - p
    side = edge[..., 0] * (-p[..., 1]) - edge[..., 1] * (-p[..., 0])
    holds_axis = (np.all(side >= 0.0, axis=1) | np.all(side <= 0.0, axis=1)) & (np.abs(side).max(1) > 0.0)
    rho_t = np.where(holds_axis, 0.0, _axis_distance(p))
    rec = np.zeros(BAND_WIDTH)
    rec[5:] = float(rho_t.min()), float(np.sqrt((p**2).sum(-1)).max())
    if helix is None:
        return rec
    th = np.arctan2(p[..., 1], p[..., 0])
    th = th[:, :1] + np.angle(np.exp(1j * (th - th[:, :1])))  # one branch per face
    if np.any(th.max(1) - th.min(1) >= 0.5 * math.pi) or np.any(rho_t <= 0.0):
        raise ValueError("part_record: a helicoid face spans a quarter turn or reaches the axis")
    lead = float(helix.lead)
    if not lead > 0.0:  # a record's lead > 0 is what marks it a blade (band_clear)
        raise ValueError(f"part_record: helix lead {lead:g} m, must be > 0")
    c = helix.hand * lead / (2.0 * math.pi)
    g = tri[..., 0] - helix.x0 - c * (th - helix.theta0)
    k = np.round(g.mean(1) / lead)
    w = float(np.max(np.abs(g - k[:, None] * lead).max(1) + abs(c) * _enclosing_radius(p) ** 2 / (2.0 * rho_t**2)))
    if w >= 0.5 * lead:
        raise ValueError(f"part_record: band half-width {w:g} m covers the lead {lead:g} m")
    rec[:5] = helix.x0, helix.theta0, lead, c, w
    return rec

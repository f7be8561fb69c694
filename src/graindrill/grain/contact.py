"""The Hertz-Mindlin (no slip) contact law as generic warp functions.

Written once, used by grain-grain and grain-wall contacts here and by grain-body contacts
(a moving rigid surface point) elsewhere. All functions are generic (``typing.Any``): they
run in float32 or float64 kernels alike. Conventions, for a contact of particle ``i`` with
an "other" (particle, wall, body):

- ``n``: unit normal pointing from the centre of ``i`` towards the other;
- ``delta``: normal overlap (> 0 when touching), m;
- ``v_rel``: velocity of ``i``'s material point at the contact minus the other's, m/s
  (so ``dot(v_rel, n) > 0`` means approach);
- ``spring``: tangential spring (accumulated tangential displacement of ``i`` relative to
  the other, in the tangent plane of the last step), m;
- effective parameters ``e_star`` (Pa), ``g_star`` (Pa), ``r_star`` (m), ``m_star`` (kg),
  ``damp = -2 sqrt(5/6) beta`` (>= 0), ``mu_s``; ``clamp`` (int) 1 clamps the total normal
  force at zero, 0 lets the damping make it tensile at the end of unloading (EDEM; this is
  the variant whose restitution equals the input e, see docs/grain.md).

Equations (``d = delta``, ``s = sqrt(R* d)``):

- normal: ``F_n = 4/3 E* s d + damp sqrt(S_n m*) v_n`` with ``S_n = 2 E* s``,
  ``v_n = dot(v_rel, n)``; force on ``i`` is ``-F_n n``;
- tangential: the old spring is rotated into the current tangent plane keeping its length,
  then ``xi = xi + v_t dt`` with ``v_t = v_rel - v_n n``;
  ``F_t = -S_t xi - damp sqrt(S_t m*) v_t``, ``S_t = 8 G* s``;
- Coulomb: if ``|F_t| > mu_s max(F_n, 0)``, ``F_t`` is scaled to that length and the spring
  is truncated to match: ``xi = -(F_t + damp sqrt(S_t m*) v_t) / S_t``;
- rolling (EDEM type A, constant torque): magnitude ``mu_r max(F_n, 0) R_i`` with ``R_i``
  the distance from the centre of ``i`` to the contact point, directed against the spin of
  ``i``; the solver sums the magnitudes per particle and applies them implicitly in the
  integrator (no chatter at zero spin).
"""

from __future__ import annotations

from typing import Any

import warp as wp


@wp.func
def effective_pair(ra: Any, rb: Any):
    """R* = ra rb / (ra + rb) (bit-exactly symmetric in a, b); also works for masses."""
    return ra * rb / (ra + rb)


@wp.func
def point_velocity(v: Any, w: Any, arm: Any):
    """Velocity of the material point at ``arm`` from the centre: v + w x arm."""
    return v + wp.cross(w, arm)


@wp.func
def rotate_spring(spring: Any, n: Any):
    """Project ``spring`` onto the plane normal to ``n`` and restore its length."""
    zero = type(spring[0])(0.0)
    s2 = wp.dot(spring, spring)
    out = spring - n * wp.dot(spring, n)
    p2 = wp.dot(out, out)
    if p2 > zero:
        out = out * wp.sqrt(s2 / p2)
    return out


@wp.func
def hertz_mindlin(
    n: Any,
    delta: Any,
    v_rel: Any,
    spring: Any,
    dt: Any,
    e_star: Any,
    g_star: Any,
    r_star: Any,
    m_star: Any,
    damp: Any,
    mu_s: Any,
    clamp: int,
):
    """Hertz-Mindlin force on ``i``; returns (force on i, new spring, normal force magnitude >= 0)."""
    zero = type(delta)(0.0)
    s = wp.sqrt(r_star * delta)
    vn = wp.dot(v_rel, n)
    sn = type(delta)(2.0) * e_star * s
    fn = type(delta)(4.0) / type(delta)(3.0) * e_star * s * delta + damp * wp.sqrt(sn * m_star) * vn
    if clamp != 0:
        fn = wp.max(fn, zero)
    vt = v_rel - n * vn
    xi = rotate_spring(spring, n) + vt * dt
    st = type(delta)(8.0) * g_star * s
    ct = damp * wp.sqrt(st * m_star)
    ft = -(xi * st) - vt * ct
    fn_pos = wp.max(fn, zero)
    fmax = mu_s * fn_pos
    ft2 = wp.dot(ft, ft)
    if ft2 > fmax * fmax:
        ft = ft * (fmax / wp.sqrt(ft2))
        xi = -(ft + vt * ct) / st
    return ft - n * fn, xi, fn_pos


@wp.func
def contact_torque(lever: Any, n: Any, force: Any):
    """Torque about the centre of ``i`` of ``force`` applied at ``lever * n`` from it."""
    return wp.cross(n, force) * lever


@wp.func
def rolling_magnitude(mu_r: Any, fn: Any, lever: Any):
    """Constant rolling-resistance torque magnitude mu_r F_n R_i (EDEM type A), N m."""
    return mu_r * fn * lever

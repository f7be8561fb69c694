"""The RFT wrench of a machine's surface elements: per-element tractions
(:mod:`graindrill.rft.stress`) summed into per-body forces and moments, with the velocity
derivatives the implicit step needs (:data:`MODE_FULL` 6x6 blocks, :data:`MODE_DIAGONAL`
joint damping).

SI units, world frame, z up; MuJoCo's float64 body poses and velocities in, float32 sums out.
"""

import warp as wp

from graindrill.rft.stress import effective_depth, traction_at, traction_lanes

#: CPU compiler flags as :mod:`graindrill.rft.stress` (the lane arithmetic of :func:`traction_lanes`
#: is inlined here): host features with LLVM's default inlining and SLP vectorisation
wp.set_module_options({"cpu_compiler_flags": "-march=native"})

#: ``wrench_kernel`` modes: no velocity derivative; the old diagonal damping sums; the full
#: per-body 6x6 blocks of ``d(wrench)/d(twist)``
MODE_EXPLICIT = 0
MODE_DIAGONAL = 1
MODE_FULL = 2
#: forward-difference step of :func:`traction_jacobian`, in units of ``v_eps``: a secant over 2 mm/s, the
#: order of a step's velocity change. The tangent (1e-3) sees only the side of the leading share's kinks
#: it sits on; at 2 ms the shell then locked into a two-step sideways oscillation whenever rounding
#: nudged it there (group g1, 8 mm blades); with 0.1 every group is stable to 3 ms (docs/rft.md)
FD_STEP = 0.1


@wp.func
def traction_jacobian(n: wp.vec3, v: wp.vec3, t: wp.vec3, ze: float, zeta: float, v_eps: float,
                      lead: float, lift: float, shear: float, fd_step: float) -> wp.mat33:
    """``d traction / d v`` (Pa s/m, world; column k: along world axis k) of :func:`traction_at`
    at ``v`` (where it is ``t``; saturated depth ``ze``), by forward differences of ``fd_step``
    (m/s): exact for the linear low-speed part, a secant over ``fd_step`` across the kinks of
    the leading share. Above ``v_eps`` the traction depends on the direction of ``v`` only
    (``d t / d v`` maps ``v`` to zero): two differences across ``v``, along unit ``e1``, ``e2``
    normal to it, would give ``K = D1 e1^T + D2 e2^T`` (tried: no faster). The kernel takes these
    differences together with the traction from :func:`traction_lanes` (the same values)."""
    c0 = (traction_at(n, v + wp.vec3(fd_step, 0.0, 0.0), ze, zeta, v_eps, lead, lift, shear) - t) / fd_step
    c1 = (traction_at(n, v + wp.vec3(0.0, fd_step, 0.0), ze, zeta, v_eps, lead, lift, shear) - t) / fd_step
    c2 = (traction_at(n, v + wp.vec3(0.0, 0.0, fd_step), ze, zeta, v_eps, lead, lift, shear) - t) / fd_step
    return wp.matrix_from_cols(c0, c1, c2)


@wp.func
def skew_times(r: wp.vec3, m: wp.mat33) -> wp.mat33:
    """``skew(r) m`` by columns, ``r x m[:, j]`` (the skew matrix's zeros not multiplied)."""
    return wp.matrix_from_cols(wp.cross(r, wp.vec3(m[0, 0], m[1, 0], m[2, 0])), wp.cross(r, wp.vec3(m[0, 1], m[1, 1], m[2, 1])),
                               wp.cross(r, wp.vec3(m[0, 2], m[1, 2], m[2, 2])))


@wp.func
def times_skew(m: wp.mat33, r: wp.vec3) -> wp.mat33:
    """``m skew(r)`` by rows: row i is ``m[i, :] skew(r) = m[i, :] x r``."""
    return wp.matrix_from_rows(wp.cross(wp.vec3(m[0, 0], m[0, 1], m[0, 2]), r), wp.cross(wp.vec3(m[1, 0], m[1, 1], m[1, 2]), r),
                               wp.cross(wp.vec3(m[2, 0], m[2, 1], m[2, 2]), r))


@wp.func
def trails_beyond(n: wp.vec3, v: wp.vec3, lead: float, fd_step: float) -> bool:
    """Whether the element trails so far that it and every forward difference of
    :func:`traction_jacobian` have zero traction: ``n.(v + dv) <= -lead |v + dv|`` for any
    ``|dv| <= fd_step``, as ``n.v + fd_step <= -lead (|v| + fd_step)``."""
    return wp.dot(n, v) + fd_step <= -lead * (wp.length(v) + fd_step)


@wp.kernel
def wrench_kernel(centroid: wp.array(dtype=wp.vec3), normal: wp.array(dtype=wp.vec3), area: wp.array(dtype=float),
                  body: wp.array(dtype=wp.int32), xpos: wp.array(dtype=wp.vec3d), rot: wp.array(dtype=wp.mat33d),
                  cvel: wp.array(dtype=wp.spatial_vectord), vref: wp.array(dtype=wp.vec3d), ref: wp.array(dtype=wp.int32),
                  com: wp.array(dtype=wp.vec3d), root: wp.array(dtype=wp.int32), hinge: wp.array(dtype=wp.vec3),
                  surface: float, zeta: float, lam: float, v_eps: float, lead: float, lift: float, shear: float, mode: int,
                  fd_step: float, jac_speed: float, all_elements: int, slow: wp.array(dtype=wp.int32), index: wp.array(dtype=wp.int32),
                  count: wp.array(dtype=wp.int32), chunk: int,
                  force: wp.array(dtype=wp.vec3), torque: wp.array(dtype=wp.vec3), wetted: wp.array(dtype=float),
                  damp_lin: wp.array(dtype=wp.vec3), damp_ang: wp.array(dtype=wp.vec3), damp_hinge: wp.array(dtype=float),
                  blocks: wp.array2d(dtype=wp.mat33), force_fast: wp.array(dtype=wp.vec3),
                  torque_fast: wp.array(dtype=wp.vec3), wetted_fast: wp.array(dtype=float)):
    """Per element (body-frame centroid, normal; area m^2; MuJoCo body id): world pose from the
    body's ``xpos``, ``rot`` (float64, MuJoCo's ``xpos``, ``xmat``); velocity
    ``vb + omega x (c - xpos)`` with ``omega``, ``vl`` = ``cvel[body]`` (angular, linear: MuJoCo's
    ``cvel``, the linear part at ``vref[ref[body]]``) and ``vb = vl + omega x (xpos - vref[ref])``;
    RFT force into ``force[body]``, its moment about ``com[body]`` (world) into ``torque[body]``
    and the loaded area into ``wetted[body]``.

    Thread ``i`` takes the elements ``index[i chunk ... (i + 1) chunk)`` below ``count[0]``
    (on the CPU a thread per element would copy the kernel's arguments once per element).

    Slow and fast elements (multirate): with ``all_elements`` (``index`` then lists every
    element) each element is marked ``slow[e] = |v| < jac_speed``, and a fast one's wrench goes
    to ``force_fast``, ``torque_fast``, ``wetted_fast`` instead. Without, ``index`` lists the
    elements marked slow (the caller holds the fast wrench of the last evaluation of all).

    ``mode`` :data:`MODE_FULL`: each submerged slow element (``|v| < jac_speed``, m/s; loaded or
    not: at rest the stress is zero, its derivative is not) adds its
    force Jacobian ``K = df/dv`` (N s/m, :func:`traction_jacobian` times the area) to its
    body's 6x6 derivative of ``(force, moment about com)`` with respect to the body's twist
    ``(v_com, omega)`` (world), as four 3x3 blocks ``blocks[body, 0..3] = sum K, -K S, S K,
    -S K S`` with ``S = skew(c - com)`` (the element's velocity is ``v_com - S omega``, its
    moment ``S f``). Faster elements (the turning blades) are rate-independent and stiff only
    across their velocity, ``|f| / |v|``: left out.

    ``mode`` :data:`MODE_DIAGONAL` (the step with MuJoCo's diagonal joint damping, see
    :mod:`graindrill.rft.effect`): each loaded element gives the size of ``df/dv`` (N s/m):
    across its velocity ``k_c = |f| / |v|`` (the stress turns with the velocity), along it
    ``k_a = k_c`` below ``v_eps`` (viscous) and 0 above it (rate independent), i.e.
    ``K = k_a vh vh^T + k_c (I - vh vh^T)``; then for each dof direction ``u`` of the element's
    velocity (``du/dqdot``) the damping ``u^T K u`` goes to: the root body's three world
    translations (``damp_lin[root]``), the root body's three rotations about its own axes
    (``damp_ang[root]``, ``u = e x r``, ``r`` from the root's origin), and the element's own
    body's hinge (``damp_hinge[body]``, axis ``hinge[body]`` in the body frame, zero: none)."""
    i = wp.tid()
    q0 = i * chunk
    q1 = wp.min(q0 + chunk, count[0])
    for q in range(q0, q1):
        e = index[q]
        b = body[e]
        R = wp.mat33(rot[b])
        xb = wp.vec3(xpos[b])
        c = xb + R * centroid[e]
        n = R * normal[e]
        w = wp.vec3(wp.spatial_top(cvel[b]))
        vb = wp.vec3(wp.spatial_bottom(cvel[b])) + wp.cross(w, xb - wp.vec3(vref[ref[b]]))
        v = vb + wp.cross(w, c - xb)
        depth = surface - c[2]
        is_slow = int(1)
        if all_elements != 0:
            if wp.length(v) >= jac_speed:
                is_slow = 0
            slow[e] = is_slow
        if depth <= 0.0:
            continue
        if trails_beyond(n, v, lead, fd_step):
            continue  # zero traction and (MODE_FULL) zero Jacobian: nothing to add
        ze = effective_depth(depth, lam)
        full = mode == MODE_FULL and is_slow != 0 and wp.length(v) < jac_speed
        t = wp.vec3(0.0, 0.0, 0.0)
        K = wp.mat33(0.0)
        if full:  # the traction and its three differences at once
            tl = traction_lanes(n, v, ze, zeta, v_eps, lead, lift, shear, fd_step)
            t = wp.vec3(tl[0, 0], tl[1, 0], tl[2, 0])
            K = wp.matrix_from_cols((wp.vec3(tl[0, 1], tl[1, 1], tl[2, 1]) - t) / fd_step,
                                    (wp.vec3(tl[0, 2], tl[1, 2], tl[2, 2]) - t) / fd_step,
                                    (wp.vec3(tl[0, 3], tl[1, 3], tl[2, 3]) - t) / fd_step) * area[e]
        else:
            t = traction_at(n, v, ze, zeta, v_eps, lead, lift, shear)
        f = t * area[e]
        fl = wp.length(f)
        if fl > 0.0 and is_slow == 0:
            rc = c - wp.vec3(com[b])
            wp.atomic_add(force_fast, b, f)
            wp.atomic_add(torque_fast, b, wp.cross(rc, f))
            wp.atomic_add(wetted_fast, b, area[e])
        elif is_slow != 0:
            rc = c - wp.vec3(com[b])
            if fl > 0.0:
                wp.atomic_add(force, b, f)
                wp.atomic_add(torque, b, wp.cross(rc, f))
                wp.atomic_add(wetted, b, area[e])
            if mode == MODE_FULL:
                # also where the stress is zero (at rest, trailing): its derivative need not be
                if full:
                    KS = times_skew(K, rc)
                    wp.atomic_add(blocks, b, 0, K)
                    wp.atomic_add(blocks, b, 1, -KS)
                    wp.atomic_add(blocks, b, 2, skew_times(rc, K))
                    wp.atomic_add(blocks, b, 3, -skew_times(rc, KS))
            elif mode == MODE_DIAGONAL and fl > 0.0:
                speed = wp.length(v)
                vh = v / speed
                kc = fl / speed
                ka = float(0.0)
                if speed < v_eps:
                    ka = kc
                dk = ka - kc
                rb = root[b]
                Rr = wp.mat33(rot[rb])
                # the root's free dofs: isotropic (k_c along v too), so a Coulomb-like stress that
                # flips with the direction of a slow velocity is damped, not chattered
                ki = fl / wp.max(speed, v_eps)
                wp.atomic_add(damp_lin, rb, wp.vec3(ki, ki, ki))
                rr = c - wp.vec3(xpos[rb])
                r2 = wp.dot(rr, rr)
                ang = wp.vec3(0.0, 0.0, 0.0)
                for k in range(3):
                    ek = wp.vec3(Rr[0, k], Rr[1, k], Rr[2, k])
                    ang[k] = ki * (r2 - wp.dot(rr, ek) * wp.dot(rr, ek))
                wp.atomic_add(damp_ang, rb, ang)
                h = hinge[b]
                if wp.dot(h, h) > 0.0:
                    a = R * h
                    ro = c - xb
                    ra = wp.dot(ro, a)
                    av = wp.dot(a, wp.cross(ro, vh))
                    wp.atomic_add(damp_hinge, b, kc * (wp.dot(ro, ro) - ra * ra) + dk * av * av)

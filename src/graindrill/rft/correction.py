"""The correction of :class:`graindrill.rft.implicit.FullImplicitStep` as one compiled call (CPU).

:func:`correction_kernel` does in one warp thread, in float64, what the numpy reference
(:meth:`graindrill.rft.implicit.FullImplicitStep.finish_numpy`) does in some 60 numpy and Python
calls on an 11-dof system: ``A = M - h qDeriv``, ``rhs = A dv1``, ``J = sum_b Jb^T H_b Jb``,
``L = A - h J`` and the servos' active set, each pass one dense elimination with partial
pivoting. It reads MuJoCo's ``qvel``, ``qDeriv``, ``ctrl``, ``actuator_length``,
``actuator_velocity`` and ``actuator_force`` in place (warp arrays over ``MjData``'s own memory),
writes ``qvel`` and the servos' ``actuator_force`` in place and leaves the correction of ``qvel``
in ``delta`` for ``mj_integratePos``. :class:`DirectLaunch` calls a recorded CPU launch's entry
point with its argument block built once (warp rebuilds it on every ``Launch.launch``: some
7 us for a kernel of 20 arguments).
"""

from typing import Any

import numpy as np
import warp as wp

from graindrill.parallel import DirectLaunch  # noqa: F401 (re-exported: its home was here)

#: columns of the servos' float parameters (``servo_par``)
SERVO_COLUMNS = ("gear", "slope", "lo", "hi", "gain", "bias0", "bias1", "ctrl_lo", "ctrl_hi", "ctrl_limited", "kept_below")


@wp.kernel
def correction_kernel(M: wp.array2d(dtype=wp.float64), qderiv: wp.array(dtype=wp.float64), d_rows: wp.array(dtype=wp.int32),
                      d_cols: wp.array(dtype=wp.int32), jac: wp.array3d(dtype=wp.float64), blocks: wp.array2d(dtype=wp.mat33),
                      bodies: wp.array(dtype=wp.int32), qvel: wp.array(dtype=wp.float64), qvel0: wp.array(dtype=wp.float64),
                      ctrl: wp.array(dtype=wp.float64), alen: wp.array(dtype=wp.float64), avel: wp.array(dtype=wp.float64),
                      aforce: wp.array(dtype=wp.float64), servo_int: wp.array2d(dtype=wp.int32),
                      servo_par: wp.array2d(dtype=wp.float64), h: wp.float64, D: wp.array2d(dtype=wp.float64),
                      L: wp.array2d(dtype=wp.float64), W: wp.array2d(dtype=wp.float64), HJ: wp.array2d(dtype=wp.float64),
                      vec: wp.array2d(dtype=wp.float64), sv: wp.array2d(dtype=wp.float64), delta: wp.array(dtype=wp.float64),
                      servo_force: wp.array(dtype=wp.float64), iterations: wp.array(dtype=wp.int32)):
    """One thread. ``M`` (nv, nv) MuJoCo's mass matrix (``mj_fullM``), ``qderiv`` its sparse
    ``qDeriv`` at ``(d_rows, d_cols)``, ``jac`` (nb, 6, nv) the COM Jacobians ``(v_com, omega)``
    of ``bodies`` at the step's start, ``blocks`` (nbody, 4) the RFT kernel's ``K, -K S, S K,
    -S K S`` (N s/m, N s, N m s), ``qvel0`` the velocity at the step's start, ``h`` the step (s);
    per servo ``servo_int`` (actuator, dof) and ``servo_par`` (:data:`SERVO_COLUMNS`). Scratch:
    ``D``, ``L``, ``W`` (nv, nv), ``HJ`` (6, nv), ``vec`` (4, nv: dv1, rhs, dv, elimination
    right-hand side), ``sv`` (ns, 5: u, diag, r0, w, state). Out: ``qvel`` and the servos'
    ``aforce`` corrected, ``delta`` (the correction of ``qvel``), ``servo_force``, ``iterations``."""
    nv = qvel.shape[0]
    ns = servo_int.shape[0]
    zero = wp.float64(0.0)
    for i in range(nv):
        for j in range(nv):
            D[i, j] = zero
    for k in range(qderiv.shape[0]):
        D[d_rows[k], d_cols[k]] = qderiv[k]
    # A = M - h D (in L), dv1, rhs = A dv1
    for i in range(nv):
        vec[0, i] = qvel[i] - qvel0[i]
    for i in range(nv):
        s = zero
        for j in range(nv):
            a = M[i, j] - h * D[i, j]
            L[i, j] = a
            s += a * vec[0, j]
        vec[1, i] = s
    # L = A - h sum_b Jb^T H_b Jb, H_b = [[K, -K S], [S K, -S K S]]
    for k in range(bodies.shape[0]):
        b = bodies[k]
        for r in range(6):
            for j in range(nv):
                s = zero
                for c in range(6):
                    blk = blocks[b, (r // 3) * 2 + c // 3]
                    s += wp.float64(blk[r % 3, c % 3]) * jac[k, c, j]
                HJ[r, j] = s
        for i in range(nv):
            for j in range(nv):
                s = zero
                for r in range(6):
                    s += jac[k, r, i] * HJ[r, j]
                L[i, j] = L[i, j] - h * s
    # the servos: unclamped force at the step's start, MuJoCo's own servo terms taken out
    for q in range(ns):
        act = servo_int[q, 0]
        j = servo_int[q, 1]
        g = servo_par[q, 0]
        slope = servo_par[q, 1]
        cv = ctrl[act]
        if servo_par[q, 9] > zero:
            cv = wp.min(wp.max(cv, servo_par[q, 7]), servo_par[q, 8])
        u = servo_par[q, 4] * cv + servo_par[q, 5] + servo_par[q, 6] * alen[act] + (slope / g) * avel[act]
        diag = L[j, j]
        if D[j, j] < servo_par[q, 10]:
            diag = diag + h * g * slope
        sv[q, 0] = u
        sv[q, 1] = diag
        sv[q, 2] = vec[1, j] - h * g * aforce[act]
        state = wp.float64(0.0)
        if u <= servo_par[q, 2]:
            state = wp.float64(-1.0)
        elif u >= servo_par[q, 3]:
            state = wp.float64(1.0)
        sv[q, 4] = state
    passes = 2 * ns + 2
    it = int(0)
    for _p in range(passes):
        it += 1
        for q in range(ns):
            j = servo_int[q, 1]
            g = servo_par[q, 0]
            state = sv[q, 4]
            if state == zero:
                L[j, j] = sv[q, 1] - h * g * servo_par[q, 1]
                vec[1, j] = sv[q, 2] + h * g * sv[q, 0]
            else:
                L[j, j] = sv[q, 1]
                lim = servo_par[q, 3]
                if state < zero:
                    lim = servo_par[q, 2]
                vec[1, j] = sv[q, 2] + h * g * lim
        # dv = L^-1 rhs: elimination with partial pivoting on copies
        for i in range(nv):
            vec[3, i] = vec[1, i]
            for j in range(nv):
                W[i, j] = L[i, j]
        for col in range(nv):
            piv = col
            big = wp.abs(W[col, col])
            for r in range(col + 1, nv):
                if wp.abs(W[r, col]) > big:
                    big = wp.abs(W[r, col])
                    piv = r
            if piv != col:
                for j in range(nv):
                    t = W[col, j]
                    W[col, j] = W[piv, j]
                    W[piv, j] = t
                t = vec[3, col]
                vec[3, col] = vec[3, piv]
                vec[3, piv] = t
            inv = wp.float64(1.0) / W[col, col]
            for r in range(col + 1, nv):
                f = W[r, col] * inv
                if f != zero:
                    for j in range(col + 1, nv):
                        W[r, j] = W[r, j] - f * W[col, j]
                    vec[3, r] = vec[3, r] - f * vec[3, col]
        for ii in range(nv):
            row = nv - 1 - ii
            s = vec[3, row]
            for j in range(row + 1, nv):
                s -= W[row, j] * vec[2, j]
            vec[2, row] = s / W[row, row]
        changed = int(0)
        for q in range(ns):
            slope = servo_par[q, 1]
            lo = servo_par[q, 2]
            hi = servo_par[q, 3]
            w = sv[q, 0] + slope * vec[2, servo_int[q, 1]]
            sv[q, 3] = w
            state = sv[q, 4]
            new = state
            if state == zero:
                if w > hi:
                    new = wp.float64(1.0)
                elif w < lo:
                    new = wp.float64(-1.0)
            elif (state > zero and w < hi) or (state < zero and w > lo):
                new = zero
            if new != state:
                sv[q, 4] = new
                changed = 1
        if changed == 0:
            break
    iterations[0] = it
    for q in range(ns):
        f = wp.min(wp.max(sv[q, 3], servo_par[q, 2]), servo_par[q, 3])
        servo_force[q] = f
        aforce[servo_int[q, 0]] = f
    for i in range(nv):
        dl = vec[2, i] - vec[0, i]
        delta[i] = dl
        qvel[i] = qvel[i] + dl


def host_array(a: np.ndarray, dtype: Any) -> wp.array:
    """A CPU warp array over ``a``'s memory (no copy; ``a`` must stay alive and in place)."""
    return wp.array(a, dtype=dtype, device="cpu", copy=False)

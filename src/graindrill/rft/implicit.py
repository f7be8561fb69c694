"""The linearly implicit step of the ``rft`` grain model with the full Jacobian (MuJoCo C).

MuJoCo C steps as usual (``implicitfast``), with the RFT wrench of the step's start
``F(v_n)`` in ``xfrc_applied``: ``A dv1 = h f`` with ``A = M - h qDeriv`` (MuJoCo's own matrix,
read back after the step) and ``f`` every generalised force MuJoCo applied. This module then
replaces ``dv1`` by the step that also takes, at the step's end,

- the RFT force linearised in the generalised velocity: ``F(v_n) + J (v_{n+1} - v_n)`` with
  ``J = sum_b Jb^T H_b Jb`` (``Jb``: body ``b``'s 6 x nv Jacobian of ``(v_com, omega)``, world;
  ``H_b``: the 6x6 derivative of its RFT wrench with respect to that twist, summed by the
  kernel :func:`graindrill.rft.stress.wrench_kernel` over the body's elements), and
- the motors' torque-limited velocity servos (``force = clamp(kv (ctrl - qdot), lo, hi)``)
  implicitly *with* their saturation: MuJoCo drops a clamped actuator's derivative and steps
  its force explicitly, and a light rotor at a limit then jumps past its target by
  ``h lo / I`` every step (the unloaded conveyor at 2 ms: +-40 rad/s around 44 rad/s); here each
  such servo's force is the one at ``v_{n+1}``, linear inside its range and clamped outside
  it, found by a small active-set iteration;

so ``(A' - h J) dv = A dv1 + h (servo forces at v_{n+1} - MuJoCo's)``, with ``A'`` = ``A`` without
MuJoCo's servo derivatives plus those of the servos found in range. ``qvel`` gets ``dv - dv1``
added and ``qpos`` is advanced by ``h (dv - dv1)`` (``mj_integratePos``). Everything else
(inertia, gravity, constraints, other actuators) stays as MuJoCo computed it.
"""

from __future__ import annotations

import mujoco
import numpy as np


def implicit_integrator(m: mujoco.MjModel) -> bool:
    """Whether ``m`` steps with ``implicitfast`` or ``implicit`` (whose ``qDeriv`` the step reads)."""
    return int(m.opt.integrator) in (int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST), int(mujoco.mjtIntegrator.mjINT_IMPLICIT))


def servo_actuators(m: mujoco.MjModel) -> np.ndarray:
    """Actuators taken implicitly with their saturation: force-limited, no activation, fixed
    gain, affine bias with a velocity term, on a hinge or slide joint of its own (one actuator
    per dof). Indices (k,)."""
    out = []
    scalar = (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
    dof_users = np.zeros(m.nv, int)
    for i in range(m.nu):
        if m.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_JOINT:
            j = m.actuator_trnid[i, 0]
            if int(m.jnt_type[j]) in scalar:
                dof_users[m.jnt_dofadr[j]] += 1
    for i in range(m.nu):
        if (m.actuator_trntype[i] != mujoco.mjtTrn.mjTRN_JOINT or not m.actuator_forcelimited[i]
                or m.actuator_dyntype[i] != mujoco.mjtDyn.mjDYN_NONE or m.actuator_gaintype[i] != mujoco.mjtGain.mjGAIN_FIXED
                or m.actuator_biastype[i] != mujoco.mjtBias.mjBIAS_AFFINE or m.actuator_biasprm[i, 2] >= 0.0):
            continue
        j = m.actuator_trnid[i, 0]
        if int(m.jnt_type[j]) in scalar and dof_users[m.jnt_dofadr[j]] == 1:
            out.append(i)
    return np.array(out, dtype=int)


class FullImplicitStep:
    """Per step: :meth:`begin` before ``mj_step`` (the Jacobian from the kernel's body blocks
    and the velocity at the step's start), :meth:`finish` after it (the correction)."""

    def __init__(self, m: mujoco.MjModel, bodies: np.ndarray) -> None:
        if not implicit_integrator(m):
            raise ValueError("the full-Jacobian RFT step needs MuJoCo's implicitfast or implicit integrator")
        self.m = m
        nv = m.nv
        self.bodies = np.asarray(bodies, dtype=int)  # bodies that carry RFT elements
        self.jac = np.zeros((len(self.bodies), 6, nv))
        self.J = np.zeros((nv, nv))
        self.qvel0 = np.zeros(nv)
        self.M = np.zeros((nv, nv))
        self.D = np.zeros((nv, nv))
        self.d_rows = np.repeat(np.arange(nv), m.D_rownnz)
        self.d_cols = m.D_colind[: m.nD].copy()
        self.servo = servo_actuators(m)
        # per servo: actuator, dof, gear, d force / d qdot (< 0), force range, gain, bias (constant,
        # length), control range (None: unlimited), qDeriv below which MuJoCo kept its derivative
        self.servo_params = []
        for i in self.servo:
            j = int(m.jnt_dofadr[m.actuator_trnid[i, 0]])
            g = float(m.actuator_gear[i, 0])
            slope = float(m.actuator_biasprm[i, 2]) * g
            crange = (float(m.actuator_ctrlrange[i, 0]), float(m.actuator_ctrlrange[i, 1])) if m.actuator_ctrllimited[i] else None
            self.servo_params.append((int(i), j, g, slope, float(m.actuator_forcerange[i, 0]), float(m.actuator_forcerange[i, 1]),
                                      float(m.actuator_gainprm[i, 0]), float(m.actuator_biasprm[i, 0]),
                                      float(m.actuator_biasprm[i, 1]), crange, -float(m.dof_damping[j]) + 0.5 * g * slope))
        self.servo_force = np.zeros(len(self.servo))
        self.iterations = 0

    def begin(self, d: mujoco.MjData, blocks: np.ndarray) -> None:
        """Assemble ``J`` (nv, nv; N s/m, N s, N m s by dof) from ``blocks`` (nbody, 4, 3, 3): the
        kernel's ``sum K, -K S, S K, -S K S`` per body; ``d`` has the step's start kinematics."""
        m = self.m
        for k, b in enumerate(self.bodies):
            mujoco.mj_jacBodyCom(m, d, self.jac[k, :3], self.jac[k, 3:], int(b))
        nb, nv = self.jac.shape[0], m.nv
        H = blocks[self.bodies].reshape(nb, 2, 2, 3, 3).transpose(0, 1, 3, 2, 4).reshape(nb, 6, 6)
        self.J = self.jac.reshape(nb * 6, nv).T @ (H @ self.jac).reshape(nb * 6, nv)
        self.qvel0[:] = d.qvel

    def finish(self, d: mujoco.MjData) -> np.ndarray:
        """Correct ``qvel``, ``qpos`` (and the servos' ``actuator_force``) of the step MuJoCo
        just took; returns the correction of ``qvel`` (nv,)."""
        m = self.m
        h = m.opt.timestep
        mujoco.mj_fullM(m, d, self.M)
        self.D[self.d_rows, self.d_cols] = d.qDeriv
        A = self.M - h * self.D
        dv1 = d.qvel - self.qvel0
        rhs = A @ dv1
        L = A - h * self.J
        dv = self._servo_solve(d, L, rhs, h)
        delta = dv - dv1
        d.qvel[:] += delta
        mujoco.mj_integratePos(m, d.qpos, delta, h)
        return delta

    def _servo_solve(self, d: mujoco.MjData, L: np.ndarray, rhs: np.ndarray, h: float) -> np.ndarray:
        """Solve ``L dv = rhs`` with each servo's force taken at the step's end: ``u + slope dv``
        where that lies in its range, the limit where not (an active set over below / in /
        above, from MuJoCo's clamping at the step's start; each pass one dense solve). Scalar
        Python: a handful of servos."""
        if not self.servo_params:
            return np.linalg.solve(L, rhs)
        ctrl, alen, avel = d.ctrl.tolist(), d.actuator_length.tolist(), d.actuator_velocity.tolist()
        aforce, ddiag, ldiag, rhs0 = d.actuator_force.tolist(), self.D.diagonal().tolist(), L.diagonal().tolist(), rhs.tolist()
        rows = []
        for i, j, g, slope, lo, hi, gain, b0, b1, crange, kept_below in self.servo_params:
            c = ctrl[i] if crange is None else min(max(ctrl[i], crange[0]), crange[1])
            # unclamped force at the step's start (MuJoCo's actuator_length/velocity are of that state)
            u = gain * c + b0 + b1 * alen[i] + (slope / g) * avel[i]
            # take out MuJoCo's own servo terms: its explicit force, and its derivative where it kept one
            diag = ldiag[j] + (h * g * slope if ddiag[j] < kept_below else 0.0)
            r0 = rhs0[j] - h * g * aforce[i]
            state = -1 if u <= lo else (1 if u >= hi else 0)
            rows.append([i, j, g, slope, lo, hi, u, diag, r0, state])
        self.iterations = 0
        for _ in range(2 * len(rows) + 2):
            self.iterations += 1
            for _i, j, g, slope, lo, hi, u, diag, r0, state in rows:
                L[j, j] = diag - h * g * slope if state == 0 else diag
                rhs[j] = r0 + h * g * (u if state == 0 else (lo if state < 0 else hi))
            dv = np.linalg.solve(L, rhs)
            dvl = dv.tolist()
            changed = False
            for row in rows:
                slope, lo, hi, u, state = row[3], row[4], row[5], row[6], row[9]
                w = u + slope * dvl[row[1]]
                new = state
                if state == 0:
                    new = 1 if w > hi else (-1 if w < lo else 0)
                elif (state > 0 and w < hi) or (state < 0 and w > lo):
                    new = 0
                row.append(w)
                if new != state:
                    row[9] = new
                    changed = True
            if not changed:
                break
            for row in rows:
                del row[10:]
        for k, row in enumerate(rows):
            f = min(max(row[-1], row[4]), row[5])
            self.servo_force[k] = f
            d.actuator_force[row[0]] = f
        return dv

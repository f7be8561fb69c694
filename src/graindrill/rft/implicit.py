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
        if m.opt.integrator != mujoco.mjtIntegrator.mjINT_IMPLICITFAST and m.opt.integrator != mujoco.mjtIntegrator.mjINT_IMPLICIT:
            raise ValueError("the full-Jacobian RFT step needs MuJoCo's implicitfast or implicit integrator")
        self.m = m
        nv = m.nv
        self.bodies = np.asarray(bodies, dtype=int)  # bodies that carry RFT elements
        self.jac = np.zeros((len(self.bodies), 6, nv))
        self.H = np.zeros((len(self.bodies), 6, 6))
        self.J = np.zeros((nv, nv))
        self.qvel0 = np.zeros(nv)
        self.M = np.zeros((nv, nv))
        self.D = np.zeros((nv, nv))
        self.d_rows = np.repeat(np.arange(nv), m.D_rownnz)
        self.d_cols = m.D_colind[: m.nD].copy()
        self.servo = servo_actuators(m)
        a = self.servo
        self.s_dof = m.jnt_dofadr[m.actuator_trnid[a, 0]].astype(int)
        self.s_gear = m.actuator_gear[a, 0].copy()
        self.s_lo = m.actuator_forcerange[a, 0].copy()
        self.s_hi = m.actuator_forcerange[a, 1].copy()
        self.servo_force = np.zeros(len(a))
        self.iterations = 0

    def begin(self, d: mujoco.MjData, blocks: np.ndarray) -> None:
        """Assemble ``J`` (nv, nv; N s/m, N s, N m s by dof) from ``blocks`` (nbody, 4, 3, 3): the
        kernel's ``sum K, -K S, S K, -S K S`` per body; ``d`` has the step's start kinematics."""
        m = self.m
        for k, b in enumerate(self.bodies):
            mujoco.mj_jacBodyCom(m, d, self.jac[k, :3], self.jac[k, 3:], int(b))
        B = blocks[self.bodies]
        H = self.H
        H[:, :3, :3], H[:, :3, 3:], H[:, 3:, :3], H[:, 3:, 3:] = B[:, 0], B[:, 1], B[:, 2], B[:, 3]
        self.J = np.einsum("bki,bkj->ij", self.jac, H @ self.jac)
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
        """Solve ``L dv = rhs`` with the servos' forces at the step's end (active set over
        below / in / above the force range)."""
        if len(self.servo) == 0:
            return np.linalg.solve(L, rhs)
        m, a, j, g = self.m, self.servo, self.s_dof, self.s_gear
        slope = m.actuator_biasprm[a, 2] * g  # d force / d qdot (< 0)
        ctrl = d.ctrl[a]
        lim = m.actuator_ctrllimited[a].astype(bool)
        ctrl = np.where(lim, np.clip(ctrl, m.actuator_ctrlrange[a, 0], m.actuator_ctrlrange[a, 1]), ctrl)
        # unclamped force at the step's start (MuJoCo's actuator_length/velocity are of that state)
        u = (m.actuator_gainprm[a, 0] * ctrl + m.actuator_biasprm[a, 0] + m.actuator_biasprm[a, 1] * d.actuator_length[a]
             + m.actuator_biasprm[a, 2] * d.actuator_velocity[a])
        L = L.copy()
        rhs = rhs.copy()
        # take out MuJoCo's own servo terms: its explicit force, and its derivative where it kept one
        kept = self.D[j, j] < -m.dof_damping[j] + 0.5 * g * slope
        L[j, j] += h * g * slope * kept
        rhs[j] -= h * g * d.actuator_force[a]
        lo, hi = self.s_lo, self.s_hi
        state = np.where(u <= lo, -1, np.where(u >= hi, 1, 0))
        for it in range(2 * len(a) + 2):
            B = L.copy()
            r = rhs.copy()
            lin = state == 0
            B[j[lin], j[lin]] -= h * g[lin] * slope[lin]
            r[j] += h * g * np.where(lin, u, np.where(state < 0, lo, hi))
            dv = np.linalg.solve(B, r)
            w = u + slope * dv[j]
            new = state.copy()
            new[(state == 1) & (w < hi)] = 0
            new[(state == -1) & (w > lo)] = 0
            new[(state == 0) & (w > hi)] = 1
            new[(state == 0) & (w < lo)] = -1
            if np.array_equal(new, state):
                break
            state = new
        self.iterations = it + 1
        self.servo_force = np.clip(w, lo, hi)
        d.actuator_force[a] = self.servo_force
        return dv

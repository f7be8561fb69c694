"""The MuJoCo C engine backend: the host ``MjData`` is the state itself."""

from __future__ import annotations

import mujoco
import numpy as np

from graindrill.backends.base import Backend


class MujocoCBackend(Backend):
    """Steps with ``mujoco.mj_step``; ``sync`` is free."""

    name = "mujoco_c"

    def set_ctrl(self, ctrl: np.ndarray) -> None:
        self.data.ctrl[:] = ctrl

    def set_xfrc_applied(self, wrench: np.ndarray) -> None:
        self.data.xfrc_applied[:] = wrench

    def set_damping(self, dof_damping: np.ndarray, qfrc_applied: np.ndarray) -> None:
        self.model.dof_damping[:] = dof_damping
        self.data.qfrc_applied[:] = qfrc_applied

    def set_state(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
        self.data.qpos[:] = qpos
        self.data.qvel[:] = qvel

    def step(self, nstep: int = 1) -> None:
        mujoco.mj_step(self.model, self.data, nstep)

    def sync(self) -> mujoco.MjData:
        return self.data

    def sync_kinematics(self) -> mujoco.MjData:
        m, d = self.model, self.data
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        mujoco.mj_comVel(m, d)
        return d

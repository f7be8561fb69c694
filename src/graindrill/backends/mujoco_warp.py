"""The MuJoCo-Warp backend: one world on the warp device, stepped through a captured graph.

The first step compiles MuJoCo-Warp's kernels (about 30 s on CPU, cached afterwards in
warp's kernel cache). Later steps replay a captured graph (CUDA graph on GPU, warp's CPU
graph on the host), which cuts per-step launch overhead from milliseconds to tens of
microseconds. Controls and wrenches are copied in before each replay; ``sync`` copies the
state back into the host ``MjData`` mirror (``mjw.get_data_into``).
"""

from __future__ import annotations

import mujoco
import numpy as np

from graindrill.backends.base import Backend
from graindrill.kinematics import rotmat
from graindrill.warp_setup import init_warp


class MujocoWarpBackend(Backend):
    """MuJoCo-Warp, nworld = 1, float32 (MuJoCo-Warp's precision)."""

    name = "mujoco_warp"

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, device: str = "cpu") -> None:
        super().__init__(model, data)
        wp = init_warp(device)
        import mujoco_warp as mjw

        self._wp = wp
        self._mjw = mjw
        self.device = wp.get_device(device)
        mujoco.mj_forward(model, data)
        with wp.ScopedDevice(self.device):
            self.wmodel = mjw.put_model(model)
            self.wdata = mjw.put_data(model, data)
        self._graph = None
        self._ctrl = np.zeros((1, model.nu), dtype=np.float32)
        self._xfrc = np.zeros((1, model.nbody, 6), dtype=np.float32)

    def set_ctrl(self, ctrl: np.ndarray) -> None:
        self._ctrl[0] = ctrl
        self.wdata.ctrl.assign(self._ctrl)

    def set_xfrc_applied(self, wrench: np.ndarray) -> None:
        self._xfrc[0] = wrench
        self.wdata.xfrc_applied.assign(self._xfrc)

    def set_damping(self, dof_damping: np.ndarray, qfrc_applied: np.ndarray) -> None:
        self.model.dof_damping[:] = dof_damping
        for arr, host in ((self.wmodel.dof_damping, dof_damping), (self.wdata.qfrc_applied, qfrc_applied)):
            arr.assign(np.asarray(host, dtype=np.float32).reshape(arr.shape))

    def set_state(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
        self.data.qpos[:] = qpos
        self.data.qvel[:] = qvel
        self.wdata.qpos.assign(np.asarray(qpos, dtype=np.float32).reshape(self.wdata.qpos.shape))
        self.wdata.qvel.assign(np.asarray(qvel, dtype=np.float32).reshape(self.wdata.qvel.shape))

    def _capture(self) -> None:
        wp, mjw = self._wp, self._mjw
        with wp.ScopedDevice(self.device):
            # compile and load every kernel outside the capture, on a scratch copy so the
            # real state does not advance (capture records without executing)
            scratch = mjw.put_data(self.model, self.data)
            mjw.step(self.wmodel, scratch)
            del scratch
            with wp.ScopedCapture() as capture:
                mjw.step(self.wmodel, self.wdata)
        self._graph = capture.graph

    def step(self, nstep: int = 1) -> None:
        wp = self._wp
        if self._graph is None:
            self._capture()
        for _ in range(nstep):
            wp.capture_launch(self._graph)

    def sync(self) -> mujoco.MjData:
        self._wp.synchronize_device(self.device)
        self._mjw.get_data_into(self.data, self.model, self.wdata)
        return self.data

    def sync_kinematics(self) -> mujoco.MjData:
        mjw, w, d = self._mjw, self.wdata, self.data
        with self._wp.ScopedDevice(self.device):
            mjw.kinematics(self.wmodel, w)
            mjw.com_pos(self.wmodel, w)
            mjw.com_vel(self.wmodel, w)
        for name in ("qpos", "qvel", "xpos", "xquat", "xipos", "cvel", "subtree_com"):
            arr = getattr(w, name).numpy()[0]
            getattr(d, name)[:] = arr.reshape(getattr(d, name).shape)
        if hasattr(w, "xmat"):  # mujoco-warp < 4.1 keeps the rotation matrices on the device
            d.xmat[:] = w.xmat.numpy()[0].reshape(d.xmat.shape)
        else:  # mujoco-warp 4.1 dropped Data.xmat: derive it from xquat, as its get_data_into does
            d.xmat[:] = rotmat(d.xquat).reshape(d.xmat.shape)
        return d

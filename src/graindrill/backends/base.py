"""The backend interface: step a MuJoCo model, set controls and external wrenches.

Every backend keeps a host ``mujoco.MjData`` mirror (``self.data``) that :meth:`sync`
brings up to date; readers use only that mirror, so the simulation loop and effects
are backend-agnostic. Quaternions in the mirror are MuJoCo's w,x,y,z.
"""

from __future__ import annotations

import abc

import mujoco
import numpy as np


class Backend(abc.ABC):
    """One MuJoCo world. ``model``/``data`` are the host model and its mirror."""

    name = "backend"

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self.model = model
        self.data = data

    @abc.abstractmethod
    def set_ctrl(self, ctrl: np.ndarray) -> None:
        """Actuator controls, shape (nu,): rotor speed targets in rad/s."""

    @abc.abstractmethod
    def set_xfrc_applied(self, wrench: np.ndarray) -> None:
        """External wrench per body, shape (nbody, 6), world frame, force then torque,
        acting at each body's centre of mass (``xipos``). Held until set again."""

    @abc.abstractmethod
    def set_damping(self, dof_damping: np.ndarray, qfrc_applied: np.ndarray) -> None:
        """Joint damping per dof (N s/m or N m s; MuJoCo's ``implicitfast`` integrator takes it
        implicitly) and applied generalised forces (nv,), both held until set again."""

    @abc.abstractmethod
    def set_state(self, qpos: np.ndarray, qvel: np.ndarray) -> None:
        """Overwrite the generalised positions (nq,) and velocities (nv,) (e.g. to hold a body still)."""

    @abc.abstractmethod
    def step(self, nstep: int = 1) -> None:
        """Advance ``nstep`` MuJoCo steps."""

    @abc.abstractmethod
    def sync(self) -> mujoco.MjData:
        """Bring ``self.data`` up to date with the backend's state and return it."""

    @abc.abstractmethod
    def sync_kinematics(self) -> mujoco.MjData:
        """Make the mirror's body poses (``xpos``, ``xquat``, ``xmat``, ``xipos``), ``cvel`` and
        ``subtree_com`` consistent with the current ``qpos``/``qvel`` and return it.

        (After a step MuJoCo's stored kinematics belong to the start of that step.)"""

    @property
    def time(self) -> float:
        """Simulated time of the last sync, s."""
        return float(self.data.time)

"""How the rotors are driven: a torque-limited motor (``servo``) or a prescribed speed (``prescribed``).

``machine.drive`` selects, per scene:

- ``servo`` (the MJCF as built): each rotor's velocity servo gives
  ``tau = clamp(kv (w_target - w), -limit, limit)`` with ``kv = machine.motor_kv`` and the
  screw / conveyor torque limits. A motor that cannot deliver the torque slows down or
  stalls. The dm-control tasks use it: a controller commands a real motor.
- ``prescribed`` (the paper's runs: its rotor speeds are "set in Adams", a prescribed motion
  whatever torque it takes, spec section 5): each rotor's hinge speed relative to the shell
  follows its schedule; the torque this takes is reported as the rotor's torque.

The prescribed speed is imposed as a velocity constraint solved implicitly by MuJoCo's
integrator: the same actuator, with no torque limit and a gain ``kv = s M_r / h`` (``M_r``
the rotor's inertia about its hinge, ``h`` the MuJoCo step, ``s =
machine.prescribed_stiffness``). With ``implicitfast`` (or ``implicit``) a step solves
``(M + h kv) dv = h (f + kv (w* - v))`` for the velocity change, so after one step the hinge
speed is ``w* + tau_load / kv`` up to a factor ``1 / (1 + s)`` of the previous error: it
tracks the schedule to ``|tau_load| h / (s M_r)`` rad/s (1e-5 of the speed at s = 1e4 under a
40 N m load), unconditionally stable, and the torque reported is the one applied in the step.
The reaction acts on the shell through the hinge, as a motor's does. What made a stiff
*servo* fail (rotors running backwards at the negative limit with ``motor_kv = 2000``) is its
torque limit: MuJoCo drops a saturated actuator's derivative and steps it explicitly, and
``h limit / M_r`` then exceeds the whole speed range; the prescribed drive has no limit.
Explicit integrators (Euler, RK4) are refused with it.
"""

from __future__ import annotations

import mujoco
import numpy as np

from graindrill.errors import InputError
from graindrill.machine.params import ROTOR_NAMES

DRIVES = ("servo", "prescribed")


def rotor_actuators(m: mujoco.MjModel) -> tuple[np.ndarray, np.ndarray]:
    """The ``<rotor>_motor`` actuator ids and their hinge dof addresses, in ROTOR_NAMES order."""
    act = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{r}_motor") for r in ROTOR_NAMES])
    dof = np.array([m.jnt_dofadr[m.actuator_trnid[a, 0]] for a in act])
    return act, dof


def apply_drive(m: mujoco.MjModel, drive: str, stiffness: float) -> np.ndarray:
    """Set the rotor actuators of the compiled model ``m`` for ``drive``; returns their gains kv (N m s/rad).

    ``servo`` leaves the model as built. ``prescribed`` removes the torque limits and sets
    ``kv = stiffness * M_r / h`` per rotor (``M_r``: ``dof_M0`` of the hinge, kg m2). Call it
    after the timestep is final and before a backend copies the model.
    """
    if drive not in DRIVES:
        raise InputError("machine.drive", drive, f"one of {', '.join(DRIVES)}")
    act, dof = rotor_actuators(m)
    if drive == "servo":
        return m.actuator_gainprm[act, 0].copy()
    if m.opt.integrator not in (mujoco.mjtIntegrator.mjINT_IMPLICITFAST, mujoco.mjtIntegrator.mjINT_IMPLICIT):
        raise InputError("machine.drive", drive, "'servo' unless the model's integrator is implicitfast or implicit "
                         "(the prescribed speed is solved implicitly)")
    h = float(m.opt.timestep)
    kv = stiffness * m.dof_M0[dof] / h
    m.actuator_gainprm[act, 0] = kv
    m.actuator_biasprm[act, 1] = 0.0
    m.actuator_biasprm[act, 2] = -kv
    m.actuator_forcelimited[act] = 0
    return kv


def applied_torque(m: mujoco.MjModel, d: mujoco.MjData, act: np.ndarray, dof: np.ndarray) -> np.ndarray:
    """Torque the prescribed drive applied over the step just taken, N m: ``kv (w* - w)`` at the
    step's end velocity (the implicit step's force; MuJoCo's ``actuator_force`` is of its start)."""
    return m.actuator_gainprm[act, 0] * (d.ctrl[act] - d.qvel[dof])

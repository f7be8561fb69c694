"""Checks of a built machine before its first step: a stable rotor servo, a start above the floor.

Servo. Each rotor motor is a velocity servo, ``tau = clamp(kv (w_target - w), +-tau_max)``.
Under MuJoCo's ``implicitfast`` integrator the unsaturated servo is integrated implicitly
(the mass matrix gets ``h kv`` added), which is stable for every ``kv``; but when the force is
clamped, its velocity derivative is zero and the step is explicit: the speed moves by
``s = h tau_max / I`` in one step, with ``I = 1 / (M^-1)_jj`` the rotor's effective inertia
(its own, less what the free shell takes back). The servo's linear band is ``|w_target - w| <
tau_max / kv``. If ``s > 2 tau_max / kv`` (that is ``kv > 2 I / h``) a saturated step can jump
over the whole band and land saturated on the other side: the speed then alternates between
two values ``s`` apart, the torque between ``+tau_max`` and ``-tau_max``, a period-2 cycle
that only load or damping moves. The lower of the two speeds is below zero (the rotor turns
backwards) when ``s > w_peak + tau_max / kv``. That case is refused when the schedule can
saturate the servo at all (a jump of its target larger than the band ``tau_max / kv``; a
rotor asked for 1 rpm from rest never saturates), with the bounds on
``kv``, the torque limit and the step computed from the model. (Measured: kv = 2000 N m s/rad
with a 1000 N m limit on the rigid floor: s = 122 rad/s against a 31 rad/s target.) Under
Euler (actuator damping explicit) the linear servo itself needs ``kv h / I <= 2`` and under
RK4 ``<= 2.78``.

Not checked with the ``rft`` grain: its step puts the grain's resistance into MuJoCo's implicit
damping, so a saturated step is damped as well (measured: experiment group g1 at 2 ms with
kv = 2000 and a 1000 N m limit reaches 180 rpm in two steps, no chatter; the RFT groups at the
default kv = 20 would fail the rigid bound above, and do not chatter).

Floor. With a rigid floor, MuJoCo's own collision at the initial pose must find no machine
geom deeper than ``FLOOR_TOLERANCE`` in the plane (a shell started inside it is thrown out).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import mujoco
import numpy as np

from graindrill.errors import InputError
from graindrill.machine.params import ROTOR_NAMES, RPM

if TYPE_CHECKING:
    from graindrill.schedule import Schedule
    from graindrill.simulation import Simulation

#: deepest start in the floor plane accepted, m (MuJoCo's resting contacts are ~1e-5 m deep)
FLOOR_TOLERANCE = 1e-3
#: linear stability bound of kv h / I for the explicit integrators
EXPLICIT_BOUND = {mujoco.mjtIntegrator.mjINT_EULER: 2.0, mujoco.mjtIntegrator.mjINT_RK4: 2.78}


def effective_inertia(m: mujoco.MjModel, d: mujoco.MjData, dofs: np.ndarray) -> np.ndarray:
    """``1 / (M^-1)_jj`` for each dof in ``dofs`` at the current pose, kg m2."""
    mujoco.mj_fwdPosition(m, d)
    full = np.zeros((m.nv, m.nv))
    try:
        mujoco.mj_fullM(m, d, full)  # MuJoCo >= 3.3
    except TypeError:  # pragma: no cover
        mujoco.mj_fullM(m, full, d.qM)
    inv = np.linalg.inv(full)
    return 1.0 / np.diag(inv)[dofs]


def largest_jump(schedule: Schedule, h: float) -> float:
    """Largest change of a schedule's target within one step ``h`` (rpm), starting from rest."""
    if schedule.kind == "constant":
        return abs(schedule.rpm)
    vals = [0.0, *schedule.values]
    if schedule.kind == "steps":
        return max(abs(b - a) for a, b in zip(vals, vals[1:]))
    times = list(schedule.times)
    slopes = [abs(b - a) / (tb - ta) * h for a, b, ta, tb in zip(vals[1:], vals[2:], times, times[1:])]
    return max([abs(vals[1]), *slopes])  # a ramp jumps only at its first knot, from 0


def servo_limits(sim: Simulation) -> list[dict]:
    """Per rotor: kv, tau_max, effective inertia, the saturated step s and the bounds (SI units)."""
    m, h = sim.model, sim.model.opt.timestep
    inertia = effective_inertia(m, sim.data, sim.rotor_dof)
    rows = []
    for k, rotor in enumerate(ROTOR_NAMES):
        a = int(sim.actuator_ids[k])
        kv = float(m.actuator_gainprm[a, 0])
        tau = float(m.actuator_forcerange[a, 1]) if m.actuator_forcelimited[a] else math.inf
        peak = abs(sim.schedules[k].peak_rpm()) * RPM
        i = float(inertia[k])
        rows.append({"rotor": rotor, "kv": kv, "tau_max": tau, "inertia": i, "peak": peak, "step": h * tau / i,
                     "jump": largest_jump(sim.schedules[k], h) * RPM,
                     "kv_chatter": 2.0 * i / h, "band": tau / kv if kv > 0 else math.inf})
    return rows


def _keys(sim: Simulation, rotor: str) -> tuple[str, str]:
    if sim.scene.physics.model:
        return "physics.model", "physics.model"
    return "machine.motor_kv", "machine.conveyor_torque_limit" if rotor == "conveyor" else "machine.screw_torque_limit"


def check_servos(sim: Simulation) -> None:
    """Refuse servo settings that make a rotor chatter backwards (see the module doc)."""
    if getattr(sim.scene.machine, "drive", "servo") != "servo":  # a prescribed drive does not use the servo
        return
    if sim.scene.effects.grain == "rft":  # the grain's resistance is in the implicit step: a saturated step is damped too
        return
    m, h = sim.model, sim.model.opt.timestep
    integ = mujoco.mjtIntegrator(m.opt.integrator)
    for r in servo_limits(sim):
        kv_key, tau_key = _keys(sim, r["rotor"])
        value = sim.scene.physics.model or r["kv"]
        if integ in EXPLICIT_BOUND:
            bound = EXPLICIT_BOUND[integ] * r["inertia"] / h
            if r["kv"] > bound:
                raise InputError(kv_key, value, f"kv <= {bound:.4g} N m s/rad for {r['rotor']} under the {integ.name} integrator "
                                                f"at physics.timestep = {h:g} s ({EXPLICIT_BOUND[integ]:g} I/h, I = {r['inertia']:.4g} "
                                                "kg m2 from the model), or a smaller physics.timestep")
            continue
        if r["peak"] == 0.0 or not math.isfinite(r["step"]):
            continue  # an idle rotor, or an unlimited (always implicit) servo
        if r["kv"] > r["kv_chatter"] and r["jump"] > r["band"] and r["step"] > r["peak"] + r["band"]:
            tau_ok = r["peak"] / (h / r["inertia"] - 1.0 / r["kv"])
            raise InputError(
                kv_key, value,
                f"kv <= {r['kv_chatter']:.4g} N m s/rad for {r['rotor']} at physics.timestep = {h:g} s (2 I/h, I = "
                f"{r['inertia']:.4g} kg m2 from the model), or {tau_key} <= {tau_ok:.4g} N m, or physics.timestep <= "
                f"{2.0 * r['inertia'] / r['kv']:.3g} s: with kv = {r['kv']:g} and a {r['tau_max']:g} N m limit one saturated step "
                f"changes the speed by {r['step']:.4g} rad/s, more than the {r['peak']:.4g} rad/s target plus the servo's "
                f"{r['band']:.3g} rad/s band, so the rotor chatters between +-limit and runs backwards")


def check_floor(sim: Simulation) -> None:
    """Refuse a start with the machine inside a rigid floor (MuJoCo's contacts at the initial pose)."""
    m, d = sim.model, sim.data
    floors = {g for g in range(m.ngeom) if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_PLANE and m.geom_bodyid[g] == 0}
    if not floors:
        return
    mujoco.mj_forward(m, d)
    deepest = 0.0
    for c in d.contact[:d.ncon]:
        if (c.geom1 in floors) != (c.geom2 in floors):
            deepest = max(deepest, -float(c.dist))
    if deepest > FLOOR_TOLERANCE:
        pose = sim.scene.pose
        z = float(sim.shell_pos()[2])
        raise InputError("pose.position", list(pose.position),
                         f"a start above the floor (physics.floor): at pitch {pose.pitch_deg:g} deg, heading {pose.heading_deg:g} "
                         f"deg, roll {pose.roll_deg:g} deg the machine reaches {deepest:.4g} m into it; raise the z of "
                         f"pose.position to at least {z + deepest:.4g} m")


def check_start(sim: Simulation) -> None:
    """Both checks (called by :class:`~graindrill.simulation.Simulation` once the machine is placed)."""
    check_servos(sim)
    check_floor(sim)

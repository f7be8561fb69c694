"""``steer``: turn the machine's forward axis to a target direction inside the pile.

Turning comes only from speed differences between screw pairs (spec section 1: |w1| =
|w2| > |w3| = |w4| turns about one lateral axis, |w1| = |w3| > |w2| = |w4| about the other).
Each episode draws a target direction: the start forward axis turned by ``turn_deg``
(drawn in the range) about world z (a heading change) when the machine lies within 45 deg
of horizontal, else about a horizontal axis at a random azimuth (tilting a machine that
drills down).

Reward per control step, in [0, 1]: ``tolerance(angle to target, bounds=(0, tolerance_deg),
margin=turn)`` with a linear ramp: 0 at the start error, 1 within ``tolerance_deg``.
"""

from __future__ import annotations

import collections
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from dm_control.utils import containers, rewards

from graindrill.kinematics import rotmat

from . import common

SUITE = containers.TaggedTasks()
TIME_LIMIT = 3.0  # s
CONTROL_TIMESTEP = 0.01  # s


def rotate(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """``v`` turned by ``angle`` (rad) about the unit ``axis`` (Rodrigues)."""
    k = axis / np.linalg.norm(axis)
    return v * math.cos(angle) + np.cross(k, v) * math.sin(angle) + k * (k @ v) * (1.0 - math.cos(angle))


class Physics(common.Physics):
    """Steer read-outs: the rotation that would take the forward axis to a direction."""

    def error_vector(self, target: np.ndarray) -> np.ndarray:
        """``forward x target`` in the shell frame (3,): the axis (and sine) of the turn still to make."""
        R = rotmat(self.shell_quaternion())
        return R.T @ np.cross(self.forward_axis(), target)


class Steer(common.GrainDrillTask):
    """Turn the forward axis onto a target direction ``turn_deg`` away."""

    def __init__(self, turn_deg: tuple[float, float] = (10.0, 20.0), tolerance_deg: float = 2.0, random: Any = None) -> None:
        if not 0 < turn_deg[0] <= turn_deg[1] < 180:
            raise ValueError(f"turn_deg must be 0 < lo <= hi < 180, got {turn_deg}")
        self.turn = tuple(math.radians(a) for a in turn_deg)
        self.tolerance = math.radians(tolerance_deg)
        self.target = np.array([1.0, 0.0, 0.0])
        self.start_error = 1.0
        super().__init__(random=random)

    def start_episode(self, physics: Physics) -> None:
        f = physics.forward_axis()
        angle = float(self.random.uniform(*self.turn))
        if abs(f[2]) < math.sqrt(0.5):  # near horizontal: a heading change, left or right
            axis = np.array([0.0, 0.0, 1.0 if self.random.uniform() < 0.5 else -1.0])
        else:  # near vertical: tilt towards a random azimuth
            az = float(self.random.uniform(0.0, 2.0 * math.pi))
            axis = np.cross(f, np.array([math.cos(az), math.sin(az), 0.0]))
        self.target = rotate(f, axis, angle)
        self.start_error = common.angle_between(f, self.target)

    def error(self, physics: Physics) -> float:
        """Angle between the forward axis and the target direction, rad."""
        return common.angle_between(physics.forward_axis(), self.target)

    def get_observation(self, physics: Physics) -> collections.OrderedDict:
        obs = self.common_observations(physics)
        obs["target_direction"] = rotmat(physics.shell_quaternion()).T @ self.target  # shell frame
        obs["error"] = np.array([self.error(physics)])
        return obs

    def get_reward(self, physics: Physics) -> float:
        margin = max(self.start_error - self.tolerance, 1e-6)
        return float(rewards.tolerance(self.error(physics), bounds=(0.0, self.tolerance), margin=margin,
                                       sigmoid="linear", value_at_margin=0.0))


def screw_turn_map(params: Any) -> np.ndarray:
    """(4, 2): the moment about shell y and z per unit forward thrust of each screw (m):
    a thrust F along +x at (0, y_i, z_i) has the moment F (0, z_i, -y_i) about the shell origin."""
    az = np.radians(params.screw_azimuth_deg)
    y, z = params.screw_axis_distance * np.cos(az), params.screw_axis_distance * np.sin(az)
    return np.stack([z, -y], axis=1)


def scripted_action(physics: Physics, task: Steer, rpm: float = 300.0, gain: float = 4.0, conveyor_rpm: float = 420.0) -> np.ndarray:
    """Differential screw speeds from geometry: more thrust on the screws whose moment about
    the shell origin turns the forward axis towards the target (proportional, saturating at
    a 4:1 speed ratio as in the paper's steering runs)."""
    e = physics.error_vector(task.target)[1:]  # wanted rotation about shell y, z
    if task.error(physics) <= task.tolerance:
        return np.zeros(5)
    m = screw_turn_map(physics.sim.params)
    share = (m @ e) / (np.abs(m).max() * max(np.linalg.norm(e), 1e-9))  # in [-1.4, 1.4]
    u = np.clip(gain * math.degrees(task.error(physics)) / 20.0, 0.0, 1.0) * np.clip(share, -1.0, 1.0)
    speeds = rpm * (1.0 + 0.6 * u)  # 0.4..1.6 x rpm: 4:1 at full differential
    return np.concatenate([speeds, [conveyor_rpm]]) * common.RPM


def make(grain: str = "dem", grain_diameter: float = 0.03, time_limit: float = TIME_LIMIT, random: Any = None,
         scene_overrides: Mapping[str, Any] | None = None, environment_kwargs: Mapping[str, Any] | None = None,
         rrd: str | None = None, settle_time: float = 0.27, **task_kwargs: Any):
    """The steer environment (arguments as :func:`tasks.drill.make`)."""
    scene = common.scene_for("steer", grain, grain_diameter, common.with_recording(scene_overrides, rrd))
    physics = Physics.from_scene(scene, settle_time)
    task = Steer(random=random, **task_kwargs)
    return common.make_environment(physics, task, time_limit, CONTROL_TIMESTEP, environment_kwargs)


dem, rft = common.add_grain_variants(SUITE, make, "Steer", TIME_LIMIT)

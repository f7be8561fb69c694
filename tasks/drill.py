"""``drill``: reach a target depth as fast as possible with bounded motor effort.

The machine starts nose down, buried 0.06 m (its highest point) in the bed. Each episode
draws a target depth for the shell's front end, ``advance`` (m) below its start depth.

Reward per control step, in [0, 1] (so reaching the target sooner earns more):
``progress * effort`` where ``progress`` rises linearly from 0 at the start depth to 1 at
the target depth and stays 1 beyond it, and ``effort`` is 1 while the motors' mechanical
power sum |torque * speed| is within ``power_budget`` (a fraction of the maximum, every
motor at its torque and speed limits) and falls quadratically to 0.5 at twice the budget.
"""

from __future__ import annotations

import collections
from collections.abc import Mapping
from typing import Any

import numpy as np
from dm_control.utils import containers, rewards

from . import common

SUITE = containers.TaggedTasks()
TIME_LIMIT = 3.0  # s
CONTROL_TIMESTEP = 0.01  # s


class Physics(common.Physics):
    """Drill read-outs: the front end's depth below the free surface."""

    def depth(self) -> float:
        """Depth of the shell's front end below the free surface, m."""
        return self.nose_depth()


class Drill(common.GrainDrillTask):
    """Reach ``start depth + advance`` (advance drawn in ``advance`` m) quickly, within a power budget."""

    def __init__(self, advance: tuple[float, float] = (0.05, 0.10), power_budget: float = 0.25, random: Any = None) -> None:
        if not 0 < advance[0] <= advance[1]:
            raise ValueError(f"advance must be 0 < lo <= hi, got {advance}")
        self.advance = tuple(float(a) for a in advance)
        self.power_budget = float(power_budget)
        self.start_depth = 0.0
        self.target_depth = 0.0
        super().__init__(random=random)

    def start_episode(self, physics: Physics) -> None:
        self.start_depth = physics.depth()
        self.target_depth = self.start_depth + float(self.random.uniform(*self.advance))

    def get_observation(self, physics: Physics) -> collections.OrderedDict:
        obs = self.common_observations(physics)
        d = physics.depth()
        obs["depth"] = np.array([d])
        obs["to_target"] = np.array([self.target_depth - d])
        return obs

    def progress(self, physics: Physics) -> float:
        return float(rewards.tolerance(physics.depth(), bounds=(self.target_depth, np.inf),
                                       margin=self.target_depth - self.start_depth, sigmoid="linear", value_at_margin=0.0))

    def effort(self, physics: Physics) -> float:
        b = self.power_budget
        return 0.5 + 0.5 * float(rewards.tolerance(physics.motor_power_fraction(), bounds=(0.0, b), margin=b,
                                                   sigmoid="quadratic", value_at_margin=0.0))

    def get_reward(self, physics: Physics) -> float:
        return self.progress(physics) * self.effort(physics)


def scripted_action(physics: Physics, task: Drill, rpm: float = 300.0, conveyor_rpm: float = 420.0) -> np.ndarray:
    """All four screws forward at ``rpm`` and the conveyor at ``conveyor_rpm`` until the target
    depth, then stop (the reference run's speeds: inside the power budget)."""
    if physics.depth() >= task.target_depth:
        return np.zeros(5)
    return np.array([rpm] * 4 + [conveyor_rpm]) * common.RPM


def make(grain: str = "dem", grain_diameter: float = 0.03, time_limit: float = TIME_LIMIT, random: Any = None,
         scene_overrides: Mapping[str, Any] | None = None, environment_kwargs: Mapping[str, Any] | None = None,
         rrd: str | None = None, settle_time: float = 0.27, **task_kwargs: Any):
    """The drill environment. ``grain``/``grain_diameter``: grain model and resolution (m);
    ``scene_overrides``: tables merged over ``tasks/drill.toml``; ``rrd``: write a recording;
    ``settle_time``: s of held rotors before each episode."""
    scene = common.scene_for("drill", grain, grain_diameter, common.with_recording(scene_overrides, rrd))
    physics = Physics.from_scene(scene, settle_time)
    task = Drill(random=random, **task_kwargs)
    return common.make_environment(physics, task, time_limit, CONTROL_TIMESTEP, environment_kwargs)


dem, rft = common.add_grain_variants(SUITE, make, "Drill through", TIME_LIMIT)

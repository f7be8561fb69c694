"""``survey``: visit sampling points and report the grain condition at each.

The scene has the ``sensors`` effect: a granary field with an insect hot spot below the
machine (``tasks/survey.toml``) and the machine's temperature, CO2 and humidity sensors
(:mod:`graindrill.sensors`). Each episode places ``n_points`` sampling points ahead of the
sensor head (the mean of the three mounting points) along the start forward axis, spaced
by distances drawn in ``spacing`` (m) with a lateral jitter of ``jitter`` (m).

Sampling: while the sensor head is within ``capture_radius`` of a point and every rotor
turns slower than ``stop_rpm`` (the machine holds still to sample), each control step
takes a sample: the point's **report** is its latest sample (the three readings). Its
score is the readings' accuracy against the true field at each sensor's own mounting
point: the mean over the three quantities of ``tolerance(|reading - truth|, bounds=(0,
accuracy), margin=3 accuracy, gaussian)``, accuracies 0.5 C, 100 ppm, 3 %RH. Waiting lets
the lagging sensors settle and so improves the report.

Reward per control step, in [0, 1]: the mean over the points of the report's score, or,
for a point not yet sampled, half its proximity (linear from 1 inside the capture radius
to 0 at ``capture_radius + 0.1`` m).
"""

from __future__ import annotations

import collections
from collections.abc import Mapping
from typing import Any

import numpy as np
from dm_control.utils import containers, rewards

from graindrill.kinematics import rotmat

from . import common

SUITE = containers.TaggedTasks()
TIME_LIMIT = 200.0  # s: three points, two sensor time constants (30 s) of dwell at each
CONTROL_TIMESTEP = 0.01  # s
ACCURACY = np.array([0.5, 100.0, 3.0])  # C, ppm, %RH


class Physics(common.Physics):
    """Survey read-outs: the sensor head."""

    def sensor_head(self) -> np.ndarray:
        """Mean of the three sensors' mounting points, world, m (3,)."""
        return self.sensor_positions().mean(axis=0)


class Survey(common.GrainDrillTask):
    """Visit ``n_points`` sampling points and report the readings at each."""

    sensors = True

    def __init__(self, n_points: int = 3, spacing: tuple[float, float] = (0.03, 0.06), jitter: float = 0.005,
                 capture_radius: float = 0.02, stop_rpm: float = 30.0, random: Any = None) -> None:
        if n_points < 1 or not 0 < spacing[0] <= spacing[1]:
            raise ValueError(f"need n_points >= 1 and 0 < spacing lo <= hi, got {n_points}, {spacing}")
        self.n_points = int(n_points)
        self.spacing = tuple(float(s) for s in spacing)
        self.jitter = float(jitter)
        self.capture_radius = float(capture_radius)
        self.stop_speed = float(stop_rpm) * common.RPM
        self.points = np.zeros((self.n_points, 3))
        self.reports: list[dict[str, Any] | None] = [None] * self.n_points
        super().__init__(random=random)

    def start_episode(self, physics: Physics) -> None:
        f = physics.forward_axis()
        head = physics.sensor_head()
        s = np.cumsum(self.random.uniform(*self.spacing, size=self.n_points))
        lateral = self.random.uniform(-self.jitter, self.jitter, size=(self.n_points, 3))
        lateral -= np.outer(lateral @ f, f)
        self.points = head + np.outer(s, f) + lateral
        self.reports = [None] * self.n_points

    def after_step(self, physics: Physics) -> None:
        head = physics.sensor_head()
        if np.all(np.abs(physics.rotor_speeds()) < self.stop_speed):
            for k in np.flatnonzero(np.linalg.norm(self.points - head, axis=1) <= self.capture_radius):
                reading, truth = physics.sensor_readings(), physics.sensor_truth()
                self.reports[k] = {"time": physics.time(), "point": self.points[k].copy(), "head": head.copy(),
                                   "reading": reading, "truth": truth, "score": self.score(reading, truth)}
        super().after_step(physics)

    @staticmethod
    def score(reading: np.ndarray, truth: np.ndarray) -> float:
        """Report accuracy, 0-1 (module docstring)."""
        err = np.abs(np.asarray(reading) - np.asarray(truth))
        return float(np.mean([rewards.tolerance(e, bounds=(0.0, a), margin=3.0 * a, sigmoid="gaussian")
                              for e, a in zip(err, ACCURACY)]))

    def next_point(self) -> int | None:
        """Index of the first point without a report, or None."""
        return next((k for k, r in enumerate(self.reports) if r is None), None)

    def get_observation(self, physics: Physics) -> collections.OrderedDict:
        obs = self.common_observations(physics)
        k = self.next_point()
        R = rotmat(physics.shell_quaternion())
        obs["to_point"] = R.T @ (self.points[k] - physics.sensor_head()) if k is not None else np.zeros(3)
        obs["sampled"] = np.array([r is not None for r in self.reports], dtype=np.float64)
        return obs

    def get_reward(self, physics: Physics) -> float:
        head = physics.sensor_head()
        values = []
        for p, r in zip(self.points, self.reports):
            if r is not None:
                values.append(r["score"])
            else:
                d = float(np.linalg.norm(p - head))
                values.append(0.5 * float(rewards.tolerance(d, bounds=(0.0, self.capture_radius), margin=0.1,
                                                            sigmoid="linear", value_at_margin=0.0)))
        return float(np.mean(values))


class ScriptedSurvey:
    """Drive forward to each point, hold the rotors for ``dwell`` s to sample, move on.
    ``dwell`` None: twice the slowest sensor's time constant (the lag then leaves 14 % of a
    step in the field; the points are centimetres apart, so that is within the accuracies)."""

    def __init__(self, dwell: float | None = None, rpm: float = 300.0, conveyor_rpm: float = 420.0) -> None:
        self.dwell = dwell
        self.rpm = rpm
        self.conveyor_rpm = conveyor_rpm
        self.hold_since: float | None = None
        self.done: set[int] = set()

    def __call__(self, physics: Physics, task: Survey) -> np.ndarray:
        head, f = physics.sensor_head(), physics.forward_axis()
        todo = [k for k in range(task.n_points) if k not in self.done]
        if not todo:
            return np.zeros(5)
        if self.dwell is None:
            self.dwell = 2.0 * float(physics.sim.effect("sensors").cfg.taus().max())
        k = todo[0]
        d = task.points[k] - head
        if np.linalg.norm(d) <= 0.7 * task.capture_radius or d @ f < 0.0:  # there (or past it): hold and sample
            if self.hold_since is None:
                self.hold_since = physics.time()
            if physics.time() - self.hold_since >= self.dwell or d @ f < -task.capture_radius:
                self.done.add(k)
                self.hold_since = None
            return np.zeros(5)
        return np.array([self.rpm] * 4 + [self.conveyor_rpm]) * common.RPM


def make(grain: str = "dem", grain_diameter: float = 0.03, time_limit: float = TIME_LIMIT, random: Any = None,
         scene_overrides: Mapping[str, Any] | None = None, environment_kwargs: Mapping[str, Any] | None = None,
         rrd: str | None = None, settle_time: float = 0.27, **task_kwargs: Any):
    """The survey environment (arguments as :func:`tasks.drill.make`; ``scene_overrides``
    may carry a ``sensors`` table, merged over the file's)."""
    scene = common.scene_for("survey", grain, grain_diameter, common.with_recording(scene_overrides, rrd))
    physics = Physics.from_scene(scene, settle_time)
    task = Survey(random=random, **task_kwargs)
    return common.make_environment(physics, task, time_limit, CONTROL_TIMESTEP, environment_kwargs)


dem, rft = common.add_grain_variants(SUITE, make, "Survey", TIME_LIMIT)

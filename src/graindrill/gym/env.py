"""``GrainDrillEnv``: a ``gymnasium.Env`` over a graindrill dm-control task.

The dm-control environment (:func:`graindrill.tasks.load`) does the work; this class maps
the spaces and the step's result:

- **action**: ``Box(-1, 1, (5,), float32)`` (screws 1-4, conveyor), mapped linearly onto
  the motors' speed-target range ``[-w, w]`` rad/s (``machine.motor_max_speed_rpm``, 1000 rpm:
  -1 is full reverse, 0 stop, 1 full forward); values outside [-1, 1] are clipped to the
  range, as dm_env clips out-of-range targets. ``normalize_actions=False``: the dm_env
  action in rad/s (``Box(-w, w, (5,), float64)``).
- **observation**: a ``Dict`` of float64 ``Box`` es, the task's dm_env observations (docs/tasks.md).
- **reward**: the task's per-step reward in [0, 1].
- **terminated**: the state became invalid (MuJoCo's bad-acceleration warning, a
  non-finite state, a run-time guard): ``info["physics_error"]`` says why, the observation
  is the last valid state. **truncated**: the task's time limit.
- ``render_mode="rgb_array"``: frames of :class:`graindrill.gym.render.FrameRenderer`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from graindrill import tasks


class GrainDrillEnv(gymnasium.Env):
    """The ``domain`` task (``drill``, ``steer``, ``survey``) with ``grain`` (``rft``, ``dem``).

    ``task_kwargs``: the task's keyword arguments (docs/tasks.md: ``grain_diameter``,
    ``time_limit``, ``scene_overrides``, ``rrd``, ...; ``random`` is set by ``reset(seed=)``);
    ``width``/``height``: frame size, pixels; ``camera``: the model camera to render from."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 100}

    def __init__(self, domain: str = "drill", grain: str = "rft", task_kwargs: Mapping[str, Any] | None = None,
                 normalize_actions: bool = True, render_mode: str | None = None, width: int = 640, height: int = 480,
                 camera: str = "track") -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or one of {self.metadata['render_modes']}, got {render_mode!r}")
        self.domain, self.grain = domain, grain
        self.dm_env = tasks.load(domain, grain, task_kwargs=dict(task_kwargs or {}))
        spec = self.dm_env.action_spec()
        self._low = np.asarray(spec.minimum, np.float64)
        self._high = np.asarray(spec.maximum, np.float64)
        self.normalize_actions = bool(normalize_actions)
        if self.normalize_actions:
            self.action_space = spaces.Box(-1.0, 1.0, shape=spec.shape, dtype=np.float32)
        else:
            self.action_space = spaces.Box(self._low, self._high, shape=spec.shape, dtype=np.float64)
        self.observation_space = spaces.Dict({k: spaces.Box(-np.inf, np.inf, shape=v.shape, dtype=np.float64)
                                              for k, v in self.dm_env.observation_spec().items()})
        self.metadata = {**self.metadata, "render_fps": int(round(1.0 / self.dm_env.control_timestep()))}
        self.render_mode = render_mode
        self._renderer: Any = None
        if render_mode == "rgb_array":
            from graindrill.gym.render import FrameRenderer

            self._renderer = FrameRenderer(width, height, camera)

    @property
    def physics(self) -> Any:
        """The task's :class:`graindrill.tasks.common.Physics`."""
        return self.dm_env.physics

    def to_physical(self, action: np.ndarray) -> np.ndarray:
        """Speed targets, rad/s (5,), of an action of :attr:`action_space`."""
        a = np.asarray(action, dtype=np.float64)
        if not self.normalize_actions:
            return a
        return self._low + 0.5 * (np.clip(a, -1.0, 1.0) + 1.0) * (self._high - self._low)

    def _obs(self, ts: Any) -> dict[str, np.ndarray]:
        return {k: np.array(v, dtype=np.float64).reshape(self.observation_space[k].shape) for k, v in ts.observation.items()}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:  # the task's goals and sensor noise
            self.dm_env.task._random = np.random.RandomState(seed)
        ts = self.dm_env.reset()
        return self._obs(ts), {}

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        ts = self.dm_env.step(self.to_physical(action))
        failure = self.physics.failure
        info: dict[str, Any] = {}
        if failure is not None:
            info["physics_error"] = failure
        terminated = failure is not None or (ts.last() and ts.discount == 0.0)
        truncated = bool(ts.last()) and not terminated
        reward = 0.0 if ts.reward is None else float(ts.reward)  # None: a step after the last one (dm-control then resets)
        return self._obs(ts), reward, bool(terminated), truncated, info

    def render(self) -> np.ndarray | None:
        if self._renderer is None:
            return None
        return self._renderer.render(self.physics)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self.physics.close()

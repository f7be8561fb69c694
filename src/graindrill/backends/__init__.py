"""MuJoCo C and MuJoCo-Warp behind one small interface (:class:`base.Backend`)."""

from __future__ import annotations

import mujoco

from graindrill.backends.base import Backend


def make_backend(kind: str, model: mujoco.MjModel, data: mujoco.MjData, device: str = "cpu") -> Backend:
    """The backend ``kind`` ("mujoco_c" or "mujoco_warp") for ``model`` starting from ``data``.

    Imports MuJoCo-Warp (and warp) only when asked for.
    """
    if kind == "mujoco_c":
        from graindrill.backends.mujoco_c import MujocoCBackend

        return MujocoCBackend(model, data)
    if kind == "mujoco_warp":
        from graindrill.backends.mujoco_warp import MujocoWarpBackend

        return MujocoWarpBackend(model, data, device)
    raise ValueError(f"unknown backend {kind!r}")

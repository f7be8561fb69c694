"""MuJoCo C and MuJoCo-Warp behind one small interface (:class:`base.Backend`)."""

from __future__ import annotations

import mujoco

from graindrill.backends.base import Backend

_SEEN: set[str] = set()


def _warning(msg: str | bytes) -> None:
    """MuJoCo's warnings on stderr (once each), instead of its default MUJOCO_LOG.TXT in the working directory."""
    import sys

    text = msg.decode(errors="replace") if isinstance(msg, bytes) else str(msg)
    if text not in _SEEN:
        _SEEN.add(text)
        print(f"graindrill: MuJoCo warning: {text.strip()}", file=sys.stderr)


def quiet_mujoco_log() -> None:
    """Route MuJoCo's warnings to stderr, so that no MUJOCO_LOG.TXT is written (process-wide, idempotent)."""
    mujoco.set_mju_user_warning(_warning)


def make_backend(kind: str, model: mujoco.MjModel, data: mujoco.MjData, device: str = "cpu") -> Backend:
    """The backend ``kind`` ("mujoco_c" or "mujoco_warp") for ``model`` starting from ``data``.

    Imports MuJoCo-Warp (and warp) only when asked for.
    """
    quiet_mujoco_log()
    if kind == "mujoco_c":
        from graindrill.backends.mujoco_c import MujocoCBackend

        return MujocoCBackend(model, data)
    if kind == "mujoco_warp":
        from graindrill.backends.mujoco_warp import MujocoWarpBackend

        return MujocoWarpBackend(model, data, device)
    raise ValueError(f"unknown backend {kind!r}")

"""graindrill: simulator of the drill-in granary grain condition detector.

A five-rotor burrowing machine in MuJoCo (C or MuJoCo-Warp) coupled to a Hertz-Mindlin
DEM grain bed computed by warp kernels on CPU or GPU. Units are SI; the world is z-up.
"""

import os as _os
import sys as _sys

__version__ = "0.1.0"


def _headless_gl() -> None:
    """Headless Linux (no X11 / Wayland display) with libEGL: offscreen rendering through EGL
    unless MUJOCO_GL says otherwise (mujoco and dm-control read it when first imported; GLFW
    would only warn, and dm-control fails to import with a MUJOCO_GL it cannot load)."""
    if "MUJOCO_GL" in _os.environ or not _sys.platform.startswith("linux"):
        return
    if _os.environ.get("DISPLAY") or _os.environ.get("WAYLAND_DISPLAY"):
        return
    import ctypes.util

    if ctypes.util.find_library("EGL"):
        _os.environ["MUJOCO_GL"] = "egl"


_headless_gl()

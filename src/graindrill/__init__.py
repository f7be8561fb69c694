"""graindrill: simulator of the drill-in granary grain condition detector.

A five-rotor burrowing machine in MuJoCo (C or MuJoCo-Warp) coupled to a Hertz-Mindlin
DEM grain bed computed by warp kernels on CPU or GPU. Units are SI; the world is z-up.
"""

import os as _os
import sys as _sys

__version__ = "0.1.0"

# Headless Linux (no X11 / Wayland display): offscreen rendering through EGL unless MUJOCO_GL
# says otherwise (mujoco and dm-control read it when first imported; GLFW would only warn).
if _sys.platform.startswith("linux") and not (_os.environ.get("DISPLAY") or _os.environ.get("WAYLAND_DISPLAY")):
    _os.environ.setdefault("MUJOCO_GL", "egl")

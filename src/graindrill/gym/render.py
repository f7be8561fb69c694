"""Offscreen frames of a task's physics: the machine from the model's ``track`` camera plus
the grain near it.

The camera (``<camera name="track" mode="trackcom">`` of :mod:`graindrill.machine.mjcf`)
looks at the machine from world -y, 1.1 m off, following its centre of mass. The grain is
not a MuJoCo body, so it is drawn as extra geoms in a cut-away: the half of the pile beyond
the machine (world y >= the shell's y) within :data:`GRAIN_RADIUS` of the shell, as spheres
(DEM particles, their own radii) or as a block up to the free surface (RFT), with the free
surface itself a translucent sheet. Headless: set ``MUJOCO_GL=egl`` (or ``osmesa``) before
importing mujoco.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

CAMERA = "track"
GRAIN_RADIUS = 0.45  # m: grain drawn within this distance of the shell origin
GRAIN_RGBA = np.array([0.80, 0.66, 0.38, 1.0], np.float32)  # soybean
SURFACE_RGBA = np.array([0.80, 0.66, 0.38, 0.25], np.float32)
MAX_GEOM = 20000


class FrameRenderer:
    """RGB frames (height, width, 3) uint8 of a :class:`graindrill.tasks.common.Physics`."""

    def __init__(self, width: int = 640, height: int = 480, camera: str = CAMERA) -> None:
        self.width, self.height, self.camera = int(width), int(height), camera
        self._renderer: mujoco.Renderer | None = None
        self._model: Any = None

    def _ready(self, model: mujoco.MjModel) -> mujoco.Renderer:
        if self._renderer is None or self._model is not model:  # each episode builds its model again
            self.close()
            model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
            model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
            model.vis.headlight.ambient[:] = 0.35  # buried in grain: light from the viewer, not only the sun above
            model.vis.headlight.diffuse[:] = 0.6
            self._renderer = mujoco.Renderer(model, self.height, self.width, max_geom=MAX_GEOM)
            self._model = model
        return self._renderer

    def render(self, physics: Any) -> np.ndarray:
        """The frame of ``physics``' current state."""
        m, d = physics.model.ptr, physics.data.ptr
        r = self._ready(m)
        cam: Any = self.camera
        if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, self.camera) < 0:  # a model file without it: a tracking view
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
            cam.trackbodyid = physics.sim.shell_id
            cam.distance, cam.azimuth, cam.elevation = 1.1, 90.0, -12.0
        r.update_scene(d, camera=cam)
        r.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False  # the pile would shadow itself black
        add_grain(r.scene, physics)
        return r.render().copy()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
        self._renderer, self._model = None, None


def _add(scn: mujoco.MjvScene, kind: int, size: np.ndarray, pos: np.ndarray, rgba: np.ndarray) -> bool:
    if scn.ngeom >= scn.maxgeom:
        return False
    mujoco.mjv_initGeom(scn.geoms[scn.ngeom], kind, np.asarray(size, float), np.asarray(pos, float), np.eye(3).ravel(),
                        np.asarray(rgba, np.float32))
    scn.ngeom += 1
    return True


def add_grain(scn: mujoco.MjvScene, physics: Any) -> int:
    """Append the cut-away grain near the machine to ``scn``; returns the geoms added."""
    c = physics.shell_position()
    n0 = scn.ngeom
    surface = physics.grain_surface()
    dem = physics.sim.effect("grain.dem")
    if dem is not None:
        x = dem.state.x.numpy()
        rad = dem.state.radius.numpy()
        near = (np.linalg.norm(x - c, axis=1) < GRAIN_RADIUS) & (x[:, 1] >= c[1])
        for p, r in zip(x[near].astype(float), rad[near].astype(float)):
            if not _add(scn, mujoco.mjtGeom.mjGEOM_SPHERE, np.array([r, r, r]), p, GRAIN_RGBA):
                break
    elif surface is not None:  # rft: the pile beyond the machine, a block up to the free surface
        h = GRAIN_RADIUS
        bottom = max(c[2] - h, surface - 2.0 * h)
        if surface > bottom:
            half = np.array([h, 0.5 * h, 0.5 * (surface - bottom)])
            _add(scn, mujoco.mjtGeom.mjGEOM_BOX, half, np.array([c[0], c[1] + 0.5 * h, bottom + half[2]]), GRAIN_RGBA)
    if surface is not None:
        _add(scn, mujoco.mjtGeom.mjGEOM_BOX, np.array([GRAIN_RADIUS, GRAIN_RADIUS, 1e-3]),
             np.array([c[0], c[1], surface]), SURFACE_RGBA)
    return scn.ngeom - n0

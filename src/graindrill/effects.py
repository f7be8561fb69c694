"""Effects: the optional pieces a scene calls for, behind one small interface.

An effect is imported, built, allocated and stepped only when the scene's ``[effects]``
table selects it: the registry below maps each effect to a ``module:Class`` string that
is imported on demand, so an effect a scene does not list costs nothing (no module, no
warp kernels, no arrays, no time).

Hooks, called by :class:`graindrill.simulation.Simulation`:

- ``before_step(sim)``: before each MuJoCo step (e.g. grain substeps -> body wrenches);
- ``after_step(sim)``: after each MuJoCo step (e.g. sensors read);
- ``add_columns(sim, row)``: add this effect's columns to a timeseries row;
- ``summary()``: entries for ``summary.json``; ``close()``: release, flush.
"""

from __future__ import annotations

import importlib
import importlib.util
from typing import TYPE_CHECKING, Any

from graindrill.errors import InputError

if TYPE_CHECKING:
    from graindrill.scene import Scene
    from graindrill.simulation import Simulation


class Effect:
    """Base class: every hook is a no-op; an effect overrides what it needs."""

    name = "effect"

    def __init__(self, scene: Scene, sim: Simulation) -> None:
        self.scene = scene

    def before_step(self, sim: Simulation) -> None:
        """Called before each MuJoCo step."""

    def after_step(self, sim: Simulation) -> None:
        """Called after each MuJoCo step."""

    def add_columns(self, sim: Simulation, row: dict[str, float]) -> None:
        """Add this effect's values to a timeseries row (called at output times)."""

    def summary(self) -> dict[str, Any]:
        """Entries merged into summary.json."""
        return {}

    def close(self) -> None:
        """Flush and release resources."""


# effect name -> (module, class). Only names whose module exists are available.
REGISTRY: dict[str, tuple[str, str]] = {
    "grain.dem": ("graindrill.coupling.effect", "DemGrainEffect"),
    "grain.rft": ("graindrill.rft", "RftGrainEffect"),
    "conveyor": ("graindrill.coupling.conveyor", "ConveyorEffect"),
    "sensors": ("graindrill.sensors", "SensorsEffect"),
    "far_field": ("graindrill.coupling.far_field", "FarFieldEffect"),
    "recording": ("graindrill.recording", "RecordingEffect"),
}

# which scene field selects each effect (for error messages)
_FIELD = {
    "grain.dem": ("effects.grain", "dem"),
    "grain.rft": ("effects.grain", "rft"),
    "conveyor": ("effects.conveyor", True),
    "sensors": ("effects.sensors", True),
    "far_field": ("effects.far_field", True),
    "recording": ("effects.recording", True),
}


def is_available(name: str) -> bool:
    """Whether this build of graindrill implements effect ``name`` (without importing it)."""
    module, _ = REGISTRY[name]
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:
        return False


def selected(scene: Scene) -> list[str]:
    """Names of the effects the scene calls for, in stepping order."""
    fx = scene.effects
    names: list[str] = []
    if fx.grain != "none":
        names.append("grain." + fx.grain)
    if fx.far_field:
        names.append("far_field")
    if fx.conveyor:
        names.append("conveyor")
    if fx.sensors:
        names.append("sensors")
    if fx.recording:
        names.append("recording")
    return names


def check_available(scene: Scene, source: str | None = None) -> None:
    """Refuse, with one clear error, a scene that calls for an effect not built yet."""
    for name in selected(scene):
        if not is_available(name):
            field, value = _FIELD[name]
            have = [n for n in REGISTRY if is_available(n)]
            allowed = "an effect this version implements: " + (", ".join(have) or "none yet (rigid-only scenes)")
            raise InputError(field, value, allowed, source)


def load(name: str) -> type[Effect]:
    """Import and return the class of effect ``name`` (imports its module now)."""
    module, cls = REGISTRY[name]
    return getattr(importlib.import_module(module), cls)


def build_effects(scene: Scene, sim: Simulation) -> list[Effect]:
    """Instantiate the scene's effects, and only those."""
    check_available(scene)
    return [load(name)(scene, sim) for name in selected(scene)]

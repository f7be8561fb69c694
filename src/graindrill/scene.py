"""Scene files: what to simulate, validated into frozen dataclasses.

A scene is a TOML file (read with ``tomllib``) with the tables below; every key has a
default, a unit and an allowed range (``graindrill scene-reference`` prints them). Unknown
keys, wrong types and out-of-range values raise one :class:`InputError` naming the field.

``[effects]`` lists what the scene calls for; an effect it does not list is never
imported, built, allocated or stepped (see :mod:`graindrill.effects`).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from graindrill.errors import InputError
from graindrill.fields import build, param
from graindrill.machine.params import ROTOR_NAMES, MachineParams
from graindrill.schedule import Schedule

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


@dataclasses.dataclass(frozen=True)
class Pose:
    """Initial pose of the shell frame in the world (z up, gravity -z)."""

    position: tuple[float, float, float] = param((0.0, 0.0, 0.0), unit="m", lo=-100.0, hi=100.0,
                                                 doc="shell frame origin (mid-length on the axis), world frame")
    heading_deg: float = param(0.0, unit="deg", lo=-360.0, hi=360.0, doc="azimuth of the forward axis about z, from +x")
    pitch_deg: float = param(0.0, unit="deg", lo=-90.0, hi=90.0, doc="elevation of the forward axis; -90 = nose straight down")
    roll_deg: float = param(0.0, unit="deg", lo=-360.0, hi=360.0, doc="roll about the forward axis")
    depth: float | None = param(None, unit="m", lo=0.0, hi=50.0,
                                doc="with grain: depth of the machine's highest point below the free surface; replaces position z")
    release_time: float = param(0.0, unit="s", lo=0.0, hi=1e4,
                                doc="the shell is held still at its initial pose until this time (grain settles around it), "
                                    "then released; 0: free from the start")


@dataclasses.dataclass(frozen=True)
class Rotors:
    """Speed schedules (drive rpm, positive = forward) of the five rotors.

    ``screws`` applies to screws 1-4 unless ``screw1`` .. ``screw4`` override it.
    """

    screws: Schedule = dataclasses.field(default_factory=Schedule)
    screw1: Schedule | None = None
    screw2: Schedule | None = None
    screw3: Schedule | None = None
    screw4: Schedule | None = None
    conveyor: Schedule = dataclasses.field(default_factory=Schedule)

    def schedule(self, rotor: str) -> Schedule:
        """The schedule in force for ``rotor`` (one of ROTOR_NAMES)."""
        own = getattr(self, rotor)
        if own is not None:
            return own
        return self.screws


@dataclasses.dataclass(frozen=True)
class Physics:
    """Rigid-body engine settings."""

    backend: str = param("mujoco_c", choices=("mujoco_c", "mujoco_warp"), doc="MuJoCo C engine or MuJoCo-Warp")
    device: str = param("cpu", choices=("cpu", "cuda"), doc="where warp kernels run (MuJoCo-Warp and grain)")
    timestep: float = param(5e-4, unit="s", lo=1e-6, hi=1e-2, doc="MuJoCo step")
    floor: bool = param(False, doc="add a rigid floor plane at z = 0 (rigid-only scenes)")
    model: str = param("", doc="MJCF file used instead of building the machine from [machine] (must keep the detector's names)")
    gravity: tuple[float, float, float] = param((0.0, 0.0, -9.8), unit="m/s2", lo=-100.0, hi=100.0, doc="gravity, world frame")
    threads: int | None = param(None, lo=1, hi=256, doc="CPU threads the grain kernels (DEM and RFT) are split over (unset: all cores this "
                                                        "process may use, os.sched_getaffinity); ignored on CUDA")


@dataclasses.dataclass(frozen=True)
class Output:
    """What the runner writes and how often."""

    dir: str = param("", doc="output directory; empty = out/<scene name>; `--out` overrides")
    interval: float = param(0.01, unit="s", lo=1e-5, hi=10.0, doc="simulated time between timeseries rows")


@dataclasses.dataclass(frozen=True)
class Effects:
    """The effects a scene calls for; nothing else is built."""

    grain: str = param("none", choices=("none", "dem", "rft"), doc="grain model")
    conveyor: bool = param(False, doc="conveyor transport report (needs grain)")
    sensors: bool = param(False, doc="grain-condition field and the machine's sensors")
    far_field: bool = param(False, doc="far-field overburden pressure on the bed's top")
    recording: bool = param(False, doc="write a Rerun .rrd recording")


@dataclasses.dataclass(frozen=True)
class Recording:
    """What the ``recording`` effect writes (used only when ``effects.recording`` is on)."""

    file: str = param("", doc="the .rrd file; empty = <output dir>/run.rrd; `graindrill run --rrd FILE` sets it")
    color: str = param("speed", choices=("speed", "depth", "contact_force"),
                       doc="grain colour: speed (m/s), depth below the free surface (m), grain-machine contact force (N)")
    color_max: float | None = param(None, lo=0.0, lo_open=True,
                                    doc="value at the top of the colour scale (None: 0.5 m/s, the bed depth, 99th percentile)")
    max_points: int = param(20000, lo=0, hi=100_000_000, doc="grain points per frame (a fixed random subset of a bigger bed)")
    slab: float | None = param(None, unit="m", lo=0.0, lo_open=True,
                               doc="only grain within slab/2 of the vertical x-z plane through the machine's start")
    arrow_scale: float = param(0.0005, unit="m/N", lo=0.0, lo_open=True, hi=10.0, doc="length of the grain-force arrows per newton")


@dataclasses.dataclass(frozen=True)
class Guards:
    """Run-time guards (see :mod:`graindrill.guards`): what is checked, how often, and what a trip does.

    Grain guards (particles, contacts, energy) run only with ``effects.grain = "dem"``; a rigid
    scene checks only that the machine state is finite.
    """

    action: str = param("stop", choices=("stop", "warn"),
                        doc="on a trip: stop the run (exit 3, outputs so far valid) or warn on stderr and go on "
                            "(a non-finite state always stops)")
    every: int = param(10, lo=1, hi=1_000_000, doc="MuJoCo steps between guard checks (also checked at every output row)")
    max_overlap: float = param(1.0, lo=0.0, hi=2.0, lo_open=True,
                               doc="largest grain overlap allowed, as a fraction of the smaller radius (grain, walls, machine; "
                                   "at 1 a centre reaches the other surface)")
    domain_margin: float = param(1.0, unit="m", lo=0.0, hi=1e3,
                                 doc="particles must stay inside the bin walls and within this of the neighbour grid's box")
    energy_tolerance: float = param(0.25, lo=0.0, lo_open=True,
                                    doc="energy from nowhere: mechanical energy gained beyond the drivers' work, as a "
                                        "fraction of the energy scale (initial energy + |work| + |potential change|)")
    energy_floor: float = param(1e-4, unit="J", lo=0.0, lo_open=True, doc="absolute slack of the energy guard")


@dataclasses.dataclass(frozen=True)
class FarField:
    """The ``far_field`` effect: overburden pressure on the bed's top layer, standing in for grain above it."""

    depth: float = param(0.0, unit="m", lo=0.0, hi=100.0, doc="depth of grain the pressure stands for: p = bulk density x g x depth")
    pressure: float | None = param(None, unit="Pa", lo=0.0, hi=1e8, doc="overburden pressure; overrides `depth` when set")
    bulk_density: float | None = param(None, unit="kg/m3", lo=1.0, hi=1e5,
                                       doc="bulk density of the grain above (None: the bed's packing fraction x grain density)")
    layer: float = param(1.0, lo=0.25, hi=10.0, doc="thickness of the loaded top layer, in mean grain diameters")
    ramp: float = param(0.05, unit="s", lo=0.0, hi=100.0, doc="time over which the pressure rises linearly from zero")


@dataclasses.dataclass(frozen=True)
class Rig:
    """The traction rig (``graindrill traction``): the shell carried at an imposed axial speed.

    With ``axial_speed`` set, from ``pose.release_time`` on the shell moves along its initial
    forward axis at exactly this speed, its orientation held, while the rotors follow their
    schedules; the grain's axial force on the machine is then a measured output, not a cause
    of motion. Unset: the machine moves freely under the grain's forces."""

    axial_speed: float | None = param(None, unit="m/s", lo=-10.0, hi=10.0,
                                      doc="imposed speed of the shell along its initial forward axis after the release "
                                          "(None: free)")


@dataclasses.dataclass(frozen=True)
class Scene:
    """A validated scene."""

    name: str = param("scene", doc="scene name (output folder name)")
    description: str = param("", doc="free text")
    duration: float = param(1.0, unit="s", lo=0.0, hi=1e4, lo_open=True, doc="simulated time")
    seed: int = param(0, lo=0, hi=2**31 - 1, doc="random seed (beds, sensor noise)")
    preset: str = param("", choices=("", "fast", "balanced", "accurate"),
                        doc="resolution preset from docs/tradeoff.md (scenes/presets/<name>.toml); its keys win over the scene's")
    machine: MachineParams = dataclasses.field(default_factory=MachineParams)
    pose: Pose = dataclasses.field(default_factory=Pose)
    rotors: Rotors = dataclasses.field(default_factory=Rotors)
    physics: Physics = dataclasses.field(default_factory=Physics)
    output: Output = dataclasses.field(default_factory=Output)
    effects: Effects = dataclasses.field(default_factory=Effects)
    recording: Recording = dataclasses.field(default_factory=Recording)
    guards: Guards = dataclasses.field(default_factory=Guards)
    far_field: FarField = dataclasses.field(default_factory=FarField)
    rig: Rig = dataclasses.field(default_factory=Rig)
    grain: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """Raw ``[grain]`` table, validated by the grain effect that the scene selects."""
    sensors: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    """Raw ``[sensors]`` table, validated by the ``sensors`` effect (used only when ``effects.sensors`` is on)."""

    def check(self, prefix: str = "", source: str | None = None) -> None:
        limit = self.machine.motor_max_speed_rpm
        for rotor in ROTOR_NAMES:
            sched = self.rotors.schedule(rotor)
            field = f"rotors.{rotor}" if getattr(self.rotors, rotor) is not None else "rotors.screws"
            if rotor == "conveyor":
                field = "rotors.conveyor"
            if sched.peak_rpm() > limit:
                key = "rpm" if sched.kind == "constant" else "values"
                raise InputError(f"{field}.{key}", sched.peak_rpm(),
                                 f"|speed| <= machine.motor_max_speed_rpm = {limit:g} rpm", source)
        if self.effects.grain == "none":
            if self.grain:
                raise InputError("grain", dict(self.grain), "no [grain] table unless effects.grain is 'dem' or 'rft'", source)
            if self.effects.conveyor:
                raise InputError("effects.conveyor", True, "false unless effects.grain is 'dem' (conveyor transport needs grain)", source)
            if self.pose.depth is not None:
                raise InputError("pose.depth", self.pose.depth, "unset without grain (use pose.position)", source)
        if self.effects.far_field and self.effects.grain != "dem":
            raise InputError("effects.far_field", True, "false unless effects.grain is 'dem' (the pressure acts on the particles)", source)
        ff = self.far_field
        if self.effects.far_field and ff.pressure is None and ff.depth <= 0.0:
            raise InputError("far_field.depth", ff.depth, "> 0 m, or far_field.pressure set, when effects.far_field is on", source)
        if self.sensors and not self.effects.sensors:
            raise InputError("sensors", dict(self.sensors), "no [sensors] table unless effects.sensors is true", source)
        from graindrill.scene_checks import check_scene

        check_scene(self, source)
        if self.output.interval < self.physics.timestep:
            raise InputError("output.interval", self.output.interval, f">= physics.timestep = {self.physics.timestep:g} s", source)

    @property
    def n_steps(self) -> int:
        """MuJoCo steps in the run."""
        return int(math.ceil(self.duration / self.physics.timestep - 1e-9))


_TABLE_FIELDS = {"machine", "pose", "rotors", "physics", "output", "effects", "recording", "guards", "far_field", "rig"}


def _build_rotors(table: Mapping[str, Any], source: str | None) -> Rotors:
    allowed = ("screws", *ROTOR_NAMES)
    kwargs: dict[str, Any] = {}
    for key, value in table.items():
        if key not in allowed:
            raise InputError("rotors." + key, value, "one of the keys " + ", ".join(allowed), source)
        if not isinstance(value, Mapping):
            raise InputError("rotors." + key, value, "a table (kind, rpm, start, times, values)", source)
        kwargs[key] = build(Schedule, value, f"rotors.{key}.", source)
    return Rotors(**kwargs)


PRESETS = ("fast", "balanced", "accurate")


def apply_preset(data: dict[str, Any], name: Any, source: str | None = None) -> None:
    """Overlay ``scenes/presets/<name>.toml`` on a parsed scene (in place): the preset's keys
    win; if the preset picks another grain model than the scene, the scene's ``[grain]``
    table is dropped for the preset's (the two models take different keys)."""
    from graindrill.paths import scenes_dir

    if name == "":
        return
    if name not in PRESETS:
        raise InputError("preset", name, "one of " + ", ".join(repr(p) for p in PRESETS) + " (or empty)", source)
    preset = tomllib.loads((scenes_dir() / "presets" / f"{name}.toml").read_text())
    model = preset.get("effects", {}).get("grain")
    if model is not None and model != data.get("effects", {}).get("grain", "none"):
        old = data.pop("grain", {})
        if model == "rft" and isinstance(old, Mapping):  # the DEM bed's fill height and width locate the pile
            data["grain"] = {k: v for k, v in (("surface", old.get("height")), ("bin_width", (old.get("size") or [None])[0]))
                             if v is not None}

    def merge(dst: dict[str, Any], src: Mapping[str, Any]) -> None:
        for k, v in src.items():
            if isinstance(v, Mapping) and isinstance(dst.get(k), dict):
                merge(dst[k], v)
            else:
                dst[k] = dict(v) if isinstance(v, Mapping) else v

    merge(data, preset)
    data["preset"] = name


def scene_from_dict(data: Mapping[str, Any], source: str | None = None) -> Scene:
    """Validate a parsed scene mapping into a :class:`Scene` (a ``preset`` key is applied first)."""
    data = copy.deepcopy(dict(data))
    apply_preset(data, data.get("preset", ""), source)
    return _validate(data, source)


def _validate(data: dict[str, Any], source: str | None) -> Scene:
    """Build and check a :class:`Scene` from a parsed mapping whose preset is already applied."""
    data = dict(data)
    rotors = data.pop("rotors", {})
    grain = data.pop("grain", {})
    sensors = data.pop("sensors", {})
    if not isinstance(sensors, Mapping):
        raise InputError("sensors", sensors, "a table", source)
    if not isinstance(rotors, Mapping):
        raise InputError("rotors", rotors, "a table", source)
    if not isinstance(grain, Mapping):
        raise InputError("grain", grain, "a table", source)
    base = build(Scene, data, "", source)
    scene = dataclasses.replace(base, rotors=_build_rotors(rotors, source), grain=dict(grain), sensors=dict(sensors))
    scene.check("", source)
    return scene


def _set_dotted(data: dict[str, Any], key: str, value: Any) -> None:
    parts = key.split(".")
    node = data
    for p in parts[:-1]:
        nxt = node.setdefault(p, {})
        if not isinstance(nxt, dict):
            raise InputError(key, value, f"{p} is not a table", "--set")
        node = nxt
    node[parts[-1]] = value


def parse_override(text: str) -> tuple[str, Any]:
    """Parse one ``--set key=value``; the value is read as TOML (``1.5``, ``true``, ``"x"``, ``[1,2]``)."""
    if "=" not in text:
        raise InputError("--set", text, "key=value, e.g. rotors.screws.rpm=240", None)
    key, raw = text.split("=", 1)
    key = key.strip()
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()  # bare word: a string
    return key, value


def load_scene(path: str | Path | None, overrides: list[str] | tuple[str, ...] = ()) -> Scene:
    """Read, override (``--set``) and validate a scene file. ``None`` loads the default scene."""
    from graindrill.paths import scenes_dir

    if path is None:
        path = scenes_dir() / "default.toml"
    path = Path(path)
    source = str(path)
    if not path.is_file():
        candidate = scenes_dir() / path.name
        if path.parent == Path(".") and candidate.is_file():
            path = candidate
        elif not path.suffix and (scenes_dir() / (path.name + ".toml")).is_file():
            path = scenes_dir() / (path.name + ".toml")
        else:
            raise InputError("scene", str(path), "an existing .toml file, or a scene name in " + str(scenes_dir()), None)
        source = str(path)
    from graindrill.preflight import read_text

    try:
        data = tomllib.loads(read_text(path, "scene"))
    except tomllib.TOMLDecodeError as exc:
        raise InputError("scene", str(path), f"valid TOML ({exc})", None) from None
    parsed = [parse_override(item) for item in overrides]
    preset = next((v for k, v in reversed(parsed) if k == "preset"), data.get("preset", ""))
    apply_preset(data, preset, source)  # scene file, then the preset, then --set
    for key, value in parsed:
        if key != "preset":
            _set_dotted(data, key, value)
    data["preset"] = preset
    from graindrill.scene_checks import blame_overrides

    with blame_overrides([k for k, _ in parsed]):  # an error in a --set key says --set, not the file
        return _validate(data, source)

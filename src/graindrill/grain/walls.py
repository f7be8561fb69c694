"""Static bins: a floor and side walls (box or vertical cylinder), free top.

Walls are infinite surfaces (the side walls have no top edge; there is no lid). Each
particle keeps one tangential spring per wall (``(n_walls, N)`` array) and a bit mask of the
walls it touched last step, so the history of a resting particle survives across steps.
The wall material is a :class:`~graindrill.grain.materials.Material` name in the solver's
:class:`~graindrill.grain.materials.MaterialTable` (steel by default: grain-steel pairs).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import warp as wp

from graindrill.errors import InputError
from graindrill.fields import param, validate

KIND_NONE, KIND_BOX, KIND_CYLINDER = 0, 1, 2
WALL_PARAMS = 8


@dataclasses.dataclass(frozen=True)
class BoxBin:
    """Rectangular bin: floor at ``floor_z``, walls at x = lo[0], hi[0] and y = lo[1], hi[1]."""

    lo: tuple[float, float] = param((-0.05, -0.05), unit="m", doc="lower x, y corner of the floor")
    hi: tuple[float, float] = param((0.05, 0.05), unit="m", doc="upper x, y corner of the floor")
    floor_z: float = param(0.0, unit="m", doc="height of the floor")
    height: float = param(0.1, unit="m", lo=0.0, lo_open=True, doc="height of the bin (grid extent only: the top is free)")
    material: str = param("steel", doc="wall material name")

    kind = KIND_BOX
    n_walls = 5

    def check(self, prefix: str = "", source: str | None = None) -> None:
        for k in range(2):
            if not self.hi[k] > self.lo[k]:
                raise InputError(prefix + "hi", self.hi, "hi > lo on both axes", source)

    def pack(self) -> np.ndarray:
        return np.array([self.lo[0], self.lo[1], self.hi[0], self.hi[1], self.floor_z, 0.0, 0.0, 0.0])

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned box (lower, upper) of the bin volume, m."""
        return np.array([self.lo[0], self.lo[1], self.floor_z]), np.array([self.hi[0], self.hi[1], self.floor_z + self.height])

    def floor_area(self) -> float:
        return (self.hi[0] - self.lo[0]) * (self.hi[1] - self.lo[1])

    def inside(self, xy: np.ndarray, margin: float) -> np.ndarray:
        """Mask of points (..., 2) at least ``margin`` inside the side walls."""
        return np.all((xy >= np.asarray(self.lo) + margin) & (xy <= np.asarray(self.hi) - margin), axis=-1)


@dataclasses.dataclass(frozen=True)
class CylinderBin:
    """Vertical cylinder of ``radius`` about (center[0], center[1]) with a floor at ``floor_z``."""

    center: tuple[float, float] = param((0.0, 0.0), unit="m", doc="x, y of the cylinder axis")
    radius: float = param(0.05, unit="m", lo=0.0, lo_open=True, doc="inner radius")
    floor_z: float = param(0.0, unit="m", doc="height of the floor")
    height: float = param(0.1, unit="m", lo=0.0, lo_open=True, doc="height (grid extent only: the top is free)")
    material: str = param("steel", doc="wall material name")

    kind = KIND_CYLINDER
    n_walls = 2

    def pack(self) -> np.ndarray:
        return np.array([self.center[0], self.center[1], self.radius, self.floor_z, 0.0, 0.0, 0.0, 0.0])

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        c, r = np.asarray(self.center), self.radius
        return np.array([c[0] - r, c[1] - r, self.floor_z]), np.array([c[0] + r, c[1] + r, self.floor_z + self.height])

    def floor_area(self) -> float:
        return float(np.pi * self.radius**2)

    def inside(self, xy: np.ndarray, margin: float) -> np.ndarray:
        return np.linalg.norm(xy - np.asarray(self.center), axis=-1) <= self.radius - margin


Bin = BoxBin | CylinderBin


def check_bin(b: Bin, prefix: str = "grain.bin.") -> None:
    validate(b, prefix)


@wp.func
def wall_geometry(kind: int, p: Any, k: int, x: Any):
    """Wall ``k`` of a bin: (unit normal from the particle towards the wall, centre-to-wall distance).

    Box walls: 0 floor, 1 x-lo, 2 x-hi, 3 y-lo, 4 y-hi. Cylinder: 0 floor, 1 side.
    The distance is positive inside the bin.
    """
    zero = type(x[0])(0.0)
    one = type(x[0])(1.0)
    n = type(x)(zero, zero, -one)
    dist = x[2] - p[4]
    if kind == 2:
        dist = x[2] - p[3]
        if k == 1:
            rho = type(x)(x[0] - p[0], x[1] - p[1], zero)
            rl = wp.length(rho)
            dist = p[2] - rl
            n = type(x)(one, zero, zero)
            if rl > zero:
                n = rho / rl
    elif k == 1:
        n = type(x)(-one, zero, zero)
        dist = x[0] - p[0]
    elif k == 2:
        n = type(x)(one, zero, zero)
        dist = p[2] - x[0]
    elif k == 3:
        n = type(x)(zero, -one, zero)
        dist = x[1] - p[1]
    elif k == 4:
        n = type(x)(zero, one, zero)
        dist = p[3] - x[1]
    return n, dist

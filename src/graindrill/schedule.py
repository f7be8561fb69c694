"""Rotor speed schedules: constant, steps or ramps, per rotor.

A schedule gives a rotor's *drive* speed target in rpm as a function of simulated time
(s). Positive drive speed turns each rotor in the sense of its own helix, which pushes
the machine forward (+x of the shell) whatever the hand; the backend maps it to the
hinge's signed speed.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from graindrill.errors import InputError
from graindrill.fields import param

KINDS = ("constant", "steps", "ramp")


@dataclasses.dataclass(frozen=True)
class Schedule:
    """Speed target of one rotor over time.

    - ``constant``: ``rpm`` from ``start`` on, 0 before.
    - ``steps``: ``rpm[k]`` held from ``times[k]`` until ``times[k+1]``; 0 before ``times[0]``.
    - ``ramp``: piecewise linear through ``(times[k], rpm[k])``, held at the ends; 0 before
      ``times[0]``.
    """

    kind: str = param("constant", choices=KINDS, doc="constant, steps or ramp")
    rpm: float = param(0.0, unit="rpm", lo=-1e5, hi=1e5, doc="speed of a constant schedule")
    start: float = param(0.0, unit="s", lo=0.0, doc="time a constant schedule starts")
    times: tuple[float, ...] = param((), unit="s", lo=0.0, doc="knot times of steps/ramp, increasing")
    values: tuple[float, ...] = param((), unit="rpm", lo=-1e5, hi=1e5, doc="speeds at the knots of steps/ramp")

    def check(self, prefix: str = "", source: str | None = None) -> None:
        if self.kind == "constant":
            if self.times or self.values:
                raise InputError(prefix + "times", self.times, "empty for kind = 'constant' (use rpm and start)", source)
            return
        if len(self.times) == 0:
            raise InputError(prefix + "times", self.times, f"at least one knot time for kind = {self.kind!r}", source)
        if len(self.values) != len(self.times):
            raise InputError(prefix + "values", self.values, f"exactly {len(self.times)} speeds, one per knot time", source)
        if any(b <= a for a, b in zip(self.times, self.times[1:])):
            raise InputError(prefix + "times", self.times, "strictly increasing times", source)

    def peak_rpm(self) -> float:
        """Largest |speed| the schedule asks for, rpm."""
        if self.kind == "constant":
            return abs(self.rpm)
        return max(abs(v) for v in self.values)

    def rpm_at(self, t: float) -> float:
        """Speed target at time ``t`` (s), rpm."""
        if self.kind == "constant":
            return self.rpm if t >= self.start else 0.0
        times = self.times
        if t < times[0]:
            return 0.0
        if self.kind == "steps":
            k = int(np.searchsorted(np.asarray(times), t, side="right")) - 1
            return self.values[k]
        return float(np.interp(t, times, self.values))

    def first_drive_time(self) -> float:
        """First time the speed target is non-zero (s); ``inf`` if never."""
        if self.kind == "constant":
            return self.start if self.rpm != 0.0 else float("inf")
        for k, v in enumerate(self.values):
            if v != 0.0:
                # a ramp starts rising at the knot before its first non-zero value
                return self.times[k - 1] if (self.kind == "ramp" and k > 0) else self.times[k]
        return float("inf")

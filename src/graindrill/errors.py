"""The one error type users see for bad input.

Every validation failure (scene file, parameter, MJCF, CLI flag) raises ``InputError``
naming the field, the offending value and what is allowed. The CLI prints its message
and exits with status 2, without a traceback.
"""

from __future__ import annotations

from typing import Any


class InputError(ValueError):
    """Bad user input: one field, its value, and the allowed range or form."""

    def __init__(self, field: str, value: Any, allowed: str, source: str | None = None):
        self.field = field
        self.value = value
        self.allowed = allowed
        self.source = source
        where = f"{source}: " if source else ""
        super().__init__(f"{where}{field} = {value!r} is invalid; allowed: {allowed}")


class SimulationError(RuntimeError):
    """A run stopped by a run-time guard (NaN, blow-up, overflow); says what to change."""

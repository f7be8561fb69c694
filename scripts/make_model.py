"""Regenerate ``models/detector.xml`` from the spec defaults (``MachineParams()``).

Usage: ``python scripts/make_model.py [PATH]``. The test suite checks that the shipped file
matches the builder, so run this after changing the machine's defaults or geometry code.
"""

from __future__ import annotations

import sys

from graindrill.machine.mjcf import write_default_model


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    path = write_default_model(argv[0] if argv else None)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Where the shipped data lives: ``models/``, ``scenes/``, ``tasks/`` and ``scripts/``.

In a wheel they are under ``graindrill/_data``; in a source checkout (editable install or
``PYTHONPATH=src``) they are at the repository root. Both are found without configuration.
"""

from __future__ import annotations

from pathlib import Path

_PKG = Path(__file__).resolve().parent


def data_dir(name: str) -> Path:
    """Directory ``name`` (``models``, ``scenes`` or ``tasks``) of the installed package."""
    for candidate in (_PKG / "_data" / name, _PKG.parent.parent / name):
        if candidate.is_dir():
            return candidate
    raise FileNotFoundError(f"graindrill data directory {name!r} not found next to {_PKG}")


def models_dir() -> Path:
    return data_dir("models")


def scenes_dir() -> Path:
    return data_dir("scenes")


def tasks_dir() -> Path:
    return data_dir("tasks")


def scripts_dir() -> Path:
    """The benchmark, report and example scripts (find them with
    ``python -c "import graindrill.paths as p; print(p.scripts_dir())"``)."""
    return data_dir("scripts")


def cache_dir() -> Path:
    """Cache for settled beds and calibrations: ``$GRAINDRILL_CACHE`` or ``~/.cache/graindrill``."""
    import os

    root = os.environ.get("GRAINDRILL_CACHE")
    path = Path(root) if root else Path.home() / ".cache" / "graindrill"
    path.mkdir(parents=True, exist_ok=True)
    return path

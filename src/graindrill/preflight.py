"""Checks of the paths a command will write or read, made before any work starts, so that a
bad path is one :class:`~graindrill.errors.InputError` naming the flag or key, not a traceback
after minutes of simulation."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from graindrill.errors import InputError


def _first_existing(path: Path) -> Path:
    for p in (path, *path.parents):
        if p.exists():
            return p
    return Path(".")  # pragma: no cover


def check_writable_file(path: Path, field: str) -> Path:
    """``path`` can be written as a file: not a directory, and its folder exists (writable) or can be made."""
    path = Path(path)
    if path.is_dir():
        raise InputError(field, str(path), "a file path, not a directory")
    if path.exists() and not os.access(path, os.W_OK):
        raise InputError(field, str(path), "a file this user can write (it is read-only)")
    top = _first_existing(path.parent)
    if not top.is_dir():
        raise InputError(field, str(path), f"a path whose folder can be made ({top} is a file)")
    if not os.access(top, os.W_OK | os.X_OK):
        raise InputError(field, str(path), f"a path in a writable folder ({top} is not writable)")
    return path


def check_writable_dir(path: Path, field: str) -> Path:
    """``path`` is a writable directory or can be made as one."""
    path = Path(path)
    top = _first_existing(path)
    if not top.is_dir():
        raise InputError(field, str(path), f"a directory ({top} is a file)")
    if not os.access(top, os.W_OK | os.X_OK):
        raise InputError(field, str(path), f"a writable directory ({top} is not writable)")
    return path


def read_text(path: Path, field: str) -> str:
    """The UTF-8 text of ``path``; an unreadable or non-UTF-8 file is an InputError naming ``field``."""
    try:
        return Path(path).read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(field, str(path), f"a UTF-8 text file (byte {exc.start} is not UTF-8)") from None
    except OSError as exc:
        raise InputError(field, str(path), f"a readable file ({exc.strerror or exc})") from None


def check_run_paths(scene: Any, out: Path, args: Any) -> None:
    """``graindrill run``'s output folder and recording file, before the scene is built."""
    check_writable_dir(out, "--out" if getattr(args, "out", None) else ("output.dir" if scene.output.dir else "name"))
    if out.exists() and not out.is_dir():  # pragma: no cover (check_writable_dir says so first)
        raise InputError("--out", str(out), "a directory")
    if scene.effects.recording and scene.recording.file:
        check_writable_file(Path(scene.recording.file), "--rrd" if getattr(args, "rrd", None) else "recording.file")


RRD_MAGIC = (b"RRF2", b"RRF0", b"RRIO")


def check_rrd(path: Path) -> Path:
    """An existing Rerun recording (its first bytes are Rerun's file magic)."""
    if not path.is_file():
        raise InputError("file", str(path), "an existing .rrd file (graindrill run --rrd FILE writes one)")
    try:
        with open(path, "rb") as fh:
            head = fh.read(4)
    except OSError as exc:
        raise InputError("file", str(path), f"a readable .rrd file ({exc.strerror or exc})") from None
    if head not in RRD_MAGIC:
        raise InputError("file", str(path), "a Rerun recording (.rrd, starting with the bytes RRF2); this file is not one")
    return path

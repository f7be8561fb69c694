"""The README's scene reference covers every scene key, and its commands match CI."""

from __future__ import annotations

import io
from contextlib import redirect_stdout
from pathlib import Path

from graindrill.cli import main

ROOT = Path(__file__).resolve().parents[1]


def test_scene_reference_is_current():
    buf = io.StringIO()
    with redirect_stdout(buf):
        assert main(["scene-reference"]) == 0
    readme = (ROOT / "README.md").read_text()
    missing = [line for line in buf.getvalue().splitlines() if line not in readme]
    assert not missing, "README scene reference is stale; paste `graindrill scene-reference`:\n" + "\n".join(missing[:5])


def test_ci_runs_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    command = next(line.strip() for line in ci.splitlines() if "pytest" in line)
    assert command in readme

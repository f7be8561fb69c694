"""A plain (non-editable) wheel ships models/, scenes/ and tasks/ and finds them."""

from __future__ import annotations

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("wheel")
    r = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(out), str(ROOT)],
                       capture_output=True, text=True, timeout=600)
    if r.returncode != 0:
        pytest.fail("pip wheel failed:\n" + r.stdout + r.stderr)
    (whl,) = out.glob("graindrill-*.whl")
    return whl


def test_wheel_contains_data(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    assert "graindrill/_data/models/detector.xml" in names
    assert "graindrill/_data/scenes/default.toml" in names
    assert "graindrill/_data/scenes/reference.toml" in names
    assert any(n.startswith("graindrill/_data/tasks/") for n in names)
    assert "graindrill/cli.py" in names


def test_installed_wheel_finds_its_data(wheel, tmp_path):
    target = tmp_path / "site"
    subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", str(target), str(wheel)],
                   check=True, capture_output=True, timeout=300)
    code = ("import graindrill.paths as p, sys; "
            "assert str(p.models_dir()).startswith(sys.argv[1]), p.models_dir(); "
            "assert (p.models_dir() / 'detector.xml').is_file(); assert (p.scenes_dir() / 'default.toml').is_file(); "
            "assert p.tasks_dir().is_dir(); print('ok')")
    r = subprocess.run([sys.executable, "-c", code, str(target)], cwd=tmp_path, capture_output=True, text=True,
                       env={"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"}, timeout=120)
    assert r.stdout.strip() == "ok", r.stdout + r.stderr

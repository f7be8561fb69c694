"""Fuzz (issue 23, Deliver 4): random scenes, ``--set`` values within and beyond each field's
range, and random particle files, degenerate ones included. Every run ends with exit 0, 2 or 3
and never a traceback (an exception other than the CLI's own would escape ``main`` and fail the
test); a run that ends 0 has finite outputs. The default profile runs in well under 2 minutes;
``-m slow`` runs a longer one."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any, get_type_hints

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from graindrill.cli import main  # noqa: E402
from graindrill.paths import scenes_dir  # noqa: E402
from graindrill.scene import Scene  # noqa: E402

SCENES = ["rigid_floor", "free_fall"]
#: keys not fuzzed here: the grain model (a default dem bed is millions of particles), the output folder
#: and recording file (paths are fuzzed in test_bad_input), the MJCF file
SKIP = {"effects.grain", "effects.conveyor", "effects.sensors", "effects.far_field", "effects.recording", "output.dir",
        "recording.file", "physics.model", "physics.device", "physics.backend", "name", "description", "pose.depth"}
#: a cap on the run's cost: simulated time and MuJoCo steps
MAX_DURATION = 0.03


def scalar_fields() -> list[tuple[str, Any, dict]]:
    """(dotted key, type, metadata) of every scalar scene key, nested tables included."""
    out = []

    def walk(cls: type, prefix: str) -> None:
        hints = get_type_hints(cls)
        for f in dataclasses.fields(cls):
            h = hints[f.name]
            if dataclasses.is_dataclass(h):
                walk(h, prefix + f.name + ".")
            elif f.metadata and prefix + f.name not in SKIP:
                out.append((prefix + f.name, h, dict(f.metadata)))

    walk(Scene, "")
    return out


FIELDS = scalar_fields()


@st.composite
def values(draw: Any, meta: dict) -> str:
    """A TOML value for a field: inside its range, at or beyond its ends, non-finite, or of a wrong type."""
    lo, hi = meta.get("lo"), meta.get("hi")
    span_lo = lo if lo is not None else -1e3
    span_hi = hi if hi is not None else 1e3
    kinds = [
        st.floats(min_value=span_lo, max_value=span_hi, allow_nan=False),
        st.sampled_from([x for x in (lo, hi) if x is not None] or [0.0]),
        st.sampled_from([-1e30, -1.0, 0.0, 1e-300, 1e30, (hi or 1e3) * 10, (lo or 0.0) - 1.0]),
        st.sampled_from(["nan", "inf", "-inf"]),
        st.integers(min_value=-10, max_value=10**12),
        st.sampled_from(['"text"', "true", "[1, 2]", "{a = 1}", '""']),
    ]
    if meta.get("choices"):
        kinds.append(st.sampled_from([json.dumps(c) for c in meta["choices"]]))
    v = draw(st.one_of(*kinds))
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if v != v else ("inf" if v > 0 else "-inf"))
    return str(v)


@st.composite
def overrides(draw: Any) -> list[str]:
    n = draw(st.integers(min_value=1, max_value=4))
    picks = draw(st.lists(st.sampled_from(FIELDS), min_size=n, max_size=n, unique_by=lambda f: f[0]))
    sets = [f"{key}={draw(values(meta))}" for key, _, meta in picks]
    if draw(st.booleans()):
        sets.append(draw(st.sampled_from(["no_such.key=1", "machine=3", "rotors.screws.kind=\"wobble\"", "rotors.screws.rpm=-5000",
                                          "rotors.screw9.rpm=1", "=3", "duration"])))
    return sets


def check_outputs(out: Path) -> None:
    summary = json.loads((out / "summary.json").read_text())  # strict JSON
    for k in ("sim_s", "displacement_m", "steps"):
        assert isinstance(summary[k], (int, float)) and math.isfinite(summary[k]), (k, summary[k])
    rows = (out / "timeseries.csv").read_text().splitlines()
    assert len(rows) >= 2
    data = np.array([[float(v) for v in r.split(",")] for r in rows[1:]])
    assert np.all(np.isfinite(data[:, :13]))  # t, pose, axial speed, displacement (slip, column 14, is nan at rest)


def run_cli(argv: list[str], capsys: Any) -> tuple[int, str]:
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc in (0, 2, 3), (rc, argv, err)
    assert "Traceback" not in err
    if rc == 2:
        lines = [ln for ln in err.splitlines() if ln.startswith("graindrill")]
        assert len(lines) == 1 and lines[0].startswith("graindrill: error:"), err
    return rc, err


def _scene_case(tmp_path: Path, capsys: Any, scene: str, sets: list[str]) -> None:
    out = tmp_path / "o"
    argv = ["run", str(scenes_dir() / f"{scene}.toml"), "--quiet", "--out", str(out), "--set", f"duration={MAX_DURATION}", *sum(
        (["--set", s] for s in sets if not s.startswith("duration=")), [])]
    rc, err = run_cli(argv, capsys)
    if rc == 0:
        check_outputs(out)


FUZZ = settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
                derandomize=True)
FUZZ_SLOW = settings(FUZZ, max_examples=400, derandomize=False)


@FUZZ
@given(scene=st.sampled_from(SCENES), sets=overrides())
def test_fuzz_scene_overrides(tmp_path, capsys, scene, sets):
    _scene_case(tmp_path, capsys, scene, sets)


@pytest.mark.slow
@FUZZ_SLOW
@given(scene=st.sampled_from(SCENES), sets=overrides())
def test_fuzz_scene_overrides_long(tmp_path, capsys, scene, sets):
    _scene_case(tmp_path, capsys, scene, sets)


@st.composite
def particle_files(draw: Any) -> dict[str, np.ndarray]:
    """Random particle arrays, degenerate ones included (empty, one particle, coincident, NaN,
    zero or negative radii, wrong shapes and dtypes, out-of-range materials)."""
    n = draw(st.sampled_from([0, 1, 2, 7, 40]))
    rng = np.random.default_rng(draw(st.integers(0, 2**31 - 1)))
    x = rng.uniform([-0.2, -0.2, 0.02], [0.2, 0.2, 0.4], size=(n, 3))
    r = np.full(n, draw(st.sampled_from([0.01, 0.015, 0.03])))
    arrays: dict[str, Any] = {"x": x, "radius": r}
    for defect in draw(st.lists(st.sampled_from(["coincident", "nan", "zero_r", "neg_r", "x2", "r_len", "r_scalar", "mat", "mat_float",
                                                 "v", "w_shape", "no_radius", "int_x", "huge_v"]), max_size=2)):
        if defect == "coincident" and n >= 2:
            x[1] = x[0]
        elif defect == "nan" and n:
            x[0, 0] = np.nan
        elif defect == "zero_r" and n:
            r[0] = 0.0
        elif defect == "neg_r" and n:
            r[-1] = -0.01
        elif defect == "x2":
            arrays["x"] = x[:, :2]
        elif defect == "r_len":
            arrays["radius"] = np.full(n + 1, 0.015)
        elif defect == "r_scalar":
            arrays["radius"] = np.float64(0.015)
        elif defect == "mat":
            arrays["material"] = np.full(n, draw(st.sampled_from([-1, 0, 1, 2, 99])))
        elif defect == "mat_float":
            arrays["material"] = np.full(n, 0.5)
        elif defect == "v":
            arrays["v"] = rng.normal(size=(n, 3))
        elif defect == "w_shape":
            arrays["w"] = np.zeros((n, 2))
        elif defect == "no_radius":
            arrays.pop("radius", None)
        elif defect == "int_x":
            arrays["x"] = (x * 100).astype(np.int64)
        elif defect == "huge_v" and n:
            arrays["v"] = np.full((n, 3), 1e6)
    return arrays


def _particle_case(tmp_path: Path, capsys: Any, arrays: dict[str, np.ndarray], corrupt: str) -> None:
    f = tmp_path / "p.npz"
    np.savez(f, **arrays)
    if corrupt == "truncated":
        f.write_bytes(f.read_bytes()[: max(1, len(f.read_bytes()) // 2)])
    elif corrupt == "empty":
        f.write_bytes(b"")
    out = tmp_path / "o"
    argv = ["run", str(scenes_dir() / "free_fall.toml"), "--quiet", "--out", str(out), "--set", "duration=0.004",
            "--set", 'effects.grain="dem"', "--set", 'grain.bin="none"', "--set", f"grain.particles={json.dumps(str(f))}",
            "--set", "grain.shear_modulus_scale=0.01", "--set", "physics.timestep=4e-4", "--set", "output.interval=0.002"]
    rc, _ = run_cli(argv, capsys)
    if rc == 0:
        check_outputs(out)


PARTICLES = settings(FUZZ, max_examples=20)


@PARTICLES
@given(arrays=particle_files(), corrupt=st.sampled_from(["", "", "", "truncated", "empty"]))
def test_fuzz_particle_files(tmp_path, capsys, arrays, corrupt):
    _particle_case(tmp_path, capsys, arrays, corrupt)


@pytest.mark.slow
@settings(PARTICLES, max_examples=150, derandomize=False)
@given(arrays=particle_files(), corrupt=st.sampled_from(["", "", "", "truncated", "empty"]))
def test_fuzz_particle_files_long(tmp_path, capsys, arrays, corrupt):
    _particle_case(tmp_path, capsys, arrays, corrupt)

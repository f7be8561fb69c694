"""Bad input through the command line: exit 2 and one line naming the field, never a traceback
(issue 23, "What fails" items 2 and 5). Each case runs ``graindrill.cli.main`` with its argv."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from graindrill.cli import main
from graindrill.paths import scenes_dir

RIGID = str(scenes_dir() / "rigid_floor.toml")
SHORT = ["--set", "duration=0.01", "--quiet"]
DEM = ["--set", 'effects.grain="dem"', "--set", 'grain.bin="none"', "--set", "physics.floor=false", *SHORT]


@pytest.fixture(autouse=True)
def _cwd(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("GRAINDRILL_CACHE", str(tmp_path / "cache"))


def one_error(argv: list[str], capsys, field: str) -> str:
    """Run ``argv``: exit 2, one ``graindrill: error:`` line on stderr naming ``field``; returns it."""
    rc = main(argv)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("graindrill")]
    assert rc == 2, err
    assert "Traceback" not in err
    assert len(lines) == 1 and lines[0].startswith("graindrill: error:"), err
    assert field in lines[0], lines[0]
    return lines[0]


def test_scene_not_utf8(tmp_path, capsys):
    (tmp_path / "bad.toml").write_bytes(b'name = "\xff\xfe"\n')
    assert "UTF-8" in one_error(["run", "bad.toml"], capsys, "scene")


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads any file")
def test_scene_unreadable(tmp_path, capsys):
    p = tmp_path / "s.toml"
    p.write_text('name = "s"\n')
    p.chmod(0)
    one_error(["run", str(p)], capsys, "scene")


def test_out_is_a_file(tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    one_error(["run", RIGID, "--out", "afile", *SHORT], capsys, "--out")
    one_error(["run", RIGID, "--out", "afile/sub", *SHORT], capsys, "--out")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes anywhere")
def test_out_read_only(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    one_error(["run", RIGID, "--out", str(ro / "o"), *SHORT], capsys, "--out")


def test_rrd_is_a_directory(tmp_path, capsys):
    one_error(["run", RIGID, "--rrd", str(tmp_path), *SHORT], capsys, "--rrd")


@pytest.mark.parametrize("name", ["../../x", "a/b", ".hidden", ""])
def test_scene_name_stays_under_out(tmp_path, capsys, name):
    one_error(["run", RIGID, "--set", f"name={json.dumps(name)}", *SHORT], capsys, "name")
    assert not (tmp_path.parent.parent / "x").exists()


def test_set_errors_name_set_not_the_file(capsys):
    line = one_error(["run", RIGID, "--set", "physics.timestep=0"], capsys, "physics.timestep")
    assert "--set:" in line and "rigid_floor.toml" not in line
    line = one_error(["run", RIGID, "--set", "grain.particles=1"], capsys, "grain")
    assert "--set:" in line


def test_infinity_is_not_printed_as_allowed(capsys):
    line = one_error(["run", RIGID, "--set", "guards.energy_floor=inf"], capsys, "guards.energy_floor")
    assert "inf]" not in line and "(0, inf)" in line


def test_view_refuses_a_file_that_is_no_recording(tmp_path, capsys):
    (tmp_path / "notes.rrd").write_text("hello")
    one_error(["view", "notes.rrd", "--print"], capsys, "file")
    one_error(["view", "missing.rrd", "--print"], capsys, "file")


def _particles(tmp_path: Path, name: str, **arrays) -> str:
    np.savez(tmp_path / f"{name}.npz", **arrays)
    return f"{name}.npz"


def _row(n: int) -> np.ndarray:
    return np.column_stack([np.linspace(-0.2, 0.2, n), np.zeros(n), np.full(n, 0.05)])


@pytest.mark.parametrize("case,hint", [
    ("not_npz", "npz"), ("npy", "npz"), ("x2", "(N,3)"), ("radius_len", "radius"), ("material", "material"),
    ("negative_radius", "radius > 0"), ("nan", "finite"), ("coincident", "overlap"), ("no_radius", "radius"),
    ("v_shape", "v of shape"),
])
def test_bad_particle_files(tmp_path, capsys, case, hint):
    r = np.full(5, 0.015)
    if case == "not_npz":
        (tmp_path / "p.npz").write_text("hello")
        f = "p.npz"
    elif case == "npy":
        np.save(tmp_path / "p.npy", _row(5))
        os.replace(tmp_path / "p.npy", tmp_path / "p.npz")
        f = "p.npz"
    elif case == "x2":
        f = _particles(tmp_path, case, x=np.zeros((6, 2)), radius=np.full(6, 0.015))
    elif case == "radius_len":
        f = _particles(tmp_path, case, x=_row(5), radius=np.full(3, 0.015))
    elif case == "material":
        f = _particles(tmp_path, case, x=_row(5), radius=r, material=np.array([0, 0, 0, 0, 7]))
    elif case == "negative_radius":
        f = _particles(tmp_path, case, x=_row(5), radius=-r)
    elif case == "nan":
        x = _row(5)
        x[2, 1] = np.nan
        f = _particles(tmp_path, case, x=x, radius=r)
    elif case == "coincident":
        x = _row(5)
        x[4] = x[0] + [0.001, 0.0, 0.0]
        f = _particles(tmp_path, case, x=x, radius=r)
    elif case == "no_radius":
        f = _particles(tmp_path, case, x=_row(5))
    else:
        f = _particles(tmp_path, case, x=_row(5), radius=r, v=np.zeros((5, 2)))
    line = one_error(["run", RIGID, *DEM, "--set", f"grain.particles={json.dumps(f)}"], capsys, "grain.particles")
    assert hint in line, line


def test_grain_too_big_for_the_bin_fails_before_pouring(capsys):
    line = one_error(["run", RIGID, "--set", 'effects.grain="dem"', "--set", "physics.floor=false", "--set", "grain.diameter=0.1",
                      "--set", "grain.size=[0.3,0.3]", *SHORT], capsys, "grain.diameter")
    assert "grain.size" in line


def test_huge_bin_is_refused_with_an_estimate(capsys):
    line = one_error(["run", RIGID, "--set", 'effects.grain="dem"', "--set", "physics.floor=false", "--set", "grain.size=[100,100]",
                      "--set", "grain.height=100", *SHORT], capsys, "grain.height")
    assert "particles" in line and "e+" in line
    line = one_error(["bed", "--size", "100", "--height", "100", "--diameter", "0.001"], capsys, "bed.height")
    assert "1.13e+15" in line


def test_bed_memory_estimate_against_the_machine(capsys, monkeypatch):
    from graindrill.grain import bed_checks

    monkeypatch.setattr(bed_checks, "memory_limit", lambda device: (1e6, "a 1 MB test machine"))
    line = one_error(["bed", "--size", "0.1", "--height", "0.05"], capsys, "bed.height")
    assert "GiB" in line and "a 1 MB test machine" in line


def test_bed_cuda_without_gpu(capsys):
    import warp as wp

    if wp.is_cuda_available():
        pytest.skip("a CUDA device is here")
    one_error(["bed", "--device", "cuda", "--count", "40", "--size", "0.03"], capsys, "bed.device")


def test_bed_out_under_a_file_fails_before_pouring(tmp_path, capsys):
    (tmp_path / "afile").write_text("x")
    one_error(["bed", "--out", "afile/b.npz", "--count", "40", "--size", "0.03"], capsys, "--out")
    assert not (tmp_path / "cache" / "beds").exists() or not list((tmp_path / "cache" / "beds").glob("*.npz"))


def test_experiment_report_checks_docs_and_matplotlib(tmp_path, capsys, monkeypatch):
    one_error(["experiment", "report"], capsys, "--docs")  # run outside the repository: no docs/ here
    import importlib.util

    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "experiments_data.json").write_text("{}")
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "matplotlib" else real(name, *a))
    one_error(["experiment", "report", "--docs", str(docs)], capsys, "--no-figures")


def test_summary_line_is_valid_json(tmp_path, capsys):
    """A rigid run whose screws never turn has NaN mean speed: the stdout summary says null."""
    rc = main(["run", RIGID, "--out", "o", "--set", "rotors.screws.rpm=0", "--set", "rotors.conveyor.rpm=0", *SHORT])
    out = capsys.readouterr().out
    assert rc == 0
    first = out.splitlines()[0]
    data = json.loads(first)  # strict JSON: NaN is not allowed
    assert "NaN" not in first and data["mean_slip"] is None
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()


def test_interrupt_during_setup_says_nothing_was_written(tmp_path, capsys, monkeypatch):
    import graindrill.simulation as simmod

    def interrupted(self, scene):
        raise KeyboardInterrupt

    monkeypatch.setattr(simmod.Simulation, "__init__", interrupted)
    assert main(["run", RIGID, "--out", "o", *SHORT]) == 130
    err = capsys.readouterr().err
    assert "nothing was written" in err and "valid" not in err


def test_mujoco_warnings_go_to_stderr_not_a_log_file(tmp_path, capsys):
    import mujoco

    from graindrill.backends import quiet_mujoco_log

    quiet_mujoco_log()
    m = mujoco.MjModel.from_xml_string("<mujoco><worldbody><body><joint/><geom size='.1'/></body></worldbody></mujoco>")
    d = mujoco.MjData(m)
    d.qacc_warmstart[:] = np.nan
    d.qvel[:] = 1e20  # MuJoCo warns about (and resets) a huge velocity
    mujoco.mj_step(m, d)
    assert not (tmp_path / "MUJOCO_LOG.TXT").exists()
    assert "MuJoCo warning" in capsys.readouterr().err

"""Scene files: defaults, schedules, overrides, and one clear error per bad input."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import pytest

from graindrill.cli import main
from graindrill.errors import InputError
from graindrill.paths import scenes_dir
from graindrill.scene import load_scene, scene_from_dict
from graindrill.schedule import Schedule

BASE = """
name = "t"
duration = 0.05
[physics]
floor = true
"""


def write(tmp_path: Path, text: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def test_shipped_scenes_load():
    names = sorted(p.stem for p in scenes_dir().glob("*.toml"))
    assert {"default", "reference", "rigid_floor", "free_fall"} <= set(names)
    for n in names:
        s = load_scene(scenes_dir() / f"{n}.toml")
        assert s.duration > 0
    ref = load_scene("reference")
    assert ref.rotors.schedule("screw1").rpm == 300.0 and ref.rotors.schedule("conveyor").rpm == 420.0
    assert ref.rotors.schedule("screw3").start == pytest.approx(0.27)
    assert ref.effects.grain == "dem" and ref.pose.depth == pytest.approx(0.06)


def test_schedules():
    c = Schedule(kind="constant", rpm=300.0, start=0.27)
    assert c.rpm_at(0.2) == 0.0 and c.rpm_at(0.27) == 300.0
    s = Schedule(kind="steps", times=(0.0, 1.0, 2.0), values=(100.0, 200.0, 0.0))
    assert [s.rpm_at(t) for t in (0.5, 1.0, 1.5, 2.5)] == [100.0, 200.0, 200.0, 0.0]
    r = Schedule(kind="ramp", times=(1.0, 2.0), values=(0.0, 300.0))
    assert r.rpm_at(0.5) == 0.0 and r.rpm_at(1.5) == pytest.approx(150.0) and r.rpm_at(3.0) == 300.0
    assert r.first_drive_time() == 1.0 and r.peak_rpm() == 300.0


def test_per_rotor_override_and_set(tmp_path):
    p = write(tmp_path, BASE + "[rotors.screws]\nrpm = 200.0\n[rotors.screw2]\nrpm = 50.0\n")
    s = load_scene(p, ["rotors.screws.rpm=240", "machine.blade_height=0.008", 'name="x"'])
    assert s.rotors.schedule("screw1").rpm == 240.0
    assert s.rotors.schedule("screw2").rpm == 50.0
    assert s.machine.blade_height == 0.008 and s.name == "x"
    assert math.isclose(s.machine.lead, math.pi * (0.035 + 0.043) * math.tan(math.radians(30.0)))


def test_pitch_from_helix_angle_matches_spec():
    for h, eta, lead in ((0.015, 30.0, 0.1542), (0.008, 25.0, 0.1143), (0.015, 25.0, 0.1245)):
        s = scene_from_dict({"machine": {"blade_height": h, "helix_angle_deg": eta}})
        assert s.machine.lead == pytest.approx(lead, abs=1e-4)


# (scene text appended to BASE or full text, --set overrides, field named in the error)
BAD = [
    ("unknown key", "bogus = 1\n", [], "bogus"),
    ("unknown table key", "[machine]\nblade_hieght = 0.01\n", [], "machine.blade_hieght"),
    ("wrong type", "", ["duration=\"long\""], "duration"),
    ("negative radius", "[machine]\ndrum_radius = -0.01\n", [], "machine.drum_radius"),
    ("helix angle 95", "[machine]\nhelix_angle_deg = 95.0\n", [], "machine.helix_angle_deg"),
    ("helix angle 0", "[machine]\nhelix_angle_deg = 0.0\n", [], "machine.helix_angle_deg"),
    ("speed beyond motor", "[rotors.screws]\nrpm = 5000.0\n", [], "rotors.screws.rpm"),
    ("speed beyond motor, one rotor", "[rotors.screw3]\nkind='ramp'\ntimes=[0.0,1.0]\nvalues=[0.0,1500.0]\n", [], "rotors.screw3.values"),
    ("unknown rotor", "[rotors.screw9]\nrpm = 10.0\n", [], "rotors.screw9"),
    ("steps length", "[rotors.screws]\nkind='steps'\ntimes=[0.0,1.0]\nvalues=[1.0]\n", [], "rotors.screws.values"),
    ("times not increasing", "[rotors.screws]\nkind='ramp'\ntimes=[1.0,0.5]\nvalues=[1.0,2.0]\n", [], "rotors.screws.times"),
    ("bad backend", "", ["physics.backend=\"bullet\""], "physics.backend"),
    ("bad handedness", "[machine]\nhandedness = [1, -1, 0, 1]\n", [], "machine.handedness[2]"),
    ("screws hit shell", "[machine]\nscrew_axis_distance = 0.1\n", [], "machine.screw_axis_distance"),
    ("inner >= outer", "[machine]\nshell_inner_radius = 0.07\n", [], "machine.shell_inner_radius"),
    ("conveyor without grain", "[effects]\nconveyor = true\n", [], "effects.conveyor"),
    ("bad rft grain key", "[effects]\ngrain = 'rft'\n[grain]\nx = 1\n", [], "grain.x"),
    ("bad grain model", "[effects]\ngrain = 'sph'\n", [], "effects.grain"),
    ("negative duration", "", ["duration=-1.0"], "duration"),
    ("bad --set", "", ["duration"], "--set"),
    ("missing MJCF", "", ["physics.model=\"/nonexistent/model.xml\""], "physics.model"),
]


@pytest.mark.parametrize("label,extra,sets,field", BAD, ids=[b[0] for b in BAD])
def test_bad_input_one_clear_error(tmp_path, capsys, label, extra, sets, field):
    p = write(tmp_path, "name = 't'\nduration = 0.05\n" + extra)
    args = ["run", str(p), "--out", str(tmp_path / "o"), "--quiet"]
    for s in sets:
        args += ["--set", s]
    rc = main(args)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "Traceback" not in err
    assert err.count("\n") == 1, err  # one line
    assert field in err and "allowed" in err, err


def test_missing_scene_and_bad_toml(tmp_path, capsys):
    assert main(["run", str(tmp_path / "nope.toml")]) == 2
    assert "scene" in capsys.readouterr().err
    p = write(tmp_path, "duration = = 1\n")
    assert main(["run", str(p)]) == 2
    assert "valid TOML" in capsys.readouterr().err


def test_malformed_mjcf(tmp_path, capsys):
    bad = write(tmp_path, "<mujoco><worldbody><body name='shell'><geom type='sphere'/></worldbody></mujoco>", "bad.xml")
    p = write(tmp_path, BASE)
    assert main(["run", str(p), "--set", f"physics.model=\"{bad}\"", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "physics.model" in err and "MJCF" in err and "Traceback" not in err
    xml = "<mujoco><worldbody><body name='shell'><freejoint/><geom size='0.1'/></body></worldbody></mujoco>"
    incomplete = write(tmp_path, xml, "inc.xml")
    assert main(["run", str(p), "--set", f"physics.model=\"{incomplete}\"", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "screw1" in err and "physics.model" in err


def test_cli_exit_code_without_traceback(tmp_path):
    p = write(tmp_path, BASE + "[machine]\nhelix_angle_deg = 120.0\n")
    r = subprocess.run([sys.executable, "-m", "graindrill.cli", "run", str(p)], capture_output=True, text=True)
    assert r.returncode == 2
    assert "machine.helix_angle_deg" in r.stderr and "(0, 90)" in r.stderr and "Traceback" not in r.stderr


def test_python_api_raises_inputerror():
    with pytest.raises(InputError) as e:
        scene_from_dict({"machine": {"blade_height": 0.0}})
    assert e.value.field == "machine.blade_height"


def test_preset_overlays_scene_then_set_wins():
    """A preset's keys win over the scene's; --set wins over the preset; DEM -> RFT keeps the pile."""
    from graindrill.scene import load_scene

    s = load_scene("default", ['preset="fast"'])
    assert s.preset == "fast" and s.effects.grain == "rft" and s.physics.timestep == 2e-3
    assert s.grain == {"surface": 0.95, "bin_width": 0.5}  # the DEM bed's fill height and width
    assert load_scene("default", ['preset="fast"', "physics.timestep=1e-3"]).physics.timestep == 1e-3
    for name in ("balanced", "accurate"):
        p = load_scene("default", [f'preset="{name}"'])
        assert p.preset == name and p.effects.grain == "dem"


def test_preset_errors_name_the_field():
    from graindrill.scene import load_scene, scene_from_dict

    with pytest.raises(InputError) as e:
        load_scene("default", ['preset="quick"'])
    assert "preset" in str(e.value) and "fast" in str(e.value)
    with pytest.raises(InputError):
        scene_from_dict({"preset": 3})


def test_sigterm_closes_a_run_like_ctrl_c(tmp_path):
    """``timeout`` or a batch scheduler sends SIGTERM: the CLI exits with 130 and the outputs are
    closed (summary.json written with ``complete: false``, the rows so far readable)."""
    import json
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "o"
    cmd = [sys.executable, "-m", "graindrill.cli", "run", "rigid_floor", "--set", "duration=1000", "--out", str(out), "--quiet"]
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ts = out / "timeseries.csv"
    t0 = time.time()
    while (not ts.exists() or len(ts.read_text().splitlines()) < 3) and time.time() - t0 < 120 and p.poll() is None:
        time.sleep(0.2)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130, err
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is False and s["sim_s"] > 0
    assert len(ts.read_text().splitlines()) >= 3

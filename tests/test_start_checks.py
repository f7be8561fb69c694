"""Silent nonsense refused or honoured (issue 23 item 4): a servo that chatters backwards,
MJCF files with the wrong joints or motor targets, physics.model with [machine] keys or
physics.floor, and a start inside the floor. Each refusal's advice is applied and checked."""

from __future__ import annotations

import re

import numpy as np
import pytest

from graindrill.errors import InputError
from graindrill.machine.params import RPM
from graindrill.paths import models_dir, scenes_dir
from graindrill.scene import load_scene
from graindrill.simulation import Simulation

RIGID = scenes_dir() / "rigid_floor.toml"
DRIVE = ["rotors.screws.start=0.0"]


def speeds(sets: list[str], steps: int) -> np.ndarray:
    """Screw speeds (rpm) after each of ``steps`` MuJoCo steps of the rigid floor scene."""
    sim = Simulation(load_scene(RIGID, [*DRIVE, *sets]))
    out = []
    for _ in range(steps):
        sim.step()
        out.append(sim.rotor_speeds()[:4] / RPM)
    return np.array(out)


def number_after(text: str, key: str) -> float:
    return float(re.search(re.escape(key) + r" <= ([0-9.e+-]+)", text).group(1))


def test_servo_that_runs_backwards_is_refused_and_the_advice_works():
    """kv = 2000 with a 1000 N m limit: refused, naming machine.motor_kv with the bound from the
    model's inertia; each of the three remedies it prints gives a run whose screws never turn backwards."""
    bad = ["machine.motor_kv=2000", "machine.screw_torque_limit=1000"]
    with pytest.raises(InputError) as exc:
        Simulation(load_scene(RIGID, [*DRIVE, *bad]))
    msg = str(exc.value)
    assert exc.value.field == "machine.motor_kv" and "backwards" in msg
    kv_max = number_after(msg, "kv")
    tau_max = number_after(msg, "machine.screw_torque_limit")
    h_max = number_after(msg, "physics.timestep")
    assert 10.0 < kv_max < 25.0  # 2 I / h with I = 4.0e-3 kg m2, h = 5e-4 s
    for fix in (["machine.motor_kv=2000", f"machine.screw_torque_limit={0.95 * tau_max}"],
                [f"machine.motor_kv={0.95 * kv_max}", "machine.screw_torque_limit=1000"]):
        w = speeds(fix, 600)
        assert w.min() > 0.0, fix  # never backwards
    w = speeds([*bad, f"physics.timestep={h_max}", "output.interval=0.01"], 3000)
    assert w.min() > 0.0 and abs(w[-1].mean() - 300.0) < 1.0


def test_the_refused_servo_really_runs_backwards(monkeypatch):
    """The refused case, with the check bypassed, does turn the screws backwards (the check is not vacuous)."""
    import graindrill.machine.start_checks as sc

    monkeypatch.setattr(sc, "check_servos", lambda sim: None)
    w = speeds(["machine.motor_kv=2000", "machine.screw_torque_limit=1000"], 600)
    assert w.min() < -50.0


def test_default_servo_is_accepted():
    w = speeds([], 2000)
    assert abs(w[-1].mean() - 300.0) < 1.0


def _mjcf(tmp_path, old: str, new: str) -> str:
    text = (models_dir() / "detector.xml").read_text()
    assert old in text
    p = tmp_path / "m.xml"
    p.write_text(text.replace(old, new, 1))
    return str(p)


@pytest.mark.parametrize("old,new,says", [
    ('name="screw2_hinge" type="hinge"', 'name="screw2_hinge" type="slide"', "hinge"),
    ('joint="screw3_hinge"', 'joint="screw1_hinge"', "screw3_motor"),
    ('<freejoint name="shell_free"/>', '<joint name="shell_free" type="ball"/>', "free joint"),
    ('<velocity name="conveyor_motor" joint="conveyor_hinge" kv=', '<position name="conveyor_motor" joint="conveyor_hinge" kp=',
     "velocity servo"),
])
def test_mjcf_structure_is_checked(tmp_path, old, new, says):
    f = _mjcf(tmp_path, old, new)
    with pytest.raises(InputError) as exc:
        Simulation(load_scene(RIGID, [f"physics.model={f!r}".replace("'", '"')]))
    assert exc.value.field == "physics.model" and says in str(exc.value)


def test_model_file_with_floor_stands_on_it():
    """physics.model with physics.floor: the machine rests on the floor as the built model does
    (the same trajectory), instead of falling through z = 0."""
    model = str(models_dir() / "detector.xml")
    runs = []
    for sets in ([f'physics.model="{model}"'], []):
        sim = Simulation(load_scene(RIGID, sets))
        for _ in range(400):
            sim.step()
        runs.append(sim.shell_pos().copy())
    assert runs[0][2] > 0.1
    np.testing.assert_allclose(runs[0], runs[1], atol=1e-6)


def test_model_file_with_machine_keys_is_refused():
    model = str(models_dir() / "detector.xml")
    with pytest.raises(InputError) as exc:
        load_scene(RIGID, [f'physics.model="{model}"', "machine.motor_kv=10"])
    assert exc.value.field == "machine.motor_kv" and "physics.model" in str(exc.value)


def test_pitch_90_inside_the_floor_is_refused_and_the_advice_works():
    with pytest.raises(InputError) as exc:
        Simulation(load_scene(RIGID, ["pose.pitch_deg=90"]))
    assert exc.value.field == "pose.position"
    z = float(re.search(r"at least ([0-9.]+) m", str(exc.value)).group(1))
    sim = Simulation(load_scene(RIGID, ["pose.pitch_deg=90", f"pose.position=[0, 0, {z + 0.001}]"]))
    top = 0.0
    for _ in range(400):  # 0.2 s: it stands on its tail and falls over, it is not thrown up
        sim.step()
        top = max(top, float(sim.data.qvel[sim.free_dof + 2]))
    assert top < 0.5


def test_shipped_scenes_and_experiment_groups_pass_the_servo_check():
    """No shipped scene or experiment group is refused (DEM groups checked on their machine and
    step without the bed, which the servo check does not read)."""
    import dataclasses

    from graindrill.experiments.groups import EXPERIMENTS, PRESETS, build_scene, groups_of
    from graindrill.machine.start_checks import check_servos
    from graindrill.scene import Effects

    def rigid(scene):
        return dataclasses.replace(scene, effects=Effects(), grain={}, sensors={}, pose=dataclasses.replace(scene.pose, depth=None))

    scenes = [load_scene(p) for p in sorted(scenes_dir().glob("*.toml"))]
    scenes += [build_scene(g, p) for p in PRESETS for e in EXPERIMENTS for g in groups_of(e)]
    for sc in scenes:
        if sc.effects.grain != "rft":
            sc = rigid(sc)
        sim = Simulation.__new__(Simulation)  # the check needs the model and the schedules, not the effects
        import mujoco

        from graindrill.machine.mjcf import build_model
        from graindrill.machine.params import ROTOR_NAMES

        sim.scene, sim.model = sc, build_model(sc.machine, timestep=sc.physics.timestep)
        sim.data = mujoco.MjData(sim.model)
        sim.schedules = [sc.rotors.schedule(r) for r in ROTOR_NAMES]
        sim.actuator_ids = [mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"{r}_motor") for r in ROTOR_NAMES]
        sim.rotor_dof = [sim.model.jnt_dofadr[mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_JOINT, f"{r}_hinge")] for r in ROTOR_NAMES]
        check_servos(sim)

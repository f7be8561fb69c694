"""The fidelity record (graindrill.fidelity): run folders read, verdicts against the paper, the table."""

from __future__ import annotations

import json

import pytest

from graindrill.fidelity import PAPER, build, drive_torques, part_forces, plot_rpm, plot_speeds, table, verdict, window_means


def _run(tmp_path, name, rpm, speed, slip):
    d = tmp_path / name
    d.mkdir()
    (d / "summary.json").write_text(json.dumps({"mean_speed_mps": speed, "mean_slip": slip, "steady_speed_mps": float("nan"),
                                                "displacement_m": speed * 3.0, "sim_s": 3.27, "device": "cpu", "complete": True}))
    (d / "scene.json").write_text(json.dumps({"rotors": {"screws": {"rpm": rpm}}, "grain": {"diameter": 0.01, "shear_modulus_scale": 0.01},
                                              "effects": {"grain": "dem"}, "machine": {"drive": "prescribed"},
                                              "pose": {"release_time": 0.27}}))
    return d


def test_records_and_verdicts(tmp_path):
    a = _run(tmp_path, "a", 300.0, 0.04, 0.95)  # ratio 1.33, slip -0.009: meets the goal
    b = _run(tmp_path, "b", 180.0, 0.05, 0.90)  # 5.8x too fast
    rec = build([a, b])
    ra, rb = rec["runs"]
    assert ra["speed_ratio"] == pytest.approx(0.04 / PAPER[300.0][0]) and ra["meets_goal"] is True
    assert rb["meets_goal"] is False and rb["slip_diff"] == pytest.approx(0.90 - 0.98)
    assert ra["steady_speed_mps"] is None  # NaN becomes null (valid JSON)
    for key in ("rpm", "grain_diameter", "shear_modulus_scale", "drive", "device", "mean_speed_mps", "mean_slip",
                "steady_speed_mps", "displacement_m", "sim_s"):
        assert key in ra
    assert ra["material"] == "spec table" and ra["torque_Nm"] is None  # no material named, no timeseries
    json.dumps(rec, allow_nan=False)
    assert "| a | 300 |" in table(rec)
    assert verdict({"rpm": 123.0, "mean_speed_mps": 1.0, "mean_slip": 0.5})["meets_goal"] is None


def test_part_forces_grouped_over_the_second_half_of_the_drive(tmp_path):
    """Per-part columns summed by kind (tube, drums, noses, blades, conveyor) and averaged over the
    second half of the driven period: the values before the rotors start and in its first half drop out."""
    t = [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]
    cols = {"shell_tube": -10.0, "screw1_drum": -1.0, "screw2_drum": -2.0, "screw1_nose": -3.0, "screw1_blade0": 5.0,
            "screw4_blade0": 7.0, "conveyor_core": 1.0, "conveyor_blade2": 2.0}
    head = ["t", "grain_force_axial", *[f"{k}_force_axial" for k in cols]]
    lines = [",".join(head)]
    for ti in t:
        late = ti >= 0.55  # the drive starts at 0.2 s: its second half is 0.55-0.9 s
        lines.append(",".join([f"{ti}", "0"] + [f"{(v if late else 1000.0)}" for v in cols.values()]))
    (tmp_path / "timeseries.csv").write_text("\n".join(lines) + "\n")
    f = part_forces(tmp_path, 0.2)
    assert f["tube"] == -10.0 and f["drums"] == -3.0 and f["noses"] == -3.0 and f["blades"] == 12.0 and f["conveyor"] == 3.0
    assert f["window_s"] == [0.6, 0.9]
    assert part_forces(tmp_path, 0.85) is None  # fewer than 4 rows of drive


def test_drive_torques_are_magnitudes_over_the_same_window(tmp_path):
    """Screws of opposite handedness turn with torques of opposite sign: the record keeps the mean
    of their magnitudes, over the second half of the drive (0.55-0.9 s for a start at 0.2 s)."""
    late = {"screw1_torque": 4.0, "screw2_torque": -4.0, "screw3_torque": -6.0, "screw4_torque": 6.0, "conveyor_torque": -2.0}
    lines = [",".join(["t", *late])]
    for ti in [0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9]:
        lines.append(",".join([f"{ti}"] + [f"{(v if ti >= 0.55 else 99.0)}" for v in late.values()]))
    (tmp_path / "timeseries.csv").write_text("\n".join(lines) + "\n")
    assert drive_torques(tmp_path, 0.2) == {"screw": 5.0, "conveyor": 2.0}
    assert drive_torques(tmp_path, 0.85) is None


def test_window_means_over_an_explicit_window(tmp_path):
    """Means over the rows in [t0, t1] only: speed, slip, grain force, parts and torques."""
    lines = ["t,axial_speed,slip,grain_force_axial,shell_tube_force_axial,screw1_torque,screw2_torque"]
    for i, ti in enumerate([0.0, 0.1, 0.2, 0.3, 0.4]):
        inside = 0.1 <= ti <= 0.3
        lines.append(f"{ti},{0.1 * i if inside else 9.0},{0.9 if inside else 0.0},{10.0 * i if inside else 99.0},-5.0,"
                     f"{3.0 if inside else 99.0},{-1.0 if inside else 99.0}")
    (tmp_path / "timeseries.csv").write_text("\n".join(lines) + "\n")
    w = window_means(tmp_path, 0.1, 0.3)
    assert w["window_s"] == [0.1, 0.3] and w["speed_mps"] == pytest.approx(0.2) and w["slip"] == pytest.approx(0.9)
    assert w["grain_force_axial_N"] == pytest.approx(20.0) and w["parts_force_axial_N"]["tube"] == -5.0
    assert w["torque_Nm"] == {"screw": 2.0}
    with pytest.raises(ValueError, match="no output row"):
        window_means(tmp_path, 0.41, 0.5)


def test_speed_plot_of_run_folders(tmp_path):
    d = _run(tmp_path, "a", 300.0, 0.04, 0.95)
    (d / "timeseries.csv").write_text("t,axial_speed\n0,0\n0.1,0.2\n0.2,0.1\n")
    plot_speeds([d], tmp_path / "s.png", ["a run"])
    assert (tmp_path / "s.png").read_bytes()[:4] == b"\x89PNG"


def test_rpm_plot_of_named_runs(tmp_path):
    rec = build([_run(tmp_path, "a", 180.0, 0.01, 0.97), _run(tmp_path, "b", 300.0, 0.04, 0.95)])
    plot_rpm(rec, tmp_path / "r.png", [("ours", ["b", "a"])])
    assert (tmp_path / "r.png").read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(KeyError, match="no run named"):
        plot_rpm(rec, tmp_path / "r.png", [("ours", ["c"])])

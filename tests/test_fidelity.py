"""The fidelity record (graindrill.fidelity): run folders read, verdicts against the paper, the table."""

from __future__ import annotations

import json

import pytest

from graindrill.fidelity import PAPER, build, table, verdict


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
    json.dumps(rec, allow_nan=False)
    assert "| a | 300 |" in table(rec)
    assert verdict({"rpm": 123.0, "mean_speed_mps": 1.0, "mean_slip": 0.5})["meets_goal"] is None

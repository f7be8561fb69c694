"""scripts/reference_report.py: the table of drilling runs against the paper, from run directories."""

import importlib.util
import json
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
spec = importlib.util.spec_from_file_location("reference_report", ROOT / "scripts" / "reference_report.py")
reference_report = importlib.util.module_from_spec(spec)
spec.loader.exec_module(reference_report)


def _run_dir(root: Path, name: str, rpm: float, complete: bool, sim_s: float) -> Path:
    d = root / name
    d.mkdir()
    (d / "scene.json").write_text(json.dumps({"rotors": {"screws": {"rpm": rpm}}, "effects": {"grain": "dem"}}))
    (d / "summary.json").write_text(json.dumps({
        "displacement_m": 0.1, "mean_speed_mps": 0.03, "mean_slip": 0.9, "wall_s": 100.0, "sim_s": sim_s,
        "real_time_factor": sim_s / 100.0, "n_particles": 1000, "complete": complete, "drive_start_s": 0.27}))
    (d / "timeseries.csv").write_text("t,screw1_torque,screw2_torque,screw3_torque,screw4_torque\n"
                                      "0.1,9,9,9,9\n0.5,1,-2,3,-4\n")
    return d


def test_table_marks_partial_runs_and_means_the_driven_torque(tmp_path):
    full = _run_dir(tmp_path, "reference", 300.0, True, 3.27)
    part = _run_dir(tmp_path, "sweep_240", 240.0, False, 1.2)
    text = reference_report.table([reference_report.row(full), reference_report.row(part)], "a card")
    lines = {ln.split("|")[1].strip(): ln for ln in text.splitlines() if ln.startswith("| ") and "---" not in ln}
    assert "0.1000 (0.095)" in lines["reference"]  # a complete 300 rpm run stands beside the paper's 95 mm
    assert "0.1000 (partial run)" in lines["sweep_240"] and "(0.0182)" in lines["sweep_240"]
    assert "not comparable" in text
    # mean |torque| of the four screws after the drive starts (0.27 s): the row at t = 0.1 s is left out
    assert reference_report.screw_torque(full, 0.27) == 2.5
    assert "| 2.5 |" in lines["reference"]

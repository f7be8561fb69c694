"""The fidelity record: free runs and traction-rig predictions beside the paper (``docs/fidelity.json``).

:func:`run_record` reads one finished run folder (``summary.json`` and ``scene.json``) into the
record the fidelity report keeps; :func:`build` merges run folders and rig records
(``traction.json``) into ``{"paper": ..., "runs": [...], "rig": [...]}``; :func:`table`
sets each run beside the paper's speed and slip at its rpm (spec section 6).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from graindrill.outputs import read_timeseries

#: spec section 6: mean speed (m/s) and slip of the screw-speed sweep (eta 30 deg, h 15 mm, 0.06 m deep)
PAPER = {180.0: (0.0086, 0.98), 240.0: (0.0182, 0.9694), 300.0: (0.030, 0.959)}
#: the goal of issue 19: mean speed within this factor of the paper's, slip within this many points
SPEED_FACTOR, SLIP_POINTS = 1.5, 0.03


def run_record(folder: Path, device_name: str | None = None) -> dict[str, Any]:
    """The fidelity record of one run folder (``graindrill run --out FOLDER``)."""
    folder = Path(folder)
    s = json.loads((folder / "summary.json").read_text())
    sc = json.loads((folder / "scene.json").read_text())
    grain = sc.get("grain", {})
    dem = sc["effects"]["grain"] == "dem"  # RFT has no grain size or stiffness
    rpm = float(sc["rotors"]["screws"]["rpm"])
    start = float(sc["rotors"]["screws"].get("start", 0.0))
    return {"name": folder.name, "rpm": rpm, "grain_diameter": grain.get("diameter", 0.006) if dem else None,
            "shear_modulus_scale": grain.get("shear_modulus_scale", 1.0) if dem else None, "grain": sc["effects"]["grain"],
            "drive": sc["machine"].get("drive", "servo"), "release_time": sc["pose"].get("release_time", 0.0),
            "device": device_name or s.get("device"), "mean_speed_mps": _num(s.get("mean_speed_mps")),
            "mean_slip": _num(s.get("mean_slip")), "steady_speed_mps": _num(s.get("steady_speed_mps")),
            "displacement_m": _num(s.get("displacement_m")), "sim_s": s.get("sim_s"), "complete": s.get("complete"),
            "wall_s": s.get("wall_s"), "n_particles": s.get("n_particles"),
            "shell_nose_length": sc["machine"].get("shell_nose_length", 0.0),
            "shell_intake_radius": sc["machine"].get("shell_intake_radius", 0.0),
            "material": (grain.get("material") or "spec table") if dem else None,
            "torque_Nm": drive_torques(folder, start),
            "parts_force_axial_N": part_forces(folder, start) if dem else None}


def _steady_window(folder: Path, start: float) -> tuple[dict[str, np.ndarray], np.ndarray] | None:
    """The run's timeseries and a mask of the second half of its driven period (from ``start``,
    the rotors' start, s); None without a timeseries of at least four driven rows."""
    path = Path(folder) / "timeseries.csv"
    if not path.is_file():
        return None
    ts = read_timeseries(path)
    t = ts["t"]
    drive = t >= start - 1e-9
    if drive.sum() < 4:
        return None
    return ts, drive & (t >= t[drive][0] + 0.5 * (t[drive][-1] - t[drive][0]))


def _parts_over(ts: dict[str, np.ndarray], sel: np.ndarray) -> dict[str, Any] | None:
    """Per-kind sums of the per-part axial force columns, averaged over the rows ``sel``."""
    cols = [k for k in ts if k.endswith("_force_axial") and k != "grain_force_axial"]
    if not cols:
        return None
    out: dict[str, Any] = {}
    for k in cols:
        body, part = k[: -len("_force_axial")].split("_", 1)
        kind = {"shell": "tube", "conveyor": "conveyor"}.get(body) or {"drum": "drums", "nose": "noses"}.get(part, "blades")
        out[kind] = out.get(kind, 0.0) + float(np.mean(ts[k][sel]))
    out["window_s"] = [float(ts["t"][sel][0]), float(ts["t"][sel][-1])]
    return out


def _torques_over(ts: dict[str, np.ndarray], sel: np.ndarray) -> dict[str, float | None]:
    """The four screws' mean |mean torque| and the conveyor's |mean torque| over the rows ``sel``."""
    screws = [abs(float(np.mean(ts[f"screw{i}_torque"][sel]))) for i in range(1, 5) if f"screw{i}_torque" in ts]
    out: dict[str, float | None] = {"screw": float(np.mean(screws)) if screws else None}
    if "conveyor_torque" in ts:
        out["conveyor"] = abs(float(np.mean(ts["conveyor_torque"][sel])))
    return out


def part_forces(folder: Path, start: float) -> dict[str, float] | None:
    """Mean axial grain force (N, + forward) on each kind of machine part over the second half of
    the driven period (from ``start``, the rotors' start, s), summed over the four screws:
    ``tube``, ``drums``, ``noses``, ``blades``, ``conveyor``; None without ``grain.part_forces``."""
    got = _steady_window(folder, start)
    return None if got is None else _parts_over(*got)


def drive_torques(folder: Path, start: float) -> dict[str, float] | None:
    """Mean drive torque magnitudes (N m) over the same window as :func:`part_forces`: ``screw``,
    the mean over the four screws of each one's |mean torque| (their senses differ with
    handedness), and ``conveyor``; None without a timeseries."""
    got = _steady_window(folder, start)
    return None if got is None else _torques_over(*got)


def window_means(folder: Path, t0: float, t1: float) -> dict[str, Any]:
    """Means over the output rows with ``t0 <= t <= t1`` (s) of a run or rig-point folder: axial
    speed (m/s), slip, grain axial force (N), the part forces and drive torques as in
    :func:`part_forces` and :func:`drive_torques`; for comparing runs over one common window."""
    ts = read_timeseries(Path(folder) / "timeseries.csv")
    sel = (ts["t"] >= t0 - 1e-9) & (ts["t"] <= t1 + 1e-9)
    if not sel.any():
        raise ValueError(f"window_means: no output row of {folder} in [{t0}, {t1}] s")
    return {"name": Path(folder).name, "window_s": [float(ts["t"][sel][0]), float(ts["t"][sel][-1])],
            "speed_mps": float(np.mean(ts["axial_speed"][sel])), "slip": float(np.mean(ts["slip"][sel])),
            "grain_force_axial_N": float(np.mean(ts["grain_force_axial"][sel])) if "grain_force_axial" in ts else None,
            "parts_force_axial_N": _parts_over(ts, sel), "torque_Nm": _torques_over(ts, sel)}


def _num(v: Any) -> float | None:
    return None if v is None or (isinstance(v, float) and not math.isfinite(v)) else float(v)


def verdict(rec: dict[str, Any]) -> dict[str, Any]:
    """Against the paper at the run's rpm: speed ratio, slip difference, and whether both meet the goal."""
    if rec["rpm"] not in PAPER or rec["mean_speed_mps"] is None or rec["mean_slip"] is None:
        return {"speed_ratio": None, "slip_diff": None, "meets_goal": None}
    v, s = PAPER[rec["rpm"]]
    ratio = rec["mean_speed_mps"] / v
    diff = rec["mean_slip"] - s
    ok = (1.0 / SPEED_FACTOR <= ratio <= SPEED_FACTOR) and abs(diff) <= SLIP_POINTS
    return {"speed_ratio": ratio, "slip_diff": diff, "meets_goal": ok}


def build(run_folders: Iterable[Path], rig_files: Iterable[Path] = (), device_name: str | None = None) -> dict[str, Any]:
    """The whole record: the paper's values, each run (with its verdict) and the rig predictions."""
    runs = []
    for f in run_folders:
        rec = run_record(Path(f), device_name)
        rec.update(verdict(rec))
        runs.append(rec)
    rig = []
    for f in rig_files:
        r = json.loads(Path(f).read_text())
        rig.append({"source": Path(f).parent.name, "scene": r["scene"], "sets": r["sets"], "predictions": r["predictions"],
                    "points": [{k: p[k] for k in ("rpm", "slip", "axial_speed_mps", "force_axial_N", "net_axial_N", "bodies", "torque_Nm")}
                               for p in r["points"]]})
    return {"paper": [{"rpm": k, "mean_speed_mps": v, "mean_slip": s} for k, (v, s) in PAPER.items()], "runs": runs, "rig": rig}


def table(record: dict[str, Any]) -> str:
    """A Markdown table of the runs beside the paper."""
    head = ("| run | rpm | grain | d (mm) | G scale | drive | device | sim s | mean speed (m/s) | paper | ratio | mean slip | paper "
            "| steady speed |")
    rows = [head, "| " + " | ".join(["---"] * 14) + " |"]

    def f(v: Any, fmt: str) -> str:
        return "-" if v is None else format(v, fmt)

    for r in record["runs"]:
        v, s = PAPER.get(r["rpm"], (None, None))
        d = None if r["grain_diameter"] is None else r["grain_diameter"] * 1e3
        rows.append(f"| {r['name']} | {r['rpm']:g} | {r['grain']} | {f(d, '.0f')} | {f(r['shear_modulus_scale'], 'g')} | {r['drive']} | "
                    f"{r['device']} | {f(r['sim_s'], '.2f')} | {f(r['mean_speed_mps'], '.4f')} | {f(v, '.4f')} | "
                    f"{f(r.get('speed_ratio'), '.2f')} | {f(r['mean_slip'], '.3f')} | {f(s, '.3f')} | {f(r['steady_speed_mps'], '.4f')} |")
    return "\n".join(rows)


def plot_speeds(folders: Iterable[Path], png: Path, labels: Iterable[str] | None = None) -> None:
    """Axial speed (m/s) against time since the rotors' start (s), one line per run folder, beside
    the paper's mean speed at each rpm the runs use; written to ``png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folders = [Path(f) for f in folders]
    labels = list(labels) if labels is not None else [f.name for f in folders]
    fig, ax = plt.subplots(figsize=(7, 4))
    rpms = set()
    for f, lab in zip(folders, labels):
        sc = json.loads((f / "scene.json").read_text())
        start = float(sc["rotors"]["screws"].get("start", 0.0))
        rpms.add(float(sc["rotors"]["screws"]["rpm"]))
        ts = read_timeseries(f / "timeseries.csv")
        ax.plot(ts["t"] - start, ts["axial_speed"], label=lab)
    for rpm in sorted(rpms):
        if rpm in PAPER:
            ax.axhline(PAPER[rpm][0], ls="--", c="k", lw=1)
            ax.annotate(f"paper, {rpm:g} rpm", (0.0, PAPER[rpm][0]), textcoords="offset points", xytext=(4, 4), fontsize=8)
    ax.set_xlabel("time since the rotors started (s)")
    ax.set_ylabel("axial speed (m/s)")
    ax.set_xlim(left=-0.05)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)


def plot_rpm(record: dict[str, Any], png: Path, series: Iterable[tuple[str, list[str]]]) -> None:
    """Speed (m/s) against screw speed (rpm): the paper's mean speeds, and one line per
    ``(label, [run names])`` of ``record["runs"]``, each run at its steady speed (the second half of
    its drive; the mean where it has none), on log axes so that the paper's x3.49 over x1.67 reads
    as a slope; written to ``png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    by_name = {r["name"]: r for r in record["runs"]}
    fig, ax = plt.subplots(figsize=(6, 4))
    rpm = sorted(PAPER)
    ax.plot(rpm, [PAPER[k][0] for k in rpm], "k-o", label="paper (mean)")
    for label, names in series:
        missing = [n for n in names if n not in by_name]
        if missing:
            raise KeyError(f"plot_rpm: no run named {missing} in the record")
        rows = sorted((by_name[n] for n in names), key=lambda r: r["rpm"])
        v = [r["steady_speed_mps"] if r["steady_speed_mps"] is not None else r["mean_speed_mps"] for r in rows]
        ax.plot([r["rpm"] for r in rows], v, "-s", label=label)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xticks(rpm, [f"{k:g}" for k in rpm])
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("screw speed (rpm)")
    ax.set_ylabel("axial speed (m/s)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    plt.close(fig)

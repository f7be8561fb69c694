"""docs/experiments.md and its figures, regenerated from the runs' data.

``graindrill experiment report [RESULTS ...]`` merges each ``results.json`` (written by
``graindrill experiment single-factor|steering``) into ``docs/experiments_data.json``
(one entry per preset and experiment, replacing an older one), then writes the Markdown
report (:func:`render`, a pure function of that JSON, so a test can check that the
committed report is what its data gives) and the figures ``docs/experiments_*.png``.
"""

from __future__ import annotations

import json
import math
import os
import re
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from graindrill.experiments import text
from graindrill.experiments.groups import FACTORS
from graindrill.outputs import json_safe

DATA_FILE = "experiments_data.json"
REPORT_FILE = "experiments.md"
FIGURES = ("experiments_velocity.png", "experiments_slip.png", "experiments_displacement.png", "experiments_steering.png")
PRESET_ORDER = ("rft", "dem", "reference")
STYLE = {"rft": "-", "dem": "--", "reference": ":"}


def find_results(paths: Iterable[Path]) -> list[Path]:
    """``results.json`` files named directly or found under the given directories."""
    found: list[Path] = []
    for p in map(Path, paths):
        if p.is_file():
            found.append(p)
        elif p.is_dir():
            found += sorted(p.rglob("results.json"))
    return found


def slim(result: dict[str, Any]) -> dict[str, Any]:
    """A results.json without machine-local paths (what the committed data keeps)."""
    out = json.loads(json.dumps(result))
    for g in out["groups"]:
        g.pop("out_dir", None)
        g.setdefault("sets", out.get("sets", []))
        g.setdefault("stopped", None)
        if g.get("recording_file"):
            g["recording_file"] = Path(g["recording_file"]).name
    return out


def merge(data: dict[str, Any], results: Iterable[dict[str, Any]]) -> dict[str, Any]:
    """``data`` with each result's groups added (a group already there is replaced)."""
    runs = {(r["preset"], r["experiment"]): r for r in data.get("runs", [])}
    for res in results:
        res = slim(res)
        key = (res["preset"], res["experiment"])
        if key in runs:
            old = {g["name"]: g for g in runs[key]["groups"]}
            old.update({g["name"]: g for g in res["groups"]})
            res["groups"] = sorted(old.values(), key=lambda g: g["name"])
            res["batches"] = _merge_batches(runs[key].get("batches", []), res["batches"])
            res["sets"] = sorted({x for g in res["groups"] for x in g["sets"]})
        runs[key] = res
    order = {p: i for i, p in enumerate(PRESET_ORDER)}
    return {"runs": sorted(runs.values(), key=lambda r: (order.get(r["preset"], 9), r["experiment"]))}


def _merge_batches(old: list[dict[str, Any]], new: list[dict[str, Any]]) -> list[dict[str, Any]]:
    names = {n for b in new for n in b["groups"]}
    kept = [dict(b, groups=[n for n in b["groups"] if n not in names]) for b in old]
    return [b for b in kept if b["groups"]] + new


_NUMBER_LIST = re.compile(r"\[(\s*(?:-?[0-9][0-9.eE+-]*|null)(?:,\s*(?:-?[0-9][0-9.eE+-]*|null))*)\s*\]")


def write_data(path: Path, data: dict[str, Any]) -> None:
    """The data file: indented JSON with each list of numbers on one line; written atomically."""
    text_ = json.dumps(json_safe(data), indent=1, sort_keys=True)
    text_ = _NUMBER_LIST.sub(lambda m: "[" + ", ".join(x.strip() for x in m.group(1).split(",")) + "]", text_)
    tmp = Path(str(path) + ".tmp")
    tmp.write_text(text_ + "\n")
    os.replace(tmp, path)


def load_data(path: Path) -> dict[str, Any]:
    """The committed experiment data (empty if absent)."""
    return json.loads(Path(path).read_text()) if Path(path).is_file() else {"runs": []}


def groups_by(data: dict[str, Any]) -> dict[str, dict[str, dict[str, Any]]]:
    """preset -> group name -> group entry (both experiments)."""
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for run in data["runs"]:
        for g in run["groups"]:
            out.setdefault(run["preset"], {})[g["name"]] = dict(g, _run=run)
    return out


def render(data: dict[str, Any]) -> str:
    """The Markdown report, a pure function of the data."""
    return text.render(data, groups_by(data))


def figures(data: dict[str, Any], out_dir: Path) -> list[Path]:
    """Write the four figures into ``out_dir``; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by = groups_by(data)
    presets = [p for p in PRESET_ORDER if p in by]
    names = [n for ns in FACTORS.values() for n in ns]
    names = list(dict.fromkeys(names))
    paths = []
    for fig_name, key, ylabel in ((FIGURES[0], "speed_mps", "axial speed (m/s)"), (FIGURES[1], "slip", "slip rate")):
        fig, axes = plt.subplots(3, 3, figsize=(11, 8), sharex=True)
        for ax, name in zip(axes.flat, names):
            for p in presets:
                g = by[p].get(name)
                if g is None:
                    continue
                s = g["series"]
                if key == "speed_mps" and p != "rft":
                    ax.plot(s["t"], _nan(s["speed_raw_mps"]), color="0.8", lw=0.6)
                ax.plot(s["t"], _nan(s[key]), STYLE.get(p, "-"), label=p)
            g0 = next(by[p][name] for p in presets if name in by[p]) if any(name in by[p] for p in presets) else None
            ax.set_title(f"{name}: {g0['label']}" if g0 else name, fontsize=8)
            if key == "slip":
                ax.set_ylim(0.5, 1.1)
            ax.grid(alpha=0.3)
        for ax in axes[-1]:
            ax.set_xlabel("t (s)")
        for ax in axes[:, 0]:
            ax.set_ylabel(ylabel)
        _legend(axes.flat[0], 7)
        fig.suptitle(f"{ylabel} per group (filtered: Savitzky-Golay, 0.21 s; DEM raw in grey)", fontsize=10)
        fig.tight_layout()
        paths.append(_save(fig, out_dir / fig_name))
    fig, axes = plt.subplots(1, 4, figsize=(14, 3.6), sharey=True)
    for ax, factor in zip(axes, ("blade_height", "helix_angle", "screw_speed", "depth")):
        for i, name in enumerate(FACTORS[factor]):
            for p in presets:
                g = by[p].get(name)
                if g is not None:
                    ax.plot(g["series"]["t"], _nan(g["series"]["displacement_m"]), STYLE.get(p, "-"), color=f"C{i}",
                            label=f"{name} {p}: {g['label']}")
        if factor == "screw_speed":  # the paper's mean speeds (spec section 6) as lines from the drive start
            from graindrill.experiments.text import PAPER_SPEED

            for i, (rpm, (v, _)) in enumerate(PAPER_SPEED.items()):
                ax.plot([0.27, 3.27], [0.0, 3.0 * v], ":", color=f"C{i}", lw=1, label=f"paper mean speed, {rpm:g} rpm")
        ax.set_title(factor.replace("_", " "), fontsize=9)
        ax.set_xlabel("t (s)")
        ax.grid(alpha=0.3)
        _legend(ax, 5.5)
    axes[0].set_ylabel("displacement along the axis (m)")
    fig.tight_layout()
    paths.append(_save(fig, out_dir / FIGURES[2]))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for i, name in enumerate(list(FACTORS["steering"]) + ["g4"]):
        for p in presets:
            g = by[p].get(name)
            if g is None:
                continue
            s = g["series"]
            lab = f"{name} {p}: {g['label']}"
            axes[0].plot(s["t"], _nan(s["steering_deg"]), STYLE.get(p, "-"), color=f"C{i}", label=lab)
            axes[1].plot(_nan(s["lateral_m"]), _nan(s["displacement_m"]), STYLE.get(p, "-"), color=f"C{i}", label=lab)
    axes[0].set(xlabel="t (s)", ylabel="steering angle (deg, + towards screws 1/3)")
    axes[1].set(xlabel="lateral offset towards screws 1/3 (m)", ylabel="advance along the initial axis (m)")
    for ax in axes:
        ax.grid(alpha=0.3)
        _legend(ax, 6)
    fig.suptitle("steering: angle in the plane of turning, and the trajectory in that plane (g4: straight, same bed)", fontsize=9)
    fig.tight_layout()
    paths.append(_save(fig, out_dir / FIGURES[3]))
    plt.close("all")
    return paths


def _legend(ax: Any, size: float) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=size)


def _nan(values: list[float | None]) -> list[float]:
    return [math.nan if v is None else v for v in values]


def _save(fig: Any, path: Path) -> Path:
    fig.savefig(path, dpi=110)
    return path


def batch_benchmarks(docs: Path) -> dict[str, Any]:
    """``docs/bench/bench_batch_<device>.json`` (scripts/bench_batch.py) by device kind, for the report's batching section."""
    out = {}
    for path in sorted((Path(docs) / "bench").glob("bench_batch_*.json")):
        d = json.loads(path.read_text())
        out[path.stem.removeprefix("bench_batch_")] = {k: d.get(k) for k in ("device", "name", "host", "diameter_m", "sim_s",
                                                                              "steps", "grain_substeps", "results")}
    return out


def report(results: Iterable[Path] = (), docs: Path = Path("docs"), make_figures: bool = True) -> list[Path]:
    """Merge ``results`` into the data file in ``docs``, then write the report and figures."""
    docs = Path(docs)
    data_path = docs / DATA_FILE
    data = load_data(data_path)
    found = find_results(results)
    bench = batch_benchmarks(docs)
    if found or bench != data.get("batch_bench", {}):
        if found:
            data = merge(data, [json.loads(p.read_text()) for p in found])
        data["batch_bench"] = bench
        write_data(data_path, data)
    (docs / REPORT_FILE).write_text(render(data))
    written = [data_path, docs / REPORT_FILE]
    if make_figures:
        written += figures(data, docs)
    return written

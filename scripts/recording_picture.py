"""Render docs/recording.png from a Rerun recording's own contents (read back with RrdReader).

    python scripts/recording_picture.py [--rrd FILE] [--png docs/recording.png]

Without ``--rrd`` it first records a short coarse-grain run (the default scene with 45 mm
grain in a 0.4 m bin, 0.5 s: the screws start at 0.27 s) into a temporary folder. The
picture: left, the last frame in 3-D (machine meshes placed by their Transform3D, the
back half of the grain points with their recorded colours, bin outline, trajectory, grain
force arrows); right, three of the recorded time series. Needs matplotlib (``pip install
".[docs]"``), which graindrill itself does not.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SCENE = ["default", "--set", "grain.diameter=0.045", "--set", "grain.size=[0.4,0.4]", "--set", "grain.height=0.85",
         "--set", "duration=0.5", "--set", "output.interval=0.005"]


def record(out: Path) -> Path:
    """Run the short scene with the recording on; returns the .rrd path."""
    from graindrill.cli import main

    os.environ.setdefault("GRAINDRILL_CACHE", str(out / "cache"))
    rrd = out / "run.rrd"
    if main(["run", *SCENE, "--out", str(out / "o"), "--rrd", str(rrd), "--quiet"]) != 0:
        sys.exit("the recording run failed")
    return rrd


def rotation_xyzw(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion given x, y, z, w (Rerun's order)."""
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def static_value(batches: list, component: str):
    """The value of a static component of an entity (None if absent)."""
    for b in batches:
        if "step" not in b.schema.names and component in b.schema.names:
            return b.column(component).to_pylist()[0]
    return None


def step_seconds(batches: list) -> dict[int, float]:
    """step -> sim_time (s) of an entity's temporal rows (sim_time is a duration in ns)."""
    out: dict[int, float] = {}
    for b in batches:
        if "sim_time" in b.schema.names:
            ns = b.column("sim_time").cast("int64").to_pylist()
            out.update({int(k): v * 1e-9 for k, v in zip(b.column("step").to_pylist(), ns)})
    return out


def render(rrd: Path, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from graindrill.recording import frames, read_rrd

    d = read_rrd(rrd)
    fig = plt.figure(figsize=(11, 6.2), dpi=80)
    ax = fig.add_subplot(1, 2, 1, projection="3d", computed_zorder=False)
    # grain: last frame, back half (y > 0) so the machine in front of it stays visible
    if "/world/grain" in d:
        step, pos = frames(d["/world/grain"], "Points3D:positions")[-1]
        col = dict(frames(d["/world/grain"], "Points3D:colors"))[step]
        pos = np.array(pos)
        rgba = np.array([[(c >> 24) & 255, (c >> 16) & 255, (c >> 8) & 255, c & 255] for c in col]) / 255.0
        back = pos[:, 1] > 0.0
        ax.scatter(pos[back, 0], pos[back, 1], pos[back, 2], c=rgba[back], s=14, depthshade=False, zorder=1)
    if "/world/bin" in d:
        for strip in static_value(d["/world/bin"], "LineStrips3D:strips") or []:
            s = np.array(strip)
            ax.plot(s[:, 0], s[:, 1], s[:, 2], color="0.55", lw=0.6, zorder=0)
    for ent in sorted(e for e in d if e.startswith("/world/machine/")):
        v = np.array(static_value(d[ent], "Mesh3D:vertex_positions"))
        f = np.array(static_value(d[ent], "Mesh3D:triangle_indices"))
        color = static_value(d[ent], "Mesh3D:albedo_factor")
        c = color[0] if isinstance(color, list) else color
        rgb = [((c >> 24) & 255) / 255, ((c >> 16) & 255) / 255, ((c >> 8) & 255) / 255]
        step, t = frames(d[ent], "Transform3D:translation")[-1]
        q = dict(frames(d[ent], "Transform3D:quaternion"))[step][0]
        w = v @ rotation_xyzw(np.array(q)).T + np.array(t[0])
        tri = w[f]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-30
        shade = 0.35 + 0.65 * np.abs(n @ np.array([-0.3, -0.8, 0.5]) / np.linalg.norm([-0.3, -0.8, 0.5]))
        ax.add_collection3d(Poly3DCollection(tri, facecolors=np.clip(shade[:, None] * rgb, 0, 1), edgecolor="none", zorder=2))
    if "/world/trajectory" in d:
        tr = np.array(frames(d["/world/trajectory"], "LineStrips3D:strips")[-1][1][0])
        ax.plot(tr[:, 0], tr[:, 1], tr[:, 2], color="tab:red", lw=2, zorder=3)
    if "/world/grain_force" in d:
        step, vec = frames(d["/world/grain_force"], "Arrows3D:vectors")[-1]
        org = np.array(dict(frames(d["/world/grain_force"], "Arrows3D:origins"))[step])
        vec = np.array(vec)
        ax.quiver(org[:, 0], org[:, 1], org[:, 2], vec[:, 0], vec[:, 1], vec[:, 2], color="magenta", lw=1.5, zorder=4)
    ax.set_xlim(-0.25, 0.25)
    ax.set_ylim(-0.25, 0.25)
    ax.set_zlim(0.0, 0.9)
    ax.set_box_aspect((0.5, 0.5, 0.9))
    ax.view_init(elev=18, azim=-75)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    t_end = frames(d["/world/machine/shell"], "Transform3D:translation")[-1][0]
    ax.set_title(f"{rrd.name}: last frame (step {t_end}); grain coloured by speed")
    plots = [("/timeseries/motion/axial_speed", "axial speed (m/s)"),
             ("/timeseries/rotor_speed/screw1_rpm", "screw 1 speed (rpm)"),
             ("/timeseries/grain/grain_force_axial", "grain force, axial (N)")]
    seconds = step_seconds(d["/world/machine/shell"])
    for i, (ent, label) in enumerate(plots):
        a = fig.add_subplot(len(plots), 2, 2 * i + 2)
        if ent in d:
            rows = frames(d[ent], "Scalars:scalars")
            a.plot([seconds[r[0]] for r in rows], [r[1][0] for r in rows], color="tab:blue", lw=1.2)
        a.set_ylabel(label, fontsize=9)
        a.grid(alpha=0.3)
        if i == len(plots) - 1:
            a.set_xlabel("sim_time (s)")
    fig.suptitle("graindrill Rerun recording, rendered from the .rrd's contents", fontsize=11)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png)
    print(f"wrote {png} ({png.stat().st_size / 1024:.0f} KB) from {rrd}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--rrd", default=None, help="render this recording instead of recording a short run")
    p.add_argument("--png", default=str(ROOT / "docs" / "recording.png"))
    args = p.parse_args()
    if args.rrd:
        render(Path(args.rrd), Path(args.png))
        return
    with tempfile.TemporaryDirectory(prefix="graindrill-picture-") as tmp:
        render(record(Path(tmp)), Path(args.png))


if __name__ == "__main__":
    main()

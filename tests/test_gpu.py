"""CUDA runs the same kernels as the CPU and gets the same answers (run on a GPU: -m gpu).

- grain step: a lattice bed stepped 200 times on CPU and on CUDA (float64 both, no
  re-sort): positions agree to 1e-9 m (floating-point order differs only in atomics-free
  gathers, so the trajectories stay together over a short run);
- graph replay equals eager stepping on CUDA;
- the coupled drilling step (C backend, CUDA grain) gives the same machine motion as the
  CPU grain within 1e-6 m over 20 MuJoCo steps.
"""

from __future__ import annotations

import numpy as np
import pytest

wp = pytest.importorskip("warp")

pytestmark = pytest.mark.gpu


def _cuda() -> bool:
    wp.init()
    return wp.is_cuda_available()


needs_cuda = pytest.mark.skipif(not _cuda(), reason="no CUDA device")


def _bed_run(device: str, steps: int, graph: bool) -> np.ndarray:
    from graindrill.grain.bed import lattice_bed
    from graindrill.grain.materials import soybean_table
    from graindrill.grain.solver import DemSolver
    from graindrill.grain.state import GrainState

    x, r, box = lattice_bed(2000, spread=0.0, seed=1)
    table = soybean_table()
    a = GrainState.from_numpy(x, r, density=table.materials[0].density, precision="float64", device=device)
    b = a.twin()
    sol = DemSolver(DemSolver.Config(precision="float64", device=device, reorder=False), table, box, a)
    out = sol.simulate(a, b, steps, graph=graph)
    return out.to_numpy()["x"]


@needs_cuda
def test_grain_step_cuda_matches_cpu():
    cpu = _bed_run("cpu", 200, graph=False)
    gpu = _bed_run("cuda", 200, graph=False)
    assert np.max(np.abs(cpu - gpu)) < 1e-9


@needs_cuda
def test_graph_replay_matches_eager():
    eager = _bed_run("cuda", 200, graph=False)
    graph = _bed_run("cuda", 200, graph=True)
    assert np.max(np.abs(eager - graph)) < 1e-12


@needs_cuda
def test_coupled_step_cuda_matches_cpu(tmp_path, monkeypatch):
    from graindrill.scene import scene_from_dict
    from graindrill.simulation import Simulation

    monkeypatch.setenv("GRAINDRILL_CACHE", str(tmp_path))
    base = {"duration": 0.004, "pose": {"pitch_deg": -90.0, "depth": 0.02},
            "rotors": {"screws": {"rpm": 300.0}, "conveyor": {"rpm": 420.0}},
            "physics": {"timestep": 2e-4}, "effects": {"grain": "dem"},
            "grain": {"diameter": 0.03, "size": [0.45, 0.45], "height": 0.85, "shear_modulus_scale": 0.01, "precision": "float64"}}
    runs = {}
    for device in ("cpu", "cuda"):
        d = dict(base, physics=dict(base["physics"], device=device))
        sim = Simulation(scene_from_dict(d))
        for _ in range(20):
            sim.step()
        sim.backend.sync()
        runs[device] = sim.data.qpos.copy()
    assert np.max(np.abs(runs["cpu"] - runs["cuda"])) < 1e-6


@needs_cuda
def test_mujoco_warp_cuda_matches_c_on_rigid_scene(tmp_path):
    """Rotors spun up in free fall: MuJoCo-Warp on CUDA against MuJoCo C (tolerances as in
    tests/test_backends.py)."""
    from graindrill.outputs import read_timeseries
    from graindrill.scene import load_scene
    from graindrill.simulation import Simulation

    cols = {}
    for backend, device in (("mujoco_c", "cpu"), ("mujoco_warp", "cuda")):
        scene = load_scene("free_fall", [f'physics.backend="{backend}"', f'physics.device="{device}"', "duration=0.6"])
        Simulation(scene).run(tmp_path / backend, progress=False)
        cols[backend] = {k: np.asarray(v) for k, v in read_timeseries(tmp_path / backend / "timeseries.csv").items()}
    c, w = cols["mujoco_c"], cols["mujoco_warp"]
    for r in ("screw1", "screw2", "screw3", "screw4", "conveyor"):
        np.testing.assert_allclose(w[f"{r}_rpm"], c[f"{r}_rpm"], rtol=5e-3, atol=0.5)
    for k in ("qw", "qx", "qy", "qz"):
        np.testing.assert_allclose(w[k], c[k], atol=1e-4)

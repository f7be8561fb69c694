"""The ``far_field`` effect (:mod:`graindrill.coupling.far_field`) against hand computations:

- the top-layer weights: one share per column of one diameter, split between the particles
  within ``layer`` diameters of the column's top, summing to the loaded area;
- the overburden on free particles (zero gravity, no walls, no contacts): each loaded
  particle accelerates downwards at ``p w_i / m_i``, and the energy guard counts the
  pressure's work as the kinetic energy it gives them.

(The far field on a settled bed under the buried machine is the stability suite's deep-bed
case, marked slow.)
"""

from __future__ import annotations

import numpy as np
import pytest

from graindrill.coupling.far_field import top_layer_weights


def test_top_layer_weights_share_each_column_and_sum_to_the_area():
    """3 x 4 columns (d = 0.25 m, exact in binary) of two layers: only the upper one is loaded
    (layer 0.5 d), area / 12 each; a 13th particle 0.2 d below a column's top shares its column."""
    d = 0.25
    r = 0.5 * d
    xs, ys = np.meshgrid(np.arange(3) * d, np.arange(4) * d, indexing="ij")
    top = np.stack([xs.ravel(), ys.ravel(), np.full(12, r + d)], axis=1)
    x = np.vstack([top - [0.0, 0.0, d], top])
    w = top_layer_weights(x, np.full(24, r), area=1.2, layer=0.5)
    assert np.all(w[:12] == 0.0)
    assert w[12:] == pytest.approx(np.full(12, 0.1), rel=1e-12)
    x2 = np.vstack([x, top[:1] - [0.0, 0.0, 0.2 * d]])
    w2 = top_layer_weights(x2, np.full(25, r), area=1.2, layer=0.5)
    assert w2.sum() == pytest.approx(1.2, rel=1e-12)
    assert w2[12] == pytest.approx(0.05, rel=1e-12) and w2[24] == pytest.approx(0.05, rel=1e-12)
    assert w2[13:24] == pytest.approx(np.full(11, 0.1), rel=1e-12)


def test_overburden_accelerates_free_particles_and_its_work_is_counted(tmp_path):
    """Nine particles (d = 10 mm, 30 mm apart: no contacts) 0.5 m above the machine, zero
    gravity, rotors still, ``far_field.pressure`` = 10 Pa at once (ramp 0): every particle is in
    the top layer of its own column, so ``w = A / 9`` with ``A`` = (span + d)^2, and between two
    times its vertical speed changes by ``-p w dt / m`` (float64: to 1e-12). The energy guard's
    account closes: the kinetic energy gained equals the far-field work it integrates (within
    1 %). Measured: speed change to 4e-15; KE 9.368e-5 J against work 9.396e-5 J (0.3 %: the
    work's trapezoid between checks)."""
    from graindrill.scene import scene_from_dict
    from graindrill.simulation import Simulation

    n, gap, rad, p = 3, 0.03, 0.005, 10.0
    gx = (np.arange(n) - 1) * gap
    X, Y = np.meshgrid(gx, gx, indexing="ij")
    x = np.stack([X.ravel(), Y.ravel(), np.full(n * n, 0.5)], axis=1)
    np.savez(tmp_path / "free.npz", x=x, radius=np.full(n * n, rad))
    still = {"rpm": 0.0}
    scene = scene_from_dict({
        "name": "far_field_free", "duration": 0.05, "rotors": {"screws": still, "conveyor": still},
        "physics": {"timestep": 5e-4, "gravity": [0.0, 0.0, 0.0]}, "effects": {"grain": "dem", "far_field": True},
        "far_field": {"pressure": p, "ramp": 0.0}, "guards": {"every": 1},
        "grain": {"bin": "none", "particles": str(tmp_path / "free.npz"), "shear_modulus_scale": 0.01, "precision": "float64"}})
    sim = Simulation(scene)
    grain, far = sim.effects
    area = (2 * gap + 2 * rad) ** 2
    assert far.area == pytest.approx(area, rel=1e-12) and far.n_loaded == n * n
    m = grain.state.to_numpy(order="index")["mass"]
    sim.step()  # the load acts from the first step: one step gives its full impulse
    v0 = grain.state.to_numpy(order="index")["v"].copy()
    one = -p * (area / (n * n)) * sim.model.opt.timestep / m
    assert v0[:, 2] == pytest.approx(one, rel=1e-12)
    steps = 40
    for _ in range(steps):
        sim.step()
    s = grain.state.to_numpy(order="index")
    dv = s["v"] - v0
    expected = -p * (area / (n * n)) * steps * sim.model.opt.timestep / s["mass"]
    assert dv[:, 2] == pytest.approx(expected, rel=1e-12)
    assert np.abs(dv[:, :2]).max() < 1e-12 * np.abs(expected).max()
    e = grain.guard.last
    ke = 0.5 * float(np.sum(s["mass"] * np.sum(s["v"] ** 2, axis=1)))
    assert e["ke_grain"] == pytest.approx(ke, rel=1e-9)
    assert e["work_far_field"] > 0 and e["ke_grain"] == pytest.approx(e["work_far_field"], rel=0.01)
    assert abs(e["excess"]) < 0.01 * e["work_far_field"]

"""The ``far_field`` effect: an overburden pressure on the bed's top layer, standing in for grain above.

A deep bed (the machine 2 m under the surface) costs particles in proportion to its depth;
what the grain above does to the grain around the machine is, to first order, to press on
it. This effect loads the top layer of the ``dem`` bed with the pressure ``p`` of the grain
it replaces: ``p = bulk_density * |g| * depth`` (hydrostatic: an upper bound, the Janssen
wall-friction arch of a real bin carries part of it), or ``far_field.pressure``.

Top layer: the bed's free surface is cut into square columns one mean diameter wide; in
each, the particles whose tops lie within ``layer`` diameters of the column's highest top
carry that column's area equally. The weights are scaled so that they sum to the bin's
floor area, so the total downward (-z) force is exactly ``p * A``. The set of loaded
particles is chosen once, at the start; the pressure ramps up linearly over ``ramp``
seconds (no shock wave) and then stays.

Per DEM substep, a contact-provider kernel adds ``-p w_i e_z`` to each loaded particle's
external force. The pressure sits in a one-element device array written once per MuJoCo
step, so CUDA graphs of the substeps see its changes. Its work (a driver for the energy
guard) is ``sum w_i p dz_i``, integrated at each guard check from ``sum w_i z_i``.
"""

import functools
import math
from typing import Any

import numpy as np
import warp as wp

from graindrill.effects import Effect, EffectContext, ParticleGrainModel
from graindrill.errors import InputError
from graindrill.parallel import OFFSET


@functools.cache
def load_kernel(scalar: Any) -> Any:
    """The overburden kernel for one scalar type: ``force_ext[i] -= (0, 0, load[i] p)`` (N) for
    grains with a positive load weight (m^2), ``p`` (Pa) read from a one-element array."""
    vec3 = wp.types.vector(3, scalar)

    @wp.kernel(module="unique", enable_backward=False)
    def apply_load(offset: int, load_in: wp.array(dtype=scalar), p_in: wp.array(dtype=scalar), force_ext_out: wp.array(dtype=vec3)):
        i = wp.tid() + offset
        w = load_in[i]
        if w > scalar(0.0):
            force_ext_out[i] = force_ext_out[i] - vec3(scalar(0.0), scalar(0.0), w * p_in[0])

    return apply_load


def top_layer_weights(x: np.ndarray, radius: np.ndarray, area: float, layer: float) -> np.ndarray:
    """Area weights (m^2, summing to ``area``) of the particles in the top layer of each
    column (one mean diameter square) of a bed at positions ``x`` (N, 3) with radii (N,)."""
    w = np.zeros(len(x))
    if not len(x):
        return w
    d = 2.0 * float(radius.mean())
    top = x[:, 2] + radius
    cols = np.floor((x[:, :2] - x[:, :2].min(axis=0)) / d).astype(np.int64)
    key = cols[:, 0] * (int(cols[:, 1].max()) + 1) + cols[:, 1]
    uniq, inv = np.unique(key, return_inverse=True)
    col_top = np.full(len(uniq), -np.inf)
    np.maximum.at(col_top, inv, top)
    sel = top >= col_top[inv] - layer * d
    per_col = np.bincount(inv[sel], minlength=len(uniq))
    w[sel] = 1.0 / per_col[inv[sel]]
    return w * (area / w.sum())


class FarFieldEffect(Effect):
    """Overburden pressure on the top layer of the ``dem`` bed (scene ``effects.far_field = true``)."""

    name = "far_field"

    def __init__(self, scene: Any, ctx: EffectContext) -> None:
        super().__init__(scene, ctx)
        self.cfg = scene.far_field
        self.columns = ("far_field_pressure",)
        self.p_now = 0.0
        self.work = 0.0

    def attach(self, ctx: EffectContext) -> None:
        """Pick the loaded particles and join the dem bed's solver as a contact provider."""
        grain = ctx.effect(ParticleGrainModel)
        if grain is None:
            raise InputError("effects.far_field", True, "false unless effects.grain is 'dem'")
        self.grain = grain
        cfg, sol, state = self.cfg, grain.solver, grain.state
        g = float(np.linalg.norm(ctx.scene.physics.gravity))
        rho = cfg.bulk_density
        if rho is None:
            phi = float(grain.bed_info.get("packing_fraction", math.nan))
            rho = (phi if math.isfinite(phi) and phi > 0 else 0.6) * float(sol.table.materials[0].density)
        self.bulk_density = rho
        self.pressure = cfg.pressure if cfg.pressure is not None else rho * g * cfg.depth
        host = state.to_numpy(order="index")
        bin_ = sol.bin
        if bin_ is not None:
            area = bin_.floor_area()
        else:
            span = host["x"][:, :2].max(axis=0) - host["x"][:, :2].min(axis=0) if state.n else np.zeros(2)
            area = float(np.prod(span + 2.0 * host["radius"].mean())) if state.n else 0.0
        self.area = area
        weights = top_layer_weights(host["x"], host["radius"], area, cfg.layer)
        self.n_loaded = int((weights > 0).sum())
        fdt = np.float32 if sol.config.precision == "float32" else np.float64
        dev = sol.device
        self.load = wp.array(weights.astype(fdt), dtype=sol.scalar, device=dev)
        self._scr = wp.zeros(max(state.n, 1), dtype=sol.scalar, device=dev)
        self.p_dev = wp.zeros(1, dtype=sol.scalar, device=dev)
        self._kernel = load_kernel(sol.scalar)
        sol.providers.append(self)
        grain.guard.load = self.load
        grain.guard.load_work = self._work
        self._z_prev: float | None = None
        self._p_prev = 0.0

    # ---- contact provider ----
    def apply(self, solver: Any, state: Any, dt: float) -> None:
        if state.n:
            solver.launch(self._kernel, state.n, inputs=[OFFSET, self.load, self.p_dev], outputs=[state.force_ext])

    def reorder(self, solver: Any, new_to_old: wp.array, old_to_new: wp.array) -> None:
        solver.launch(solver.kn.gather_scalar, solver.n, inputs=[OFFSET, new_to_old, self.load], outputs=[self._scr])
        wp.copy(self.load, self._scr, count=solver.n)

    # ---- stepping ----
    def pressure_at(self, t: float) -> float:
        """Pressure at time ``t``, Pa (linear ramp from 0 over ``far_field.ramp``)."""
        ramp = self.cfg.ramp
        return self.pressure if ramp <= 0.0 else self.pressure * min(1.0, t / ramp)

    def prepare(self, ctx: EffectContext) -> None:
        """Set this step's pressure (at the step's midpoint) before any ``before_step``: the grain's
        substeps, which run in the dem effect's ``before_step``, feel it in the same step."""
        p = self.pressure_at(ctx.time + 0.5 * ctx.model.opt.timestep)
        if p != self.p_now:
            self.p_dev.fill_(p)
            self.p_now = p

    def _work(self, load_z: float) -> float:
        """Work of the pressure so far, J, from ``sum w_i z_i`` now (trapezoid in p between calls)."""
        if self._z_prev is not None:
            self.work += 0.5 * (self._p_prev + self.p_now) * (self._z_prev - load_z)
        self._z_prev, self._p_prev = load_z, self.p_now
        return self.work

    def add_columns(self, ctx: EffectContext, row: dict[str, float]) -> None:
        row["far_field_pressure"] = self.p_now

    def summary(self) -> dict[str, Any]:
        return {"far_field": {"pressure_pa": self.pressure, "bulk_density": self.bulk_density, "area_m2": self.area,
                              "loaded_particles": self.n_loaded, "work_J": self.work}}

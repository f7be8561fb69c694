"""Surface elements of the ``rft`` grain model, from the one source of geometry.

Each part's watertight body-frame mesh (:mod:`graindrill.machine.geometry`) gives its
triangles; those in contact with the outer pile are kept (see :func:`outer_pile_mask`), and
the two triangles of each quad of the mesh (the meshes split every quad ``(a, b, c, d)`` into
``(a, b, c)`` and ``(a, c, d)``) are merged into one element when their normals agree: area
the sum, centroid the area-weighted mean, normal the normalised area-weighted sum. The
element's stress is evaluated at its centroid, so a quad is sampled once instead of twice;
the RFT stress is linear in depth and the rigid-body velocity is linear across an element,
so the error is in the stress's dependence on direction only (docs/rft.md, element count).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from graindrill.machine import geometry
from graindrill.machine.params import ROTOR_NAMES, MachineParams

#: two triangles of a quad are merged when their normals are within this angle
MERGE_MAX_ANGLE_DEG = 30.0


@dataclasses.dataclass(frozen=True, eq=False)
class Elements:
    """Surface elements (body frame): centroid (N,3) m, outward unit normal (N,3), area (N,) m^2,
    MuJoCo body id (N,)."""

    centroid: np.ndarray
    normal: np.ndarray
    area: np.ndarray
    body: np.ndarray


def triangles(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centroids (F,3), outward unit normals (F,3) and areas (F,) of a mesh's triangles."""
    c, n, a, _ = _triangles(vertices, faces)
    return c, n, a


def _triangles(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    cr = np.cross(b - a, c - a)
    area2 = np.linalg.norm(cr, axis=1)
    ok = area2 > 1e-14
    return (a + b + c)[ok] / 3.0, cr[ok] / area2[ok, None], 0.5 * area2[ok], faces[ok]


def quad_pairs(faces: np.ndarray, normal: np.ndarray, max_angle_deg: float = MERGE_MAX_ANGLE_DEG) -> np.ndarray:
    """Index pairs (P, 2) of triangles ``(a, b, c)``, ``(a, c, d)`` (one quad of the mesh) whose
    normals are within ``max_angle_deg``; each triangle in at most one pair."""
    second = {(int(f[0]), int(f[1])): i for i, f in enumerate(faces)}
    used = np.zeros(len(faces), bool)
    cos_max = math.cos(math.radians(max_angle_deg))
    pairs = []
    for i, f in enumerate(faces):
        k = second.get((int(f[0]), int(f[2])))
        if k is None or k == i or used[i] or used[k] or faces[k][1] != f[2]:
            continue
        if float(normal[i] @ normal[k]) < cos_max:
            continue
        used[i] = used[k] = True
        pairs.append((i, k))
    return np.array(pairs, dtype=int).reshape(-1, 2)


def merge_quads(c: np.ndarray, n: np.ndarray, a: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge the quad pairs of :func:`quad_pairs` among these triangles (centroids ``c``,
    normals ``n``, areas ``a``, vertex indices ``faces``); unpaired triangles stay."""
    pairs = quad_pairs(faces, n)
    single = np.ones(len(a), bool)
    single[pairs.ravel()] = False
    i, k = pairs[:, 0], pairs[:, 1]
    am = a[i] + a[k]
    cm = (a[i, None] * c[i] + a[k, None] * c[k]) / am[:, None]
    nm = a[i, None] * n[i] + a[k, None] * n[k]
    nm /= np.linalg.norm(nm, axis=1)[:, None]
    return np.concatenate([c[single], cm]), np.concatenate([n[single], nm]), np.concatenate([a[single], am])


def outer_pile_mask(p: MachineParams, body: str, c: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Which elements (body frame centroids ``c``, normals ``n``) touch the outer pile (see
    :mod:`graindrill.rft.effect`): not the shell's inner wall, nothing of the conveyor inside
    the bore, not the screws' cavity walls, not the blades' inner bands (on the drum)."""
    rad = np.hypot(c[:, 1], c[:, 2])
    if body == "shell":
        n_rad = (n[:, 1] * c[:, 1] + n[:, 2] * c[:, 2]) / np.maximum(rad, 1e-12)
        return ~((n_rad < -0.5) & (rad < 0.5 * (p.shell_inner_radius + p.shell_outer_radius)))
    if body == "conveyor":
        return ~((rad < p.shell_inner_radius) & (np.abs(c[:, 0]) < 0.5 * p.shell_length))
    lay = geometry.screw_layout(p)
    x = c[:, 0]
    prof = np.where(x <= lay.x_front, p.drum_radius, geometry.nose_radius(p, np.clip(x, lay.x_front, lay.x_tip)))
    cavity = (x > lay.x_rear + 0.5 * p.drum_wall) & (x < lay.x_tip) & (rad < prof - 0.5 * p.drum_wall)
    # the blades' inner bands lie on the drum, facing its axis: welded to it, not in the pile
    n_rad = (n[:, 1] * c[:, 1] + n[:, 2] * c[:, 2]) / np.maximum(rad, 1e-12)
    on_drum = (n_rad < -0.5) & (rad < p.drum_radius + 0.5 * p.drum_wall)
    return ~(cavity | on_drum)


def machine_elements(p: MachineParams, body_ids: dict[str, int], segments: int = 16, max_edge: float = 0.05,
                     merge: bool = False) -> Elements:
    """The machine's surface elements in contact with the outer pile, grouped by body:
    ``segments`` per circle and per blade turn, straight profile edges of at most ``max_edge``
    (m), each quad's two triangles merged if ``merge``."""
    res = geometry.MeshResolution(segments=segments, blade_segments_per_turn=segments, blade_radial=1,
                                  nose_segments=max(2, segments // 4), max_edge=max_edge)
    solids = geometry.solids(p, res)
    cs, ns, areas, bodies = [], [], [], []
    for name in ("shell", *ROTOR_NAMES):
        for part in solids[name].parts:
            c, n, a, f = _triangles(np.asarray(part.vertices, float), np.asarray(part.faces, np.int64))
            keep = outer_pile_mask(p, name, c, n)
            c, n, a, f = c[keep], n[keep], a[keep], f[keep]
            if merge:
                c, n, a = merge_quads(c, n, a, f)
            cs.append(c)
            ns.append(n)
            areas.append(a)
            bodies.append(np.full(len(a), body_ids[name], np.int32))
    return Elements(np.concatenate(cs), np.concatenate(ns), np.concatenate(areas), np.concatenate(bodies))

"""Stage 1's decomposition error: how far an object's convex hulls depart from its
mesh, as lengths (metres).

The simulation sees an object as its hulls, and MuJoCo makes the contacts of a
hand with each hull apart; the grasp's fingers rest where the real surface is.
Three lengths say where the two differ (docs/method.md 2):

- ``inside_m``: the deepest a point of the mesh's surface lies inside one hull (its
  least distance to that hull's faces). A hull that fills a cavity (a mug's inside,
  the gap of its handle) buries the cavity's real surface in solid: a finger resting
  on it presses that far into the hull.
- ``outside_m``: the farthest a point of the hulls' outer surface (the boundary of
  their union) stands off the mesh. A hull that bridges a concavity puts a surface
  where the object has none: a finger is stopped that far short of it.
- ``uncovered_m``: the farthest a point of the mesh's surface lies outside every hull
  (hulls simplified to fewer vertices cut corners off): a finger there touches
  nothing (a lower bound: the distance to the nearest hull's face planes).

Each is a quantile of the distances at points drawn over the surfaces
(area-weighted, a fixed count and seed: the same mesh and hulls give the same
numbers), ``decompose.object.accuracy.quantile`` in the stage.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from forcelabel.labelling.hulls import Hull


@dataclass(frozen=True)
class HullError:
    """The decomposition error of one object (metres): see the module's docstring."""

    inside_m: float
    outside_m: float
    uncovered_m: float

    @property
    def worst_m(self) -> float:
        """The largest of the three (m)."""
        return max(self.inside_m, self.outside_m, self.uncovered_m)


def hull_planes(hulls: list[Hull]) -> list[np.ndarray]:
    """Each hull's face planes (f, 4): outward unit normal and offset, so that
    ``points @ n + d`` is a point's signed distance (m) to the plane, < 0 inside."""
    from scipy.spatial import ConvexHull

    return [ConvexHull(np.asarray(v, dtype=np.float64)).equations for v, _ in hulls]


def _plane_distances(points: np.ndarray, planes: list[np.ndarray]) -> np.ndarray:
    """For each point (n, 3) m and hull, the most of its signed distances to that
    hull's face planes (n, H): < 0 inside the hull (minus its depth), > 0 outside."""
    return np.stack([(points @ p[:, :3].T + p[:, 3]).max(axis=1) for p in planes], axis=1)


#: A point of a hull's surface this close to another hull (m) or inside it is not on
#: the union's surface: CoACD's cut faces, which two pieces share across a gap of some
#: micrometres (16 um seen on the demo bottle).
_SHARED_FACE_M = 1e-4


def _union_surface(hulls: list[Hull], planes: list[np.ndarray], n_points: int, seed: int) -> np.ndarray:
    """Points (k, 3) m on the surface of the hulls' union: ``n_points`` drawn over the
    hulls' faces (area-weighted), those inside or on another hull (its ``planes``,
    :func:`hull_planes`; within :data:`_SHARED_FACE_M`) dropped."""
    import trimesh

    meshes = [trimesh.Trimesh(np.asarray(v, dtype=np.float64), np.asarray(f), process=False) for v, f in hulls]
    areas = np.array([m.area for m in meshes])
    counts = np.floor(n_points * areas / areas.sum()).astype(int)
    counts[np.argmax(areas)] += n_points - counts.sum()
    rng = np.random.default_rng(seed)
    points, owner = [], []
    for h, (m, k) in enumerate(zip(meshes, counts)):
        if k:
            points.append(np.asarray(trimesh.sample.sample_surface(m, int(k), seed=rng)[0]))
            owner.append(np.full(int(k), h))
    points, owner = np.concatenate(points), np.concatenate(owner)
    signed = _plane_distances(points, planes)
    signed[np.arange(len(points)), owner] = np.inf
    return points[signed.min(axis=1) > _SHARED_FACE_M]


def hull_error(vertices: np.ndarray, faces: np.ndarray, hulls: list[Hull], n_points: int,
               quantile: float = 1.0, seed: int = 0) -> HullError:
    """The decomposition error of ``hulls`` against the mesh (vertices (V, 3) m, faces
    (F, 3)): each of its lengths the ``quantile`` (1: the largest) of the distances at
    ``n_points`` points drawn over the mesh's surface, or as many over the hulls'
    (area-weighted, generators seeded by ``seed``). A quantile below 1 leaves out
    slivers of area that a fingertip cannot reach (a scan's cracks)."""
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces), process=False)
    on_mesh = np.asarray(trimesh.sample.sample_surface(mesh, n_points, seed=seed)[0])
    planes = hull_planes(hulls)
    nearest = _plane_distances(on_mesh, planes).min(axis=1)  # < 0: inside a hull
    surface = _union_surface(hulls, planes, n_points, seed)
    outside = trimesh.proximity.closest_point(mesh, surface)[1] if len(surface) else np.zeros(1)

    def q(values: np.ndarray) -> float:
        return float(np.quantile(values, quantile))

    return HullError(q(np.maximum(-nearest, 0.0)), q(outside), q(np.maximum(nearest, 0.0)))


__all__ = ["HullError", "hull_error", "hull_planes"]

"""Stage 9, grasp metrics: PD and CR, how deep the hand goes into the object, and
whether it touches it.

- PD, penetration depth (docs/method.md 9): the largest distance to the object's surface
  among the hand's vertices inside the object (m; 0 when none is inside);
- CR, contact ratio: a grasp touches its object when a hand vertex lies within
  ``metrics.contact_distance_m`` (5 mm) of the object's surface or inside it; the
  ratio is the share of grasps that touch (:mod:`forcelabel.scoring.grasp_metrics`).

The object is its mesh in the world (watertight: inside needs a closed surface).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Proximity:
    """penetration_m: PD (m); distance_m: the least distance from a hand vertex outside
    the object to its surface (m; 0 when a vertex is inside)."""

    penetration_m: float
    distance_m: float


def hand_proximity(hand_vertices: np.ndarray, object_mesh, near_m: float) -> Proximity:
    """PD and the hand's least distance to a watertight object mesh (``trimesh.Trimesh``
    in the world frame), from the hand's vertices (V, 3) m. Distances are exact for the
    vertices within ``near_m`` of the object's bounding box (the others cannot be
    inside it, nor nearer than ``near_m``); beyond, the least distance is that to the
    nearest object vertex."""
    import trimesh
    from scipy.spatial import cKDTree

    v = np.asarray(hand_vertices, dtype=np.float64)
    lo, hi = object_mesh.bounds
    near = np.all((v >= lo - near_m) & (v <= hi + near_m), axis=1)
    if near.any():
        signed = trimesh.proximity.ProximityQuery(object_mesh).signed_distance(v[near])  # > 0 inside
        inside = signed > 0
        if inside.any():
            return Proximity(float(signed[inside].max()), 0.0)
        least = float(np.abs(signed).min())
        if least <= near_m:
            return Proximity(0.0, least)
    least = float(cKDTree(np.asarray(object_mesh.vertices)).query(v)[0].min())
    return Proximity(0.0, least)

"""Stage 9, grasp metrics: IV, the intersection volume of hand and object, two ways
(docs/method.md 9).

- exact: the volume of the boolean intersection of the hand, the union of its part
  hulls (watertight by construction: what the simulation sees), with the object mesh
  (manifold3d through trimesh);
- the field's voxel protocol (ObMan / GraspTTA): the object voxelised at 0.5 cm, the
  voxels of its surface whose centres lie inside the hand mesh, times 0.5^3 cm^3. It
  counts the surface shell only, so it is biased: a 2 cm cube pushed 0.5, 1 or 1.5 cm
  into a box gives 2 cm^3 each time, where the exact volumes are 2, 4 and 6 cm^3.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np


def exact_volume(hand_hulls: Sequence[tuple[np.ndarray, np.ndarray]], object_mesh) -> float:
    """The volume (m^3) of (union of the hand's part hulls) & object (watertight, world)."""
    import trimesh

    parts = [trimesh.Trimesh(v, f, process=True) for v, f in hand_hulls]
    if not parts:
        return 0.0
    hand = trimesh.boolean.union(parts, engine="manifold") if len(parts) > 1 else parts[0]
    both = trimesh.boolean.intersection([hand, object_mesh], engine="manifold")
    return float(max(both.volume, 0.0)) if len(both.faces) else 0.0


def voxel_volume(hand_mesh, object_mesh, pitch: float) -> float:
    """The field's voxel IV (m^3): surface voxels of the object (``pitch`` m) whose
    centres lie inside the hand (a watertight ``trimesh.Trimesh``; every body of it
    tried alone, so that overlapping parts count once)."""
    centres = np.asarray(object_mesh.voxelized(pitch).points, dtype=np.float64)
    if not len(centres):
        return 0.0
    inside = np.zeros(len(centres), dtype=bool)
    lo, hi = hand_mesh.bounds
    near = np.all((centres >= lo) & (centres <= hi), axis=1)
    if near.any():
        for body in hand_mesh.split(only_watertight=False):
            inside[near] |= body.contains(centres[near])
    return float(inside.sum()) * pitch**3

"""The hand's 16 parts in MANO's joint order, and the posed, part-labelled hand mesh.

Part ``k`` is the rigid segment driven by joint ``k`` (docs/method.md 1): 0 Palm (driven by
the wrist/root joint), 1-3 Index1..3, 4-6 Middle1..3, 7-9 Pinky1..3, 10-12 Ring1..3,
13-15 Thumb1..3 (metacarpal, proximal, distal; 'Thumb3' is the thumb tip segment).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

PART_NAMES: tuple[str, ...] = (
    "Palm",
    "Index1",
    "Index2",
    "Index3",
    "Middle1",
    "Middle2",
    "Middle3",
    "Pinky1",
    "Pinky2",
    "Pinky3",
    "Ring1",
    "Ring2",
    "Ring3",
    "Thumb1",
    "Thumb2",
    "Thumb3",
)
"""Part (= joint) names in MANO's order."""

PARENTS: tuple[int, ...] = (-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14)
"""Parent joint of each joint; -1 for the root (the wrist, which drives the palm)."""

N_PARTS: int = len(PART_NAMES)
"""Number of parts (and joints): 16."""


def part_name(part: int) -> str:
    """The name of hand part ``part`` (``part<k>`` outside 0..15)."""
    return PART_NAMES[part] if 0 <= part < len(PART_NAMES) else f"part{part}"

FINGERS: dict[str, tuple[int, int, int]] = {
    "index": (1, 2, 3),
    "middle": (4, 5, 6),
    "pinky": (7, 8, 9),
    "ring": (10, 11, 12),
    "thumb": (13, 14, 15),
}
"""The joint chain of each finger, base joint first."""


def children(joint: int) -> tuple[int, ...]:
    """The joints whose parent is ``joint`` (ascending)."""
    _check_joint(joint)
    return tuple(j for j, p in enumerate(PARENTS) if p == joint)


def descendants(joint: int, include_self: bool = False) -> tuple[int, ...]:
    """All joints below ``joint`` in the kinematic tree (ascending).

    With ``include_self`` the joint itself is included: the set of parts that move
    when joint ``joint`` rotates.
    """
    _check_joint(joint)
    out = {joint} if include_self else set()
    # PARENTS is topologically ordered (parent index < child index): one pass suffices.
    below = {joint}
    for j in range(joint + 1, N_PARTS):
        if PARENTS[j] in below:
            below.add(j)
            out.add(j)
    return tuple(sorted(out))


def _check_joint(joint: int) -> None:
    if not 0 <= int(joint) < N_PARTS:
        raise ValueError(f"joint index {joint} outside 0..{N_PARTS - 1}")


@dataclass(frozen=True)
class PosedHand:
    """A posed hand: one triangle mesh, every vertex labelled with its part.

    Attributes:
        vertices: (V, 3) float64, metres, world frame.
        faces: (F, 3) int64 vertex indices, counter-clockwise seen from outside.
        part_labels: (V,) int64 in 0..15 (MANO order, see :data:`PART_NAMES`).
        joints: (16, 3) float64, metres: the posed joint positions.
        face_labels: (F,) int64 in 0..15, the part each face belongs to.
    """

    vertices: np.ndarray
    faces: np.ndarray
    part_labels: np.ndarray
    joints: np.ndarray
    face_labels: np.ndarray = field(repr=False)

    def part_meshes(self) -> list:
        """The 16 part meshes (``trimesh.Trimesh``, metres), in MANO order.

        Each is built from the faces of that part, with its vertices re-indexed in
        their order in :attr:`vertices`. For the procedural hand every part is a closed
        watertight surface; for MANO a part is an open patch of the skin.
        """
        import trimesh

        meshes = []
        for k in range(N_PARTS):
            faces = self.faces[self.face_labels == k]
            used = np.unique(faces)
            remap = np.full(len(self.vertices), -1, dtype=np.int64)
            remap[used] = np.arange(len(used), dtype=np.int64)
            meshes.append(
                trimesh.Trimesh(
                    vertices=self.vertices[used], faces=remap[faces], process=False
                )
            )
        return meshes

    def mesh(self):
        """The whole hand as one ``trimesh.Trimesh`` (vertex order kept)."""
        import trimesh

        return trimesh.Trimesh(vertices=self.vertices, faces=self.faces, process=False)

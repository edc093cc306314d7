"""The hand's part anchors c_k(theta): where each part meets its keypoint (docs/method.md 8b).

Part k's anchor sits at the joint-to-child midpoint of a finger's proximal and middle
segments, at the tip of a distal part, and at the palm's centre, as the method says;
but on the part's skin, not on its bone. A keypoint's target lies 5 mm outside the
object, against its force: an anchor on the bone axis, 8-10 mm inside a finger, would
put the skin 3-5 mm inside the object at the target. So each anchor is the part's rest
vertex nearest a point 5 cm palmar of that axis point (the palmar surface there), and
the tip is the distal part's vertex farthest from its joint. Anchors are vertices, so
any hand model works: on the built-in hand, whose parts are rigid, they move with
their parts' transforms; on MANO, with the posed vertices.
"""

from __future__ import annotations

import numpy as np
import torch

from forcelabel.hand.parts import N_PARTS, PARENTS

_PALMAR_REACH_M = 0.05  # farther than any part's thickness: the nearest vertex is on the palmar skin


def palmar_direction(hand) -> np.ndarray:
    """The unit normal (3,) of the palm at rest, pointing out of its grasping side:
    ``hand.palmar_direction`` where the model defines it, else the palm vertices' axis
    of least spread, turned toward the thumb's tip (the thumb rests palmar of the palm)."""
    given = getattr(hand, "palmar_direction", None)
    if given is not None:
        return np.asarray(given, dtype=np.float64) / np.linalg.norm(given)
    rest_v = np.asarray(hand.rest_vertices, dtype=np.float64)
    palm = rest_v[np.asarray(hand.part_labels) == 0]
    centre = palm.mean(0)
    normal = np.linalg.svd(palm - centre, full_matrices=False)[2][-1]
    thumb_tip = rest_v[np.asarray(hand.part_labels) == N_PARTS - 1].mean(0)
    return normal if (thumb_tip - centre) @ normal > 0 else -normal


def anchor_vertices(hand) -> np.ndarray:
    """Each part's anchor vertex (16,) int64, indices into the hand's vertices."""
    rest_v = np.asarray(hand.rest_vertices, dtype=np.float64)
    rest_j = np.asarray(hand.rest_joints, dtype=np.float64)
    labels = np.asarray(hand.part_labels)
    palmar = palmar_direction(hand)
    child = np.full(N_PARTS, -1, dtype=np.int64)
    for j in range(1, N_PARTS):
        if PARENTS[j] > 0:  # the palm has several children: it gets its centre
            child[PARENTS[j]] = j
    out = np.empty(N_PARTS, dtype=np.int64)
    for k in range(N_PARTS):
        idx = np.flatnonzero(labels == k)
        if k > 0 and child[k] < 0:  # a distal part: its tip
            out[k] = idx[np.argmax(np.linalg.norm(rest_v[idx] - rest_j[k], axis=1))]
            continue
        axis_point = rest_v[idx].mean(0) if k == 0 else 0.5 * (rest_j[k] + rest_j[child[k]])
        probe = axis_point + _PALMAR_REACH_M * palmar
        out[k] = idx[np.argmin(np.linalg.norm(rest_v[idx] - probe, axis=1))]
    return out


class Anchors:
    """``anchors(joints (B, 16, 3), vertices (B, V, 3) or None, transforms) -> (B, 16, 3)``
    m for a hand; a rigid-part hand (the built-in one) needs no vertices: its anchors
    move with their parts' transforms (B, 16, 4, 4)."""

    def __init__(self, hand):
        from forcelabel.hand.procedural import ProceduralHand

        self.vertex = anchor_vertices(hand)
        self.rigid = isinstance(hand, ProceduralHand)
        self.rest = np.asarray(hand.rest_vertices, dtype=np.float64)[self.vertex]  # (16, 3)

    def __call__(self, joints: torch.Tensor, vertices: torch.Tensor | None, transforms: torch.Tensor | None = None):
        if self.rigid and transforms is not None:
            cache = self.__dict__.setdefault("_cache", {})
            key = (transforms.dtype, transforms.device)
            if key not in cache:
                cache[key] = torch.as_tensor(self.rest, dtype=transforms.dtype, device=transforms.device)
            rest = cache[key]
            return torch.einsum("bkij,kj->bki", transforms[..., :3, :3], rest) + transforms[..., :3, 3]
        return vertices[:, torch.as_tensor(self.vertex, device=vertices.device)]

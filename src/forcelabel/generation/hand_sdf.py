"""Signed distances to the hand's parts, posed, differentiable (torch).

phi_k(p) is negative inside part k. Two ways, one interface: ``sdf(points, transforms, vertices) -> (B, N, 16)`` for
every point and part, and ``sdf.pairs(points, batch, part, transforms, vertices) ->
(P,)`` for chosen (point, part) pairs (the optimisation's gradients go through the
few pairs that matter):

- :class:`ProceduralSDF`, the built-in hand's own shapes, exact: each phalanx a tapered
  capsule (the convex hull of two spheres), the palm a rounded box
  (:attr:`forcelabel.hand.procedural.ProceduralHand.phalanx_shapes`, ``palm_shape``),
  a point taken back into its part's rest frame by the part's rigid transform;
- :class:`HullSDF`, any hand (MANO): the convex hull of each part's vertices at rest,
  its faces' planes taken from the posed vertices, phi_k(p) = max over faces of
  n_f . p - d_f (exact inside, a lower bound outside: the distance to the farthest
  supporting plane).
"""

from __future__ import annotations

import numpy as np
import torch

from forcelabel.hand.parts import N_PARTS

_EPS = 1e-12


def _norm(x: torch.Tensor, dim: int = -1) -> torch.Tensor:
    return torch.sqrt((x * x).sum(dim) + _EPS)


def round_cone_sdf(u: torch.Tensor, length: torch.Tensor, r0: torch.Tensor, r1: torch.Tensor) -> torch.Tensor:
    """Signed distance to the convex hull of a sphere of radius r0 at the origin and one
    of r1 at (length, 0, 0), for points ``u`` (..., 3) in that frame (broadcasting
    ``length``, ``r0``, ``r1``)."""
    b = (r0 - r1) / length
    a = torch.sqrt(torch.clamp(1.0 - b * b, min=_EPS))
    radial = _norm(u[..., 1:])
    axial = u[..., 0]
    k = -b * radial + a * axial
    near_start = _norm(torch.stack((radial, axial), -1)) - r0
    near_end = _norm(torch.stack((radial, axial - length), -1)) - r1
    side = a * radial + b * axial - r0
    return torch.where(k < 0, near_start, torch.where(k > a * length, near_end, side))


def rounded_box_sdf(u: torch.Tensor, half: torch.Tensor, radius: torch.Tensor) -> torch.Tensor:
    """Signed distance to a box of half extents ``half`` (3,) with edges rounded by
    ``radius``, centred at the origin, for points ``u`` (..., 3)."""
    q = u.abs() - (half - radius)
    outside = _norm(torch.clamp(q, min=0.0))
    inside = torch.clamp(q.max(-1).values, max=0.0)
    return outside + inside - radius


def _to_rest(points: torch.Tensor, transforms: torch.Tensor) -> torch.Tensor:
    """Posed points (B, N, 3) into each part's rest frame: (B, N, 16, 3)."""
    rot = transforms[..., :3, :3]  # (B, 16, 3, 3)
    trans = transforms[..., :3, 3]  # (B, 16, 3)
    d = points[:, :, None, :] - trans[:, None]  # (B, N, 16, 3)
    return torch.einsum("bkji,bnkj->bnki", rot, d)  # R^T d


class ProceduralSDF:
    """Exact part distances of the built-in hand (see the module docstring)."""

    def __init__(self, hand):
        self.joints = np.asarray(hand.rest_joints, dtype=np.float64)
        self.frames = np.asarray(hand.part_frames, dtype=np.float64)
        self.shapes = np.asarray(hand.phalanx_shapes, dtype=np.float64)
        self.palm = np.asarray(hand.palm_shape, dtype=np.float64)
        self._cache: dict = {}

    def _t(self, like: torch.Tensor):
        key = (like.dtype, like.device)
        if key not in self._cache:
            f = lambda a: torch.as_tensor(np.array(a), dtype=like.dtype, device=like.device)  # noqa: E731
            self._cache[key] = (f(self.joints[1:]), f(self.frames[1:]), f(self.shapes[1:]), f(self.palm))
        return self._cache[key]

    def __call__(self, points: torch.Tensor, transforms: torch.Tensor, vertices: torch.Tensor | None = None):
        """phi (B, N, 16) m of posed points (B, N, 3), from the skinning transforms (B, 16, 4, 4)."""
        joints, frames, shapes, palm = self._t(points)
        rest = _to_rest(points, transforms)  # (B, N, 16, 3)
        palm_phi = rounded_box_sdf(rest[:, :, 0] - palm[:3], palm[3:6], palm[6])
        local = torch.einsum("kji,bnkj->bnki", frames, rest[:, :, 1:] - joints)  # frame^T (x - j)
        fingers = round_cone_sdf(local, shapes[:, 0], shapes[:, 1], shapes[:, 2])
        return torch.cat((palm_phi[..., None], fingers), dim=-1)

    def pairs(self, points, batch, part, transforms, vertices=None):
        """phi (P,) m of points (P, 3) of grasps ``batch`` (P,) to parts ``part`` (P,)."""
        joints, frames, shapes, palm = self._t(points)
        a = transforms[batch, part]  # (P, 4, 4)
        rest = torch.einsum("pji,pj->pi", a[:, :3, :3], points - a[:, :3, 3])
        is_palm = part == 0
        k = (part - 1).clamp_min(0)
        local = torch.einsum("pji,pj->pi", frames[k], rest - joints[k])
        finger = round_cone_sdf(local, shapes[k, 0], shapes[k, 1], shapes[k, 2])
        palm_phi = rounded_box_sdf(rest - palm[:3], palm[3:6], palm[6])
        return torch.where(is_palm, palm_phi, finger)

    def deep_pairs(self, points: torch.Tensor, transforms: torch.Tensor, tol: float, vertices=None):
        """The (grasp, point, part) index arrays (P,) of the pairs deeper than ``tol``
        inside a part (no gradient; a negative ``tol``: the pairs within -tol of the
        part's surface, outside it too): the palm by its distance at every point; a
        phalanx only where the point lies within its bounding sphere (a capsule inside
        the sphere around its axis's midpoint of radius half its length plus its
        larger radius, and -tol), where its distance is then read."""
        joints, frames, shapes, palm = self._t(points)
        with torch.no_grad():
            a0 = transforms[:, 0]
            rest0 = torch.einsum("bji,bnj->bni", a0[:, :3, :3], points - a0[:, None, :3, 3])
            palm_deep = rounded_box_sdf(rest0 - palm[:3], palm[3:6], palm[6]) < -tol
            centre_rest = joints + frames[:, :, 0] * (shapes[:, 0:1] / 2)  # (15, 3)
            radius = shapes[:, 0] / 2 + shapes[:, 1:].max(-1).values + max(0.0, -tol)
            rot, trans = transforms[:, 1:, :3, :3], transforms[:, 1:, :3, 3]
            centre = torch.einsum("bkij,kj->bki", rot, centre_rest) + trans  # (B, 15, 3)
            d2 = ((points[:, :, None] - centre[:, None]) ** 2).sum(-1)
            cb, ci, ck = torch.nonzero(d2 < radius**2, as_tuple=True)
            phi = self.pairs(points[cb, ci], cb, ck + 1, transforms)
            keep = phi < -tol
            pb0, pi0 = torch.nonzero(palm_deep, as_tuple=True)
            return (torch.cat((pb0, cb[keep])), torch.cat((pi0, ci[keep])),
                    torch.cat((torch.zeros_like(pb0), ck[keep] + 1)))


class HullSDF:
    """Part distances of any hand from the convex hull of each part at rest."""

    def __init__(self, hand, n_parts: int = N_PARTS):
        from forcelabel.labelling.hulls import convex_hull

        rest = np.asarray(hand.rest_vertices, dtype=np.float64)
        labels = np.asarray(hand.part_labels)
        faces = []
        for k in range(n_parts):
            idx = np.flatnonzero(labels == k)
            hv, hf = convex_hull(rest[idx])
            # the hull's vertices are some of the part's: map them back to mesh indices
            lookup = {tuple(v): i for v, i in zip(rest[idx].tolist(), idx.tolist())}
            faces.append(np.array([[lookup[tuple(hv[c])] for c in f] for f in hf], dtype=np.int64))
        width = max(len(f) for f in faces)
        # pad each part's faces by repeating its first: the max over planes is unchanged
        self.faces = np.stack([np.concatenate([f, np.repeat(f[:1], width - len(f), axis=0)]) for f in faces])

    def __call__(self, points: torch.Tensor, transforms: torch.Tensor, vertices: torch.Tensor):
        """phi (B, N, 16) m of posed points (B, N, 3), from the posed vertices (B, V, 3)."""
        faces = torch.as_tensor(self.faces, device=points.device)  # (16, F, 3)
        tri = vertices[:, faces]  # (B, 16, F, 3, 3)
        normal = torch.cross(tri[..., 1, :] - tri[..., 0, :], tri[..., 2, :] - tri[..., 0, :], dim=-1)
        normal = normal / _norm(normal)[..., None]
        offset = (normal * tri[..., 0, :]).sum(-1)  # (B, 16, F)
        dist = torch.einsum("bkfi,bni->bnkf", normal, points) - offset[:, None]
        return dist.max(-1).values

    def deep_pairs(self, points: torch.Tensor, transforms: torch.Tensor, tol: float, vertices=None):
        """The (grasp, point, part) pairs (P,) deeper than ``tol`` inside a part (no gradient)."""
        with torch.no_grad():
            return torch.nonzero(self(points, transforms, vertices) < -tol, as_tuple=True)

    def pairs(self, points, batch, part, transforms, vertices):
        """phi (P,) m of points (P, 3) of grasps ``batch`` (P,) to parts ``part`` (P,)."""
        faces = torch.as_tensor(self.faces, device=points.device)[part]  # (P, F, 3)
        tri = vertices[batch[:, None, None], faces]  # (P, F, 3, 3)
        normal = torch.cross(tri[..., 1, :] - tri[..., 0, :], tri[..., 2, :] - tri[..., 0, :], dim=-1)
        normal = normal / _norm(normal)[..., None]
        dist = (normal * (points[:, None] - tri[..., 0, :])).sum(-1)
        return dist.max(-1).values


def part_sdf(hand):
    """The exact distances for the built-in hand, the hulls' for any other."""
    from forcelabel.hand.procedural import ProceduralHand

    return ProceduralSDF(hand) if isinstance(hand, ProceduralHand) else HullSDF(hand)

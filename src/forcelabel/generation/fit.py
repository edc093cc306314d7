"""The hand fitted to a grasp's targets and maps (docs/method.md 8b), batched, in torch.

A batch of B grasps, each on its object's points p_i (the world frame: gravity down),
with its contact map C_i, part map h_i and keypoints (parts k, targets y_k, weights
w_k; padded to one K with zero weights):

1. :func:`rigid_fit`: the weighted rigid fit (Kabsch) of the rest-pose anchors of the
   keypoints' parts to their targets: the hand's global orientation and translation;
2. the second initialisation stage, ``optimise.init_iterations`` (200) Adam steps at
   ``init_learning_rate`` (0.05) over global orientation, joint rotations and
   translation, minimising L_kp = sum_k w_k |y_k - c_k|^2;
3. the optimisation, ``optimise.iterations`` (1000) Adam steps at ``learning_rate``
   (0.005), minimising
   w_c sum_i C_i |phi_{h_i}(p_i)| + w_pene sum_i relu(-phi(p_i) - tol)
   + w_kp L_kp + w_reg (|pose|^2 + joint-limit penalty),
   phi_k the signed distance to hand part k (:mod:`forcelabel.generation.hand_sdf`),
   phi their minimum, tol ``optimise.penetration_tolerance_m`` (1 mm) (or, with
   ``optimise.penetration_pairs: every``, the method's authors' sum over every
   (point, part) pair, sum_i sum_k relu(-phi_k(p_i) - tol)); and beside the
   method's terms, ``w_pene_hand`` sum_v relu(-(v - p_v) . n_v) over the hand's
   vertices v, p_v the object point nearest v and n_v its outward normal. The method's
   penetration term sees only object points inside the hand: a finger wholly inside
   the object holds none of them (its skin passes under the surface between them) and
   costs nothing, so the method's terms alone can settle with a finger deep inside
   the object, at a loss lower than the true grasp's.

Each grasp's loss depends on its own parameters alone, so summing them over the batch
optimises every grasp as if alone (Adam is elementwise).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from forcelabel.config import OptimiseSettings
from forcelabel.hand.kinematics import forward_kinematics, skin_rigid


@dataclass
class Problem:
    """A batch: points (B, N, 3) m, contact (B, N), part (B, N) int64, keypoint parts
    (B, K) int64, targets (B, K, 3) m, weights (B, K) (0: padding), and the points'
    outward unit normals (B, N, 3) (None: no hand-vertex penetration term)."""

    points: torch.Tensor
    contact: torch.Tensor
    part: torch.Tensor
    kp_parts: torch.Tensor
    targets: torch.Tensor
    weights: torch.Tensor
    normals: torch.Tensor | None = None


@dataclass
class Pose:
    """global_orient (B, 3) rad, hand_pose (B, 15, 3) rad, transl (B, 3) m."""

    global_orient: torch.Tensor
    hand_pose: torch.Tensor
    transl: torch.Tensor


class Posing:
    """The hand posed in torch: vertices (B, V, 3), joints (B, 16, 3), transforms
    (B, 16, 4, 4). A rigid-part hand's vertices are not computed (None) unless
    ``vertices`` is asked for: its distances and anchors need its transforms alone."""

    def __init__(self, hand):
        from forcelabel.hand.procedural import ProceduralHand

        self.hand = hand
        self.rigid = isinstance(hand, ProceduralHand)
        self._rest = {}

    def _t(self, name, like):
        key = (name, like.dtype, like.device)
        if key not in self._rest:
            arr = np.asarray(getattr(self.hand, name))
            dtype = like.dtype if np.issubdtype(arr.dtype, np.floating) else torch.int64
            self._rest[key] = torch.as_tensor(np.array(arr), dtype=dtype, device=like.device)
        return self._rest[key]

    def __call__(self, pose: Pose, vertices: bool = False):
        joints, transforms = forward_kinematics(pose.global_orient, pose.hand_pose, pose.transl,
                                                self._t("rest_joints", pose.transl))
        if self.rigid:
            verts = skin_rigid(self._t("rest_vertices", pose.transl), self._t("part_labels", pose.transl),
                               transforms) if vertices else None
        else:
            verts, joints = self.hand.forward_torch(pose.global_orient, pose.hand_pose, pose.transl)
        return verts, joints, transforms

    def all_vertices(self, verts: torch.Tensor | None, transforms: torch.Tensor) -> torch.Tensor:
        """Every posed vertex (B, V, 3), without gradient."""
        with torch.no_grad():
            if verts is not None:
                return verts.detach()
            return skin_rigid(self._t("rest_vertices", transforms), self._t("part_labels", transforms),
                              transforms.detach())

    def some_vertices(self, verts: torch.Tensor | None, transforms: torch.Tensor, b: torch.Tensor,
                      v: torch.Tensor) -> torch.Tensor:
        """The posed vertices v (P,) of grasps b (P,): (P, 3) m, with gradient; a rigid
        hand's from their parts' transforms alone."""
        if verts is not None:
            return verts[b, v]
        a = transforms[b, self._t("part_labels", transforms)[v]]  # (P, 4, 4)
        rest = self._t("rest_vertices", transforms)[v]
        return torch.einsum("pij,pj->pi", a[:, :3, :3], rest) + a[:, :3, 3]


def kabsch(src: np.ndarray, dst: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The proper rotation R (3, 3) and shift t (3,) minimising sum w |R src + t - dst|^2
    (src, dst (K, 3), K >= 3 and not collinear)."""
    w = np.asarray(w, dtype=np.float64) / np.sum(w)
    cs, cd = w @ src, w @ dst
    h = (w[:, None] * (src - cs)).T @ (dst - cd)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    return rot, cd - rot @ cs


def _rotvec(rot: np.ndarray) -> np.ndarray:
    """Axis-angle (3,) of a rotation matrix."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(rot).as_rotvec()


def rigid_fit(rest_anchors: np.ndarray, rest_root: np.ndarray, parts: np.ndarray, targets: np.ndarray,
              weights: np.ndarray, palm_normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Global orientation (3,) rad and translation (3,) m that place the rest hand's
    anchors of ``parts`` (rest_anchors (16, 3)) on ``targets`` by a weighted rigid fit;
    the rotation is about the root joint ``rest_root`` (3,), as MANO's. With fewer than
    three parts (or collinear ones) the palm's rest normal ``palm_normal`` is turned
    towards the targets' side of the origin (the object's centre), then shifted."""
    src = rest_anchors[parts]
    w = np.asarray(weights, dtype=np.float64)
    spread = np.linalg.svd(src - src.mean(0), compute_uv=False) if len(src) >= 3 else np.zeros(3)
    if len(src) >= 3 and spread[1] > 1e-6:
        rot, t = kabsch(src, targets, w)
    else:
        centre = (w / w.sum()) @ targets if len(targets) else np.zeros(3)
        want = -centre / max(np.linalg.norm(centre), 1e-12)  # palm facing the object's centre
        rot = _align(np.asarray(palm_normal, dtype=np.float64), want)
        t = centre - rot @ ((w / w.sum()) @ src if len(src) else rest_root)
    transl = t - rest_root + rot @ rest_root
    return _rotvec(rot), transl


def _align(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rotation taking unit vector a onto unit vector b."""
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    v, c = np.cross(a, b), float(a @ b)
    if c < -1 + 1e-9:
        axis = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k / (1 + c)


def keypoint_loss(anchors: torch.Tensor, problem: Problem) -> torch.Tensor:
    """L_kp (B,): sum_k w_k |y_k - c_k|^2 of the anchors (B, 16, 3) of the keypoint parts."""
    idx = problem.kp_parts.clamp_min(0)
    c = torch.gather(anchors, 1, idx[..., None].expand(-1, -1, 3))
    return (problem.weights * ((problem.targets - c) ** 2).sum(-1)).sum(-1)


def limit_penalty(hand_pose: torch.Tensor, hand) -> torch.Tensor:
    """Squared excess (B,) of the built-in hand's flexion and abduction over their
    limits (each joint's rotation read along its axes); 0 for a hand without limits."""
    if not hasattr(hand, "flexion_limits"):
        return torch.zeros(hand_pose.shape[0], dtype=hand_pose.dtype, device=hand_pose.device)
    t = lambda a: torch.as_tensor(np.array(a), dtype=hand_pose.dtype, device=hand_pose.device)  # noqa: E731
    total = 0.0
    for axes, limits in ((hand.flexion_axes[1:], hand.flexion_limits),
                         (hand.abduction_axes[1:], hand.abduction_limits)):
        angle = (hand_pose * t(axes)).sum(-1)  # (B, 15)
        lo, hi = t(limits[:, 0]), t(limits[:, 1])
        total = total + (torch.relu(angle - hi) ** 2 + torch.relu(lo - angle) ** 2).sum(-1)
    return total


def term_weights(optimise_settings: OptimiseSettings, use_keypoints: bool = True) -> dict[str, float]:
    """Each loss term's weight in the total (:func:`grasp_losses`): ``w_c``, ``w_pene``,
    ``w_kp`` (0 without ``use_keypoints``, the paper's baseline), ``w_reg`` and
    ``w_pene_hand``, by the terms' names."""
    s = optimise_settings
    return {"contact": s.w_c, "penetration": s.w_pene, "keypoints": s.w_kp if use_keypoints else 0.0,
            "regulariser": s.w_reg, "hand_penetration": float(s.w_pene_hand)}


def grasp_losses(pose: Pose, problem: Problem, posing: Posing, sdf, anchors, optimise_settings: OptimiseSettings,
                 nearest=None, deep=None, use_keypoints: bool = True) -> dict[str, torch.Tensor]:
    """Every loss term (B,) of the optimisation (module docstring), and their total,
    weighted by ``optimise_settings`` (``use_keypoints`` False: L_kp weighs 0, the
    paper's baseline; it is still reported).

    The contact term reads each point's distance to its own part; the penetration term
    every point's depth in the hand, from the (point, part) pairs deeper than tol (or
    the candidates of ``deep``, a :class:`NearPairs`: relu is zero on the others); the
    hand-vertex term each vertex's nearest object point, from ``nearest`` (a
    :class:`NearestPoints`) or found afresh.
    """
    s = optimise_settings
    hand_term = problem.normals is not None and float(s.w_pene_hand) > 0
    verts, joints, transforms = posing(pose)
    b_n = problem.points.shape[0]
    tol = float(s.penetration_tolerance_m)
    cb, ci = torch.nonzero(problem.contact > 0, as_tuple=True)
    on_part = sdf.pairs(problem.points[cb, ci], cb, problem.part[cb, ci], transforms, verts)
    contact = torch.zeros(b_n, dtype=on_part.dtype, device=on_part.device).index_add(
        0, cb, problem.contact[cb, ci] * on_part.abs())
    # penetration: the pairs (grasp, point, part) deeper than tol, found without
    # gradient over every point and part, then their distances with it (the same
    # value and gradient as the dense minimum: relu is zero elsewhere)
    if deep is None:
        pb, pi, pk = sdf.deep_pairs(problem.points, transforms, tol, verts)
    else:
        pb, pi, pk = deep(problem.points, transforms, verts)
    phi = sdf.pairs(problem.points[pb, pi], pb, pk, transforms, verts)
    if s.penetration_pairs == "every":
        pene = torch.zeros(b_n, dtype=phi.dtype, device=phi.device).index_add(0, pb, torch.relu(-phi - tol))
    else:
        depth = _least(b_n, problem.points.shape[1], pb, pi, phi)
        pene = torch.relu(-depth - tol).sum(-1)
    kp = keypoint_loss(anchors(joints, verts, transforms), problem)
    reg = (pose.hand_pose ** 2).sum((-1, -2)) + limit_penalty(pose.hand_pose, posing.hand)
    w = term_weights(s, use_keypoints)
    total = w["contact"] * contact + w["penetration"] * pene + w["keypoints"] * kp + w["regulariser"] * reg
    terms = {"contact": contact, "penetration": pene, "keypoints": kp, "regulariser": reg}
    if hand_term:
        nearest = nearest or NearestPoints(problem.points, problem.normals, 1, float(s.nearest_margin_m))
        b, v, i = nearest(lambda: posing.all_vertices(verts, transforms))
        terms["hand_penetration"] = hand_penetration(posing.some_vertices(verts, transforms, b, v), b, i, problem, b_n)
        total = total + w["hand_penetration"] * terms["hand_penetration"]
    return {**terms, "total": total}


class NearPairs:
    """The (grasp, point, part) pairs (P,) within ``margin_m`` of their part's surface
    (or inside it), found without gradient and kept for ``every`` calls: the candidates
    of the penetration term, whose distances are then read with gradient at each step
    (the search, every point against every part, costs more than the rest)."""

    def __init__(self, sdf, every: int, margin_m: float):
        self.sdf, self.every, self.margin, self.calls, self.pairs = sdf, max(1, int(every)), float(margin_m), 0, None

    def __call__(self, points: torch.Tensor, transforms: torch.Tensor, verts: torch.Tensor | None):
        if self.pairs is None or self.calls % self.every == 0:
            self.pairs = self.sdf.deep_pairs(points, transforms, -self.margin, verts)
        self.calls += 1
        return self.pairs


class NearestPoints:
    """The hand vertices inside or near the object and each one's nearest object point:
    index arrays (P,) (grasp b, vertex v, object point i), found without gradient over
    every vertex and kept for ``every`` calls, with the vertices then under the surface
    (at any depth) or within ``margin_m`` of the object's points outside it. A vertex's
    nearest point changes slowly between Adam steps, and the search (a (V, N) distance
    matrix a grasp) costs more than a step; a vertex ``margin_m`` outside cannot reach
    the surface in ``every`` steps."""

    def __init__(self, points: torch.Tensor, normals: torch.Tensor, every: int, margin_m: float):
        self.points, self.normals, self.every, self.margin = points, normals, max(1, int(every)), float(margin_m)
        self.calls, self.pairs = 0, None
        self.squared = (points * points).sum(-1)  # (B, N)
        self.centre = points.mean(1)  # (B, 3): the points' bounding sphere
        self.radius = (points - self.centre[:, None]).norm(dim=-1).max(-1).values

    def __call__(self, all_vertices) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``all_vertices()`` gives the posed vertices (B, V, 3), called only to refresh."""
        if self.pairs is None or self.calls % self.every == 0:
            verts = all_vertices()
            found = []
            for b in range(len(verts)):
                # the vertices in the points' bounding sphere grown by the margin, then
                # |v - p|^2 = |v|^2 - 2 v.p + |p|^2 minimised over p by one product
                v = torch.nonzero((verts[b] - self.centre[b]).norm(dim=-1) < self.radius[b] + self.margin,
                                  as_tuple=True)[0]
                near = verts[b, v]
                least, i = (self.squared[b][None] - 2.0 * near @ self.points[b].T).min(-1)
                inside = ((near - self.points[b, i]) * self.normals[b, i]).sum(-1) < 0
                keep = inside | (least + (near * near).sum(-1) < self.margin**2)
                found.append((torch.full_like(v[keep], b), v[keep], i[keep]))
            self.pairs = tuple(torch.cat(x) for x in zip(*found))
        self.calls += 1
        return self.pairs


def hand_penetration(verts: torch.Tensor, b: torch.Tensor, i: torch.Tensor, problem: Problem,
                     b_n: int) -> torch.Tensor:
    """sum_v relu(-(v - p_v) . n_v) (B,) m over the posed hand vertices ``verts`` (P, 3)
    of grasps ``b`` (P,), p_v the object point of index ``i`` (P,) (the vertex's
    nearest) and n_v its outward normal: the depth of each vertex under the surface."""
    depth = -((verts - problem.points[b, i]) * problem.normals[b, i]).sum(-1)
    return torch.zeros(b_n, dtype=verts.dtype, device=verts.device).index_add(0, b, torch.relu(depth))


def _least(b_n: int, n: int, pb: torch.Tensor, pi: torch.Tensor, phi: torch.Tensor) -> torch.Tensor:
    """Per (grasp, point) the least phi over its pairs (B, N); +inf where it has none."""
    flat = torch.full((b_n * n,), float("inf"), dtype=phi.dtype, device=phi.device)
    if len(phi):
        flat = flat.scatter_reduce(0, pb * n + pi, phi, reduce="amin", include_self=True)
    return flat.reshape(b_n, n)


def _adam(pose: Pose, lr: float, steps: int, loss_fn, progress: str | None):
    params = [pose.global_orient, pose.hand_pose, pose.transl]
    for p in params:
        p.requires_grad_(True)
    opt = torch.optim.Adam(params, lr=lr)
    bar = None
    if progress and steps:
        from tqdm import tqdm

        bar = tqdm(total=steps, desc=progress, unit="step", leave=False, dynamic_ncols=True)
    for _ in range(steps):
        opt.zero_grad(set_to_none=True)
        loss = loss_fn(pose).sum()
        loss.backward()
        opt.step()
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    for p in params:
        p.requires_grad_(False)
    return pose


def optimise(pose: Pose, problem: Problem, posing: Posing, sdf, anchors, optimise_settings: OptimiseSettings,
             use_keypoints: bool = True, progress: bool = False) -> tuple[Pose, dict[str, np.ndarray]]:
    """Stages 2 and 3 from an initial ``pose`` (stage 1's), with the iterations, rates
    and weights of ``optimise_settings``; ``use_keypoints`` False is the paper's
    baseline (no L_kp in stage 3). Returns the final pose and its loss terms (B,) as
    numpy."""
    s = optimise_settings
    pose = Pose(*(p.detach().clone() for p in (pose.global_orient, pose.hand_pose, pose.transl)))

    def init_loss(p):
        verts, joints, transforms = posing(p)
        return keypoint_loss(anchors(joints, verts, transforms), problem)

    _adam(pose, float(s.init_learning_rate), int(s.init_iterations), init_loss, "initialise" if progress else None)
    nearest = NearestPoints(problem.points, problem.normals, int(s.nearest_every), float(s.nearest_margin_m))
    deep = NearPairs(sdf, int(s.nearest_every), float(s.nearest_margin_m))
    _adam(pose, float(s.learning_rate), int(s.iterations),
          lambda p: grasp_losses(p, problem, posing, sdf, anchors, s, nearest, deep, use_keypoints)["total"],
          "optimise" if progress else None)
    with torch.no_grad():
        terms = grasp_losses(pose, problem, posing, sdf, anchors, s, use_keypoints=use_keypoints)
    return pose, {k: v.detach().cpu().numpy().astype(np.float64) for k, v in terms.items()}


def random_rotation(seed: int, key: str, index: int, max_tilt_deg: float | None = None) -> np.ndarray:
    """A random rotation (3, 3), from (seed, key, index) alone: uniform over all
    rotations (``max_tilt_deg`` None), or as the demo places its objects: a uniform turn
    about the vertical, then a tilt of up to ``max_tilt_deg`` degrees (uniform) about a
    uniform horizontal axis (:func:`forcelabel.meshes.turned_and_tilted`)."""
    import hashlib

    from scipy.spatial.transform import Rotation

    from forcelabel.meshes import quat_to_matrix, turned_and_tilted

    digest = int.from_bytes(hashlib.sha256(f"{seed}:{key}:{index}".encode()).digest()[:8], "little")
    rng = np.random.default_rng(digest)
    if max_tilt_deg is None:
        return Rotation.random(random_state=rng).as_matrix()
    yaw = rng.uniform(0.0, 2.0 * np.pi)
    tilt = np.radians(rng.uniform(0.0, max_tilt_deg))
    return quat_to_matrix(turned_and_tilted(yaw, tilt, rng.uniform(0.0, 2.0 * np.pi)))


__all__ = ["NearPairs", "NearestPoints", "Pose", "Posing", "Problem", "grasp_losses", "hand_penetration", "kabsch",
           "keypoint_loss", "limit_penalty", "optimise", "random_rotation", "rigid_fit"]

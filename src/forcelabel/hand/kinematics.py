"""Hand forward kinematics and skinning, written once in torch (differentiable).

Conventions (MANO's, as in smplx/manopth):

- A pose is ``global_orient`` (3,) + ``hand_pose`` (15, 3) + ``transl`` (3,): axis-angle
  vectors in radians (direction = axis, norm = angle) and a translation in metres.
  ``hand_pose[j - 1]`` is the rotation of joint ``j`` (1..15) relative to its parent,
  expressed in the parent's frame; at the rest pose every joint frame is aligned with
  the model frame, so an axis given in model coordinates at rest is the local axis.
- Joint ``j`` rotates its subtree about its own rest position; ``global_orient``
  rotates the whole hand about the root joint (joint 0, the wrist); ``transl`` is added
  last. With everything zero the hand is at its rest pose, unmoved.
- The skinning transform ``A[k]`` (4x4) of joint ``k`` maps a rest-pose point rigidly
  attached to part ``k`` to its posed world position: ``x = A[k] @ [x_rest, 1]``.

Everything here works on batches and keeps the input's dtype (float32 or float64) and
device; the ``*_np`` twins take and return float64 numpy arrays and compute in numpy, the
same formulas, for callers that pose one hand thousands of times (a grasp planner), where
torch's per-call overhead would dominate; they are tested equal to the torch ones.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from forcelabel.hand.parts import PARENTS, PosedHand

# Below this squared angle (rad^2) Rodrigues' coefficients come from their Taylor
# series (error ~theta^6/5040, far below float64 resolution), so that the rotation and
# its gradient are exact and finite at the zero rotation.
_SMALL_ANGLE_SQ = 1e-6


def axis_angle_to_matrix(rotvec: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula: axis-angle (..., 3) rad -> rotation matrices (..., 3, 3).

    Safe at the zero rotation: the value is the identity and the gradient there is
    finite (d R / d v at v = 0 is the skew-symmetric generator).
    """
    v = rotvec
    theta2 = (v * v).sum(-1)
    small = theta2 < _SMALL_ANGLE_SQ
    theta2_safe = torch.where(small, torch.ones_like(theta2), theta2)
    theta = torch.sqrt(theta2_safe)
    half_sin = torch.sin(0.5 * theta)
    a_exact = torch.sin(theta) / theta
    b_exact = 2.0 * half_sin * half_sin / theta2_safe  # (1 - cos theta) / theta^2
    a_series = 1.0 - theta2 / 6.0 + theta2 * theta2 / 120.0
    b_series = 0.5 - theta2 / 24.0 + theta2 * theta2 / 720.0
    a = torch.where(small, a_series, a_exact)[..., None, None]
    b = torch.where(small, b_series, b_exact)[..., None, None]
    zero = torch.zeros_like(v[..., 0])
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    k = torch.stack(
        (zero, -z, y, z, zero, -x, -y, x, zero), dim=-1
    ).reshape(v.shape[:-1] + (3, 3))
    eye = torch.eye(3, dtype=v.dtype, device=v.device).expand(k.shape)
    return eye + a * k + b * (k @ k)


def batch_pose(
    global_orient: torch.Tensor, hand_pose: torch.Tensor, transl: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Normalise a pose to batched shapes: (B, 3), (B, 15, 3), (B, 3).

    Accepts ``hand_pose`` as (B, 15, 3) or (B, 45); an unbatched pose ((3,), (15, 3) or
    (45,), (3,)) becomes a batch of one.
    """
    if global_orient.dim() == 1:
        global_orient = global_orient[None]
        hand_pose = hand_pose.reshape(1, -1)
        transl = transl[None]
    b = global_orient.shape[0]
    hand_pose = hand_pose.reshape(b, -1)
    if global_orient.shape != (b, 3) or hand_pose.shape != (b, 45) or transl.shape != (b, 3):
        raise ValueError(
            "pose shapes must be global_orient (B,3), hand_pose (B,15,3) or (B,45), "
            f"transl (B,3); got {tuple(global_orient.shape)}, {tuple(hand_pose.shape)}, "
            f"{tuple(transl.shape)}"
        )
    return global_orient, hand_pose.reshape(b, 15, 3), transl


def forward_kinematics(
    global_orient: torch.Tensor,
    hand_pose: torch.Tensor,
    transl: torch.Tensor,
    rest_joints: torch.Tensor,
    parents: Sequence[int] = PARENTS,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Posed joints and skinning transforms of a batch of poses (MANO convention).

    Args:
        global_orient: (B, 3) rad, axis-angle rotation of the root about joint 0.
        hand_pose: (B, 15, 3) or (B, 45) rad, joint ``j`` = row ``j - 1``, relative
            to its parent.
        transl: (B, 3) m, added after the rotations.
        rest_joints: (16, 3) or (B, 16, 3) m, joint positions at the rest pose.
        parents: parent of each joint, -1 for the root, parents before children.

    Returns:
        joints: (B, 16, 3) m, posed joint positions.
        transforms: (B, 16, 4, 4) skinning transforms (rest point of part k ->
            posed point), translation included.
    """
    global_orient, hand_pose, transl = batch_pose(global_orient, hand_pose, transl)
    b = global_orient.shape[0]
    rots = axis_angle_to_matrix(torch.cat((global_orient[:, None], hand_pose), dim=1))
    rest = rest_joints.to(dtype=rots.dtype, device=rots.device)
    if rest.dim() == 2:
        rest = rest.expand(b, -1, -1)
    n = rest.shape[1]
    g_rot: list[torch.Tensor] = []
    g_pos: list[torch.Tensor] = []
    for j in range(n):
        p = parents[j]
        if p < 0:
            g_rot.append(rots[:, j])
            g_pos.append(rest[:, j])
        else:
            offset = rest[:, j] - rest[:, p]
            g_rot.append(g_rot[p] @ rots[:, j])
            g_pos.append(g_pos[p] + (g_rot[p] @ offset[..., None])[..., 0])
    rot = torch.stack(g_rot, dim=1)  # (B, n, 3, 3)
    pos = torch.stack(g_pos, dim=1)  # (B, n, 3)
    joints = pos + transl[:, None]
    trans = joints - (rot @ rest[..., None])[..., 0]
    bottom = torch.zeros((b, n, 1, 4), dtype=rot.dtype, device=rot.device)
    bottom[..., 0, 3] = 1.0
    transforms = torch.cat((torch.cat((rot, trans[..., None]), dim=-1), bottom), dim=-2)
    return joints, transforms


def skin_rigid(
    vertices: torch.Tensor, part_labels: torch.Tensor, transforms: torch.Tensor
) -> torch.Tensor:
    """Rigid part skinning: each vertex moves with its part's transform.

    Args:
        vertices: (V, 3) m, rest pose.
        part_labels: (V,) int64 in 0..15.
        transforms: (B, 16, 4, 4) from :func:`forward_kinematics`.

    Returns:
        (B, V, 3) m, posed vertices.
    """
    a = transforms[:, part_labels]  # (B, V, 4, 4)
    v = vertices.to(dtype=transforms.dtype, device=transforms.device)
    return (a[..., :3, :3] @ v[None, :, :, None])[..., 0] + a[..., :3, 3]


def skin_lbs(
    vertices: torch.Tensor, weights: torch.Tensor, transforms: torch.Tensor
) -> torch.Tensor:
    """Linear blend skinning (MANO).

    Args:
        vertices: (V, 3) or (B, V, 3) m, rest pose (with shape and pose blend shapes
            already added).
        weights: (V, 16) skinning weights, rows summing to 1.
        transforms: (B, 16, 4, 4) from :func:`forward_kinematics`.

    Returns:
        (B, V, 3) m, posed vertices.
    """
    w = weights.to(dtype=transforms.dtype, device=transforms.device)
    t = torch.einsum("vk,bkij->bvij", w, transforms)
    v = vertices.to(dtype=transforms.dtype, device=transforms.device)
    if v.dim() == 2:
        v = v[None]
    return (t[..., :3, :3] @ v[..., None])[..., 0] + t[..., :3, 3]


def pose_feature(hand_pose: torch.Tensor) -> torch.Tensor:
    """MANO's pose-corrective feature: (R_j - I) of joints 1..15, flattened.

    Args:
        hand_pose: (B, 15, 3) rad.

    Returns:
        (B, 135): row-major 3x3 blocks of joint 1, 2, ... 15.
    """
    rots = axis_angle_to_matrix(hand_pose)
    eye = torch.eye(3, dtype=rots.dtype, device=rots.device)
    return (rots - eye).reshape(rots.shape[0], -1)


# --- numpy convenience (float64 in, float64 out) -----------------------------------


def axis_angle_to_matrix_np(rotvec: np.ndarray) -> np.ndarray:
    """Axis-angle (..., 3) rad -> rotation matrices (..., 3, 3), float64: Rodrigues'
    formula as :func:`axis_angle_to_matrix`, in numpy."""
    v = np.asarray(rotvec, dtype=np.float64)
    theta2 = (v * v).sum(-1)
    small = theta2 < _SMALL_ANGLE_SQ
    theta2_safe = np.where(small, 1.0, theta2)
    theta = np.sqrt(theta2_safe)
    half_sin = np.sin(0.5 * theta)
    a = np.where(small, 1.0 - theta2 / 6.0 + theta2 * theta2 / 120.0, np.sin(theta) / theta)[..., None, None]
    b = np.where(small, 0.5 - theta2 / 24.0 + theta2 * theta2 / 720.0,
                 2.0 * half_sin * half_sin / theta2_safe)[..., None, None]
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    zero = np.zeros_like(x)
    k = np.stack((zero, -z, y, z, zero, -x, -y, x, zero), axis=-1).reshape(v.shape[:-1] + (3, 3))
    return np.eye(3) + a * k + b * (k @ k)


def forward_kinematics_np(
    global_orient: np.ndarray,
    hand_pose: np.ndarray,
    transl: np.ndarray,
    rest_joints: np.ndarray,
    parents: Sequence[int] = PARENTS,
) -> tuple[np.ndarray, np.ndarray]:
    """Unbatched :func:`forward_kinematics` in float64 numpy.

    Args: global_orient (3,) rad, hand_pose (15, 3) or (45,) rad, transl (3,) m,
    rest_joints (16, 3) m. Returns joints (16, 3) m and transforms (16, 4, 4).
    """
    go, hp, tr = _np_pose(global_orient, hand_pose, transl)
    rots = axis_angle_to_matrix_np(np.vstack((go[None], hp)))
    rest = np.asarray(rest_joints, dtype=np.float64)
    n = rest.shape[0]
    rot = np.empty((n, 3, 3))
    pos = np.empty((n, 3))
    for j in range(n):
        p = parents[j]
        if p < 0:
            rot[j], pos[j] = rots[j], rest[j]
        else:
            rot[j] = rot[p] @ rots[j]
            pos[j] = pos[p] + rot[p] @ (rest[j] - rest[p])
    joints = pos + tr
    transforms = np.zeros((n, 4, 4))
    transforms[:, :3, :3] = rot
    transforms[:, :3, 3] = joints - np.einsum("kij,kj->ki", rot, rest)
    transforms[:, 3, 3] = 1.0
    return joints, transforms


def rotvec_compose_np(first: np.ndarray, then: np.ndarray) -> np.ndarray:
    """The axis-angle (3,) rad of applying rotation ``first`` and then ``then``.

    Both (3,) rad axis-angle, in the same frame: ``R = R(then) @ R(first)``. Uses
    quaternions, so it is exact and robust for any angles below pi.
    """

    def quat(v: np.ndarray) -> np.ndarray:
        angle = float(np.linalg.norm(v))
        if angle == 0.0:
            return np.array([1.0, 0.0, 0.0, 0.0])
        return np.concatenate(([np.cos(angle / 2)], np.sin(angle / 2) * v / angle))

    q1, q2 = quat(np.asarray(first, np.float64)), quat(np.asarray(then, np.float64))
    w = q2[0] * q1[0] - q2[1:] @ q1[1:]
    xyz = q2[0] * q1[1:] + q1[0] * q2[1:] + np.cross(q2[1:], q1[1:])
    if w < 0:
        w, xyz = -w, -xyz
    s = float(np.linalg.norm(xyz))
    if s == 0.0:
        return np.zeros(3)
    return 2.0 * np.arctan2(s, w) * xyz / s


def _np_pose(global_orient, hand_pose, transl) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Check and convert an unbatched pose to float64 arrays (3,), (15, 3), (3,)."""
    go = np.zeros(3) if global_orient is None else np.array(global_orient, dtype=np.float64)
    hp = np.zeros((15, 3)) if hand_pose is None else np.array(hand_pose, dtype=np.float64)
    tr = np.zeros(3) if transl is None else np.array(transl, dtype=np.float64)
    if go.shape != (3,) or hp.size != 45 or hp.shape not in ((15, 3), (45,)) or tr.shape != (3,):
        raise ValueError(
            "pose shapes must be global_orient (3,), hand_pose (15,3) or (45,), transl (3,); "
            f"got {go.shape}, {hp.shape}, {tr.shape}"
        )
    for name, arr in (("global_orient", go), ("hand_pose", hp), ("transl", tr)):
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} holds a non-finite value")
    return go, np.ascontiguousarray(hp.reshape(15, 3)), tr


class HandModel:
    """What every hand model offers: posing in numpy and in torch.

    Subclasses set ``rest_joints`` (16, 3) m, ``rest_vertices`` (V, 3) m, ``faces``
    (F, 3) int64, ``part_labels`` (V,) int64, ``face_labels`` (F,) int64, and implement
    :meth:`forward_torch`.
    """

    rest_joints: np.ndarray
    rest_vertices: np.ndarray
    faces: np.ndarray
    part_labels: np.ndarray
    face_labels: np.ndarray

    @property
    def n_vertices(self) -> int:
        """Number of mesh vertices V."""
        return int(self.rest_vertices.shape[0])

    def forward_torch(
        self, global_orient: torch.Tensor, hand_pose: torch.Tensor, transl: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Differentiable posing: (B,3) rad, (B,15,3)/(B,45) rad, (B,3) m ->
        vertices (B, V, 3) m and joints (B, 16, 3) m, in the input's dtype."""
        raise NotImplementedError

    def pose(self, global_orient=None, hand_pose=None, transl=None) -> PosedHand:
        """Pose the hand (numpy, float64).

        Args:
            global_orient: (3,) rad axis-angle about the wrist; default zero.
            hand_pose: (15, 3) or (45,) rad, MANO layout; default zero (rest pose).
            transl: (3,) m; default zero.

        Returns:
            :class:`PosedHand` with vertices (V, 3) m, faces, part labels, joints (16, 3).
        """
        go, hp, tr = _np_pose(global_orient, hand_pose, transl)
        with torch.no_grad():
            verts, joints = self.forward_torch(
                torch.from_numpy(go)[None], torch.from_numpy(hp)[None], torch.from_numpy(tr)[None]
            )
        return PosedHand(
            vertices=np.ascontiguousarray(verts[0].numpy(), dtype=np.float64),
            faces=self.faces.copy(),
            part_labels=self.part_labels.copy(),
            joints=np.ascontiguousarray(joints[0].numpy(), dtype=np.float64),
            face_labels=self.face_labels.copy(),
        )

    def _tensor(self, name: str, like: torch.Tensor) -> torch.Tensor:
        """A model array as a tensor of ``like``'s dtype (floats) and device, cached."""
        cache = self.__dict__.setdefault("_tensor_cache", {})
        arr = getattr(self, name)
        dtype = like.dtype if np.issubdtype(arr.dtype, np.floating) else torch.int64
        key = (name, dtype, like.device)
        if key not in cache:
            cache[key] = torch.from_numpy(np.array(arr)).to(dtype=dtype, device=like.device)
        return cache[key]


__all__ = [
    "HandModel",
    "axis_angle_to_matrix",
    "axis_angle_to_matrix_np",
    "batch_pose",
    "forward_kinematics",
    "forward_kinematics_np",
    "pose_feature",
    "rotvec_compose_np",
    "skin_lbs",
    "skin_rigid",
]

"""The built-in, licence-free procedural RIGHT hand: 16 rigid parts in MANO's order.

Frame convention (the hand's model frame, metres, at the zero pose):

- the wrist (joint 0, the root) is at the origin;
- the fingers point along +x: the palm spans x in [0, palm_length], and the four
  finger base (MCP) joints sit on its distal edge, x = palm_length, z = 0, spread evenly
  across its width (index at +3/8 of the width, middle +1/8, ring -1/8, pinky -3/8);
- the palm faces -z (the back of the hand is +z) and fingers flex towards -z;
- the thumb is on the +y side (a right hand). Its base joint (CMC, joint 13) sits
  as a human's does, in the thenar eminence: on the palm's radial (+y) side, 35 % of
  the palm's length from the wrist, at its palmar (-z) face; the thumb points out
  between +x and +y (40 degrees from the fingers), tilted 30 degrees palmar, and is
  rolled 70 degrees about its own axis so that its flexion sweeps the tip across the
  palm towards the fingertips (opposition): within the joint limits its tip meets the
  index's and the middle's tips (tests/test_hand.py).

Joint axes are given in the model frame at the rest pose, which in MANO's convention is
the joint's local (parent) frame: ``hand_pose[j - 1] = axis * angle`` rotates joint
``j`` by ``angle`` rad about ``axis``. Positive flexion curls the finger (finger joints
about +y; thumb joints about the thumb's own flexion axis). Positive abduction at the
finger bases spreads the finger away from the middle of the hand (index and middle
towards +y, about +z; ring and pinky towards -y, about -z); the thumb base's second
degree of freedom moves it perpendicular to its flexion plane (positive: away from the
index finger, radially and slightly palmar).

Every dimension comes from the ``hand.procedural`` settings (docs/method.md 10). Each part
is a closed, watertight surface: a phalanx is a tapered capsule (hemispherical ends
centred on its joints, so neighbouring segments overlap at the joints and no gap opens
when a joint flexes; the fingertip's cap ends exactly at the tip), the palm a slab with
fully rounded edges. Finger thickness tapers linearly from the base joint to the tip.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import torch

from forcelabel.hand.kinematics import (
    HandModel,
    forward_kinematics,
    rotvec_compose_np,
    skin_rigid,
)
from forcelabel.hand.parts import FINGERS, N_PARTS

if TYPE_CHECKING:
    from forcelabel.config import HandProceduralSettings

# Shape constants of the procedural hand itself (its modelling choices, not numbers of
# the method): target vertex spacing along a phalanx / across the palm, the number of
# segments per 45 degrees of rounding (2: a 16-gon finger cross-section), and where the
# thumb sits: its base joint as fractions of (palm length, palm width, palm thickness)
# and its rest direction (yaw from +x towards +y, pitch towards the palm side) and roll.
_PHALANX_SPACING_M = 0.005
_PALM_SPACING_M = 0.010
_ROUND_SEGMENTS = 2
_THUMB_BASE_FRACTION = (0.35, 0.4, -0.5)
_THUMB_YAW_DEG = 40.0
_THUMB_PITCH_DEG = 30.0
_THUMB_ROLL_DEG = 70.0

# Finger base positions across the palm width, as fractions of the width.
_FINGER_Y_FRACTION = {"index": 3 / 8, "middle": 1 / 8, "ring": -1 / 8, "pinky": -3 / 8}
# Sign of the abduction axis (+z or -z) so that positive abduction spreads the finger.
_ABDUCTION_SIGN = {"index": 1.0, "middle": 1.0, "ring": -1.0, "pinky": -1.0}
# Each finger's key of hand.procedural (its three phalanx lengths), for the messages.
_CONFIG_KEYS = {
    "index": "index_m",
    "middle": "middle_m",
    "ring": "ring_m",
    "pinky": "pinky_m",
    "thumb": "thumb_m",
}


class ProceduralHand(HandModel):
    """The built-in right hand (see the module docstring for its frame).

    Attributes (all float64 metres / radians, read-only arrays):
        rest_joints: (16, 3) joint positions at the zero pose.
        rest_vertices: (V, 3) the zero-pose mesh, parts concatenated in MANO order.
        faces: (F, 3) int64; part_labels: (V,) int64; face_labels: (F,) int64.
        part_frames: (16, 3, 3) rest orientation of each part, columns = (long axis,
            flexion axis, their cross product); the palm's is the identity.
        tips: (5, 3) rest fingertip positions, in :data:`FINGERS` order (index, middle,
            pinky, ring, thumb).
        flexion_axes: (16, 3) unit flexion axis of each joint (row 0, the wrist: zero).
        abduction_axes: (16, 3) unit abduction axis, zero for joints without one.
        flexion_limits: (15, 2) rad, [min, max] flexion of joints 1..15.
        abduction_limits: (15, 2) rad, [min, max] abduction of joints 1..15 ([0, 0]
            where the joint has none).
        phalanx_shapes: (16, 3) each phalanx's tapered capsule in its part frame: the
            length (m) of its axis from the joint along +x, and its radii (m) at the
            joint and at the axis's end (row 0, the palm: zeros).
        palm_shape: (7,) the palm's rounded box: its centre (3,) m and half extents
            (3,) m in the model frame at rest, and its rounding radius (m).
        palmar_direction: (3,) the palm's outward normal on its grasping side at rest.
        settings: the ``hand.procedural`` settings it was made from.
    """

    palmar_direction = np.array([0.0, 0.0, -1.0])

    def __init__(self, procedural: HandProceduralSettings):
        p = procedural
        self.settings = procedural
        palm_len = float(p.palm_length_m)
        palm_w = float(p.palm_width_m)
        palm_t = float(p.palm_thickness_m)
        t_base = float(p.finger_thickness_base_m)
        t_tip = float(p.finger_thickness_tip_m)
        flex = np.radians(np.asarray(p.flexion_deg, dtype=np.float64))
        abd = np.radians(np.asarray(p.abduction_deg, dtype=np.float64))
        thumb_base = np.radians(np.asarray(p.thumb_base_deg, dtype=np.float64))
        finger_lengths = {"index": p.index_m, "middle": p.middle_m, "ring": p.ring_m, "pinky": p.pinky_m,
                          "thumb": p.thumb_m}
        if min(palm_len, palm_w, palm_t, t_base, t_tip) <= 0:
            raise ValueError("hand.procedural: dimensions must be positive")

        joints = np.zeros((N_PARTS, 3))
        frames = np.tile(np.eye(3), (N_PARTS, 1, 1))
        flex_axes = np.zeros((N_PARTS, 3))
        abd_axes = np.zeros((N_PARTS, 3))
        flex_lim = np.zeros((N_PARTS - 1, 2))
        abd_lim = np.zeros((N_PARTS - 1, 2))
        tips = np.zeros((len(FINGERS), 3))
        phalanx_shapes = np.zeros((N_PARTS, 3))
        part_local: dict[int, np.ndarray] = {}
        part_faces: dict[int, np.ndarray] = {}

        # The palm: a slab with fully rounded edges, x in [0, palm_len], centred in y, z.
        pv, pf = _rounded_box(
            (palm_len / 2, palm_w / 2, palm_t / 2), palm_t / 2, _PALM_SPACING_M
        )
        part_local[0], part_faces[0] = pv + np.array([palm_len / 2, 0.0, 0.0]), pf
        palm_shape = np.array([palm_len / 2, 0.0, 0.0, palm_len / 2, palm_w / 2, palm_t / 2, palm_t / 2])

        for fi, (finger, chain) in enumerate(FINGERS.items()):
            lengths = np.asarray(finger_lengths[finger], dtype=np.float64)
            if lengths.shape != (3,) or np.any(lengths <= 0):
                raise ValueError(f"hand.procedural.{_CONFIG_KEYS[finger]}: three positive lengths")
            if finger == "thumb":
                base = np.array(_THUMB_BASE_FRACTION) * (palm_len, palm_w, palm_t)
                frame = _thumb_frame()
            else:
                base = np.array([palm_len, _FINGER_Y_FRACTION[finger] * palm_w, 0.0])
                frame = np.eye(3)
            along, flex_axis = frame[:, 0], frame[:, 1]
            starts = np.concatenate(([0.0], np.cumsum(lengths)[:-1]))
            total = float(lengths.sum())
            tip_cap = t_tip / 2
            if lengths[2] <= tip_cap:
                raise ValueError(
                    f"hand.procedural.{_CONFIG_KEYS[finger]}: distal length must exceed "
                    "half the tip thickness"
                )

            def radius(s: float) -> float:
                # Linear taper from the base joint to the tip cap's centre.
                return t_base / 2 + (t_tip / 2 - t_base / 2) * s / (total - tip_cap)

            for seg, j in enumerate(chain):
                joints[j] = base + starts[seg] * along
                frames[j] = frame
                flex_axes[j] = flex_axis
                end = lengths[seg] - (tip_cap if seg == 2 else 0.0)
                phalanx_shapes[j] = (end, radius(starts[seg]), radius(starts[seg] + end))
                verts, faces = _tapered_capsule(
                    end, radius(starts[seg]), radius(starts[seg] + end), _PHALANX_SPACING_M
                )
                part_local[j], part_faces[j] = verts, faces
                flex_lim[j - 1] = flex
            tips[fi] = base + total * along
            if finger == "thumb":
                abd_axes[chain[0]] = -_thumb_motion_dir(frame)
                flex_lim[chain[0] - 1] = thumb_base
                abd_lim[chain[0] - 1] = thumb_base
            else:
                abd_axes[chain[0]] = np.array([0.0, 0.0, _ABDUCTION_SIGN[finger]])
                abd_lim[chain[0] - 1] = abd

        verts_all, faces_all, labels, face_labels = [], [], [], []
        offset = 0
        for k in range(N_PARTS):
            world = joints[k] + part_local[k] @ frames[k].T
            verts_all.append(world)
            faces_all.append(part_faces[k] + offset)
            labels.append(np.full(len(world), k, dtype=np.int64))
            face_labels.append(np.full(len(part_faces[k]), k, dtype=np.int64))
            offset += len(world)

        self.rest_joints = _frozen(joints)
        self.rest_vertices = _frozen(np.concatenate(verts_all))
        self.faces = _frozen(np.concatenate(faces_all).astype(np.int64))
        self.part_labels = _frozen(np.concatenate(labels))
        self.face_labels = _frozen(np.concatenate(face_labels))
        self.part_frames = _frozen(frames)
        self.tips = _frozen(tips)
        self.flexion_axes = _frozen(flex_axes)
        self.abduction_axes = _frozen(abd_axes)
        self.flexion_limits = _frozen(flex_lim)
        self.abduction_limits = _frozen(abd_lim)
        self.phalanx_shapes = _frozen(phalanx_shapes)
        self.palm_shape = _frozen(palm_shape)

    # --- joint axes and limits ------------------------------------------------------

    def flexion_axis(self, joint: int) -> np.ndarray:
        """Unit flexion axis (3,) of joint 1..15, local (= model frame at rest)."""
        _check_moving_joint(joint)
        return self.flexion_axes[joint].copy()

    def abduction_axis(self, joint: int) -> np.ndarray | None:
        """Unit abduction axis (3,) of a finger or thumb base joint, else None."""
        _check_moving_joint(joint)
        axis = self.abduction_axes[joint]
        return axis.copy() if np.any(axis) else None

    def clamp_angles(
        self, flexion: np.ndarray, abduction: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Clip joint angles to the limits.

        Args:
            flexion: (15,) rad, joints 1..15.
            abduction: (15,) rad or None (zeros); only base joints have any range.

        Returns:
            (flexion (15,), abduction (15,)) rad, float64, inside the limits.
        """
        f, a = _angles(flexion, abduction)
        return (
            np.clip(f, self.flexion_limits[:, 0], self.flexion_limits[:, 1]),
            np.clip(a, self.abduction_limits[:, 0], self.abduction_limits[:, 1]),
        )

    def pose_from_angles(
        self, flexion: np.ndarray, abduction: np.ndarray | None = None
    ) -> np.ndarray:
        """MANO ``hand_pose`` (15, 3) rad from joint angles (not clamped).

        Joint ``j`` gets ``R = R(abduction_axis, abduction) @ R(flexion_axis, flexion)``
        (flex about the finger's own axis, then swing it sideways), as axis-angle; a joint
        with no abduction gets exactly ``flexion_axis * flexion``.

        Args:
            flexion: (15,) rad, joints 1..15.
            abduction: (15,) rad or None (zeros).
        """
        f, a = _angles(flexion, abduction)
        pose = np.zeros((N_PARTS - 1, 3))
        for j in range(1, N_PARTS):
            rv_flex = self.flexion_axes[j] * f[j - 1]
            if a[j - 1] == 0.0:
                pose[j - 1] = rv_flex
            else:
                if not np.any(self.abduction_axes[j]):
                    raise ValueError(f"joint {j} has no abduction degree of freedom")
                pose[j - 1] = rotvec_compose_np(rv_flex, self.abduction_axes[j] * a[j - 1])
        return pose

    # --- posing ---------------------------------------------------------------------

    def forward_torch(
        self, global_orient: torch.Tensor, hand_pose: torch.Tensor, transl: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Differentiable posing with rigid parts.

        Args:
            global_orient: (B, 3) rad; hand_pose: (B, 15, 3) or (B, 45) rad; transl:
                (B, 3) m (unbatched inputs give B = 1). float32 or float64.

        Returns:
            vertices (B, V, 3) m and joints (B, 16, 3) m, in the input's dtype.
        """
        joints, transforms = forward_kinematics(
            global_orient, hand_pose, transl, self._tensor("rest_joints", global_orient)
        )
        verts = skin_rigid(
            self._tensor("rest_vertices", global_orient),
            self._tensor("part_labels", global_orient),
            transforms,
        )
        return verts, joints


# --- geometry ---------------------------------------------------------------------------


def _thumb_frame() -> np.ndarray:
    """Rest frame of the thumb (columns: long axis d, flexion axis f, d x f)."""
    yaw, pitch = math.radians(_THUMB_YAW_DEG), math.radians(_THUMB_PITCH_DEG)
    cp = math.cos(pitch)
    d = np.array([cp * math.cos(yaw), cp * math.sin(yaw), -math.sin(pitch)])
    palmar = np.array([0.0, 0.0, -1.0])
    palmar = palmar - (palmar @ d) * d
    palmar /= np.linalg.norm(palmar)
    ulnar = np.cross(palmar, d)  # across the palm, towards the fingers
    roll = math.radians(_THUMB_ROLL_DEG)
    motion = math.cos(roll) * palmar + math.sin(roll) * ulnar  # where flexion moves the tip
    f = np.cross(d, motion)
    return np.stack((d, f, np.cross(d, f)), axis=1)


def _thumb_motion_dir(frame: np.ndarray) -> np.ndarray:
    """The direction (3,) in which flexion moves the thumb tip: f x d."""
    return np.cross(frame[:, 1], frame[:, 0])


def _axis_coords(inner_half: float, n_inner: int) -> np.ndarray:
    """Grid coordinates along one axis of a rounded box of rounding radius 1.

    Uniform in [-inner_half, inner_half] (``n_inner`` segments; a single 0 if
    ``inner_half`` is 0), then ``_ROUND_SEGMENTS`` points on each side placed at
    ``inner_half + tan(phi)`` so that the rounding arc is sampled at equal angles.
    """
    inner = np.linspace(-inner_half, inner_half, n_inner + 1) if inner_half > 0 else np.zeros(1)
    phi = np.arange(1, _ROUND_SEGMENTS + 1) * (math.pi / 4) / _ROUND_SEGMENTS
    zone = np.tan(phi)
    zone[-1] = 1.0  # tan(pi/4), exactly
    return np.concatenate((-inner_half - zone[::-1], inner, inner_half + zone))


def _box_surface(xs: np.ndarray, ys: np.ndarray, zs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The boundary of a 3D grid: (points (V, 3), quads (Q, 4)), quads counter-clockwise
    seen from outside."""
    shape = (len(xs), len(ys), len(zs))
    boundary = np.zeros(shape, dtype=bool)
    boundary[[0, -1], :, :] = True
    boundary[:, [0, -1], :] = True
    boundary[:, :, [0, -1]] = True
    idx = np.full(shape, -1, dtype=np.int64)
    idx[boundary] = np.arange(int(boundary.sum()))
    grid = np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), axis=-1)
    points = grid[boundary]
    quads = []
    # (a, b, c, d) below runs +e1 then +e2 of the face's two other axes: normal e1 x e2,
    # which is +x, -y, +z for axes 0, 1, 2.
    param_sign = (1, -1, 1)
    for axis in range(3):
        for side, outward in ((0, -1), (-1, 1)):
            q = np.take(idx, [side], axis=axis).squeeze(axis)
            quad = np.stack((q[:-1, :-1], q[1:, :-1], q[1:, 1:], q[:-1, 1:]), -1).reshape(-1, 4)
            if param_sign[axis] * outward < 0:
                quad = quad[:, ::-1]
            quads.append(quad)
    return points, np.concatenate(quads)


def _triangulate(vertices: np.ndarray, quads: np.ndarray) -> np.ndarray:
    """Split each quad (Q, 4) into two triangles along the diagonal that keeps the
    surface convex there (the other two corners fold inwards): faces (2Q, 3) int64."""
    a, b, c, d = (vertices[quads[:, i]] for i in range(4))
    normal_abc = np.cross(b - a, c - a)
    fold = np.einsum("ij,ij->i", normal_abc, d - a)
    use_ac = fold <= 0.0  # d lies inside the plane of (a, b, c): split along a-c
    q = quads
    first = np.where(use_ac[:, None], q[:, [0, 1, 2]], q[:, [0, 1, 3]])
    second = np.where(use_ac[:, None], q[:, [0, 2, 3]], q[:, [1, 2, 3]])
    return np.concatenate((first, second)).astype(np.int64)


def _round(points: np.ndarray, inner_half: np.ndarray) -> np.ndarray:
    """Map box-grid points onto the rounded box: inner core + unit-radius rounding."""
    core = np.clip(points, -inner_half, inner_half)
    out = points - core
    return core + out / np.linalg.norm(out, axis=1, keepdims=True)


def _rounded_box(half: tuple[float, float, float], radius: float, spacing: float):
    """A box of half-extents ``half`` (m) with edges rounded by ``radius`` (m), centred
    at the origin: (vertices (V, 3), faces (F, 3)), convex."""
    inner = np.array(half) - radius
    if np.any(inner < 0):
        raise ValueError("rounding radius larger than a half-extent")
    coords = [
        _axis_coords(c / radius, max(1, math.ceil(2 * c / spacing)) if c > 0 else 0)
        for c in inner
    ]
    pts, quads = _box_surface(*coords)
    verts = _round(pts, inner / radius) * radius
    return verts, _triangulate(verts, quads)


def _tapered_capsule(length: float, r0: float, r1: float, spacing: float):
    """The convex hull of two spheres on the +x axis, radius r0 at x=0 and r1 at
    x=length (m): (vertices (V, 3), faces (F, 3)).

    The cone between them is tangent to both spheres: it touches them at the angle
    alpha (sin alpha = (r0 - r1) / length) ahead of their equators.
    """
    if length <= abs(r0 - r1):
        raise ValueError("capsule shorter than its change of radius")
    alpha = math.asin((r0 - r1) / length)
    n_body = max(1, math.ceil(length / spacing))
    xs = _axis_coords(1.0, n_body)
    yz = _axis_coords(0.0, 0)
    pts, quads = _box_surface(xs, yz, yz)
    unit = _round(pts, np.array([1.0, 0.0, 0.0]))
    u, vw = unit[:, 0], unit[:, 1:]
    s = np.linalg.norm(vw, axis=1)
    perp = vw / np.where(s > 0, s, 1.0)[:, None]  # unit direction around the axis
    back, front = u < -1.0, u > 1.0
    # Polar angle on the unit caps (0 at the pole, pi/2 at the rim), stretched so the
    # back cap covers pi/2 + alpha of its sphere and the front cap pi/2 - alpha.
    theta = np.arccos(np.clip(np.abs(np.where(back, u + 1.0, u - 1.0)), 0.0, 1.0))
    t = np.clip((u + 1.0) / 2.0, 0.0, 1.0)
    x = r0 * math.sin(alpha) + t * (length + (r1 - r0) * math.sin(alpha))
    rho = (r0 + t * (r1 - r0)) * math.cos(alpha)
    th_b = theta * (math.pi / 2 + alpha) / (math.pi / 2)
    th_f = theta * (math.pi / 2 - alpha) / (math.pi / 2)
    x = np.where(back, -r0 * np.cos(th_b), np.where(front, length + r1 * np.cos(th_f), x))
    rho = np.where(back, r0 * np.sin(th_b), np.where(front, r1 * np.sin(th_f), rho))
    verts = np.column_stack((x, rho[:, None] * perp))
    return verts, _triangulate(verts, quads)


def _angles(flexion, abduction) -> tuple[np.ndarray, np.ndarray]:
    f = np.asarray(flexion, dtype=np.float64).reshape(-1)
    if abduction is None:
        abduction = np.zeros(N_PARTS - 1)
    a = np.asarray(abduction, dtype=np.float64).reshape(-1)
    if f.shape != (N_PARTS - 1,) or a.shape != (N_PARTS - 1,):
        raise ValueError(f"flexion and abduction must be (15,) rad; got {f.shape}, {a.shape}")
    return f, a


def _check_moving_joint(joint: int) -> None:
    if not 1 <= int(joint) < N_PARTS:
        raise ValueError(f"joint {joint}: only joints 1..15 have axes (0 is the wrist)")


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.ascontiguousarray(arr)
    arr.setflags(write=False)
    return arr

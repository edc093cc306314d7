"""The demo's grasp planner: palm placed along an approach, fingers closed to contact.

As a grasp planner would (METHOD.md 10): the palm is turned to face the object along
an approach direction, with a wrist roll, and moved in until the open hand is a
standoff away from the surface (a power grasp presses the palm in by the squeeze);
then each taking part finger is closed from its base joint outwards, each joint until
its segment (or a segment beyond it) touches the surface, pressed in by the squeeze.
Contact is judged with the object's exact signed distance function, so no vertex of
the hand is ever deeper in the object than the squeeze.

Grasp kinds, so that the labels show holds and drops:

- ``power``: palm on the object, all five fingers wrapping it;
- ``precision``: palm away, thumb and one or two fingers meeting it at their tips;
- ``weak``: palm away, one or two fingers barely curled: these cannot hold.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from forcelabel.demo.objects import DemoObject
from forcelabel.hand.kinematics import HandModel
from forcelabel.hand.parts import descendants

#: The joints of each finger, base to tip (MANO order).
CHAINS = {"index": (1, 2, 3), "middle": (4, 5, 6), "pinky": (7, 8, 9), "ring": (10, 11, 12), "thumb": (13, 14, 15)}

# Planner resolution (its own choices, not numbers of the method): the angle step
# of a closing joint and the bisection steps that refine its contact angle.
_STEP_RAD = math.radians(4.0)
_BISECT = 12
_KINDS = ("power", "precision", "weak")


@dataclass(frozen=True)
class Grasp:
    """A planned grasp: the MANO-layout pose and what it is.

    global_orient (3,) rad, hand_pose (15, 3) rad, transl (3,) m; object_pos (3,) m
    and object_quat (4,) w-first place the object in the world; kind is one of
    power / precision / weak; squeeze_m the press-in depth; vertices (V, 3) m the
    posed hand.
    """

    global_orient: np.ndarray
    hand_pose: np.ndarray
    transl: np.ndarray
    object_pos: np.ndarray
    object_quat: np.ndarray
    kind: str
    squeeze_m: float
    vertices: np.ndarray


def _rotvec(mat: np.ndarray) -> np.ndarray:
    """Axis-angle (3,) of a rotation matrix (3, 3)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(mat).as_rotvec()


def _yaw_quat(yaw: float) -> np.ndarray:
    return np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])


def _hand_rotation(approach: np.ndarray, roll: float) -> np.ndarray:
    """Rotation (3, 3) turning the palm (-z of the hand) to ``approach``, fingers rolled."""
    a = approach / np.linalg.norm(approach)
    helper = np.array([0.0, 0.0, 1.0]) if abs(a[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(a, helper)
    u /= np.linalg.norm(u)
    v = np.cross(a, u)
    fingers = math.cos(roll) * u + math.sin(roll) * v
    ez = -a
    ey = np.cross(ez, fingers)
    return np.column_stack([fingers, ey, ez])


class GraspPlanner:
    """Plans grasps of one object placed in the world by a hand model."""

    def __init__(self, hand: HandModel, obj: DemoObject, pos: np.ndarray, quat: np.ndarray, flexion_limits: np.ndarray):
        from forcelabel.meshes import quat_to_matrix

        self.hand = hand
        self.obj = obj
        self.pos = np.asarray(pos, dtype=np.float64)
        self.rot = quat_to_matrix(quat)
        self.flexion_limits = flexion_limits
        self.labels = hand.part_labels
        self.centre = self.rot @ obj.mesh.bounds.mean(axis=0) + self.pos

    def sdf(self, points: np.ndarray) -> np.ndarray:
        """The object's signed distance (n,) m at world points (n, 3); < 0 inside."""
        return self.obj.sdf((points - self.pos) @ self.rot)

    def _verts(self, orient: np.ndarray, transl: np.ndarray, flexion: np.ndarray, abduction: np.ndarray) -> np.ndarray:
        pose = self.hand.pose_from_angles(flexion, abduction)
        return self.hand.pose(orient, pose, transl).vertices

    def place(self, rot: np.ndarray, standoff: float, palm_point: np.ndarray,
              flexion: np.ndarray, abduction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The translation (3,) m that puts the open hand ``standoff`` m from the object.

        The hand moves along the approach line through the object's centre until
        the least signed distance of its vertices is ``standoff``.
        """
        orient = _rotvec(rot)
        approach = -rot[:, 2]
        rest = self._verts(orient, np.zeros(3), flexion, abduction)

        def transl_at(s: float) -> np.ndarray:
            return self.centre - approach * s - rot @ palm_point

        def gap(s: float) -> float:
            return float(self.sdf(rest + transl_at(s)).min())

        lo, hi = 0.0, 0.4
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if gap(mid) < standoff:
                lo = mid
            else:
                hi = mid
        return orient, transl_at(hi)

    def close(self, orient: np.ndarray, transl: np.ndarray, flexion: np.ndarray, abduction: np.ndarray,
              joints: tuple[int, ...], squeeze: float, max_angle: float | None = None) -> np.ndarray:
        """Close ``joints`` in order, each until contact pressed in by ``squeeze`` m."""
        flexion = flexion.copy()
        for j in joints:
            moving = np.isin(self.labels, descendants(j, include_self=True))
            top = self.flexion_limits[j - 1, 1] if max_angle is None else min(max_angle, self.flexion_limits[j - 1, 1])

            def depth(angle: float) -> float:
                f = flexion.copy()
                f[j - 1] = angle
                verts = self._verts(orient, transl, f, abduction)[moving]
                return float(-self.sdf(verts).min())

            good = flexion[j - 1]
            bad = None
            angle = good
            while angle < top:
                angle = min(angle + _STEP_RAD, top)
                if depth(angle) > squeeze:
                    bad = angle
                    break
                good = angle
            if bad is not None:
                for _ in range(_BISECT):
                    mid = 0.5 * (good + bad)
                    if depth(mid) > squeeze:
                        bad = mid
                    else:
                        good = mid
            flexion[j - 1] = good
        return flexion


def plan_grasp(planner: GraspPlanner, rng: np.random.Generator, kind: str, squeeze: float,
               standoff: float, object_pos: np.ndarray, object_quat: np.ndarray) -> Grasp:
    """Plan one grasp of ``kind`` with random approach, roll and fingers from ``rng``."""
    hand = planner.hand
    azimuth = rng.uniform(0.0, 2.0 * math.pi)
    if kind == "power":
        elevation = rng.uniform(-80.0, 30.0)
    else:
        elevation = rng.uniform(-60.0, 60.0)
    el = math.radians(elevation)
    approach = -np.array([math.cos(el) * math.cos(azimuth), math.cos(el) * math.sin(azimuth), math.sin(el)])
    roll = rng.uniform(-0.5, 0.5) + (0.0 if rng.uniform() < 0.7 else rng.uniform(0.0, math.pi))
    rot = _hand_rotation(approach, roll)

    flexion = np.zeros(15)
    abduction = np.zeros(15)
    palm = hand.rest_vertices[hand.part_labels == 0]
    palm_point = np.array([palm[:, 0].mean(), 0.0, palm[:, 2].min()])
    if kind == "power":
        fingers = ["thumb", "index", "middle", "ring", "pinky"]
        palm_gap = -squeeze
    elif kind == "precision":
        fingers = ["thumb", "index"] + (["middle"] if rng.uniform() < 0.6 else [])
        palm_gap = rng.uniform(0.015, 0.035)
    else:
        fingers = list(rng.choice(["index", "middle", "ring"], size=int(rng.integers(1, 3)), replace=False))
        palm_gap = rng.uniform(0.005, 0.03)
    orient, transl = planner.place(rot, palm_gap, palm_point, flexion, abduction)
    max_angle = math.radians(25.0) if kind == "weak" else None
    for name in ("index", "middle", "ring", "pinky", "thumb"):
        if name in fingers:
            flexion = planner.close(orient, transl, flexion, abduction, CHAINS[name], squeeze, max_angle)
        else:
            # a finger that takes no part rests slightly curled, never in the object
            flexion = planner.close(orient, transl, flexion, abduction, CHAINS[name], squeeze, math.radians(15.0))
    hand_pose = hand.pose_from_angles(flexion, abduction)
    verts = hand.pose(orient, hand_pose, transl).vertices
    return Grasp(orient, hand_pose, transl, object_pos, object_quat, kind, squeeze, verts)


def kinds(n: int, rng: np.random.Generator) -> list[str]:
    """The kinds of n grasps: about half power, a third precision, the rest weak."""
    weights = np.array([0.45, 0.33, 0.22])
    counts = np.floor(weights * n).astype(int)
    counts[0] += n - counts.sum()
    out = [k for k, c in zip(_KINDS, counts) for _ in range(c)]
    return [out[i] for i in rng.permutation(n)]


__all__ = ["CHAINS", "Grasp", "GraspPlanner", "kinds", "plan_grasp", "_yaw_quat"]

"""The demo's grasp planner: palm placed along an approach, fingers closed to contact.

As a grasp planner would (docs/method.md 10): the palm is turned to face the object along
an approach direction, with a wrist roll, and moved in until the open hand is a
standoff away from the surface (a power grasp presses the palm in by the squeeze);
then each taking part finger is closed from its base joint outwards, each joint until
its segment (or a segment beyond it) touches the surface, pressed in by the squeeze.
Contact is judged with the object's exact signed distance function, so no vertex of
the hand is ever deeper in the object than the squeeze.

Grasp kinds, so that the labels show holds and drops:

- ``power``: palm on the object, all five fingers wrapping it (the thumb swung back
  while the palm comes in, then closed round from the other side);
- ``precision``: palm away, the thumb's tip opposing the index's (and the middle's):
  the point where the two tips meet in a pinch is aimed at the object, so that both
  close onto it from opposite sides;
- ``weak``: palm and thumb away, one or two fingertips curled onto it (at most 35
  degrees a joint): these cannot hold.

A planner keeps the grasps that do what they should: each grasp is drawn up to
``_ATTEMPTS`` times until it looks like its kind (palm and four fingers with the
thumb on the object; thumb and index tips on it; a finger but neither palm nor thumb).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from forcelabel.datasets.demo.objects import DemoObject
from forcelabel.hand.kinematics import HandModel
from forcelabel.hand.parts import descendants

#: The joints of each finger, base to tip (MANO order).
CHAINS = {"index": (1, 2, 3), "middle": (4, 5, 6), "pinky": (7, 8, 9), "ring": (10, 11, 12), "thumb": (13, 14, 15)}

# Planner resolution (its own choices, not numbers of the method): the angle step
# of a closing joint and the bisection steps that refine its contact angle.
_STEP_RAD = math.radians(4.0)
_BISECT = 12
_KINDS = ("power", "precision", "weak")
#: Approach elevation range of each kind (deg; -90: hand below the object, palm up).
_ELEVATION_DEG = {"power": (-70.0, 20.0), "precision": (-30.0, 30.0), "weak": (-20.0, 70.0)}
#: Where the approach line meets the palm, as fractions of its length (from the wrist)
#: and of its half width (towards the thumb): power grasps wrap the fingers round the
#: object, precision grasps bring it between thumb and index.
_AIM_FRACTION = {"power": (0.75, 0.0)}
#: Precision grasps: the fingertips' gap to the surface before closing (m), and the
#: preshape (rad, base to tip) of the fingers that take part and of those tucked away.
_PRECISION_GAP_M = (0.003, 0.012)
_WEAK_GAP_M = (0.002, 0.01)
_PRESHAPE_RAD = {"active": (0.3, 0.3, 0.15), "tucked": (1.2, 1.2, 0.8)}
#: The pinch (rad) in which the built-in thumb's tip meets the index's: index flexion
#: (base to tip), thumb flexion and its base's second degree of freedom. A precision
#: grasp aims the point where the two tips meet at the object, so that closing from the
#: open preshape brings both tips onto it from opposite sides.
_PINCH_RAD = {"index": (0.785, 0.873, 0.349), "thumb": ((0.341, 0.492, 0.008), -0.090)}
#: The thumb's preshape: flexion of its three joints and its base's second degree of
#: freedom (rad). Precision: opposing the index finger's tip across the object; power
#: and weak: the base swung back (dorsally), so that the open hand's palm meets the
#: object before the thumb does and the thumb then wraps it from the other side.
_THUMB_PRESHAPE_RAD = {"precision": ((0.0, 0.1, 0.0), 0.0), "power": ((-0.5, 0.0, 0.0), 0.0),
                       "weak": ((-0.52, 0.0, 0.0), 0.0)}
_ROLL_SPREAD_RAD = 0.25
#: A weak grasp's fingers close at most this far (deg): they touch, they do not hold.
_WEAK_MAX_DEG = 35.0
#: A part counts as touching the object within this distance of its surface (m) ...
_TOUCH_M = 0.001
#: ... and a grasp is drawn at most this many times until it looks like its kind.
_ATTEMPTS = 6
#: The deepest a hand vertex may lie inside the object's convex hull (m). The
#: simulation sees the object as CoACD's hulls, each the hull of a piece of the mesh,
#: so inside them all; a finger in a cavity that the hulls fill (a bowl's rim, a mug's
#: handle) would press into solid hulls (demo_023: 11.6 mm, forces of 17 000 m g).
#: Under the label-sanity flag's 1 cm (``sanity.max_hull_penetration_m``).
_HULL_DEPTH_M = 0.008
#: A draw in a cavity does not count among the attempts; at most this many times
#: ``_ATTEMPTS`` draws are made in all.
_CAVITY_DRAWS = 3
#: The mix of grasp kinds.
_KIND_SHARES = {"power": 0.6, "precision": 0.22, "weak": 0.18}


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

    def hull_depth(self, points: np.ndarray) -> np.ndarray:
        """How deep (n,) m world points (n, 3) lie inside the object's convex hull
        (0 outside): the least distance to its face planes."""
        if not hasattr(self, "_hull_planes"):
            from scipy.spatial import ConvexHull

            self._hull_planes = ConvexHull(np.asarray(self.obj.mesh.vertices, dtype=np.float64)).equations
        local = (points - self.pos) @ self.rot
        signed = local @ self._hull_planes[:, :3].T + self._hull_planes[:, 3]  # (n, faces), < 0 inside
        return np.maximum(-signed.max(axis=1), 0.0)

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


def _preshape(kind: str, fingers: list[str]) -> np.ndarray:
    """Joint flexion (15,) rad before placing: the thumb as :data:`_THUMB_PRESHAPE_RAD`
    says for the kind; a precision grasp also pre-curls the fingers that take part
    (their tips lead) and tucks the others away."""
    flexion = np.zeros(15)
    flexion[[j - 1 for j in CHAINS["thumb"]]] = _THUMB_PRESHAPE_RAD[kind][0]
    if kind != "precision":
        return flexion
    for name, joints in CHAINS.items():
        if name == "thumb":
            continue
        else:
            angles = _PRESHAPE_RAD["active" if name in fingers else "tucked"]
        flexion[[j - 1 for j in joints]] = angles
    return flexion


def _aim_point(hand: HandModel, kind: str, flexion: np.ndarray, abduction: np.ndarray,
               fingers: list[str]) -> np.ndarray:
    """The point (3,) m of the hand (its own frame, preshaped) the approach line meets.

    Power grasps: a point of the palm's surface (fractions of its length and half
    width, :data:`_AIM_FRACTION`). Precision grasps: where the thumb's and the index
    finger's tips meet in the pinch :data:`_PINCH_RAD`. Weak grasps: the centroid of
    the tips of the ``fingers`` that take part, so that they, not the palm, meet it.
    """
    if kind == "precision":
        pinch, pinch_abd = np.zeros(15), np.zeros(15)
        pinch[[j - 1 for j in CHAINS["index"]]] = _PINCH_RAD["index"]
        pinch[[j - 1 for j in CHAINS["thumb"]]] = _PINCH_RAD["thumb"][0]
        pinch_abd[CHAINS["thumb"][0] - 1] = _PINCH_RAD["thumb"][1]
        posed = hand.pose(hand_pose=hand.pose_from_angles(pinch, pinch_abd))
        tips = [posed.vertices[posed.part_labels == part].mean(axis=0) for part in (3, 15)]
        return 0.5 * (tips[0] + tips[1])
    posed = hand.pose(hand_pose=hand.pose_from_angles(flexion, abduction))
    if kind == "weak":
        return np.mean([posed.vertices[posed.part_labels == CHAINS[f][-1]].mean(axis=0) for f in fingers], axis=0)
    palm = posed.vertices[posed.part_labels == 0]
    x0, x1 = palm[:, 0].min(), palm[:, 0].max()
    fx, fy = _AIM_FRACTION[kind]
    return np.array([x0 + fx * (x1 - x0), fy * palm[:, 1].max(), palm[:, 2].min()])


def touching(planner: GraspPlanner, vertices: np.ndarray) -> tuple[bool, set[str]]:
    """Whether the palm and which fingers of a posed hand (vertices (V, 3) m, world)
    reach within :data:`_TOUCH_M` of the object's surface."""
    d = planner.sdf(vertices)
    labels = planner.labels
    fingers = {name for name, chain in CHAINS.items() if d[np.isin(labels, chain)].min() < _TOUCH_M}
    return bool(d[labels == 0].min() < _TOUCH_M), fingers


def _looks_like(kind: str, palm: bool, fingers: set[str]) -> bool:
    """Whether a planned grasp is what its kind should look like: a power grasp has its
    palm and at least four fingers on the object, a precision grasp its thumb and index
    tips, a weak grasp some finger but neither thumb nor palm."""
    if kind == "power":
        return palm and len(fingers) >= 4 and "thumb" in fingers
    if kind == "precision":
        return {"thumb", "index"} <= fingers
    return not palm and "thumb" not in fingers and len(fingers) >= 1


def plan_grasp(planner: GraspPlanner, rng: np.random.Generator, kind: str, squeeze: float,
               standoff: float, object_pos: np.ndarray, object_quat: np.ndarray) -> Grasp:
    """Plan one grasp of ``kind`` with random approach, roll and fingers from ``rng``.

    As a planner keeps a grasp that does what it should, up to :data:`_ATTEMPTS`
    draws with no vertex deeper than :data:`_HULL_DEPTH_M` in the object's convex hull
    are judged (draws in a cavity are dropped, up to :data:`_CAVITY_DRAWS` times as
    many draws in all) and the first that looks like its kind (:func:`_looks_like`) is
    kept; if none does, the judged one with the most fingers on the object (for a weak
    grasp: the last).
    """
    best, best_score = None, -np.inf
    judged = 0
    for _ in range(_CAVITY_DRAWS * _ATTEMPTS):
        grasp = _plan_once(planner, rng, kind, squeeze, standoff, object_pos, object_quat)
        if planner.hull_depth(grasp.vertices).max() > _HULL_DEPTH_M:
            if best is None:
                best = grasp  # kept only if no draw keeps out of the cavities
            continue
        palm, fingers = touching(planner, grasp.vertices)
        if _looks_like(kind, palm, fingers):
            return grasp
        score = len(fingers) + palm if kind != "weak" else 0
        if score >= best_score:
            best, best_score = grasp, score
        judged += 1
        if judged == _ATTEMPTS:
            break
    return best


def _plan_once(planner: GraspPlanner, rng: np.random.Generator, kind: str, squeeze: float,
               standoff: float, object_pos: np.ndarray, object_quat: np.ndarray) -> Grasp:
    """One draw of :func:`plan_grasp`."""
    hand = planner.hand
    azimuth = rng.uniform(0.0, 2.0 * math.pi)
    elevation = rng.uniform(*_ELEVATION_DEG[kind])
    el = math.radians(elevation)
    approach = -np.array([math.cos(el) * math.cos(azimuth), math.cos(el) * math.sin(azimuth), math.sin(el)])
    # fingers across the object's vertical axis, either way round, a little tilted
    roll = rng.normal(0.0, _ROLL_SPREAD_RAD) + (math.pi if rng.uniform() < 0.5 else 0.0)
    rot = _hand_rotation(approach, roll)

    abduction = np.zeros(15)
    if kind == "power":
        fingers = ["thumb", "index", "middle", "ring", "pinky"]
        gap = -squeeze  # the palm pressed on the object
    elif kind == "precision":
        fingers = ["thumb", "index"] + (["middle"] if rng.uniform() < 0.6 else [])
        gap = rng.uniform(*_PRECISION_GAP_M)  # the fingertips near the surface
    else:
        fingers = list(rng.choice(["index", "middle", "ring"], size=int(rng.integers(1, 3)), replace=False))
        gap = rng.uniform(*_WEAK_GAP_M)
    flexion = _preshape(kind, fingers)
    abduction[CHAINS["thumb"][0] - 1] = _THUMB_PRESHAPE_RAD[kind][1]
    orient, transl = planner.place(rot, gap, _aim_point(hand, kind, flexion, abduction, fingers), flexion, abduction)
    max_angle = math.radians(_WEAK_MAX_DEG) if kind == "weak" else None
    for name in ("index", "middle", "ring", "pinky", "thumb"):
        if name in fingers:
            flexion = planner.close(orient, transl, flexion, abduction, CHAINS[name], squeeze, max_angle)
        elif kind == "weak" and name == "thumb":
            continue  # swung back, out of the way
        else:
            # a finger that takes no part rests slightly curled, never in the object
            flexion = planner.close(orient, transl, flexion, abduction, CHAINS[name], squeeze, math.radians(15.0))
    hand_pose = hand.pose_from_angles(flexion, abduction)
    verts = hand.pose(orient, hand_pose, transl).vertices
    return Grasp(orient, hand_pose, transl, object_pos, object_quat, kind, squeeze, verts)


def kinds(n: int, rng: np.random.Generator) -> list[str]:
    """The kinds of n grasps: :data:`_KIND_SHARES` of power, precision and weak."""
    weights = np.array([_KIND_SHARES[k] for k in _KINDS])
    counts = np.floor(weights * n).astype(int)
    counts[0] += n - counts.sum()
    out = [k for k, c in zip(_KINDS, counts) for _ in range(c)]
    return [out[i] for i in rng.permutation(n)]


__all__ = ["CHAINS", "Grasp", "GraspPlanner", "kinds", "plan_grasp", "touching", "_yaw_quat"]

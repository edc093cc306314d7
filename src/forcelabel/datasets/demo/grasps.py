"""The demo's grasp planner: palm placed along an approach, fingers closed to contact.

As a grasp planner would (docs/method.md 10): the palm is turned to face the object along
an approach line through its centre of mass, with a wrist roll, and moved in until the
open hand is a standoff away from the surface (a power grasp presses the palm in);
then each taking part finger is closed from its base joint outwards, each joint until
its segment (or a segment beyond it) touches the surface pressed in by a soft tissue's
depth, drawn for each segment from a range. Contact is judged as the simulation will
see it (:meth:`GraspPlanner.depth`): by the object's exact signed distance at the hand's
vertices and by the object's surface inside each hand part's convex hull, so that no
hand part is deeper in the object than its drawn depth, not even where a thin wall
passes through a finger between its vertices.

Grasp kinds, so that the labels show holds and drops:

- ``power``: palm on the object, all five fingers wrapping it (the thumb swung back
  while the palm comes in, then closed round from the other side);
- ``precision``: a tripod, palm away: the thumb (swung back and out) and the index and
  middle fingers (nearly straight) opened round the object's centre of mass, then
  closed onto it from opposite sides, so that three point contacts can hold it;
- ``weak``: palm and thumb away, one or two fingertips curled onto it (at most 35
  degrees a joint): these cannot hold.

A planner keeps the grasps that do what they should: each grasp is drawn up to
``_ATTEMPTS`` times until it looks like its kind (palm and four fingers with the
thumb on the object; thumb, index and middle tips on it; a finger but neither palm
nor thumb).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from forcelabel.datasets.demo import KINDS
from forcelabel.datasets.demo.objects import DemoObject
from forcelabel.hand.kinematics import HandModel
from forcelabel.hand.parts import N_PARTS, descendants

#: The joints of each finger, base to tip (MANO order).
CHAINS = {"index": (1, 2, 3), "middle": (4, 5, 6), "pinky": (7, 8, 9), "ring": (10, 11, 12), "thumb": (13, 14, 15)}

# Planner resolution (its own choices, not numbers of the method): the angle step
# of a closing joint and the bisection steps that refine its contact angle.
_STEP_RAD = math.radians(4.0)
_BISECT = 12
#: Placing the hand: how far (m) along the approach line it may start, and the bisection
#: steps that find where its gap is the standoff (to 0.4 m / 2^30, under a nanometre).
_PLACE_REACH_M = 0.4
_PLACE_BISECT = 30
#: Spacing (m) of the object's surface points that find a thin wall passing through a
#: hand part (:meth:`GraspPlanner.crossing_depth`): under a mug's 4 mm wall.
_SURFACE_SPACING_M = 0.0015
#: ... which can only happen where a part's vertices are this near the surface (m): the
#: built-in hand's vertices are at most 10 mm apart (the palm's).
_CROSSING_REACH_M = 0.01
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
_PRESHAPE_RAD = {"active": (0.1, 0.1, 0.1), "tucked": (1.2, 1.2, 0.8)}
#: The thumb's preshape: flexion of its three joints and its base's second degree of
#: freedom (rad). Precision: opposing the index finger's tip across the object; power
#: and weak: the base swung back (dorsally), so that the open hand's palm meets the
#: object before the thumb does and the thumb then wraps it from the other side.
_THUMB_PRESHAPE_RAD = {"precision": ((-0.5, 0.0, 0.0), 0.3), "power": ((-0.5, 0.0, 0.0), 0.0),
                       "weak": ((-0.52, 0.0, 0.0), 0.0)}
_ROLL_SPREAD_RAD = 0.25
#: A weak grasp's fingers close at most this far (deg): they touch, they do not hold.
_WEAK_MAX_DEG = 35.0
#: A part counts as touching the object within this distance of its surface (m) ...
_TOUCH_M = 0.001
#: ... and a grasp is drawn at most this many times until it looks like its kind and,
#: for power and precision grasps, its forces nearly cancel: at most this
#: :meth:`GraspPlanner.imbalance` (on the demo, every power grasp that fell had 0.78
#: or more, nine in ten of those that held less; the precision grasps that held, 0.3-0.5).
_ATTEMPTS = 10
_MAX_IMBALANCE = {"power": 0.7, "precision": 0.5}
#: The mix of grasp kinds.
_KIND_SHARES = {"power": 0.6, "precision": 0.22, "weak": 0.18}


@dataclass(frozen=True)
class Grasp:
    """A planned grasp: the MANO-layout pose and what it is.

    global_orient (3,) rad, hand_pose (15, 3) rad, transl (3,) m; object_pos (3,) m
    and object_quat (4,) w-first place the object in the world; kind is one of
    power / precision / weak; squeeze_m (16,) m the soft tissue's press-in depth of the
    palm and of each joint's segment (MANO part order); vertices (V, 3) m the posed hand.
    """

    global_orient: np.ndarray
    hand_pose: np.ndarray
    transl: np.ndarray
    object_pos: np.ndarray
    object_quat: np.ndarray
    kind: str
    squeeze_m: np.ndarray
    vertices: np.ndarray


def _rotvec(mat: np.ndarray) -> np.ndarray:
    """Axis-angle (3,) of a rotation matrix (3, 3)."""
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(mat).as_rotvec()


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


def _part_hull_planes(vertices: np.ndarray, labels: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Each hand part's convex hull at rest (vertices (V, 3) m, part labels (V,)) as its
    faces' planes: outward unit normals (F, 3) and offsets (F,) m, so that a point x is
    outside face f by ``normals[f] @ x - offsets[f]``. The built-in hand's parts are
    rigid, so a part's hull in any pose is its rest hull moved with it."""
    from scipy.spatial import ConvexHull

    planes = []
    for part in range(N_PARTS):
        hull = ConvexHull(vertices[labels == part])
        planes.append((hull.equations[:, :3].copy(), -hull.equations[:, 3].copy()))
    return planes


@dataclass(frozen=True)
class PosedParts:
    """A posed hand as its rigid parts' placements: part k's rest point x is at
    ``rot[k] @ x + trans[k]``; rot (16, 3, 3), trans (16, 3) m."""

    rot: np.ndarray
    trans: np.ndarray

    def moved(self, shift: np.ndarray) -> "PosedParts":
        """The same pose translated by ``shift`` (3,) m."""
        return PosedParts(self.rot, self.trans + shift)


class GraspPlanner:
    """Plans grasps of one object placed in the world by a hand model with rigid parts."""

    def __init__(self, hand: HandModel, obj: DemoObject, pos: np.ndarray, quat: np.ndarray, flexion_limits: np.ndarray):
        from forcelabel.meshes import quat_to_matrix

        self.hand = hand
        self.obj = obj
        self.pos = np.asarray(pos, dtype=np.float64)
        self.rot = quat_to_matrix(quat)
        self.flexion_limits = flexion_limits
        self.labels = hand.part_labels
        mesh = obj.mesh
        com = mesh.center_mass if mesh.is_watertight else mesh.bounds.mean(axis=0)
        #: The object's centre of mass (3,) m, world: every approach line passes through it.
        self.centre = self.rot @ com + self.pos
        count = int(math.ceil(mesh.area / _SURFACE_SPACING_M**2))
        points, _ = trimesh.sample.sample_surface(mesh, count, seed=0)
        #: Points (n, 3) m of the object's surface, world, about _SURFACE_SPACING_M apart.
        self.surface = np.asarray(points, dtype=np.float64) @ self.rot.T + self.pos
        self._surface_tree = cKDTree(self.surface)
        rest = hand.rest_vertices
        self._part_rest = [rest[self.labels == part] for part in range(N_PARTS)]
        self._part_planes = _part_hull_planes(rest, self.labels)
        # each part's bounding sphere about its rest vertices' mean (rigid parts: any pose)
        self._part_mean = [v.mean(axis=0) for v in self._part_rest]
        self._part_radius = [float(np.linalg.norm(v - c, axis=1).max())
                             for v, c in zip(self._part_rest, self._part_mean)]
        self._part_box = [(v.min(axis=0), v.max(axis=0)) for v in self._part_rest]

    def sdf(self, points: np.ndarray) -> np.ndarray:
        """The object's signed distance (n,) m at world points (n, 3); < 0 inside."""
        return self.obj.sdf((points - self.pos) @ self.rot)

    def pose(self, global_orient: np.ndarray, hand_pose: np.ndarray, transl: np.ndarray) -> PosedParts:
        """The hand's parts placed by a MANO-layout pose: global_orient (3,) rad,
        hand_pose (15, 3) rad, transl (3,) m."""
        from forcelabel.hand.kinematics import forward_kinematics_np

        _, transforms = forward_kinematics_np(global_orient, hand_pose, transl, self.hand.rest_joints)
        return PosedParts(transforms[:, :3, :3], transforms[:, :3, 3])

    def vertices(self, posed: PosedParts, parts=range(N_PARTS)) -> np.ndarray:
        """The posed vertices (n, 3) m, world, of ``parts``, part after part."""
        return np.concatenate([self._part_rest[k] @ posed.rot[k].T + posed.trans[k] for k in parts])

    def crossing_depth(self, posed: PosedParts, parts) -> float:
        """How deep (m) the object's surface lies inside any of ``parts`` of the posed
        hand, 0 if nowhere: each part is the convex hull of its vertices, as the
        simulation sees it. This finds what the hand's vertices alone miss: a thin wall
        (a bowl's rim, a mug's) passing through a finger or the palm between its vertices."""
        deepest = 0.0
        for part in parts:
            rot, trans = posed.rot[part], posed.trans[part]
            near = self._surface_tree.query_ball_point(rot @ self._part_mean[part] + trans, self._part_radius[part])
            if not near:
                continue
            local = (self.surface[near] - trans) @ rot  # the part's rest frame
            lo, hi = self._part_box[part]
            local = local[np.all((local > lo) & (local < hi), axis=1)]  # only these can be inside
            if not len(local):
                continue
            normals, offsets = self._part_planes[part]
            outside = local @ normals.T - offsets  # (k, F), > 0 outside a face
            deepest = max(deepest, float(-outside.max(axis=1).min()))
        return deepest

    def depth(self, posed: PosedParts, parts) -> float:
        """How far (m) ``parts`` of the posed hand are pressed into the object: the
        deepest of their vertices inside it or of its surface inside them
        (:meth:`crossing_depth`); negative: the gap between them."""
        inside = -float(self.sdf(self.vertices(posed, parts)).min())
        if inside < -_CROSSING_REACH_M:
            return inside
        crossing = self.crossing_depth(posed, parts)
        return max(inside, crossing) if crossing > 0.0 else inside

    def imbalance(self, vertices: np.ndarray) -> float:
        """How far the forces a posed hand (vertices (V, 3) m, world) starts with on the
        object are from cancelling, 0 (they cancel) to 1 (all one way): with each
        touching part pushing the object in along the surface's mean inward normal
        under its vertices inside, by its deepest vertex's depth (a spring per part),
        |sum of the forces| / sum of their sizes. A fixed hand holds a free object only
        if this is small; otherwise the object is pushed out of the grasp."""
        d = self.sdf(vertices)
        inside = d < 0.0
        if not inside.any():
            return 1.0
        points, labels = vertices[inside], self.labels[inside]
        step = 1e-4
        grad = np.stack([self.sdf(points + step * e) - self.sdf(points - step * e) for e in np.eye(3)], axis=1)
        grad /= np.maximum(np.linalg.norm(grad, axis=1, keepdims=True), 1e-12)
        forces = []
        for part in np.unique(labels):
            mine = labels == part
            inward = -grad[mine].mean(axis=0)
            inward /= max(float(np.linalg.norm(inward)), 1e-12)
            forces.append(-d[inside][mine].min() * inward)
        forces = np.array(forces)
        return float(np.linalg.norm(forces.sum(axis=0)) / np.linalg.norm(forces, axis=1).sum())

    def place(self, rot: np.ndarray, standoff: float, palm_point: np.ndarray,
              flexion: np.ndarray, abduction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The global orientation (3,) rad of ``rot`` and the translation (3,) m that
        puts the open hand ``standoff`` m from the object.

        The hand moves along the approach line through the object's centre of mass
        until its gap to the object (minus :meth:`depth` of every part) is ``standoff``.
        """
        orient = _rotvec(rot)
        approach = -rot[:, 2]
        rest = self.pose(orient, self.hand.pose_from_angles(flexion, abduction), np.zeros(3))

        def transl_at(s: float) -> np.ndarray:
            return self.centre - approach * s - rot @ palm_point

        every = range(N_PARTS)

        def gap(s: float) -> float:
            return -self.depth(rest.moved(transl_at(s)), every)

        lo, hi = 0.0, _PLACE_REACH_M
        for _ in range(_PLACE_BISECT):
            mid = 0.5 * (lo + hi)
            if gap(mid) < standoff:
                lo = mid
            else:
                hi = mid
        return orient, transl_at(hi)

    def close(self, orient: np.ndarray, transl: np.ndarray, flexion: np.ndarray, abduction: np.ndarray,
              joints: tuple[int, ...], press: np.ndarray, max_angle: float | None = None) -> np.ndarray:
        """Close ``joints`` in order, joint ``joints[i]`` until its segment (or one beyond
        it) touches the object pressed in by ``press[i]`` m (:meth:`depth`)."""
        flexion = flexion.copy()
        for j, squeeze in zip(joints, press):
            moving = descendants(j, include_self=True)
            top = self.flexion_limits[j - 1, 1] if max_angle is None else min(max_angle, self.flexion_limits[j - 1, 1])

            def depth(angle: float) -> float:
                f = flexion.copy()
                f[j - 1] = angle
                return self.depth(self.pose(orient, self.hand.pose_from_angles(f, abduction), transl), moving)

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
    width, :data:`_AIM_FRACTION`). Precision grasps: midway between the thumb's tip
    and the index's and middle's tips, opened round the object. Weak grasps: the centroid of
    the tips of the ``fingers`` that take part, so that they, not the palm, meet it.
    """
    posed = hand.pose(hand_pose=hand.pose_from_angles(flexion, abduction))
    if kind == "precision":
        index, middle, thumb = (posed.vertices[posed.part_labels == CHAINS[f][-1]].mean(axis=0)
                                for f in ("index", "middle", "thumb"))
        return 0.5 * (thumb + 0.5 * (index + middle))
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
        return {"thumb", "index", "middle"} <= fingers
    return not palm and "thumb" not in fingers and len(fingers) >= 1


def plan_grasp(planner: GraspPlanner, rng: np.random.Generator, kind: str, squeeze: tuple[float, float],
               standoff: float, object_pos: np.ndarray, object_quat: np.ndarray) -> Grasp:
    """Plan one grasp of ``kind`` with random approach, roll, fingers and press-in
    depths from ``rng``; ``squeeze``: the range (lo, hi) m of the soft tissue's depth,
    from which each touching segment's (and a power grasp's palm's) is drawn.

    As a planner keeps a grasp that does what it should, up to :data:`_ATTEMPTS`
    draws are judged and the first that looks like its kind (:func:`_looks_like`)
    and, unless weak, whose forces nearly cancel (:meth:`GraspPlanner.imbalance` at
    most :data:`_MAX_IMBALANCE` of its kind) is kept; if none is, the one that looks like its kind
    with the most fingers on the object and the least imbalance (for a weak grasp:
    the last).
    """
    best, best_score = None, -np.inf
    for _ in range(_ATTEMPTS):
        grasp = _plan_once(planner, rng, kind, squeeze, standoff, object_pos, object_quat)
        palm, fingers = touching(planner, grasp.vertices)
        looks = _looks_like(kind, palm, fingers)
        if kind == "weak":
            if looks:
                return grasp
            best = grasp
            continue
        imbalance = planner.imbalance(grasp.vertices)
        if looks and imbalance <= _MAX_IMBALANCE[kind]:
            return grasp
        score = 10.0 * looks + len(fingers) + palm - imbalance
        if score >= best_score:
            best, best_score = grasp, score
    return best


def _plan_once(planner: GraspPlanner, rng: np.random.Generator, kind: str, squeeze: tuple[float, float],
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
    press = rng.uniform(*squeeze, size=N_PARTS)  # the palm's, then each joint's segment's

    abduction = np.zeros(15)
    if kind == "power":
        fingers = ["thumb", "index", "middle", "ring", "pinky"]
        gap = -press[0]  # the palm pressed on the object
    elif kind == "precision":
        fingers = ["thumb", "index", "middle"]  # a tripod: the thumb against two fingers
        gap = rng.uniform(*_PRECISION_GAP_M)  # the fingertips near the surface
    else:
        fingers = list(rng.choice(["index", "middle", "ring"], size=int(rng.integers(1, 3)), replace=False))
        gap = rng.uniform(*_WEAK_GAP_M)
    flexion = _preshape(kind, fingers)
    abduction[CHAINS["thumb"][0] - 1] = _THUMB_PRESHAPE_RAD[kind][1]
    orient, transl = planner.place(rot, gap, _aim_point(hand, kind, flexion, abduction, fingers), flexion, abduction)
    max_angle = math.radians(_WEAK_MAX_DEG) if kind == "weak" else None
    for name in ("index", "middle", "ring", "pinky", "thumb"):
        joints = CHAINS[name]
        depths = press[list(joints)]
        if name in fingers:
            flexion = planner.close(orient, transl, flexion, abduction, joints, depths, max_angle)
        elif kind == "weak" and name == "thumb":
            continue  # swung back, out of the way
        else:
            # a finger that takes no part rests slightly curled, never in the object
            flexion = planner.close(orient, transl, flexion, abduction, joints, depths, math.radians(15.0))
    hand_pose = hand.pose_from_angles(flexion, abduction)
    verts = hand.pose(orient, hand_pose, transl).vertices
    return Grasp(orient, hand_pose, transl, object_pos, object_quat, kind, press, verts)


def kinds(n: int, rng: np.random.Generator) -> list[str]:
    """The kinds of n grasps: :data:`_KIND_SHARES` of power, precision and weak."""
    weights = np.array([_KIND_SHARES[k] for k in KINDS])
    counts = np.floor(weights * n).astype(int)
    counts[0] += n - counts.sum()
    out = [k for k, c in zip(KINDS, counts) for _ in range(c)]
    return [out[i] for i in rng.permutation(n)]


__all__ = ["CHAINS", "Grasp", "GraspPlanner", "PosedParts", "kinds", "plan_grasp", "touching"]

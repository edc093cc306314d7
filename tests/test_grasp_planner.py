"""The demo's grasp planner: what the simulation will see of its grasps (the hand's part
hulls against the object), tripod precision grasps, and the demo's placements."""

import math

import numpy as np
import pytest

from forcelabel.config import default_settings
from forcelabel.datasets.demo import grasps
from forcelabel.datasets.demo.dataset import write_demo
from forcelabel.datasets.demo.objects import DemoObject, _box, demo_objects
from forcelabel.hand import ProceduralHand


@pytest.fixture(scope="module")
def hand():
    return ProceduralHand(default_settings().hand.procedural)


def _planner(hand, obj, quat=(1.0, 0.0, 0.0, 0.0)):
    return grasps.GraspPlanner(hand, obj, np.zeros(3), np.asarray(quat), hand.flexion_limits)


def _wall(thickness_m: float) -> DemoObject:
    """A wall (m) 10 cm by 10 cm, ``thickness_m`` thick across x, centred on x = y = 0 and
    standing on z = 0, as the demo's boxes do (its centre: :data:`_WALL_CENTRE`)."""
    return DemoObject("wall", *_box(np.array([thickness_m, 0.1, 0.1])))


_WALL_CENTRE = np.array([0.0, 0.0, 0.05])


def test_a_thin_wall_through_a_finger_between_its_vertices_is_found(hand):
    """A 2 mm wall across the middle of the index finger's proximal segment, between two
    of its rings of vertices: no vertex is in the wall, yet the segment's hull (what
    MuJoCo simulates) holds the wall as deep as the segment's half thickness."""
    rest = hand.pose()
    index1 = rest.vertices[rest.part_labels == 1]
    rings = np.unique(np.round(index1[:, 0], 5))
    middle = rings[len(rings) // 2]
    gap = 0.5 * (middle + rings[len(rings) // 2 + 1])  # x between two rings
    axis_point = np.array([gap, *index1[:, 1:].mean(axis=0)])
    planner = grasps.GraspPlanner(hand, _wall(0.002), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]),
                                  hand.flexion_limits)
    # the hand moved so that the wall, at x = 0, passes through the segment's axis
    posed = planner.pose(np.zeros(3), np.zeros((15, 3)), _WALL_CENTRE - axis_point)
    assert planner.sdf(planner.vertices(posed, [1])).min() > 0.0
    half_thickness = 0.5 * (index1[:, 2].max() - index1[:, 2].min())
    depth = planner.crossing_depth(posed, [1])
    assert depth == pytest.approx(half_thickness, abs=0.0015)
    assert planner.depth(posed, [1]) == pytest.approx(depth)
    assert planner.crossing_depth(posed, [7]) == 0.0  # the pinky is clear of it


@pytest.mark.parametrize("name", ["mug", "bowl"])
def test_no_part_hull_of_a_planned_grasp_is_deeper_than_the_soft_tissue(hand, name):
    """Power and precision grasps of the mug and the bowl (thin walls, 4 mm): the object's
    surface is nowhere deeper inside a hand part's hull than the deepest press-in depth
    drawn (5 mm), to the surface points' spacing."""
    obj = {o.object_id: o for o in demo_objects()}[name]
    planner = _planner(hand, obj)
    lo, hi = 0.003, 0.005
    for seed, kind in enumerate(["power", "power", "precision"]):
        grasp = grasps.plan_grasp(planner, np.random.default_rng(seed), kind, (lo, hi), 0.01,
                                  np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))
        assert np.all((grasp.squeeze_m >= lo) & (grasp.squeeze_m <= hi)) and len(grasp.squeeze_m) == 16
        posed = planner.pose(grasp.global_orient, grasp.hand_pose, grasp.transl)
        for part in (0, 2, 15):  # each part placed as the hand poses it
            assert np.allclose(planner.vertices(posed, [part]), grasp.vertices[hand.part_labels == part], atol=1e-12)
        assert planner.crossing_depth(posed, range(16)) <= hi + grasps._SURFACE_SPACING_M
        assert -planner.sdf(grasp.vertices).min() <= hi + 1e-4


def test_precision_grasps_are_tripods_round_the_centre_of_mass(hand):
    """A precision grasp of the can puts the thumb's, the index's and the middle
    finger's tips on it, and the tips surround the centre of mass: it lies within the
    triangle's bounds, seen along the triangle's normal."""
    obj = {o.object_id: o for o in demo_objects()}["can"]
    planner = _planner(hand, obj)
    com = obj.mesh.center_mass
    held = 0
    for seed in range(3):
        grasp = grasps.plan_grasp(planner, np.random.default_rng(seed), "precision", (0.003, 0.005), 0.01,
                                  np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))
        palm, fingers = grasps.touching(planner, grasp.vertices)
        assert not palm and {"thumb", "index", "middle"} <= fingers
        d = planner.sdf(grasp.vertices)
        tips = np.array([grasp.vertices[(hand.part_labels == p)][np.argmin(d[hand.part_labels == p])]
                         for p in (3, 6, 15)])
        normal = np.cross(tips[1] - tips[0], tips[2] - tips[0])
        normal /= np.linalg.norm(normal)
        u = tips[1] - tips[0]
        u /= np.linalg.norm(u)
        v = np.cross(normal, u)
        flat = (tips - com) @ np.column_stack([u, v])
        held += bool(np.all(flat.min(axis=0) < 0) and np.all(flat.max(axis=0) > 0))
    assert held == 3


def test_placements_turn_then_tilt_by_at_most_tilt_deg():
    """turned_and_tilted (the demo's placements): a turn of yaw about +z, then a tilt
    about a horizontal axis; the
    object's own vertical ends tilt_deg from the world's."""
    from forcelabel.meshes import quat_to_matrix, turned_and_tilted

    upright = quat_to_matrix(turned_and_tilted(1.0, 0.0, 2.0))
    assert np.allclose(upright[:, 2], [0.0, 0.0, 1.0])
    assert np.allclose(upright[:2, 0], [math.cos(1.0), math.sin(1.0)])
    tilted = quat_to_matrix(turned_and_tilted(1.0, math.radians(40.0), 2.0))
    assert math.degrees(math.acos(tilted[2, 2])) == pytest.approx(40.0)
    # the tilt axis is horizontal, at 2 rad from +x: it is left where it is
    axis = np.array([math.cos(2.0), math.sin(2.0), 0.0])
    assert np.allclose(tilted @ (upright.T @ axis), axis)


@pytest.mark.slow
def test_demo_planned_by_two_workers_is_the_same_bytes(tmp_path):
    """write_demo with one and with two worker processes (tilted objects): the same files."""
    settings = default_settings().updated({"demo": {"n_grasps": 2, "tilt_deg": 60.0}})
    one, two = write_demo(tmp_path / "one", settings), write_demo(tmp_path / "two", settings, workers=2)
    names = sorted(p.relative_to(one.parent) for p in one.parent.rglob("*") if p.is_file())
    assert names == sorted(p.relative_to(two.parent) for p in two.parent.rglob("*") if p.is_file())
    assert all((one.parent / n).read_bytes() == (two.parent / n).read_bytes() for n in names)


def test_imbalance_of_one_push_is_one_and_of_a_planned_wrap_is_small(hand):
    """GraspPlanner.imbalance: the palm alone pressed 3 mm into a wide box's top pushes
    it one way (1.0); the power grasps the planner keeps on the mug nearly cancel (at
    most grasps._MAX_IMBALANCE["power"])."""
    box = _wall(0.2)  # 20 cm thick across x: a wide block
    planner = _planner(hand, box)
    rest = hand.pose()
    turn = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # hand -z (palm) -> world -x
    verts = rest.vertices @ turn.T
    palm = rest.part_labels == 0
    verts[:, 0] += 0.1 - 0.003 - verts[palm, 0].min()  # the palm 3 mm into the block's +x face
    verts[:, 2] += _WALL_CENTRE[2] - verts[palm, 2].mean()
    verts[~palm] += [1.0, 0.0, 0.0]  # every other part well clear of it
    assert -planner.sdf(verts).min() == pytest.approx(0.003, abs=1e-4)
    assert planner.imbalance(verts) == pytest.approx(1.0, abs=1e-3)
    mug = {o.object_id: o for o in demo_objects()}["mug"]
    planner = _planner(hand, mug)
    for seed in range(2):
        grasp = grasps.plan_grasp(planner, np.random.default_rng(seed), "power", (0.004, 0.0055), 0.01,
                                  np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))
        assert planner.imbalance(grasp.vertices) <= grasps._MAX_IMBALANCE["power"]

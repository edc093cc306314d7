"""The optimisation stage (docs/method.md 8b) on cases whose answers are known: the part
distances, the rigid fit, keypoint selection on a pinched box, and a demo grasp
recovered from its own ground-truth maps."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh

from forcelabel.config import default_settings, load_settings
from forcelabel.generation.anchors import Anchors
from forcelabel.generation.fit import Pose, Posing, Problem, optimise, random_rotation, rigid_fit
from forcelabel.generation.hand_sdf import HullSDF, ProceduralSDF
from forcelabel.generation.keypoints import Stability, force_keypoints
from forcelabel.hand import make_hand
from forcelabel.hand.kinematics import forward_kinematics

torch.set_num_threads(1)


def _t(a, dtype=torch.float64):
    return torch.as_tensor(np.array(a), dtype=dtype)


@pytest.fixture(scope="module")
def hand():
    return make_hand(default_settings())


def _posed(hand, go, hp, tr):
    posed = hand.pose(go, hp, tr)
    _, transforms = forward_kinematics(_t(go)[None], _t(hp)[None], _t(tr)[None], _t(hand.rest_joints))
    return posed, transforms


def test_part_distances_are_the_parts_surfaces(hand):
    """The analytic distances of the built-in hand's capsules and palm against the
    mesh's own signed distance (its 16-gon sections: within 0.5 mm), and the hull
    distances exact inside; pairs and deep pairs equal the dense evaluation."""
    rng = np.random.default_rng(0)
    go, hp, tr = rng.normal(size=3) * 0.5, hand.pose_from_angles(np.full(15, 0.5)), np.array([0.01, 0.02, -0.01])
    posed, transforms = _posed(hand, go, hp, tr)
    pts = posed.vertices[rng.choice(len(posed.vertices), 400)] + rng.normal(scale=0.006, size=(400, 3))
    sdf = ProceduralSDF(hand)
    phi = sdf(_t(pts)[None], transforms)[0].numpy()
    hull = HullSDF(hand)(_t(pts)[None], transforms, _t(posed.vertices)[None])[0].numpy()
    for k in (0, 3, 6, 9, 12, 13, 15):
        part = trimesh.Trimesh(posed.vertices, posed.faces[posed.face_labels == k])
        truth = -trimesh.proximity.signed_distance(part, pts)  # negative inside, as phi
        assert np.abs(truth - phi[:, k]).max() < 5e-4, k
        inside = truth < 0
        assert np.abs(truth[inside] - hull[inside, k]).max() < 1e-4, k
    b = np.zeros(400 * 16, dtype=np.int64)
    i, k = np.repeat(np.arange(400), 16), np.tile(np.arange(16), 400)
    pairs = sdf.pairs(_t(pts)[i], torch.as_tensor(b), torch.as_tensor(k), transforms).numpy()
    np.testing.assert_allclose(pairs.reshape(400, 16), phi, atol=1e-12)
    pb, pi, pk = sdf.deep_pairs(_t(pts)[None], transforms, 0.001)
    dense = np.argwhere(phi < -0.001)
    assert sorted(zip(pi.tolist(), pk.tolist())) == sorted(map(tuple, dense.tolist()))


def test_the_penetration_term_at_the_deepest_part_or_over_every_pair(hand):
    """An object point inside two parts counts its deepest depth once (least, ours) or
    each part's depth (every, the method's authors'); a point inside one part the same
    either way."""
    from forcelabel.generation.fit import grasp_losses

    posing, anchors = Posing(hand), Anchors(hand)
    z = torch.zeros((1, 3), dtype=torch.float64)
    pose = Pose(z, torch.zeros((1, 15, 3), dtype=torch.float64), z)
    posed, transforms = _posed(hand, np.zeros(3), np.zeros((15, 3)), np.zeros(3))
    sdf = ProceduralSDF(hand)
    # the hand's surface points drawn a tenth of the way to its centre: some inside one
    # part, some where two parts meet
    rng = np.random.default_rng(1)
    v = np.asarray(posed.vertices)
    pts = v[rng.choice(len(v), 300)] * 0.9 + v.mean(axis=0) * 0.1
    phi = sdf(_t(pts)[None], transforms)[0].numpy()
    tol = 0.001
    least = np.maximum(-phi.min(axis=1) - tol, 0.0).sum()
    every = np.maximum(-phi - tol, 0.0).sum()
    assert every > least > 0  # some point is deep in more than one part
    problem = Problem(_t(pts)[None], torch.zeros((1, len(pts)), dtype=torch.float64),
                      torch.zeros((1, len(pts)), dtype=torch.int64), torch.zeros((1, 0), dtype=torch.int64),
                      torch.zeros((1, 0, 3), dtype=torch.float64), torch.zeros((1, 0), dtype=torch.float64))
    for pairs, want in (("least", least), ("every", every)):
        s = load_settings({"optimise": {"penetration_pairs": pairs, "w_pene_hand": 0.0}}).optimise
        terms = grasp_losses(pose, problem, posing, sdf, anchors, s, use_keypoints=False)
        assert float(terms["penetration"][0]) == pytest.approx(want, rel=1e-9)


def _rest_anchors(hand):
    posing, anchors = Posing(hand), Anchors(hand)
    z = torch.zeros((1, 3), dtype=torch.float64)
    v, j, t = posing(Pose(z, torch.zeros((1, 15, 3), dtype=torch.float64), z))
    return anchors(j, v, t)[0].numpy(), posing, anchors


def test_rigid_fit_and_stage_two_recover_a_known_pose(hand):
    """Targets made from the hand's own anchors by a known rotation and shift: the
    rigid fit recovers them to 1e-6 m; targets of a known posed hand (fingers bent):
    the initialisation stage (200 Adam steps on L_kp) recovers them to 2 mm."""
    rest, posing, anchors = _rest_anchors(hand)
    rot, shift = random_rotation(0, "test", 0), np.array([0.1, -0.2, 0.05])
    parts = np.array([0, 3, 6, 12, 15])
    targets = rest[parts] @ rot.T + shift
    go, tr = rigid_fit(rest, hand.rest_joints[0], parts, targets, np.full(5, 0.2), np.array([0.0, 0.0, -1.0]))
    v, j, t = posing(Pose(_t(go)[None], torch.zeros((1, 15, 3), dtype=torch.float64), _t(tr)[None]))
    assert np.abs(anchors(j, v, t)[0].numpy()[parts] - targets).max() < 1e-6

    flexion = np.zeros(15)
    flexion[[0, 1, 2, 3, 4, 5]] = [0.6, 0.5, 0.3, 0.5, 0.6, 0.4]
    hp = hand.pose_from_angles(flexion)
    v, j, t = posing(Pose(_t(go)[None], _t(hp)[None], _t(tr)[None]))
    goal = anchors(j, v, t)[0].numpy()
    parts = np.array([0, 2, 3, 5, 6, 15])
    problem = Problem(torch.zeros((1, 1, 3)), torch.zeros((1, 1)), torch.zeros((1, 1), dtype=torch.int64),
                      torch.as_tensor(parts)[None], _t(goal[parts], torch.float32)[None],
                      torch.full((1, len(parts)), 1 / len(parts)))
    s = load_settings({"optimise": {"iterations": 0}}).optimise
    fitted, terms = optimise(Pose(_t(go, torch.float32)[None], torch.zeros((1, 15, 3)), _t(tr, torch.float32)[None]),
                             problem, posing, ProceduralSDF(hand), anchors, s)
    v, j, t = posing(fitted)
    assert np.abs(anchors(j, v, t)[0].numpy()[parts] - goal[parts]).max() < 0.002


def _box_maps(n_side=12, size=0.06):
    """A 6 cm cube's face points, centre of mass at the origin: normals, and parts."""
    box = trimesh.creation.box([size] * 3)
    pts, face = trimesh.sample.sample_surface_even(box, 2000, seed=0)
    return np.asarray(pts), np.asarray(box.face_normals[face])


def test_a_pinched_box_chooses_the_pinching_parts():
    """Thumb tip and index tip squeeze two side faces (6 N each: with mu = 1 they hold
    the 9.81 N weight), the palm pushes lightly down on top (0.5 N, against holding):
    the two keypoints chosen are the pinching parts."""
    pts, nrm = _box_maps()
    contact = np.zeros(len(pts))
    part = np.zeros(len(pts), dtype=np.int64)
    force = np.zeros(len(pts))
    for axis_sign, k, total in (((0, 1.0), 15, 6.0), ((0, -1.0), 3, 6.0), ((2, 1.0), 0, 0.5), ((1, 1.0), 6, 0.3)):
        axis, sign = axis_sign
        sel = (nrm[:, axis] * sign > 0.9) & (np.linalg.norm(np.delete(pts, axis, axis=1), axis=1) < 0.01)
        contact[sel], part[sel], force[sel] = 1.0, k, total / sel.sum()
    two = load_settings({"optimise": {"n_keypoints": 2}}).optimise
    stability = Stability(gravity_m_s2=[0.0, 0.0, -9.81], mass_kg=1.0, mu=1.0, iterations=50, cone="box")
    kp = force_keypoints(pts, nrm, contact, part, force, two, stability, contact_threshold=0.5, normal_weight=0.1)
    assert sorted(kp.parts.tolist()) == [3, 15]
    assert kp.residual < 1e-3
    np.testing.assert_allclose(kp.weights, 0.5, atol=1e-9)
    # the targets lie 5 mm outside the squeezed faces
    for target in kp.targets:
        assert abs(abs(target[0]) - 0.035) < 1e-9
    five = load_settings({"optimise": {"n_keypoints": 5}}).optimise
    everything = force_keypoints(pts, nrm, contact, part, force, five, stability, contact_threshold=0.5,
                                 normal_weight=0.1)
    assert sorted(everything.parts.tolist()) == [0, 3, 6, 15]  # fewer touch than asked: all


def test_the_authors_keypoint_settings():
    """The method's authors' choices as settings: the keypoints' own contact threshold
    (0.11 takes a lightly touching part in that 0.5 leaves out), each chosen part
    weighing 1 and the palm 0.4 (normalised), average linkage (a chain of points 1.5 cm
    apart is one cluster by single linkage at 2 cm, not by average), and parts of
    fewer points than cluster_min_points left whole."""
    from forcelabel.generation.keypoints import _clusters

    pts, nrm = _box_maps()
    contact, part, force = np.zeros(len(pts)), np.zeros(len(pts), dtype=np.int64), np.zeros(len(pts))
    for axis_sign, k, total, c in (((0, 1.0), 15, 6.0, 1.0), ((0, -1.0), 3, 6.0, 1.0), ((2, 1.0), 0, 0.5, 1.0),
                                   ((1, 1.0), 6, 0.3, 0.3)):
        axis, sign = axis_sign
        sel = (nrm[:, axis] * sign > 0.9) & (np.linalg.norm(np.delete(pts, axis, axis=1), axis=1) < 0.01)
        contact[sel], part[sel], force[sel] = c, k, total / sel.sum()
    stability = Stability(gravity_m_s2=[0.0, 0.0, -9.81], mass_kg=1.0, mu=1.0, iterations=50, cone="box")

    def keypoints(**optimise):
        o = load_settings({"optimise": {"n_keypoints": 5, **optimise}}).optimise
        return force_keypoints(pts, nrm, contact, part, force, o, stability, contact_threshold=0.5, normal_weight=0.1)

    assert keypoints().parts.tolist() == [0, 3, 15]  # part 6 at C 0.3 is under the model's 0.5
    assert keypoints(keypoint_contact_threshold=0.11).parts.tolist() == [0, 3, 6, 15]
    uniform = keypoints(keypoint_weights="uniform", keypoint_contact_threshold=0.11)
    np.testing.assert_allclose(uniform.weights, np.array([0.4, 1.0, 1.0, 1.0]) / 3.4)
    by_force = keypoints(keypoint_contact_threshold=0.11)
    np.testing.assert_allclose(by_force.weights, np.linalg.norm(by_force.forces, axis=1) / 12.8, rtol=1e-9)

    chain = np.stack([np.arange(8) * 0.015, np.zeros(8), np.zeros(8)], axis=1)
    up = np.tile([0.0, 0.0, 1.0], (8, 1))
    assert len(set(_clusters(chain, up, 0.1, 0.02, "single"))) == 1
    assert len(set(_clusters(chain, up, 0.1, 0.02, "average"))) > 1
    assert len(set(_clusters(chain, up, 0.1, 0.02, "average", min_points=10))) == 1


@pytest.mark.slow  # labels the grasp by a full sweep
def test_a_demo_grasp_is_recovered_from_its_own_maps(hand):
    """A planned power grasp of the demo ball, labelled by the pipeline's physics; its
    ground-truth maps, optimised from the rigid fit: within 1 cm mean vertex error of
    the grasp, and its penetration within twice the grasp's own (planned 1.5 mm into
    the ball; measured 2.3 mm at the default w_pene_hand 0.1, 1.8 mm at 1)."""
    from forcelabel.datasets.demo.grasps import GraspPlanner, plan_grasp
    from forcelabel.datasets.demo.objects import demo_objects
    from forcelabel.generation.hand_sdf import part_sdf
    from forcelabel.learning.points import point_maps, sample_surface
    from forcelabel.scoring.contact import hand_proximity

    settings = default_settings()
    ball = next(o for o in demo_objects() if o.object_id == "ball")
    pos, quat = np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])
    planner = GraspPlanner(hand, ball, pos, quat, hand.flexion_limits)
    squeeze_m = 0.0015
    grasp = plan_grasp(planner, np.random.default_rng(3), "power", (squeeze_m, squeeze_m), settings.demo.standoff_m,
                       pos, quat)
    labels = _label(hand, grasp, ball, settings)
    com = np.asarray(ball.mesh.center_mass)
    points, normals = sample_surface(ball.mesh.vertices, ball.mesh.faces, 2048, 0)
    maps = point_maps(points, normals, grasp.vertices, hand.faces, hand.part_labels, labels.point_object,
                      -labels.frame[:, 0, :], labels.force_local[:, 0], settings.points)
    wp = points - com  # the world: the object unturned, its centre of mass at the origin
    stability = Stability(gravity_m_s2=[0.0, 0.0, -9.81], mass_kg=1.0, mu=1.0, iterations=50, cone="box")
    kp = force_keypoints(wp, normals, maps.contact, maps.part, maps.force, settings.optimise, stability,
                         contact_threshold=0.5, normal_weight=0.1)
    rest, posing, anchors = _rest_anchors(hand)
    go, tr = rigid_fit(rest, hand.rest_joints[0], kp.parts, kp.targets, kp.weights, np.array([0.0, 0.0, -1.0]))
    f32 = lambda a, d=torch.float32: torch.as_tensor(np.array(a), dtype=d)[None]  # noqa: E731
    problem = Problem(f32(wp), f32(maps.contact), f32(maps.part, torch.int64), f32(kp.parts, torch.int64),
                      f32(kp.targets), f32(kp.weights), f32(normals))
    pose, _ = optimise(Pose(f32(go), torch.zeros((1, 15, 3)), f32(tr)), problem, posing, part_sdf(hand), anchors,
                       settings.optimise)
    result = hand.pose(pose.global_orient[0].double().numpy(), pose.hand_pose[0].double().numpy(),
                       pose.transl[0].double().numpy()).vertices + com
    error = np.linalg.norm(result - grasp.vertices, axis=1).mean()
    print(f"mean vertex error {1000 * error:.2f} mm")
    assert error < 0.01
    assert hand_proximity(result, ball.mesh, 0.01).penetration_m < 2 * squeeze_m


def _label(hand, grasp, obj, settings):
    """The grasp's contact labels by the labelling's physics (the ball's own convex hull)."""
    from forcelabel.labelling.decompose_hand import hand_part_hulls
    from forcelabel.labelling.hulls import convex_hull
    from forcelabel.labelling.label import contact_labels, label_frame
    from forcelabel.labelling.scene import build_spec, index_scene
    from forcelabel.labelling.sweep import sweep_dampratio

    hulls, _ = hand_part_hulls(grasp.vertices, hand.part_labels, 16, 4)
    model = build_spec(hulls, list(range(16)), [convex_hull(obj.mesh.vertices)], grasp.object_pos,
                       grasp.object_quat, settings.scene, settings.world,
                       settings.decompose.object_mass_kg).compile()
    index = index_scene(model)
    result = sweep_dampratio(model, index, settings.sweep, settings.scene, nthread=1)
    frame = label_frame(result.com, settings.label.d_th_m)
    labels = contact_labels(model, index, result.dampratio, result.state[frame])
    assert len(labels) > 3 and np.linalg.norm(result.com[-1] - result.com[0]) < 0.05  # it holds the ball
    return labels


def test_a_mano_hand_is_fitted_by_its_hulls_and_vertex_anchors(tmp_path):
    """A MANO hand (the format-faithful fake of tests/dataset_fixtures.py, the built-in
    hand's geometry as MANO's files): its anchors are vertices and its distances those
    of its posed part hulls; a known rotation and shift of its anchors is recovered by
    the rigid fit (< 1e-6 m), the hull distances match the built-in hand's where both are
    exact (inside), and the optimisation runs on it and lowers its loss."""
    import dataset_fixtures as fx
    from forcelabel.generation.fit import grasp_losses
    from forcelabel.generation.hand_sdf import part_sdf as make_sdf

    mano_dir = fx.write_fake_mano(tmp_path / "mano")  # of the default settings' hand
    settings = default_settings().updated({"hand": {"model": "mano", "mano_path": str(mano_dir / "MANO_RIGHT.pkl")}})
    mano = make_hand(settings)
    rest, posing, anchors = _rest_anchors(mano)
    part_sdf = make_sdf(mano)
    assert not anchors.rigid and isinstance(part_sdf, HullSDF)
    rot, shift = random_rotation(0, "mano", 0), np.array([0.05, 0.1, -0.02])
    parts = np.array([0, 3, 6, 9, 15])
    targets = rest[parts] @ rot.T + shift
    go, tr = rigid_fit(rest, mano.rest_joints[0], parts, targets, np.full(5, 0.2), np.array([0.0, 0.0, -1.0]))
    v, j, t = posing(Pose(_t(go)[None], torch.zeros((1, 15, 3), dtype=torch.float64), _t(tr)[None]))
    assert np.abs(anchors(j, v, t)[0].numpy()[parts] - targets).max() < 1e-6

    # a ball's points around the fitted hand; the loss falls over a short optimisation
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.04)
    centre = targets.mean(0) + np.array([0.0, 0.0, -0.03])
    pts = torch.as_tensor(np.asarray(ball.vertices) + centre, dtype=torch.float32)[None]
    nrm = torch.as_tensor(np.array(ball.vertex_normals), dtype=torch.float32)[None]
    n = pts.shape[1]
    problem = Problem(pts, torch.full((1, n), 0.5), torch.as_tensor(np.arange(n) % 16)[None],
                      torch.as_tensor(parts)[None], _t(targets, torch.float32)[None], torch.full((1, 5), 0.2), nrm)
    start = Pose(_t(go, torch.float32)[None], torch.zeros((1, 15, 3)), _t(tr, torch.float32)[None])
    s = settings.updated({"optimise": {"init_iterations": 0, "iterations": 30}}).optimise
    before = float(grasp_losses(start, problem, posing, part_sdf, anchors, s)["total"][0])
    _, terms = optimise(start, problem, posing, part_sdf, anchors, s)
    assert np.isfinite(terms["total"][0]) and terms["total"][0] < before


def test_generation_rotations_within_a_tilt_stay_that_near_upright():
    """optimise.max_tilt_deg: each rotation keeps the object's own vertical within the
    tilt of the world's (the poses a model trained on tilted objects saw), the same for
    the same (seed, object, index); without it, uniform rotations turn some objects far
    further over."""
    tilts = [math.degrees(math.acos(np.clip(random_rotation(0, "mug", k, 30.0)[2, 2], -1, 1))) for k in range(200)]
    assert max(tilts) <= 30.0 + 1e-9 and min(tilts) < 5.0
    np.testing.assert_array_equal(random_rotation(0, "mug", 3, 30.0), random_rotation(0, "mug", 3, 30.0))
    uniform = [math.degrees(math.acos(np.clip(random_rotation(0, "mug", k)[2, 2], -1, 1))) for k in range(200)]
    assert max(uniform) > 150.0
    rot = random_rotation(0, "mug", 7, 30.0)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)


def test_no_grasp_starts_inside_the_object(hand):
    """Maps that name contact points but put no force on them start force_aware from the
    baseline's contact targets; maps with no contact at all start above the object: the
    open hand's every vertex above the object's highest point, none inside the box (the
    old start put the wrist at the centre of mass)."""
    from forcelabel.generation.keypoints import FROM_CONTACT, FROM_FORCES
    from forcelabel.generation.optimise import Grasp, HandFit, _batch_problem, method_keypoints

    pts, nrm = _box_maps()
    rot = random_rotation(0, "box", 1)
    pts, nrm = pts @ rot.T, nrm @ rot.T  # a turned box, as generation turns the objects
    side = pts[np.argmax(pts @ rot[:, 0])]  # the middle of the box's +x face
    squeezed = (np.abs(pts @ rot[:, 0]) > 0.029) & (np.linalg.norm(pts - side, axis=1) < 0.02)

    def grasp(contact, force):
        part = np.where(contact > 0, 15, 0)
        return Grasp(0, 0, rot, pts, nrm, {"contact": contact, "part": part, "force": force,
                                           "force_class": (force > 0).astype(np.int64)})

    forced = grasp(squeezed.astype(float), np.where(squeezed, 1.0, 0.0))
    unforced = grasp(squeezed.astype(float), np.zeros(len(pts)))
    empty = grasp(np.zeros(len(pts)), np.zeros(len(pts)))
    meta = {"points": {"contact_threshold": 0.5, "normal_weight": 0.1}, "gravity_m_s2": [0.0, 0.0, -9.81],
            "object_mass_kg": 1.0, "train": {"friction_mu": 1.0, "stability_iterations": 50, "friction_cone": "box"}}
    settings = default_settings().optimise
    fit = HandFit(hand)
    kps = method_keypoints("force_aware", [forced, unforced, empty], settings, meta)
    assert [k.source for k in kps[:2]] == [FROM_FORCES, FROM_CONTACT] and len(kps[1].parts) == 1
    assert len(kps[2].parts) == 0
    _, pose = _batch_problem([0, 1, 2], [forced, unforced, empty], kps, fit, settings.target_offset_m, "cpu")
    verts, _, _ = fit.posing(Pose(pose.global_orient.double(), pose.hand_pose.double(), pose.transl.double()),
                             vertices=True)
    top = pts[:, 2].max()
    assert verts[2, :, 2].min().item() == pytest.approx(top + settings.target_offset_m, abs=1e-6)
    box = trimesh.creation.box([0.06] * 3)
    box.apply_transform(np.block([[rot, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]]))
    assert not box.contains(verts[2].numpy()).any()
    # the wrist of the contact-target start is outside too: on the squeezed face's side
    joints = fit.posing(Pose(pose.global_orient.double(), pose.hand_pose.double(), pose.transl.double()))[1]
    assert not box.contains(joints[1, :1].numpy()).any()


def test_a_force_weighted_contact_term_weighs_each_point_by_its_force(hand):
    """optimise.contact_term: force weighs force_aware's contact term by C_i F_i / F_bar
    (F_bar the mean force on the contact points): a point with twice the mean force
    counts twice, one with none not at all; a map without force keeps C_i; the
    baseline's term is the contact map's whatever the setting."""
    from forcelabel.generation.optimise import Grasp, HandFit, force_contact_weights, method_keypoints, optimise_method

    contact = np.array([1.0, 0.8, 0.6, 0.2, 0.0])
    force = np.array([2.0, 1.0, 0.0, 5.0, 0.0])  # mean over the contact points (C > 0.5): 1 N
    np.testing.assert_allclose(force_contact_weights(contact, force, 0.5), [2.0, 0.8, 0.0, 1.0, 0.0])
    np.testing.assert_allclose(force_contact_weights(contact, np.zeros(5), 0.5), contact)

    pts, nrm = _box_maps()
    side = pts[np.argmax(pts[:, 0])]
    squeezed = (pts[:, 0] > 0.029) & (np.linalg.norm(pts - side, axis=1) < 0.02)
    c = squeezed.astype(float)
    f = np.where(squeezed, 1.0 + (pts[:, 1] > side[1]), 0.0)  # twice the force on one half of the patch
    g = Grasp(0, 0, np.eye(3), pts, nrm, {"contact": c, "part": np.where(squeezed, 15, 0), "force": f,
                                          "force_class": (f > 0).astype(np.int64)})
    meta = {"points": {"contact_threshold": 0.5, "normal_weight": 0.1}, "gravity_m_s2": [0.0, 0.0, -9.81],
            "object_mass_kg": 1.0, "train": {"friction_mu": 1.0, "stability_iterations": 50, "friction_cone": "box"}}
    fit = HandFit(hand)
    quick = {"iterations": 1, "init_iterations": 1}
    terms = {}
    for method in ("force_aware", "baseline"):
        for term in ("contact", "force"):
            s = default_settings().updated({"optimise": {**quick, "contact_term": term}}).optimise
            kps = method_keypoints(method, [g], s, meta)
            _, t, _ = optimise_method(method, [g], kps, fit, s, "cpu", False, 0.5)
            terms[method, term] = t[0]["contact"]
    assert terms["baseline", "contact"] == terms["baseline", "force"]
    assert terms["force_aware", "contact"] != terms["force_aware", "force"]

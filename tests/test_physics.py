"""Physics of the labelling stages, on real MuJoCo: values the method fixes."""

import logging
import math
import shutil
from pathlib import Path

import mujoco
import numpy as np
import pytest
import trimesh

from forcelabel.config import Settings, default_settings
from forcelabel.hand import make_hand
from forcelabel.labelling.decompose_hand import hand_part_hulls
from forcelabel.labelling.label import accelerations, contact_labels, label_frame, sample_weight
from forcelabel.labelling.scene import build_spec, index_scene, n_steps
from forcelabel.labelling.sweep import (
    batch_order,
    coarse_candidates,
    fine_candidates,
    fine_range,
    set_dampratio,
    simulate,
    simulate_plain,
    sweep_dampratio,
)
from forcelabel.meshes import quat_to_matrix
from helpers import two_boxes

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


@pytest.fixture
def settings() -> Settings:
    """The complete default settings (docs/method.md's values)."""
    return default_settings()


def _scene_of(settings: Settings) -> tuple:
    """What :func:`build_spec` takes of the settings: the scene and world sections, the
    object's mass."""
    return settings.scene, settings.world, settings.decompose.object_mass_kg


def _hand_hulls(settings, global_orient=np.zeros(3)):
    hand = make_hand(settings)
    posed = hand.pose(global_orient=global_orient)
    hulls, problems = hand_part_hulls(
        posed.vertices, posed.part_labels, 16, settings.decompose.hand.min_part_vertices
    )
    assert not problems
    return hulls, list(range(16)), posed


def _box(extents):
    box = trimesh.creation.box(extents=extents)
    return [(np.asarray(box.vertices), np.asarray(box.faces))]


def test_free_fall_with_damping_falls_3_61_m(settings):
    """A 1 kg object, free-joint damping 1, untouched by the hand: x(1 s) = 9.81/e m."""
    hulls, parts, _ = _hand_hulls(settings)
    spec = build_spec(hulls, parts, _box([0.05, 0.05, 0.05]), np.array([0.0, 0.5, 0.3]), IDENTITY,
                      *_scene_of(settings))
    model = spec.compile()
    index = index_scene(model)
    assert model.body_mass[index.object_body] == pytest.approx(settings.decompose.object_mass_kg, rel=1e-9)
    rollout = simulate(model, index, np.array([1.0]), n_steps(settings.scene))
    fall = np.linalg.norm(rollout.com[0, -1] - rollout.com[0, 0])
    g, m, b, t = 9.81, 1.0, settings.scene.free_joint_damping, settings.scene.duration_s
    expected = g * (m / b) * (t - (m / b) * (1 - math.exp(-b * t / m)))
    assert expected == pytest.approx(3.61, abs=0.005)
    assert fall == pytest.approx(expected, rel=0.02)
    # straight down, no spin: the body frame sits at the centre of mass
    assert np.abs(rollout.com[0, -1, :2] - rollout.com[0, 0, :2]).max() < 1e-9


@pytest.mark.slow  # a full sweep (45 candidates of 1 s)
def test_object_resting_in_palm_up_hand_is_stable_and_balances_gravity(settings):
    """Palm up, a box lies on it: stable, and the contact forces carry m g. The built-in
    thumb's base (Thumb1) bulges out of the palm as a thenar eminence does, and may touch
    the box's side: its normal points into the box, sideways."""
    hulls, parts, posed = _hand_hulls(settings, global_orient=np.array([math.pi, 0.0, 0.0]))
    palm = posed.vertices[posed.part_labels == 0]
    top = palm[:, 2].max()
    centre = np.array([palm[:, 0].mean(), palm[:, 1].mean()])
    height = 0.03
    pos = np.array([centre[0], centre[1], top + height / 2 - 0.0005])
    spec = build_spec(hulls, parts, _box([0.05, 0.05, height]), pos, IDENTITY, *_scene_of(settings))
    model = spec.compile()
    index = index_scene(model)
    result = sweep_dampratio(model, index, settings.sweep, settings.scene, nthread=2)
    assert not result.unstable_reason
    displacement = np.linalg.norm(result.com[-1] - result.com[0])
    assert displacement < settings.label.d_th_m
    frame = label_frame(result.com, settings.label.d_th_m)
    labels = contact_labels(model, index, result.dampratio, result.state[frame])
    assert len(labels) > 0
    mg = settings.decompose.object_mass_kg * -settings.world.gravity_m_s2[2]
    assert labels.force_world[:, 2].sum() == pytest.approx(mg, rel=0.05)
    # normal forces push into the object; the palm carries it
    assert (labels.force_local[:, 0] >= 0).all()
    assert set(labels.part.tolist()) <= set(range(16)) and 0 in labels.part
    np.testing.assert_allclose(
        labels.force_world, np.einsum("jki,jk->ji", labels.frame, labels.force_local)
    )
    # frames are rotations, normals point up into the box from the palm, into it elsewhere
    np.testing.assert_allclose(np.linalg.det(labels.frame), 1.0, atol=1e-9)
    assert (labels.frame[labels.part == 0, 0, 2] > 0.9).all()
    assert set(labels.part.tolist()) <= {0, 13}
    assert (np.einsum("ji,ji->j", labels.frame[:, 0], pos - labels.point_world) > 0).all()


def test_coarse_candidates_are_eq_3():
    n, lo, hi = 25, -3.0, 3.0
    r = coarse_candidates(n, lo, hi)
    expected = [math.exp((n - i) / (n - 1) * lo + (i - 1) / (n - 1) * hi) for i in range(1, n + 1)]
    assert r.tolist() == expected
    assert r[0] == math.exp(-3.0) and r[-1] == math.exp(3.0)
    assert r[12] == 1.0  # the middle of a symmetric log range
    np.testing.assert_allclose(np.diff(np.log(r)), 6.0 / 24.0)


@pytest.mark.parametrize("i0", [0, 1, 12, 23, 24])
def test_fine_candidates_are_eqs_4_to_6(i0):
    coarse = coarse_candidates(25, -3.0, 3.0)
    r_min, r_max = fine_range(coarse, i0, 0.1, 1.2)
    assert r_min == (coarse[i0 - 1] if i0 >= 1 else 0.1 * coarse[i0])
    assert r_max == (coarse[i0 + 1] if i0 <= 23 else 1.2 * coarse[i0])
    fine = fine_candidates(20, r_min, r_max)
    expected = [(20 - i) / 19 * r_min + (i - 1) / 19 * r_max for i in range(1, 21)]
    assert fine.tolist() == expected
    assert fine[0] == r_min and fine[-1] == pytest.approx(r_max, rel=1e-15)


def test_label_frame_is_least_acceleration_under_d_th():
    """A trajectory built from chosen accelerations: the calmest frame overall lies
    past d_th, so the calmest frame under d_th must win. a_i belongs to frame i + 1
    (the state whose step makes it)."""
    rng = np.random.default_rng(0)
    n_acc = 99
    acc_set = rng.uniform(2e-5, 4e-5, n_acc)
    acc_set[40] = 1.1e-5  # the calmest frame under d_th
    acc_set[90] = 1e-6  # calmer still, but displaced past d_th
    z = np.zeros(n_acc + 2)
    for i in range(n_acc):
        z[i + 2] = 2 * z[i + 1] - z[i] - acc_set[i]
    com = np.stack([np.zeros_like(z), np.zeros_like(z), z], axis=1)
    acc = accelerations(com)
    np.testing.assert_allclose(acc, acc_set, rtol=1e-6)
    d_th = 0.05
    displacement = np.abs(z)
    assert displacement[41] < d_th < displacement[91]
    assert label_frame(com, d_th) == 41
    assert label_frame(com, 10.0) == 91  # with no threshold in the way


def test_sample_weight():
    assert sample_weight(0.0, 0.05) == 1.0
    assert sample_weight(0.01, 0.05) == 1.0
    assert sample_weight(3.61, 0.05) == pytest.approx(0.05 / 3.61)


def test_batch_equals_plain_mj_step_loop(settings):
    """The parallel sweep gives the same trajectory, bit for bit, as a mj_step loop."""
    hulls, parts, posed = _hand_hulls(settings, global_orient=np.array([math.pi, 0.0, 0.0]))
    palm = posed.vertices[posed.part_labels == 0]
    pos = np.array([palm[:, 0].mean(), 0.0, palm[:, 2].max() + 0.015 - 0.0005])
    model = build_spec(hulls, parts, _box([0.04, 0.05, 0.03]), pos, IDENTITY, *_scene_of(settings)).compile()
    index = index_scene(model)
    r = np.array([0.3, 1.0, 4.0])
    nstep = 200
    rollouts = simulate(model, index, r, nstep, nthread=2)
    for k, dampratio in enumerate(r):
        model.geom_solref[index.hand_geoms, 1] = dampratio
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        qpos = [data.qpos.copy()]
        for _ in range(nstep):
            mujoco.mj_step(model, data)
            qpos.append(data.qpos.copy())
        np.testing.assert_array_equal(np.array(qpos)[:, :3], rollouts.com[k] - model.body_ipos[index.object_body])
    # the batch steps them greatest r first; each comes back in its place, whole state and all
    assert batch_order(r).tolist() == [2, 1, 0]
    plain = simulate_plain(model, index, r, nstep)
    np.testing.assert_array_equal(rollouts.state, plain.state)
    assert rollouts.unstable.tolist() == plain.unstable.tolist() == [False] * 3


def test_fast_path_labels_equal_the_plain_way(settings):
    """The sweep and label as forcelabel runs them (mujoco.batch, forces from the
    recorded state) against the authors' plain way (an mj_step loop per candidate,
    then a rerun of the chosen one reading each step's contacts): the same chosen
    damping ratio, the same trajectory and the same forces at the label frame, bit
    for bit."""
    cfg = settings.updated({"scene": {"duration_s": 0.3}, "sweep": {"coarse": {"n": 5}, "fine": {"n": 4}}})
    hulls, parts, posed = _hand_hulls(cfg, global_orient=np.array([math.pi, 0.0, 0.0]))
    palm = posed.vertices[posed.part_labels == 0]
    pos = np.array([palm[:, 0].mean(), palm[:, 1].mean(), palm[:, 2].max() + 0.015 - 0.0005])
    model = build_spec(hulls, parts, _box([0.05, 0.05, 0.03]), pos, IDENTITY, *_scene_of(cfg)).compile()
    index = index_scene(model)
    fast = sweep_dampratio(model, index, cfg.sweep, cfg.scene, nthread=2)
    frame = label_frame(fast.com, cfg.label.d_th_m)
    labels = contact_labels(model, index, fast.dampratio, fast.state[frame])

    plain = sweep_dampratio(model, index, cfg.sweep, cfg.scene, plain=True)
    assert plain.dampratio == fast.dampratio
    np.testing.assert_array_equal(plain.com, fast.com)

    set_dampratio(model, index, plain.dampratio)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    for _ in range(frame + 1):  # the step from frame t computes frame t's contacts
        mujoco.mj_step(model, data)
    object_geom = model.geom_bodyid == index.object_body
    normal = []
    force6 = np.zeros(6)
    for c in range(data.ncon):
        g1, g2 = data.contact[c].geom
        if object_geom[g1] != object_geom[g2] and data.contact[c].efc_address >= 0:
            mujoco.mj_contactForce(model, data, c, force6)
            normal.append(force6[0])
    assert len(labels) == len(normal) > 0
    np.testing.assert_array_equal(labels.force_local[:, 0], np.array(normal))


def _sunk_box_scene(settings):
    """A box sunk 2.5 cm into a slab: with a near-zero damping ratio MuJoCo blows up."""
    slab = trimesh.creation.box([0.1, 0.1, 0.02])
    spec = build_spec([(slab.vertices, slab.faces)], [0], _box([0.05, 0.05, 0.05]), np.zeros(3), IDENTITY,
                      *_scene_of(settings))
    model = spec.compile()
    return model, index_scene(model)


def test_unstable_candidates_are_excluded_by_name(settings):
    model, index = _sunk_box_scene(settings)
    rollouts = simulate(model, index, np.array([1e-9, 1.0]), 200)
    assert rollouts.unstable.tolist() == [True, False]
    assert "mjWARN_BADQACC" in rollouts.reason[0] and rollouts.reason[1] == ""
    assert rollouts.scores[0] == np.inf and np.isfinite(rollouts.scores[1])


def test_a_sweep_that_only_blows_up_says_why(settings):
    settings = settings.updated({"sweep": {"coarse": {"log_r_min": -21.0, "log_r_max": -20.0, "n": 3}}})
    model, index = _sunk_box_scene(settings)
    result = sweep_dampratio(model, index, settings.sweep, settings.scene)
    assert math.isnan(result.dampratio)
    assert result.unstable_reason.startswith("every coarse candidate went unstable")
    assert "mjWARN_BADQACC" in result.unstable_reason


def _palm_up_box_scene(settings, height=0.03, drop=-0.0005, extents=(0.05, 0.05)):
    """A box on the palm of the palm-up built-in hand; ``drop``: its bottom above the palm (m)."""
    hulls, parts, posed = _hand_hulls(settings, global_orient=np.array([math.pi, 0.0, 0.0]))
    palm = posed.vertices[posed.part_labels == 0]
    pos = np.array([palm[:, 0].mean(), palm[:, 1].mean(), palm[:, 2].max() + height / 2 + drop])
    box = _box([*extents, height])
    model = build_spec(hulls, parts, box, pos, IDENTITY, *_scene_of(settings)).compile()
    return model, index_scene(model), box, pos


def test_effective_contact_margin_is_scene_margin(settings):
    """MuJoCo combines the margins of a pair's two geoms: the scene's contacts count
    from scene.margin_m (3 mm), not twice it. A box above a flat hand slab."""
    slab = trimesh.creation.box([0.1, 0.1, 0.02])  # top face at z = 0.01

    def contacts(gap):
        spec = build_spec([(slab.vertices, slab.faces)], [0], _box([0.04, 0.04, 0.02]),
                          np.array([0.0, 0.0, 0.01 + 0.01 + gap]), IDENTITY, *_scene_of(settings))
        model = spec.compile()
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        return [data.contact[c] for c in range(data.ncon)]

    near = contacts(0.002)  # 2 mm apart: within the margin
    assert near and {c.includemargin for c in near} == {settings.scene.margin_m} == {0.003}
    np.testing.assert_allclose([c.dist for c in near], 0.002, atol=1e-9)
    assert contacts(0.0045) == []  # 4.5 mm: beyond 3 mm (within a doubled 6 mm)


def test_forces_at_the_label_frame_make_its_acceleration(settings):
    """Newton's second law at a frame k: the contact forces read at state k, with
    gravity and the object's linear damping (-b v_k), equal
    m (p_k-1 + p_k+1 - 2 p_k) / dt^2. A box dropped onto the palm, mid-impact."""
    model, index, _, _ = _palm_up_box_scene(settings, drop=0.001)
    rollout = simulate(model, index, np.array([1.0]), 120)
    com, state = rollout.com[0], rollout.state[0]
    dt, m = settings.scene.timestep_s, settings.decompose.object_mass_kg
    b = settings.scene.free_joint_damping
    g = np.asarray(settings.world.gravity_m_s2)
    nq = model.nq
    qvel_adr = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_TIME) + nq

    def force_sum(k):
        return contact_labels(model, index, 1.0, state[k]).force_world.sum(axis=0)

    checked = 0
    for k in range(2, 118):
        if not len(contact_labels(model, index, 1.0, state[k])):
            continue
        acc = (com[k - 1] + com[k + 1] - 2 * com[k]) / dt**2
        v = state[k, qvel_adr : qvel_adr + 3]
        residual = force_sum(k) + m * g - b * v - m * acc
        np.testing.assert_allclose(residual, 0.0, atol=1e-6 * m * 9.81 + 1e-9)
        checked += 1
    assert checked > 50
    # the same with the forces of the state before is wrong while the impact changes them
    k = next(k for k in range(2, 118) if len(contact_labels(model, index, 1.0, state[k])))
    acc = (com[k] + com[k + 2] - 2 * com[k + 1]) / dt**2
    v = state[k + 1, qvel_adr : qvel_adr + 3]
    assert np.linalg.norm(force_sum(k) + m * g - b * v - m * acc) > 0.1


def _moment_about_com(labels, com_world):
    return np.cross(labels.point_world - com_world, labels.force_world).sum(axis=0) + labels.torque_world.sum(axis=0)


@pytest.mark.slow  # a full sweep (45 candidates of 1 s)
@pytest.mark.parametrize("condim", [3, 6])
def test_resting_box_labels_balance_gravity_in_force_and_moment(settings, condim):
    """The labelled forces (and with condim 6 the labelled torques) of a box resting
    on the palm hold its weight and have no moment about its centre of mass: the
    label stores the whole wrench that holds the object."""
    from forcelabel.labelling.label import object_pose

    settings = settings.updated({"scene": {"condim": condim}})
    model, index, box, _ = _palm_up_box_scene(settings)
    result = sweep_dampratio(model, index, settings.sweep, settings.scene, nthread=2)
    frame = label_frame(result.com, settings.label.d_th_m)
    labels = contact_labels(model, index, result.dampratio, result.state[frame])
    mg = settings.decompose.object_mass_kg * 9.81
    np.testing.assert_allclose(labels.force_world.sum(axis=0), [0.0, 0.0, mg], atol=0.01 * mg)
    pose = object_pose(model, index, result.state[frame])
    com_world = quat_to_matrix(pose.quaternion) @ pose.com + pose.position
    np.testing.assert_allclose(com_world, result.com[frame], atol=1e-9)
    size = float(np.sqrt((box[0][0] ** 2).sum(axis=1).mean()))  # l: rms distance of the box's corners
    assert np.linalg.norm(_moment_about_com(labels, com_world)) < 0.02 * mg * size
    if condim == 3:
        assert not labels.torque_world.any()


def test_viewer_scene_replays_the_label(settings, tmp_path):
    """The scene written for the viewer holds the chosen r: simulated from its reset
    state as MuJoCo's viewer does, it moves the object exactly as the labelled run,
    and its keyframe is the label frame's state."""
    from forcelabel.labelling.scene import VIEWER_KEY, load_model, write_scene, write_viewer_scene
    from forcelabel.labelling.sweep import STATE_SPEC

    cfg = settings.updated({"sweep": {"coarse": {"n": 5}, "fine": {"n": 4}}})
    hulls, parts, posed = _hand_hulls(cfg, global_orient=np.array([math.pi, 0.0, 0.0]))
    palm = posed.vertices[posed.part_labels == 0]
    # off the palm's centre: it tips over the edge, so the result depends on r
    pos = np.array([palm[:, 0].max() - 0.01, palm[:, 1].mean(), palm[:, 2].max() + 0.015 - 0.0005])
    model = write_scene(tmp_path / "work", hulls, parts, _box([0.05, 0.05, 0.03]), pos, IDENTITY, cfg, "s")
    index = index_scene(model)
    result = sweep_dampratio(model, index, cfg.sweep, cfg.scene, nthread=2)
    assert result.dampratio != 1.0 and repr(result.dampratio) != f"{result.dampratio:.6g}"
    frame = label_frame(result.com, cfg.label.d_th_m)
    write_viewer_scene(tmp_path / "work", tmp_path / "view", model, result.dampratio, result.state[frame], STATE_SPEC)
    # its meshes are the sweep scene's files (hard links here), and stay when that goes
    meshes = sorted((tmp_path / "work" / "meshes").iterdir())
    assert [m.name for m in meshes] == sorted(m.name for m in (tmp_path / "view" / "meshes").iterdir())
    assert all((tmp_path / "view" / "meshes" / m.name).samefile(m) for m in meshes)
    shutil.rmtree(tmp_path / "work" / "meshes")

    viewer = load_model(tmp_path / "view")
    assert set(viewer.geom_solref[index.hand_geoms, 1]) == {result.dampratio}
    data = mujoco.MjData(viewer)
    mujoco.mj_forward(viewer, data)
    com = [data.xipos[index.object_body].copy()]
    for _ in range(n_steps(cfg.scene)):
        mujoco.mj_step(viewer, data)
        mujoco.mj_kinematics(viewer, data)  # mj_step leaves the positions of the state before it
        com.append(data.xipos[index.object_body].copy())
    np.testing.assert_allclose(np.array(com), result.com, rtol=0, atol=1e-12)

    key = mujoco.mj_name2id(viewer, mujoco.mjtObj.mjOBJ_KEY, VIEWER_KEY)
    mujoco.mj_resetDataKeyframe(viewer, data, key)
    recorded = mujoco.MjData(model)
    mujoco.mj_setState(model, recorded, result.state[frame], STATE_SPEC)
    np.testing.assert_array_equal(data.qpos, recorded.qpos)
    assert data.time == pytest.approx(frame * cfg.scene.timestep_s)


@pytest.mark.slow  # a full sweep (45 candidates of 1 s)
def test_mirrored_labels_are_in_the_frames_given(settings):
    """A left sample is simulated as its mirror image; its labels, mirrored back, lie
    on the object as given, and its frames stay rotations with O^T f the force."""
    from forcelabel.labelling.hulls import mirror_hulls
    from forcelabel.labelling.label import mirror_labels, mirror_object_pose, object_pose
    from forcelabel.meshes import mirror_left, mirror_pose

    # a sheared box, so that its mirror image differs: the object as the user gives it
    box = trimesh.creation.box(extents=[0.05, 0.05, 0.03])
    v = np.asarray(box.vertices).copy()
    v[:, 0] += 0.4 * v[:, 2]  # sheared in x along z: not mirror-symmetric in x
    given = [(v, np.asarray(box.faces))]
    hulls, parts, posed = _hand_hulls(settings, global_orient=np.array([math.pi, 0.0, 0.0]))
    palm = posed.vertices[posed.part_labels == 0]
    pos = np.array([palm[:, 0].mean(), palm[:, 1].mean(), palm[:, 2].max() + 0.015 - 0.0005])
    # the user's left sample: the mirror image of this right-hand scene
    user_pos, user_quat = mirror_pose(pos, IDENTITY)
    user_object = [mirror_left(*given[0])]
    # the pipeline simulates it mirrored back: hand hulls mirrored, object hulls mirrored
    sim_pos, sim_quat = mirror_pose(user_pos, user_quat)
    model = build_spec(hulls, parts, mirror_hulls(user_object), sim_pos, sim_quat, *_scene_of(settings)).compile()
    index = index_scene(model)
    result = sweep_dampratio(model, index, settings.sweep, settings.scene, nthread=2)
    frame = label_frame(result.com, settings.label.d_th_m)
    labels = mirror_labels(contact_labels(model, index, result.dampratio, result.state[frame]))
    pose = mirror_object_pose(object_pose(model, index, result.state[frame]))
    assert len(labels) > 0
    mesh = trimesh.Trimesh(*user_object[0])
    margin = settings.scene.margin_m
    _, d_obj, _ = trimesh.proximity.closest_point(mesh, labels.point_object)
    assert d_obj.max() < margin
    placed = trimesh.Trimesh(mesh.vertices @ quat_to_matrix(pose.quaternion).T + pose.position, mesh.faces)
    _, d_world, _ = trimesh.proximity.closest_point(placed, labels.point_world)
    assert d_world.max() < margin
    np.testing.assert_allclose(np.linalg.det(labels.frame), 1.0, atol=1e-9)
    np.testing.assert_allclose(np.einsum("jki,jk->ji", labels.frame, labels.force_local), labels.force_world,
                               atol=1e-12)
    # the normal still points from the hand into the object: up from the palm, and into
    # the box from the thumb's base (Thumb1, the thenar bulge beside the box)
    assert (labels.frame[labels.part == 0, 0, 2] > 0.9).all() and set(labels.part.tolist()) <= {0, 13}
    assert (np.einsum("ji,ji->j", labels.frame[:, 0], placed.centroid - labels.point_world) > 0).all()
    assert labels.force_world[:, 2].sum() == pytest.approx(9.81, rel=0.02)


@pytest.mark.slow  # a full sweep (45 candidates of 1 s)
def test_free_fall_and_resting_support_hold_through_the_pipeline(settings, tmp_path):
    """The stages as a shard job runs them (real CoACD, the scene files, the sweep, the
    label, the Parquet tables), on a manifest of two samples: a box that nothing
    holds falls the damped 3.61 m, and a box resting on the palm-up hand is stable,
    its labelled forces carrying its weight (9.81 N up)."""
    import pyarrow.parquet as pq

    from forcelabel.labelling.label_shard import label_samples
    from forcelabel.labelling.paths import sample_paths
    from forcelabel.labelling.shard import run_shard

    prepared, results = two_boxes(settings, tmp_path)
    labels = label_samples(prepared, ["rest", "fall"], results, settings, nthread=2)
    # a run killed between a label and its clean-up leaves intermediates: a rerun that
    # finds the label current removes them, and redoes nothing
    stray = sample_paths(results, "fall", prepared.key("fall"))
    stray["hand_hulls"].parent.mkdir(parents=True, exist_ok=True)
    stray["hand_hulls"].write_bytes(b"left by a kill")
    stray["work_scene"].mkdir(parents=True, exist_ok=True)
    lines = []
    assert label_samples(prepared, ["rest", "fall"], results, settings, progress=lines.append) == labels
    assert all("labelled already" in line for line in lines) and len(lines) == 2
    assert not stray["hand_hulls"].exists() and not stray["work_scene"].exists()
    run_shard(tmp_path / "manifest.parquet", labels, tmp_path / "s.parquet", tmp_path / "c.parquet", settings)
    samples = {r["sample_id"]: r for r in pq.read_table(tmp_path / "s.parquet").to_pylist()}
    contacts = pq.read_table(tmp_path / "c.parquet").to_pylist()

    b, t = settings.scene.free_joint_damping, settings.scene.duration_s
    fall = samples["fall"]
    assert fall["status"] == "labelled" and not fall["stable"] and fall["n_contacts"] == 0
    assert fall["displacement_norm"] == pytest.approx(9.81 / b * (t - (1 - math.exp(-b * t)) / b), rel=0.01)
    assert fall["displacement_norm"] == pytest.approx(3.61, abs=0.04)
    np.testing.assert_allclose(fall["displacement"][:2], 0.0, atol=1e-9)  # straight down

    resting = samples["rest"]
    assert resting["status"] == "labelled" and resting["stable"]
    z = sum(c["force_world"][2] for c in contacts if c["sample_id"] == "rest")
    assert z == pytest.approx(9.81, rel=0.01)

    # the same two grasps by the field's metrics (PyBullet) beside the labelling's own
    from forcelabel.scoring.grasp_metrics import run_grasp_metrics

    run_grasp_metrics(tmp_path / "manifest.parquet", tmp_path / "metrics.parquet", settings,
                      hulls_dir=results / "work" / "object_hulls", samples=[tmp_path / "s.parquet"])
    metrics = {r["sample_id"]: r for r in pq.read_table(tmp_path / "metrics.parquet").to_pylist()}
    assert metrics["rest"]["sd_cm"] < 0.5 and metrics["rest"]["label_displacement_cm"] < 0.5
    assert metrics["rest"]["label_stable"] and metrics["rest"]["touches"]
    assert metrics["fall"]["sd_cm"] == pytest.approx(10.68, rel=0.01) and not metrics["fall"]["touches"]
    assert metrics["fall"]["label_displacement_cm"] == pytest.approx(100 * fall["displacement_norm"])


def test_the_helper_thread_takes_only_idle_cores_and_keeps_order():
    """The helper runs its tasks first in first out, on a thread of Linux's idle
    scheduling class (the caller's thread keeps its own)."""
    import os
    import threading

    from forcelabel.labelling.label_shard import background_thread

    with background_thread(False) as inline:  # not wanted: the caller's own thread
        assert inline.submit(threading.get_ident).result() == threading.get_ident()
    seen = []
    with background_thread() as helper:
        done = [helper.submit(lambda k: seen.append((k, threading.get_ident())) or k, k) for k in range(5)]
        policy = helper.submit(os.sched_getscheduler, 0).result()
    assert [d.result() for d in done] == [0, 1, 2, 3, 4] and [k for k, _ in seen] == [0, 1, 2, 3, 4]
    assert policy == os.SCHED_IDLE and os.sched_getscheduler(0) != os.SCHED_IDLE
    assert {t for _, t in seen} != {threading.get_ident()}


def test_labels_are_the_same_bytes_with_or_without_the_helper(settings, tmp_path, caplog):
    """A shard's stages beside its sweeps (execution.idle_helper) or one after another
    (the default): the same label files, bit for bit, and the same progress lines in
    the samples' order."""
    import forcelabel.labelling.label_shard as label_shard

    caplog.set_level(logging.INFO, logger=label_shard.__name__)
    cfg = settings.updated({"scene": {"duration_s": 0.2}, "sweep": {"coarse": {"n": 5}, "fine": {"n": 3}}})
    prepared, results = two_boxes(cfg, tmp_path)
    ids = ["rest", "fall"]
    lines = {}
    for way in ("helper", "inline"):
        shutil.copytree(results, tmp_path / way)
        lines[way] = []
        paths = label_shard.label_samples(prepared, ids, tmp_path / way, cfg, nthread=2,
                                          progress=lines[way].append, idle_helper=way == "helper")
        lines[way] = [line.split(",")[0] for line in lines[way]]
        assert [p.parent.parent.parent.name for p in paths] == [way, way]
    assert lines["helper"] == lines["inline"] == ["label_shard 1/2 rest: labelled", "label_shard 2/2 fall: labelled"]
    # the call's last log line: the samples it labelled, its wall seconds, the sweeps' share of them
    said = [r.getMessage() for r in caplog.records if r.getMessage().startswith("label_shard: ")]
    assert len(said) == 2, said
    for message in said:
        found = label_shard.read_summary_lines(message)
        assert len(found) == 1 and found[0].labelled == found[0].samples == 2, message
        assert 0 < found[0].sweeps_s <= found[0].wall_s
    for sid in ids:
        rel = Path("work") / "labels" / f"{sid}.npz"
        assert (tmp_path / "helper" / rel).read_bytes() == (tmp_path / "inline" / rel).read_bytes()
    # a sample to redo before one labelled already: the lines keep the order, either way
    for way in ("inline", "helper"):
        (tmp_path / way / "work" / "labels" / "fall.npz").unlink()
        found = []
        label_shard.label_samples(prepared, ["fall", "rest"], tmp_path / way, cfg, nthread=2, progress=found.append,
                                  idle_helper=way == "helper")
        assert [line.split(",")[0] for line in found] == ["label_shard 1/2 fall: labelled",
                                                          "label_shard 2/2 rest: labelled already"], way


def test_scene_stl_bytes_are_trimesh_exports_and_mujoco_reads_them_back(tmp_path):
    """A scene's mesh files are byte for byte trimesh's binary STL (normals included,
    a face of no area given a zero normal), and MuJoCo reads back their vertices."""
    from forcelabel.labelling.scene import _mesh_bytes

    rng = np.random.default_rng(3)
    box = trimesh.creation.box((0.02, 0.03, 0.05))
    vertices, faces = np.asarray(box.vertices) + rng.normal(0, 0.001, (8, 3)), np.asarray(box.faces)
    with_flat = np.vstack([faces, [[0, 0, 1]]])  # one face of no area
    for v, f in ((vertices, faces), (vertices, with_flat)):
        ours = _mesh_bytes(v, f)
        assert ours == trimesh.exchange.stl.export_stl(trimesh.Trimesh(v, f, process=False))
        assert len(ours) == 84 + 50 * len(f)
    (tmp_path / "box.stl").write_bytes(_mesh_bytes(vertices, faces))
    spec = mujoco.MjSpec()
    spec.modelfiledir = str(tmp_path)
    spec.add_mesh(name="box", file="box.stl")
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname="box")
    model = spec.compile()
    # MuJoCo moves a mesh to its centroid and inertia axes: the distances between its
    # corners survive, in float32
    def distances(points):
        points = np.asarray(points, dtype=np.float64)
        return np.sort(np.linalg.norm(points[:, None] - points[None], axis=-1).ravel())

    read = model.mesh_vert[: model.mesh_vertnum[0]]
    assert len(read) == 8
    np.testing.assert_allclose(distances(read), distances(vertices.astype(np.float32)), atol=1e-6)

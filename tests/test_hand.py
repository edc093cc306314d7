"""The procedural hand, the kinematics and the export (real trimesh / torch, no mocks)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from forcelabel.config import Settings, default_settings
from forcelabel.hand import (
    N_PARTS,
    PARENTS,
    PART_NAMES,
    ProceduralHand,
    children,
    descendants,
    make_hand,
)
from forcelabel.hand.export import PART_COLORS, export_hand, read_pose
from forcelabel.hand.kinematics import (
    axis_angle_to_matrix,
    axis_angle_to_matrix_np,
    forward_kinematics_np,
)


@pytest.fixture(scope="module")
def settings() -> Settings:
    return default_settings()


@pytest.fixture(scope="module")
def hand(settings) -> ProceduralHand:
    return ProceduralHand(settings.hand.procedural)


@pytest.fixture(scope="module")
def rest(hand):
    return hand.pose()


def _random_pose(seed: int, scale: float = 0.4):
    rng = np.random.default_rng(seed)
    return (
        rng.normal(scale=scale, size=3),
        rng.normal(scale=scale, size=(15, 3)),
        rng.normal(scale=0.05, size=3),
    )


def _reference_fk(go, hp, tr, rest_joints):
    """Straightforward MANO forward kinematics (scipy rotations, 4x4 loop)."""
    rots = Rotation.from_rotvec(np.vstack((go, hp))).as_matrix()
    g = np.zeros((N_PARTS, 4, 4))
    for j in range(N_PARTS):
        local = np.eye(4)
        local[:3, :3] = rots[j]
        p = PARENTS[j]
        local[:3, 3] = rest_joints[j] - (rest_joints[p] if p >= 0 else 0.0)
        g[j] = local if p < 0 else g[p] @ local
    a = g.copy()
    a[:, :3, 3] = g[:, :3, 3] - np.einsum("kij,kj->ki", g[:, :3, :3], rest_joints) + tr
    return g[:, :3, 3] + tr, a


# --- the part table ---------------------------------------------------------------------


def test_part_table_is_manos():
    assert N_PARTS == 16
    assert PART_NAMES == (
        "Palm", "Index1", "Index2", "Index3", "Middle1", "Middle2", "Middle3",
        "Pinky1", "Pinky2", "Pinky3", "Ring1", "Ring2", "Ring3",
        "Thumb1", "Thumb2", "Thumb3",
    )  # fmt: skip
    assert PARENTS == (-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14)
    assert children(0) == (1, 4, 7, 10, 13)
    assert descendants(0) == tuple(range(1, 16))
    assert descendants(1) == (2, 3)
    assert descendants(13, include_self=True) == (13, 14, 15)
    assert descendants(15) == ()
    with pytest.raises(ValueError):
        descendants(16)


# --- geometry -----------------------------------------------------------------------------


def test_sixteen_watertight_parts(hand, rest):
    meshes = rest.part_meshes()
    assert len(meshes) == 16
    for k, mesh in enumerate(meshes):
        assert mesh.is_watertight, PART_NAMES[k]
        assert mesh.is_winding_consistent, PART_NAMES[k]
        assert mesh.volume > 0, PART_NAMES[k]  # outward normals
        assert 100 <= len(mesh.vertices) <= 500, PART_NAMES[k]
        assert np.array_equal(mesh.vertices, rest.vertices[rest.part_labels == k])
    # The whole mesh is the parts concatenated in MANO order, each vertex labelled.
    assert rest.vertices.dtype == np.float64 and rest.vertices.shape == (hand.n_vertices, 3)
    assert rest.faces.dtype == np.int64 and rest.part_labels.dtype == np.int64
    assert np.all(np.diff(rest.part_labels) >= 0)
    assert set(np.unique(rest.part_labels)) == set(range(16))
    assert np.array_equal(rest.part_labels[rest.faces[:, 0]], rest.face_labels)
    assert np.array_equal(rest.part_labels[rest.faces], np.repeat(rest.face_labels[:, None], 3, 1))
    assert sum(len(m.faces) for m in meshes) == len(rest.faces)


def test_zero_pose_dimensions(settings, hand, rest):
    p = settings.hand.procedural
    v, lab = rest.vertices, rest.part_labels
    assert np.array_equal(rest.joints[0], np.zeros(3))  # the wrist at the origin
    length = v[lab == 6, 0].max() - rest.joints[0, 0]  # wrist to middle fingertip
    assert 0.18 <= length <= 0.19
    assert length == pytest.approx(p.palm_length_m + sum(p.middle_m), abs=1e-9)
    palm = v[lab == 0]
    width, thickness = np.ptp(palm[:, 1]), np.ptp(palm[:, 2])
    assert width == pytest.approx(0.085, abs=0.005)
    assert 0.025 <= thickness <= 0.030
    assert np.ptp(palm[:, 0]) == pytest.approx(p.palm_length_m, abs=1e-9)
    # finger thickness: ~19 mm at the base, ~15 mm at the tip
    for base, tip in ((1, 3), (4, 6), (7, 9), (10, 12), (13, 15)):
        across = v[lab == base] @ hand.part_frames[base][:, 2]  # perpendicular to flexion axis
        assert np.ptp(across) == pytest.approx(p.finger_thickness_base_m, abs=0.001)
        across = v[lab == tip] @ hand.part_frames[tip][:, 2]
        tip_t = p.finger_thickness_tip_m
        assert tip_t - 0.001 <= np.ptp(across) <= tip_t + 0.0015
    # phalanx lengths: joint to joint along the finger
    for name, chain in (("index_m", (1, 2, 3)), ("middle_m", (4, 5, 6)), ("pinky_m", (7, 8, 9)),
                        ("ring_m", (10, 11, 12)), ("thumb_m", (13, 14, 15))):  # fmt: skip
        j = rest.joints
        assert np.linalg.norm(j[chain[1]] - j[chain[0]]) == pytest.approx(getattr(p, name)[0], abs=1e-12)
        assert np.linalg.norm(j[chain[2]] - j[chain[1]]) == pytest.approx(getattr(p, name)[1], abs=1e-12)


def test_frame_convention(hand, rest):
    v, lab, j = rest.vertices, rest.part_labels, rest.joints
    # fingers point +x, all four finger bases on the palm's distal edge
    for base, tip in ((1, 3), (4, 6), (7, 9), (10, 12)):
        assert v[lab == tip, 0].max() > j[base, 0] + 0.05
    # right hand: thumb on +y, index next to it, pinky on -y
    assert v[lab == 15, 1].mean() > j[1, 1] > j[4, 1] > j[10, 1] > j[7, 1]
    # the palm faces -z: flexing the index curls it towards -z
    flex = np.zeros(15)
    flex[0:3] = np.radians(45.0)
    curled = hand.pose(hand_pose=hand.pose_from_angles(flex))
    assert curled.vertices[curled.part_labels == 3, 2].min() < -0.05
    # opposition: flexing the thumb brings its tip under the palm, towards the fingers
    flex = np.zeros(15)
    flex[12:15] = np.radians(30.0)
    thumb = hand.pose(hand_pose=hand.pose_from_angles(flex))
    tip = thumb.vertices[thumb.part_labels == 15]
    palm_t = np.ptp(rest.vertices[lab == 0, 2])
    assert tip[:, 2].max() < -palm_t / 2
    assert np.abs(tip[:, 1]).max() < j[1, 1] + 0.01  # swung in across the palm
    assert tip[:, 0].min() > 0.05


def _tip_points(hand, flexion, abduction):
    """The five tip points (5, 3) m (FINGERS order) of the hand posed by joint angles."""
    pose = hand.pose_from_angles(flexion, abduction)
    _, a = forward_kinematics_np(np.zeros(3), pose, np.zeros(3), hand.rest_joints)
    return np.array([a[p, :3, :3] @ hand.tips[i] + a[p, :3, 3] for i, p in enumerate((3, 6, 9, 12, 15))])


@pytest.mark.parametrize("finger", ["index", "middle"])
def test_thumb_tip_meets_the_index_and_middle_tips(hand, finger):
    """Opposition (docs/method.md 10): within the joint limits, the thumb's tip point
    reaches the index's (and the middle's) tip point in a pinch, the finger flexed no
    more than 60 degrees at any joint, and the thumb's outer segments stay out of the
    palm. The thumb's base (CMC) sits on the palm's radial, palmar side near the wrist."""
    from scipy.optimize import minimize

    base = hand.rest_joints[13]
    length, width, thickness = (hand.palm_shape[3:6] * 2)
    assert 0 < base[0] < 0.5 * length and 0.25 * width < base[1] < 0.5 * width and base[2] < 0
    chain = {"index": (1, 2, 3), "middle": (4, 5, 6)}[finger]
    tip = {"index": 0, "middle": 1}[finger]
    finger_bounds = [(hand.flexion_limits[j - 1, 0], np.radians(60.0)) for j in chain]
    bounds = [tuple(hand.flexion_limits[j - 1]) for j in (13, 14, 15)] + [tuple(hand.abduction_limits[12])]

    def angles(x):
        f, a = np.zeros(15), np.zeros(15)
        f[[j - 1 for j in chain]] = x[:3]
        f[12:15] = x[3:6]
        a[12] = x[6]
        return f, a

    def gap(x):
        t = _tip_points(hand, *angles(x))
        return float(np.linalg.norm(t[tip] - t[4]))

    best = min((minimize(gap, np.array([0.6, 0.7, 0.3, s, 0.3, 0.1, 0.0]), bounds=finger_bounds + bounds,
                         method="L-BFGS-B") for s in (0.0, 0.4, 0.8)), key=lambda r: r.fun)
    assert best.fun < 0.003  # m: the tips meet
    flex, abd = angles(best.x)
    assert np.array_equal((flex, abd), hand.clamp_angles(flex, abd))  # within the limits
    posed = hand.pose(hand_pose=hand.pose_from_angles(flex, abd))
    centre, half, r = hand.palm_shape[:3], hand.palm_shape[3:6], hand.palm_shape[6]
    outer = posed.vertices[np.isin(posed.part_labels, (14, 15))]
    q = np.abs(outer - centre) - (half - r)
    palm_sdf = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0) - r
    assert palm_sdf.min() > 0.0
    # at rest, the thumb is far from both: it is flexion that brings it across the palm
    rest = _tip_points(hand, np.zeros(15), np.zeros(15))
    assert np.linalg.norm(rest[tip] - rest[4]) > 0.05


def test_joint_axes_and_limits(settings, hand):
    p = settings.hand.procedural
    flex_lim = np.radians(p.flexion_deg)
    for j in range(1, 16):
        axis = hand.flexion_axis(j)
        assert np.linalg.norm(axis) == pytest.approx(1.0)
        if j < 13:
            assert np.array_equal(axis, [0.0, 1.0, 0.0])
    for j in (1, 4, 7, 10, 13):
        assert hand.abduction_axis(j) is not None
        assert abs(hand.abduction_axis(j) @ hand.flexion_axis(j)) < 1e-12
    for j in (2, 3, 5, 6, 8, 9, 11, 12, 14, 15):
        assert hand.abduction_axis(j) is None
    with pytest.raises(ValueError):
        hand.flexion_axis(0)
    assert np.allclose(hand.flexion_limits[0], flex_lim)
    assert np.allclose(hand.abduction_limits[0], np.radians(p.abduction_deg))
    assert np.allclose(hand.flexion_limits[12], np.radians(p.thumb_base_deg))
    assert np.allclose(hand.abduction_limits[12], np.radians(p.thumb_base_deg))
    assert np.allclose(hand.flexion_limits[13], flex_lim)
    assert np.array_equal(hand.abduction_limits[1], [0.0, 0.0])

    f, a = hand.clamp_angles(np.full(15, 3.0), np.full(15, 1.0))
    assert np.allclose(f[:12], flex_lim[1]) and np.allclose(f[13:], flex_lim[1])
    assert f[12] == pytest.approx(np.radians(p.thumb_base_deg[1]))
    assert a[0] == pytest.approx(np.radians(p.abduction_deg[1])) and a[1] == 0.0
    f, _ = hand.clamp_angles(np.full(15, -3.0))
    assert np.allclose(f[:12], flex_lim[0])

    flex = np.linspace(0.1, 1.5, 15)
    pose = hand.pose_from_angles(flex)
    assert np.array_equal(pose, hand.flexion_axes[1:] * flex[:, None])
    abd = np.zeros(15)
    abd[[0, 3, 6, 9, 12]] = [0.2, -0.1, 0.15, 0.25, -0.3]
    pose = hand.pose_from_angles(flex, abd)
    for j in (1, 4, 13):
        r_abd = axis_angle_to_matrix_np(hand.abduction_axes[j] * abd[j - 1])
        want = r_abd @ axis_angle_to_matrix_np(hand.flexion_axes[j] * flex[j - 1])
        assert np.allclose(axis_angle_to_matrix_np(pose[j - 1]), want, atol=1e-12)
    bad = np.zeros(15)
    bad[1] = 0.1  # joint 2 has no abduction
    with pytest.raises(ValueError):
        hand.pose_from_angles(np.zeros(15), bad)


# --- kinematics ---------------------------------------------------------------------------


@pytest.mark.parametrize("base_seed", [None, 3])
def test_rotating_a_joint_moves_exactly_its_subtree(hand, base_seed):
    if base_seed is None:
        go, hp, tr = np.zeros(3), np.zeros((15, 3)), np.zeros(3)
    else:
        go, hp, tr = _random_pose(base_seed)
    before = hand.pose(go, hp, tr)
    for j in range(1, 16):
        hp2 = hp.copy()
        hp2[j - 1] += [0.31, -0.47, 0.23]  # a generic axis
        after = hand.pose(go, hp2, tr)
        moving = set(descendants(j, include_self=True))
        for k in range(16):
            sel = before.part_labels == k
            if k in moving:
                disp = np.linalg.norm(after.vertices[sel] - before.vertices[sel], axis=1)
                assert disp.min() > 1e-5, (j, k)
            else:
                assert np.array_equal(after.vertices[sel], before.vertices[sel]), (j, k)
        for k in range(16):
            if k in moving and k != j:
                assert np.linalg.norm(after.joints[k] - before.joints[k]) > 1e-5
            else:  # the joint itself stays where it is
                assert np.array_equal(after.joints[k], before.joints[k]), (j, k)


def test_numpy_matches_reference_and_torch(hand):
    for seed in range(3):
        go, hp, tr = _random_pose(seed)
        ref_joints, ref_a = _reference_fk(go, hp, tr, hand.rest_joints)
        joints, a = forward_kinematics_np(go, hp, tr, hand.rest_joints)
        assert np.allclose(joints, ref_joints, atol=1e-13)
        assert np.allclose(a, ref_a, atol=1e-13)
        posed = hand.pose(go, hp.reshape(45), tr)
        lab = hand.part_labels
        ref_v = np.einsum("vij,vj->vi", ref_a[lab, :3, :3], hand.rest_vertices) + ref_a[lab, :3, 3]
        assert np.allclose(posed.vertices, ref_v, atol=1e-13)
        assert np.allclose(posed.joints, ref_joints, atol=1e-13)
        # float32 torch path, batched
        t = lambda x: torch.tensor(np.stack([x, x]), dtype=torch.float32)  # noqa: E731
        v32, j32 = hand.forward_torch(t(go), t(hp), t(tr))
        assert v32.dtype == torch.float32 and v32.shape == (2, hand.n_vertices, 3)
        assert np.allclose(v32[1].numpy(), posed.vertices, atol=2e-6)
        assert np.allclose(j32[0].numpy(), posed.joints, atol=2e-6)


def test_global_orient_about_wrist_then_translation(hand):
    go, tr = np.array([0.2, -0.7, 1.1]), np.array([0.3, -0.1, 0.05])
    posed = hand.pose(go, None, tr)
    r = Rotation.from_rotvec(go).as_matrix()
    want = (hand.rest_vertices - hand.rest_joints[0]) @ r.T + hand.rest_joints[0] + tr
    assert np.allclose(posed.vertices, want, atol=1e-14)


def test_rodrigues_is_safe_at_zero():
    for v in ([0.0, 0.0, 0.0], [1e-5, -2e-5, 3e-6], [1e-3, 0.0, 0.0], [0.3, -1.2, 2.0]):
        got = axis_angle_to_matrix_np(np.array(v))
        assert np.allclose(got, Rotation.from_rotvec(v).as_matrix(), atol=1e-15)
    assert np.array_equal(axis_angle_to_matrix_np(np.zeros(3)), np.eye(3))
    v = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    r = axis_angle_to_matrix(v)
    (g,) = torch.autograd.grad(r[0, 1], v)  # d R01 / d v = -e_z at zero
    assert torch.allclose(g, torch.tensor([0.0, 0.0, -1.0], dtype=torch.float64))


@pytest.mark.parametrize("seed", [None, 1])
def test_gradients_flow(hand, seed):
    if seed is None:
        go, hp, tr = np.zeros(3), np.zeros((15, 3)), np.zeros(3)
    else:
        go, hp, tr = _random_pose(seed)
    go_t = torch.tensor(go[None], requires_grad=True)
    hp_t = torch.tensor(hp[None], requires_grad=True)
    tr_t = torch.tensor(tr[None], requires_grad=True)
    verts, joints = hand.forward_torch(go_t, hp_t, tr_t)
    w = torch.from_numpy(np.random.default_rng(0).normal(size=verts.shape[1:]))
    loss = (verts[0] * w).sum() + joints.square().sum()
    loss.backward()
    for grad in (go_t.grad, hp_t.grad, tr_t.grad):
        assert torch.isfinite(grad).all()
    assert (hp_t.grad[0].norm(dim=1) > 1e-6).all()  # every joint gets a gradient
    assert go_t.grad.norm() > 1e-6 and tr_t.grad.norm() > 1e-6


def test_same_pose_same_bytes(settings, hand):
    go, hp, tr = _random_pose(7)
    a = hand.pose(go, hp, tr)
    b = ProceduralHand(settings.hand.procedural).pose(go.copy(), hp.copy(), tr.copy())
    assert a.vertices.tobytes() == b.vertices.tobytes()
    assert a.faces.tobytes() == b.faces.tobytes()
    assert a.part_labels.tobytes() == b.part_labels.tobytes()


def test_config_drives_dimensions(settings):
    cfg = settings.updated({"hand": {"procedural": {"middle_m": [0.05, 0.03, 0.02]}}})
    v = ProceduralHand(cfg.hand.procedural).pose()
    assert v.vertices[v.part_labels == 6, 0].max() == pytest.approx(
        cfg.hand.procedural.palm_length_m + 0.1, abs=1e-9
    )


def test_make_hand(settings):
    assert isinstance(make_hand(settings), ProceduralHand)
    cfg = settings.updated({"hand": {"model": "mano", "mano_path": None}})
    with pytest.raises(ValueError):
        make_hand(cfg)
    with pytest.raises(ValueError):  # the schema refuses an unknown model
        make_hand(cfg.updated({"hand": {"model": "nope"}}))


# --- export -------------------------------------------------------------------------------


def test_export_ply_with_labels_and_colours(settings, hand, tmp_path):
    go, hp, tr = _random_pose(5)
    pose_file = tmp_path / "pose.npy"
    np.save(pose_file, np.concatenate((go, hp.reshape(-1), tr)))
    written = export_hand(tmp_path / "hand.ply", settings, pose_path=pose_file)
    assert written == [tmp_path / "hand.ply", tmp_path / "hand.labels.npy"]
    mesh = trimesh.load(written[0], process=False, force="mesh")
    labels = np.load(written[1], allow_pickle=False)
    assert labels.dtype == np.int64
    assert len(labels) == len(mesh.vertices) == hand.n_vertices
    posed = hand.pose(go, hp, tr)
    assert np.array_equal(labels, posed.part_labels)
    assert np.allclose(mesh.vertices, posed.vertices, atol=1e-6)  # PLY stores float32
    assert np.array_equal(mesh.faces, posed.faces)
    assert np.array_equal(mesh.visual.vertex_colors, PART_COLORS[labels])
    assert len({tuple(c) for c in PART_COLORS}) == 16


def test_export_obj_json_pose_and_determinism(settings, hand, tmp_path):
    go, hp, tr = _random_pose(9)
    pose = {"global_orient": go.tolist(), "hand_pose": hp.tolist(), "transl": tr.tolist()}
    (tmp_path / "pose.json").write_text(json.dumps(pose))
    (tmp_path / "flat.json").write_text(json.dumps(np.concatenate((go, hp.ravel(), tr)).tolist()))
    for name in ("pose.json", "flat.json"):
        g2, h2, t2 = read_pose(tmp_path / name)
        assert np.array_equal(g2, go) and np.array_equal(h2, hp) and np.array_equal(t2, tr)
    a = export_hand(tmp_path / "a" / "hand.obj", settings, pose_path=tmp_path / "pose.json")
    b = export_hand(tmp_path / "b" / "hand.obj", settings, pose_path=tmp_path / "flat.json")
    for pa, pb in zip(a, b):
        assert pa.read_bytes() == pb.read_bytes()
    mesh = trimesh.load(a[0], process=False, force="mesh")
    assert len(mesh.vertices) == len(np.load(a[1])) == hand.n_vertices
    assert np.allclose(mesh.vertices, hand.pose(go, hp, tr).vertices, atol=1e-7)
    # zero pose by default; two writes give the same bytes
    z1 = export_hand(tmp_path / "z1.ply", settings)
    z2 = export_hand(tmp_path / "z2.ply", settings)
    assert z1[0].read_bytes() == z2[0].read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


def test_bad_pose_files(settings, tmp_path):
    np.save(tmp_path / "short.npy", np.zeros(50))
    (tmp_path / "nan.json").write_text(json.dumps([0.0] * 50 + [float("nan")]))
    (tmp_path / "pose.txt").write_text("0")
    for name in ("short.npy", "nan.json", "pose.txt"):
        with pytest.raises(ValueError):
            export_hand(tmp_path / "x.ply", settings, pose_path=tmp_path / name)
    with pytest.raises(ValueError):
        export_hand(tmp_path / "x.xyz", settings)
    assert not (tmp_path / "x.ply").exists()

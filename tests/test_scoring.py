"""The field's grasp metrics (docs/method.md 9) on hand-made grasps whose answers are known:
SD by PyBullet, PD, IV (exact and the voxel protocol), CR and diversity; and the
stage's rows for grasps that cannot be scored."""

from __future__ import annotations

import math

import numpy as np
import pyarrow.parquet as pq
import pytest
import trimesh

from forcelabel.config import default_settings
from forcelabel.scoring.contact import hand_proximity
from forcelabel.scoring.displacement import reduce_vertices, simulation_displacement
from forcelabel.scoring.diversity import diversity, hand_joints
from forcelabel.scoring.intersection import exact_volume, voxel_volume

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


@pytest.fixture
def settings():
    """The complete default settings (docs/method.md's values)."""
    return default_settings()


def _box(extents, centre=(0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    box = trimesh.creation.box(extents=extents)
    box.apply_translation(centre)
    return box


def test_sd_with_no_hand_is_pybullets_damped_fall(settings):
    """Nothing holds the object: 35 steps of 1/240 s under -9.8 m/s^2 with PyBullet's
    default damping: 10.68 cm (0.5 g t^2 = 10.42 cm)."""
    box = _box([0.05, 0.05, 0.05])
    sd = simulation_displacement(None, None, [(box.vertices, box.faces)], np.array([0.0, 0.0, 1.0]), IDENTITY,
                                 np.zeros(3), settings.metrics.sd)
    assert 100 * sd == pytest.approx(10.68, rel=0.01)
    t = 35 / 240
    assert 0.5 * 9.8 * t**2 * 100 == pytest.approx(10.42, abs=0.01)


def test_sd_of_a_box_resting_on_a_static_plate_is_small(settings):
    plate = _box([0.3, 0.3, 0.02])  # top at z = 0.01
    box = _box([0.05, 0.05, 0.05])
    sd = simulation_displacement(plate.vertices, plate.faces, [(box.vertices, box.faces)],
                                 np.array([0.0, 0.0, 0.01 + 0.025]), IDENTITY, np.zeros(3), settings.metrics.sd)
    assert 100 * sd < 0.2


def test_hulls_are_reduced_to_their_farthest_points():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.03)  # 2 562 vertices
    v = reduce_vertices(sphere.vertices, 256)
    assert len(v) == 256 and np.allclose(np.linalg.norm(v, axis=1), 0.03)
    assert np.array_equal(reduce_vertices(v, 256), v)  # already small enough: unchanged
    # spread over the sphere, not clumped: every sphere vertex within 5 mm of one kept
    # (256 points cover 11 300 mm^2 at a spacing of about 6.6 mm)
    d = np.linalg.norm(sphere.vertices[:, None] - v[None], axis=-1).min(axis=1)
    assert d.max() < 0.005


@pytest.mark.parametrize("depth_cm", [0.5, 1.0, 1.5])
def test_pd_and_iv_of_a_cube_pushed_into_a_box(depth_cm, settings):
    """A 2 cm cube pushed d into a 10 cm box: PD = d, exact IV = 2 x 2 x d cm^3; the
    voxel protocol (the box's surface voxels inside the cube) gives 2 cm^3 whatever d."""
    d = depth_cm / 100
    box = _box([0.1, 0.1, 0.1])  # top face at z = 0.05
    cube = _box([0.02, 0.02, 0.02], (0.0013, -0.0021, 0.05 + 0.01 - d))
    prox = hand_proximity(cube.vertices, box, 0.01)
    assert 100 * prox.penetration_m == pytest.approx(depth_cm, abs=0.02)
    assert prox.distance_m == 0.0
    iv = exact_volume([(cube.vertices, cube.faces)], box) * 1e6
    assert iv == pytest.approx(4 * depth_cm, rel=0.01)
    voxel = voxel_volume(cube, box, settings.metrics.iv_voxel_m) * 1e6
    print(f"d = {depth_cm} cm: exact IV {iv:.3f} cm^3, voxel protocol {voxel:.3f} cm^3")
    assert voxel == pytest.approx(2.0, rel=0.2)  # the protocol's bias: one shell of voxels


def test_cr_counts_a_hand_4_mm_away_and_not_6_mm(settings):
    box = _box([0.1, 0.1, 0.1])
    limit = settings.metrics.contact_distance_m
    assert limit == 0.005
    for gap, touches in ((0.004, True), (0.006, False)):
        cube = _box([0.02, 0.02, 0.02], (0.0, 0.0, 0.05 + 0.01 + gap))
        prox = hand_proximity(cube.vertices, box, 2 * limit)
        assert prox.penetration_m == 0.0
        assert prox.distance_m == pytest.approx(gap, abs=1e-9)
        assert (prox.distance_m <= limit) is touches


def test_diversity_of_20_equal_separated_clusters_is_ln_20():
    rng = np.random.default_rng(0)
    centres = rng.normal(scale=1.0, size=(20, 63))
    features = np.repeat(centres, 15, axis=0) + rng.normal(scale=1e-3, size=(300, 63))
    div = diversity(features, 20, seed=0)
    assert div.k == 20 and sorted(div.counts) == [15] * 20
    assert div.entropy == pytest.approx(math.log(20), abs=1e-9) == pytest.approx(2.996, abs=1e-3)
    assert div.cluster_size < 0.1  # tight: a small distance to the assigned centre
    one = diversity(np.repeat(centres[:1], 30, axis=0) + rng.normal(scale=1e-3, size=(30, 63)), 20, seed=0)
    assert one.entropy < math.log(20)  # no variety: a lower entropy


def test_hand_joints_are_part_centroids_and_tips(settings):
    from forcelabel.hand import make_hand

    posed = make_hand(settings).pose()
    joints = hand_joints(posed.vertices, posed.part_labels)
    assert joints.shape == (21, 3)
    np.testing.assert_allclose(joints[0], posed.vertices[posed.part_labels == 0].mean(axis=0))
    # the index tip lies on the index's distal part, beyond its middle part
    distal = posed.vertices[posed.part_labels == 3]
    assert np.min(np.linalg.norm(distal - joints[16], axis=1)) == 0.0
    assert np.linalg.norm(joints[16] - joints[2]) > np.linalg.norm(joints[3] - joints[2])


def _write(tmp_path, name, mesh):
    mesh.export(str(tmp_path / name))
    return name


def test_stage_scores_good_grasps_and_gives_bad_ones_a_reason(tmp_path, settings):
    """Three grasps: a hand resting under a box, a box without hulls (never decomposed),
    and an open (not watertight) hand mesh: one scored row, one failed row with the
    reason, one scored row without the voxel IV and a note why."""
    from forcelabel.labelling.decompose_object import run_decompose_object
    from forcelabel.scoring.grasp_metrics import STATUS_FAILED, STATUS_SCORED, run_grasp_metrics

    # a "hand" of one part, the palm: a plate with vertices every 5 mm or less (the
    # metrics read a hand by its vertices, as a MANO hand's 778)
    v, f = trimesh.remesh.subdivide_to_size(*(lambda b: (b.vertices, b.faces))(_box([0.12, 0.12, 0.02], (0, 0, -0.01))),
                                            max_edge=0.005)
    plate = trimesh.Trimesh(v, f)
    _write(tmp_path, "plate.ply", plate)
    np.savetxt(tmp_path / "plate.labels.txt", np.zeros(len(plate.vertices), dtype=int), fmt="%d")
    open_plate = plate.copy()
    open_plate.update_faces(np.arange(len(open_plate.faces)) != 0)  # one face missing
    open_plate.remove_unreferenced_vertices()
    _write(tmp_path, "open.ply", open_plate)
    np.savetxt(tmp_path / "open.labels.txt", np.zeros(len(open_plate.vertices), dtype=int), fmt="%d")
    _write(tmp_path, "box.ply", _box([0.05, 0.05, 0.05]))
    _write(tmp_path, "other.ply", _box([0.04, 0.04, 0.04]))
    header = "sample_id hand_mesh hand_labels side object_id object_mesh obj_x obj_y obj_z obj_qw obj_qx obj_qy obj_qz"
    rows = [
        ["rest", "plate.ply", "plate.labels.txt", "right", "box", "box.ply", "0", "0", "0.025"],
        ["nohulls", "plate.ply", "plate.labels.txt", "right", "other", "other.ply", "0", "0", "0.02"],
        ["open", "open.ply", "open.labels.txt", "right", "box", "box.ply", "0", "0", "0.025"],
    ]
    (tmp_path / "m.tsv").write_text("\n".join("\t".join(r) for r in [header.split()] +
                                              [r + ["1", "0", "0", "0"] for r in rows]) + "\n")
    from forcelabel.datasets.prepare import prepare

    key = prepare(tmp_path / "m.tsv").key("rest")
    settings = settings.updated({"decompose": {"object": {"cache": str(tmp_path / "cache")}}})
    run_decompose_object(tmp_path / "box.ply", tmp_path / "hulls" / f"{key}.npz", settings)
    run_grasp_metrics(tmp_path / "m.tsv", tmp_path / "m.parquet", settings, hulls_dir=tmp_path / "hulls",
                      summary_out=tmp_path / "s.json")
    got = {r["sample_id"]: r for r in pq.read_table(tmp_path / "m.parquet").to_pylist()}
    rest = got["rest"]
    assert rest["status"] == STATUS_SCORED and rest["failed_reason"] is None
    assert rest["sd_cm"] < 0.5 and rest["touches"] and rest["pd_cm"] < 0.01
    assert got["nohulls"]["status"] == STATUS_FAILED
    assert "no CoACD hulls" in got["nohulls"]["failed_reason"] and got["nohulls"]["sd_cm"] is None
    opened = got["open"]
    assert opened["status"] == STATUS_SCORED and opened["iv_voxel_cm3"] is None
    assert "not watertight" in opened["notes"] and opened["iv_cm3"] is not None
    import json

    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["n_grasps"] == 3 and summary["n_scored"] == 2 and summary["n_failed"] == 1
    assert summary["contact_ratio"] == 1.0 and summary["sd_share_stable"] == 1.0
    # the same grasps, the same bytes
    run_grasp_metrics(tmp_path / "m.tsv", tmp_path / "again.parquet", settings, hulls_dir=tmp_path / "hulls")
    assert (tmp_path / "again.parquet").read_bytes() == (tmp_path / "m.parquet").read_bytes()


def test_sd_is_also_given_over_the_grasps_under_the_pd_bound():
    """summarise: SD's mean and std over the scored grasps whose PD is under
    metrics.low_pd_cm (0.5 cm), beside their share; a failed grasp counts in neither."""
    from forcelabel.config import default_settings
    from forcelabel.scoring.grasp_metrics import STATUS_FAILED, STATUS_SCORED, summarise

    def row(sd, pd, status=STATUS_SCORED):
        return {"status": status, "sd_cm": sd, "pd_cm": pd, "iv_cm3": 1.0, "iv_voxel_cm3": 1.0, "touches": True,
                "label_stable": None, "label_displacement_cm": None, "joints": None, "failed_reason": None}

    rows = [row(1.0, 0.1), row(3.0, 0.4), row(10.0, 0.5), row(20.0, 2.0), row(None, None, STATUS_FAILED)]
    metrics = default_settings().metrics
    assert metrics.low_pd_cm == 0.5
    summary = summarise(rows, metrics)
    assert summary["sd_cm_low_pd"] == {"n": 2, "mean": 2.0, "std": 1.0}
    assert summary["low_pd_share"] == 0.5 and summary["low_pd_cm"] == 0.5
    assert summary["sd_cm"]["n"] == 4


def test_no_voxel_iv_of_an_object_in_millimetres_and_the_note_says_why(settings):
    """An object 1000 times too large (a mesh in millimetres) gets no voxel IV, at once,
    and its note names its width and the key; the same box in metres gets one."""
    from forcelabel.scoring.grasp_metrics import _voxel_iv_cm3

    hand = _box([0.02, 0.02, 0.02], (0.0013, -0.0021, 0.055))  # a 2 cm cube 0.5 cm into the box's top
    m = settings.metrics
    for scale, expect in ((1.0, 2.0), (1000.0, None)):
        box = _box([0.1 * scale, 0.1 * scale, 0.1 * scale])
        notes: list[str] = []
        got = _voxel_iv_cm3(hand.vertices, hand.faces, box, m.iv_voxel_m, m.iv_voxel_max_extent_m, notes)
        if expect is None:
            assert got is None
            assert notes == ["no voxel IV: the object is 100 m across, over metrics.iv_voxel_max_extent_m (1.5 m); "
                             "is it in metres?"]
        else:
            assert got == pytest.approx(expect, rel=0.2) and not notes

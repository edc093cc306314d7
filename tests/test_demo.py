"""The built-in demo dataset: deterministic, valid, physically sane grasps."""

import hashlib
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from forcelabel.config import default_settings
from forcelabel.datasets.demo.dataset import write_demo
from forcelabel.datasets.manifest import read_manifest, validate_manifest
from forcelabel.meshes import transform


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """A demo of 8 grasps: every object, kind and side among them."""
    settings = default_settings().updated({"demo": {"n_grasps": 8}})
    out = tmp_path_factory.mktemp("demo")
    return settings, write_demo(out, settings)


def _digest(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def test_demo_is_byte_identical_for_the_same_seed(tmp_path):
    """`forcelabel demo` twice with one seed: the same bytes; another seed: others."""
    for name in ("a", "b"):
        subprocess.run(
            [sys.executable, "-m", "forcelabel.cli", "demo", "--out", str(tmp_path / name),
             "--seed", "3", "--n-grasps", "1"],
            check=True, capture_output=True,
        )
    assert _digest(tmp_path / "a") == _digest(tmp_path / "b")
    other = tmp_path / "c"
    subprocess.run(
        [sys.executable, "-m", "forcelabel.cli", "demo", "--out", str(other), "--seed", "4", "--n-grasps", "1"],
        check=True, capture_output=True,
    )
    assert _digest(other) != _digest(tmp_path / "a")


def test_demo_manifest_is_valid_and_mixed(demo):
    settings, manifest = demo
    assert validate_manifest(manifest, settings) == []
    samples = read_manifest(manifest)
    assert len(samples) == settings.demo.n_grasps == 8 and default_settings().demo.n_grasps == 48
    objects = {s.object_id for s in samples}
    assert objects == {"mug", "bottle", "can", "box", "ball", "bowl"}
    kinds = {s.sample_id.rsplit("_", 1)[1] for s in samples}
    assert kinds == {"power", "precision", "weak"}
    assert {s.side for s in samples} == {"right", "left"}


def test_demo_of_chosen_objects_plans_their_grasps_as_the_whole_set_does(demo, tmp_path):
    """demo.objects: only those objects' grasps and meshes, each file the whole set's
    bytes (the same sample ids, hence the same labels), a left hand among them."""
    settings, manifest = demo
    whole = manifest.parent
    chosen = settings.updated({"demo": {"objects": ["bottle", "bowl"]}})
    part = write_demo(tmp_path / "part", chosen).parent
    rows = read_manifest(part / "manifest.tsv")
    assert [r.sample_id for r in rows] == [r.sample_id for r in read_manifest(manifest)
                                           if r.object_id in ("bottle", "bowl")]
    assert len(rows) == 3 and {r.side for r in rows} == {"right", "left"}  # grasps 1, 5 and 7 of 8
    files = _digest(part)
    assert sorted(p for p in files if p.startswith("objects/")) == ["objects/bottle.ply", "objects/bowl.ply"]
    assert {p: h for p, h in _digest(whole).items() if p in files and p != "manifest.tsv"} == {
        p: h for p, h in files.items() if p != "manifest.tsv"}
    assert len(files) == 2 + 2 * 3 + 1


def test_demo_objects_must_be_demo_objects_and_the_oracle_s_are_the_larger_set_s_held_out():
    """An id that is no demo object's is named, with the ids there are; the oracle's
    config chooses the larger set's held-out draw, so its grasps are that set's."""
    from forcelabel.config import ConfigError, load_settings
    from forcelabel.datasets.demo.dataset import demo_objects_chosen
    from forcelabel.datasets.demo.objects import demo_object_ids, demo_objects
    from forcelabel.learning.dataset import split_objects

    assert demo_object_ids(2) == [o.object_id for o in demo_objects(2)]
    with pytest.raises(ConfigError, match=r"demo.objects: ball_v03 not among .*object_variants 3: mug, .*bowl_v02\)"):
        demo_objects_chosen(default_settings().updated({"demo": {"objects": ["mug", "ball_v03"],
                                                                 "object_variants": 3}}))
    root = Path(__file__).resolve().parents[1] / ".test"
    oracle, large = load_settings(root / "oracle" / "config.yaml"), load_settings(root / "demo-large" / "config.yaml")
    held_out = split_objects(demo_object_ids(large.demo.object_variants), large.train.test_fraction,
                             large.train.split_seed, large.train.test_objects)[1]
    assert list(oracle.demo.objects) == list(oracle.train.test_objects) == held_out
    assert oracle.demo.as_dict() | {"objects": None} == large.demo.as_dict()


def test_demo_objects_are_household_sized_and_watertight(demo):
    _, manifest = demo
    for path in sorted((manifest.parent / "objects").glob("*.ply")):
        mesh = trimesh.load(path, force="mesh")
        assert mesh.is_watertight, path.name
        assert 0.04 <= mesh.extents.max() <= 0.20 + 1e-6, (path.name, mesh.extents)  # float32 PLY


def test_object_variants_are_new_shapes_of_each_family():
    """demo.object_variants v: 6 v distinct objects, the first six the canonical ones,
    each variant a watertight mesh that its own signed distance function describes."""
    from forcelabel.datasets.demo.objects import FAMILIES, demo_objects

    canonical = demo_objects()
    objects = demo_objects(variants=3, seed=0, scale=(0.8, 1.25))
    ids = [o.object_id for o in objects]
    assert ids[:6] == [o.object_id for o in canonical] == list(FAMILIES)
    assert ids[6:12] == [f"{f}_v01" for f in FAMILIES] and len(set(ids)) == 18
    for a, b in zip(canonical, objects[:6]):
        assert np.array_equal(a.mesh.vertices, b.mesh.vertices)
    for obj in objects[6:]:
        base = canonical[list(FAMILIES).index(obj.object_id.split("_")[0])].mesh
        assert obj.mesh.is_watertight, obj.object_id
        assert not np.allclose(obj.mesh.extents, base.extents, atol=5e-4), obj.object_id
        ratio = obj.mesh.extents / base.extents
        assert np.all((ratio > 0.7) & (ratio < 1.35)), (obj.object_id, ratio)
        # the mesh tessellates the ideal shape: its vertices lie on the SDF's zero set
        assert np.abs(obj.sdf(obj.mesh.vertices)).max() < 3e-4, obj.object_id  # 0.3 mm
        # the left-hand demo samples need a mirror symmetry y -> -y
        assert np.allclose(obj.sdf(obj.mesh.vertices * [1.0, -1.0, 1.0]), 0.0, atol=3e-4), obj.object_id
    # a variant is drawn from the seed: another seed, other shapes
    other = demo_objects(variants=2, seed=1)[6]
    assert not np.allclose(other.mesh.extents, objects[6].mesh.extents)


def test_no_demo_grasp_penetrates_deeper_than_squeeze_plus_1_mm(demo):
    settings, manifest = demo
    limit = settings.demo.squeeze_m[1] + 0.001
    meshes = {}
    deepest = 0.0
    touching = 0
    for s in read_manifest(manifest):
        if s.object_mesh not in meshes:
            meshes[s.object_mesh] = trimesh.load(s.object_mesh, force="mesh")
        obj = meshes[s.object_mesh]
        placed = obj.copy()
        placed.vertices = transform(obj.vertices, s.position, s.quaternion)
        hand = trimesh.load(s.hand_mesh, force="mesh")
        depth = trimesh.proximity.signed_distance(placed, hand.vertices)  # > 0 inside
        deepest = max(deepest, float(depth.max()))
        touching += bool((depth > -0.003).any())
    assert deepest <= limit
    # a grasp planner's grasps touch their objects (within MuJoCo's 3 mm margin)
    assert touching >= 0.7 * len(read_manifest(manifest))


def test_hand_labels_match_hand_meshes(demo):
    _, manifest = demo
    for s in read_manifest(manifest)[:5]:
        labels = np.load(s.hand_labels)
        hand = trimesh.load(s.hand_mesh, force="mesh", process=False)
        assert len(labels) == len(hand.vertices)
        assert set(np.unique(labels)) == set(range(16))


def test_demo_table_counts_fingers_tips_and_shares_per_kind():
    """measure.demo_table on hand-made tables: every number is the one worked out here."""
    from forcelabel.datasets.demo.measure import demo_table, format_table

    samples = {
        "sample_id": ["d_000_mug_power", "d_001_can_power", "d_002_ball_precision", "d_003_box_weak",
                      "d_004_bowl_weak"],
        "status": ["labelled", "labelled", "labelled", "labelled", "failed"],
        "stable": [True, False, True, False, None],
        "displacement_norm": [0.01, 3.0, 0.12, 2.5, None],  # m
        "flagged": [True, False, False, False, False],
    }
    # parts: 0 palm, 3 Index3, 6 Middle3, 15 Thumb3, 14 Thumb2; a zero force is no touch
    contacts = {
        "sample_id": ["d_000_mug_power"] * 5 + ["d_001_can_power"] * 2 + ["d_002_ball_precision"] * 3
        + ["d_004_bowl_weak"],
        "part_id": [0, 3, 6, 15, 14, 0, 3, 3, 15, 6, 9],
        "normal_force": [4.0, 1.0, 1.0, 2.0, 2.0, 1.0, 0.0, 1.5, 1.5, 0.0, 50.0],
    }
    tip_m = {"d_000_mug_power": 0.040, "d_001_can_power": 0.060, "d_002_ball_precision": 0.010}
    table = demo_table(samples, contacts, tip_m, bin_width_m=0.10)
    power, precision, weak = (table["kinds"][k] for k in ("power", "precision", "weak"))
    assert power["n"] == 2 and power["fingers_in_contact"] == pytest.approx((3 + 0) / 2)
    assert power["tip_mm_mean"] == pytest.approx(50.0) and power["tip_mm_median"] == pytest.approx(50.0)
    assert power["stable_share"] == 0.5
    assert precision["fingers_in_contact"] == 2 and precision["tip_mm_mean"] == pytest.approx(10.0)
    assert precision["stable_share"] == 1.0
    assert weak["n"] == 1 and weak["fingers_in_contact"] == 0 and weak["tip_mm_mean"] is None  # the failed one left out
    whole = table["all"]
    assert whole["n"] == 4 and whole["stable_share"] == 0.5
    assert whole["first_bin_share"] == 0.25  # 0.12 m is past the first 10 cm bin
    # mean normal force by part over the labelled samples: Palm 2.5, Thumb2 2.0, Thumb3 1.75
    assert whole["largest_mean_part"] == "Palm" and whole["largest_mean_force_n"] == pytest.approx(2.5)
    # without the flagged d_000: Thumb3 1.5 (d_002), Index3 0.75, Palm 1.0, Middle3 0
    assert whole["n_flagged"] == 1
    assert whole["largest_mean_part_unflagged"] == "Thumb3"
    assert whole["largest_mean_force_n_unflagged"] == pytest.approx(1.5)
    text = format_table(table)
    assert "| power | 2 | 1.50 | 50.0 / 50.0 | 50.0 % |" in text and "Palm, 2.5 N" in text
    assert "without the 1 flagged: Thumb3, 1.5 N" in text


def test_tip_distance_is_between_the_thumb_and_index_tips():
    """measure.tip_distance_m on the built-in hand at rest: the distance of its tip points
    (the ends of the distal capsules, ProceduralHand.tips), to the mesh's resolution."""
    from forcelabel.datasets.demo.measure import tip_distance_m
    from forcelabel.hand import ProceduralHand

    hand = ProceduralHand(default_settings().hand.procedural)
    rest = hand.pose()
    want = np.linalg.norm(hand.tips[4] - hand.tips[0])
    assert tip_distance_m(rest.vertices, rest.part_labels) == pytest.approx(want, abs=1e-4)


def test_the_built_in_thumb_opposes_the_index_within_its_limits():
    """The built-in thumb can oppose the index finger: in a pinch inside the joint limits
    (index flexion 0.785, 0.873, 0.349 rad; thumb 0.341, 0.492, 0.008 rad, its base's
    second degree of freedom -0.09 rad) its tip point meets the index's, within 3 mm."""
    from forcelabel.hand import ProceduralHand
    from forcelabel.hand.kinematics import forward_kinematics_np

    hand = ProceduralHand(default_settings().hand.procedural)
    flex, abd = np.zeros(15), np.zeros(15)
    flex[0:3] = (0.785, 0.873, 0.349)
    flex[12:15] = (0.341, 0.492, 0.008)
    abd[12] = -0.090
    assert np.array_equal((flex, abd), hand.clamp_angles(flex, abd))
    _, a = forward_kinematics_np(np.zeros(3), hand.pose_from_angles(flex, abd), np.zeros(3), hand.rest_joints)
    index_tip = a[3, :3, :3] @ hand.tips[0] + a[3, :3, 3]
    thumb_tip = a[15, :3, :3] @ hand.tips[4] + a[15, :3, 3]
    assert np.linalg.norm(index_tip - thumb_tip) < 0.003


def test_measure_command_names_a_folder_without_labels(tmp_path):
    """``python -m forcelabel.datasets.demo.measure DIR`` on a folder with no labels: one
    line naming it, exit code 2."""
    proc = subprocess.run([sys.executable, "-m", "forcelabel.datasets.demo.measure", str(tmp_path)],
                          capture_output=True, text=True)
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.count("\n") == 1 and str(tmp_path) in proc.stderr

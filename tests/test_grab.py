"""``forcelabel import grab`` on a format-faithful GRAB fixture (tests/dataset_fixtures.py:
float32 parameters in 0-d object arrays, int8 contact codes from the geometry, PLY
meshes, a fake MANO derived from the procedural hand). No GRAB or MANO data is used."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
import trimesh
import yaml
from scipy.spatial.transform import Rotation

from dataset_fixtures import GRAB_EXPECTED, GRAB_SEQUENCES, M, posed_fake_mano, procedural_hand
from forcelabel.cli import main
from forcelabel.config import default_settings
from forcelabel.datasets.grab import grab_object_pose, grab_split, hand_contacts, import_grab, select_frames
from forcelabel.datasets.importing import write_import
from forcelabel.datasets.manifest import read_manifest, validate_manifest
from forcelabel.hand.params import pose_params
from forcelabel.meshes import mirror_left, read_mesh, transform


@pytest.fixture
def settings():
    """The complete default settings (docs/method.md's values)."""
    return default_settings()


@pytest.fixture(scope="module")
def imported(grab_fixture, fake_mano, tmp_path_factory):
    """The fixture imported with the default settings: (manifest path, rows, root)."""
    root, _ = grab_fixture
    out = tmp_path_factory.mktemp("grab_import") / "manifest.parquet"
    assert main(["import", "grab", "--root", str(root), "--mano", str(fake_mano), "--out", str(out)]) == 0
    return out, pq.read_table(out).to_pylist(), root


def test_single_hand_filter_and_stride_on_codes():
    # frames: 0 none, 1-4 right, 5 both, 6 left, 7 right + forearm (code 20), 8-9 right
    codes = np.zeros((10, 6), dtype=np.int8)
    codes[1:5, 0] = 41  # right index
    codes[5, 0], codes[5, 1] = 22, 26  # right palm, left index
    codes[6, 2] = 21  # left palm
    codes[7, 0], codes[7, 1] = 55, 20  # right thumb tip, right forearm
    codes[8:10, 3] = 53
    right, left, other = hand_contacts(codes)
    assert right.tolist() == [0, 1, 1, 1, 1, 1, 0, 1, 1, 1]
    assert left.tolist() == [0, 0, 0, 0, 0, 1, 1, 0, 0, 0]
    assert other.tolist() == [0, 0, 0, 0, 0, 0, 0, 1, 0, 0]
    frames, counts = select_frames(right, left, other, stride=1)
    assert frames == [(1, "right"), (2, "right"), (3, "right"), (4, "right"), (6, "left"), (8, "right"), (9, "right")]
    assert counts["frames touched by both hands"] == 1 and counts["frames touched by no hand"] == 1
    # every n-th of the single-hand frames, not of all frames
    assert select_frames(right, left, other, stride=3)[0] == [(1, "right"), (4, "right"), (9, "right")]
    assert (7, "right") in select_frames(right, left, other, stride=1, keep_body_contact=True)[0]


def test_fixture_frames_kept_are_every_tenth_single_hand_frame(imported):
    out, rows, _ = imported
    got = [(Path(r["source"]).stem, r["frame"], r["side"]) for r in rows]
    assert sorted(got) == sorted(GRAB_EXPECTED)
    assert [r["sample_id"] for r in rows] == sorted(r["sample_id"] for r in rows)  # sequence and frame order
    assert all(r["sample_id"] == f"grab_s1_{Path(r['source']).stem}_{r['frame']:05d}" for r in rows)


def test_stride_is_a_setting(grab_fixture, fake_mano, settings):
    settings = settings.updated({"import": {"grab": {"frame_stride": 7}}})
    rows = import_grab(grab_fixture[0], fake_mano, settings).rows
    # toothpaste: single-hand frames 4-9, 11-23 (10 has the forearm too); cylinder: 3-27
    assert [(Path(r["source"]).stem, r["frame"]) for r in rows] == [
        ("cylindermedium_lift", 3), ("cylindermedium_lift", 10), ("cylindermedium_lift", 17),
        ("cylindermedium_lift", 24), ("toothpaste_pass_1", 4), ("toothpaste_pass_1", 12),
        ("toothpaste_pass_1", 19),
    ]  # fmt: skip


def test_sides_splits_and_the_split_file(imported):
    out, rows, _ = imported
    by_object = {r["object_id"]: (r["side"], r["split"]) for r in rows}
    assert by_object == {"toothpaste": ("right", "test"), "cylindermedium": ("left", "train")}
    assert grab_split("apple") == "val" and grab_split("mug") == "test" and grab_split("airplane") == "train"
    split = yaml.safe_load(out.with_name("manifest.split.yaml").read_text())
    assert split == {"train": {"test_objects": ["toothpaste"]}}
    assert out.with_name("manifest.skipped.tsv").read_text() == "source\tframe\treason\n"


def test_splits_setting_imports_only_those(grab_fixture, fake_mano, settings):
    settings = settings.updated({"import": {"grab": {"splits": ["train", "val"]}}})
    rows = import_grab(grab_fixture[0], fake_mano, settings).rows
    assert {r["object_id"] for r in rows} == {"cylindermedium"}


def test_object_quaternion_is_that_of_r_transposed(imported):
    """A vertex placed by the manifest's pose is where GRAB's own formula puts it:
    v @ R(global_orient) + transl, row vectors, i.e. world = R^T v + t."""
    out, rows, root = imported
    samples = {s.sample_id: s for s in read_manifest(out)}
    for r in rows:
        seq = np.load(root / r["source"], allow_pickle=True)
        params = seq["object"].item()["params"]
        go, t = params["global_orient"][r["frame"]], params["transl"][r["frame"]]
        sample = samples[r["sample_id"]]
        v, _ = read_mesh(sample.object_mesh)
        grab = v @ Rotation.from_rotvec(go).as_matrix() + t  # GRAB's ObjectModel
        ours = transform(v, sample.position, sample.quaternion)
        assert np.abs(ours - grab).max() < 1e-6  # float32 parameters
        wrong = v @ Rotation.from_rotvec(go).as_matrix().T + t  # the untransposed reading
        assert np.abs(wrong - grab).max() > 1e-3
    assert np.allclose(grab_object_pose(np.array([0.0, 0.0, 0.5]), np.zeros(3))[1],
                       [np.cos(0.25), 0.0, 0.0, -np.sin(0.25)])


def test_hands_posed_from_the_rows_are_the_fixture_hands(imported, grab_fixture, fake_mano):
    """The importer reads fullpose (not the PCA hand_pose) with the subject's vtemp."""
    out, _, _ = imported
    _, scenes = grab_fixture
    for sample in read_manifest(out):
        stem, frame = sample.sample_id[len("grab_s1_"):-6], int(sample.sample_id[-5:])
        scene = scenes[stem][frame]
        assert sample.side == scene.side and sample.mano.side == scene.side
        assert sample.mano.v_template.name == f"s1_{'rhand' if scene.side == 'right' else 'lhand'}.ply"
        want = posed_fake_mano(fake_mano, scene.side, scene.global_orient, scene.hand_pose, scene.transl).vertices
        got = pose_params(sample.mano).vertices
        assert np.abs(got - want).max() < 1e-5  # float32 parameters and template


def test_left_rows_mirror_to_right_hands_with_positive_volumes(imported, fake_mano):
    """A left row stays left in the manifest; the labeller's mirror (x -> -x, faces
    re-wound) of its hand is the right hand of the mirrored parameters, every part
    and the object with a positive volume (not re-winding would turn them inside out)."""
    out, _, _ = imported
    left = [s for s in read_manifest(out) if s.side == "left"]
    assert len(left) == 3
    hand = procedural_hand()
    for sample in left:
        posed = pose_params(sample.mano)
        go, hp, tr, _ = sample.mano.arrays()
        flip = lambda r: -(M @ r)  # noqa: E731
        right = hand.pose(flip(go), np.array([flip(r) for r in hp]), M @ tr)
        v, f = mirror_left(posed.vertices, posed.faces)
        assert np.abs(v - right.vertices).max() < 1e-5
        assert np.array_equal(f, posed.faces[:, [0, 2, 1]])
        for part in range(16):
            faces = f[hand.face_labels == part]
            assert trimesh.Trimesh(v, faces, process=False).volume > 0
            assert trimesh.Trimesh(v, faces[:, [0, 2, 1]], process=False).volume < 0
        ov, of = read_mesh(sample.object_mesh)
        assert trimesh.Trimesh(*mirror_left(ov, of), process=False).volume > 0
        assert trimesh.Trimesh(ov * [-1.0, 1.0, 1.0], of, process=False).volume < 0


def test_manifest_validates_and_bad_sequences_are_skipped_with_a_reason(grab_fixture, fake_mano, settings, tmp_path):
    root, _ = grab_fixture
    assert validate_manifest(_import(root, fake_mano, tmp_path / "ok"), settings) == []
    bad = tmp_path / "GRAB"
    shutil.copytree(root, bad)
    (bad / "grab" / "s1" / "airplane_fly_1.npz").write_bytes(b"not a zip file")
    seq = dict(np.load(bad / "grab" / GRAB_SEQUENCES[1][0], allow_pickle=True))
    obj = seq["object"].item()
    obj["object_mesh"] = "tools/object_meshes/contact_meshes/missing.ply"
    seq["object"] = np.array(obj, dtype=object)
    np.savez(bad / "grab" / "s1" / "cylindermedium_pass_1.npz", **seq)
    seq = dict(np.load(bad / "grab" / GRAB_SEQUENCES[1][0], allow_pickle=True))
    seq["table"] = np.array(shutil.copy, dtype=object)  # a pickle that would load a function
    np.savez(bad / "grab" / "s1" / "hammer_use_1.npz", **seq)
    out = _import(bad, fake_mano, tmp_path / "bad")
    skipped = out.with_name("manifest.skipped.tsv").read_text().splitlines()
    assert skipped[0] == "source\tframe\treason"
    reasons = {line.split("\t")[0]: line.split("\t")[2] for line in skipped[1:]}
    assert set(reasons) == {"grab/s1/airplane_fly_1.npz", "grab/s1/cylindermedium_pass_1.npz",
                            "grab/s1/hammer_use_1.npz"}
    assert reasons["grab/s1/hammer_use_1.npz"] == "UnpicklingError: refusing to load shutil.copy"
    assert reasons["grab/s1/airplane_fly_1.npz"] == "not a sequence file: not an .npz archive"
    assert reasons["grab/s1/cylindermedium_pass_1.npz"].startswith("object mesh not found: ")
    assert len(pq.read_table(out)) == len(GRAB_EXPECTED)  # the good sequences, all of them


def test_import_fails_clearly_without_mano(grab_fixture, tmp_path, capsys):
    code = main(["import", "grab", "--root", str(grab_fixture[0]), "--mano", str(tmp_path / "none"),
                 "--out", str(tmp_path / "m.parquet")])
    assert code == 1
    assert "MANO model file not found" in capsys.readouterr().err
    assert not (tmp_path / "m.parquet").exists()


def test_same_input_same_bytes(grab_fixture, fake_mano, tmp_path, settings):
    a, b = tmp_path / "a" / "m.parquet", tmp_path / "b" / "m.parquet"
    for out in (a, b):
        write_import(out, import_grab(grab_fixture[0], fake_mano, settings))
    assert a.read_bytes() == b.read_bytes()


def _import(root: Path, mano: Path, folder: Path) -> Path:
    out = folder / "manifest.parquet"
    assert main(["import", "grab", "--root", str(root / "grab"), "--mano", str(mano), "--out", str(out)]) == 0
    return out

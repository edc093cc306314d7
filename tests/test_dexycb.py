"""``forcelabel import dexycb`` on a format-faithful DexYCB fixture (tests/dataset_fixtures.py:
a subject's right-hand and left-hand sequences, pose.npz in the master camera's frame,
the hand as 45 PCA coefficients with flat_hand_mean false, meta.yml, the calibration's
extrinsics with the table's AprilTag and the subject's betas, a YCB model). No DexYCB,
YCB or MANO data is used."""

from __future__ import annotations

import numpy as np
import pyarrow.parquet as pq
import pytest

from dataset_fixtures import DEXYCB_BETAS, DEXYCB_OBJECT, DEXYCB_SUBJECT, DEXYCB_TAG, posed_fake_mano
from forcelabel.cli import main
from forcelabel.config import default_settings
from forcelabel.datasets.dexycb import dexycb_split, import_dexycb, sequence_frames
from forcelabel.datasets.importing import gravity_turn
from forcelabel.datasets.kind import dataset_kind
from forcelabel.datasets.manifest import read_manifest, validate_manifest
from forcelabel.hand.params import pose_params
from forcelabel.meshes import read_mesh, transform


@pytest.fixture(scope="module")
def imported(dexycb_fixture, tmp_path_factory):
    root, mano, _ = dexycb_fixture
    out = tmp_path_factory.mktemp("dexycb_import") / "manifest.parquet"
    assert main(["import", "dexycb", "--root", str(root), "--mano", str(mano), "--out", str(out)]) == 0
    return out


def test_each_sequence_gives_its_grasp_frame(imported, dexycb_fixture):
    """frames: grasp (the default): each sequence's last frame whose index is a multiple
    of 4, frame 8 of 10; its side, object, split and source."""
    rows = pq.read_table(imported).to_pylist()
    assert [(r["sample_id"], r["side"], r["frame"]) for r in rows] == [
        (f"dexycb_{DEXYCB_SUBJECT}_20200709_141754_000008", "right", 8),
        (f"dexycb_{DEXYCB_SUBJECT}_20200709_141841_000008", "left", 8)]
    assert {r["object_id"] for r in rows} == {DEXYCB_OBJECT} and {r["split"] for r in rows} == {"train"}
    assert rows[0]["source"] == f"{DEXYCB_SUBJECT}/20200709_141754"
    assert dataset_kind(str(dexycb_fixture[0])) == "dexycb"


def test_hands_and_objects_are_the_worlds_with_gravity_down(imported, dexycb_fixture):
    """The fixture's world (z up) seen by the master camera, the AprilTag lying on its
    table: imported, hand (decoded from its PCA, mean added, the subject's betas; a left
    hand by MANO_LEFT) and object are the world's again, turned about the vertical and
    shifted only, so gravity is -z."""
    root, mano, scenes = dexycb_fixture
    tag_rot, tag_t = DEXYCB_TAG
    turn = gravity_turn(-tag_rot[:, 2])
    a, shift = turn @ tag_rot, turn @ tag_t
    np.testing.assert_allclose(a[:, 2], [0.0, 0.0, 1.0], atol=1e-12)  # a turn about z alone
    assert validate_manifest(imported, default_settings()) == []
    for sample in read_manifest(imported):
        sequence, frame = sample.sample_id.split("_", 2)[2].rsplit("_", 1)
        scene = scenes[(sequence.split(f"{DEXYCB_SUBJECT}_")[-1], int(frame))]
        np.testing.assert_allclose(sample.mano.betas, DEXYCB_BETAS, atol=1e-6)
        v, _ = read_mesh(sample.object_mesh)
        want = scene.world_object() @ a.T + shift
        assert np.abs(transform(v, sample.position, sample.quaternion) - want).max() < 1e-5
        hand = posed_fake_mano(mano, sample.side, scene.global_orient, scene.hand_pose, scene.transl, DEXYCB_BETAS)
        assert np.abs(pose_params(sample.mano).vertices - (hand.vertices @ a.T + shift)).max() < 1e-5


def test_every_frame_the_stride_and_the_frames_without_hand_or_object(dexycb_fixture):
    """frames: all, stride 1: frame 0 (no hand pose) and frame 1 (the object unposed)
    skipped with their reasons, the other 8 of each sequence kept; stride 3 keeps 0, 3, 6, 9."""
    root, mano, _ = dexycb_fixture
    settings = default_settings().updated({"import": {"dexycb": {"frames": "all"}}})
    result = import_dexycb(root, mano, settings)
    assert len(result.rows) == 16
    reasons = {(s.source.split("/")[-1], s.frame): s.reason for s in result.skipped}
    assert reasons == {("20200709_141754", 0): "no hand pose (pose_m all zero)",
                       ("20200709_141754", 1): "the grasped object is not posed",
                       ("20200709_141841", 0): "no hand pose (pose_m all zero)",
                       ("20200709_141841", 1): "the grasped object is not posed"}
    strided = settings.updated({"import": {"dexycb": {"frame_stride": 3}}}).import_.dexycb
    assert sequence_frames(np.zeros((10, 1, 51)), strided) == [0, 3, 6, 9]
    assert sequence_frames(np.zeros((10, 1, 51)), default_settings().import_.dexycb) == [8]


def test_the_toolkits_splits():
    """s0: every fifth sequence held out (val for subjects 1-2, test for the others);
    s1: subject 7 val, 8-9 test; s3: blocks 3 and 19 val, 7, 11, 15 test; s2 refused."""
    assert [dexycb_split("s0", 0, i) for i in (0, 3, 4, 9)] == ["train", "train", "val", "val"]
    assert dexycb_split("s0", 2, 4) == "test" and dexycb_split("s0", 9, 99) == "test"
    assert [dexycb_split("s1", s, 0) for s in range(10)] == ["train"] * 6 + ["val", "test", "test", "train"]
    assert [dexycb_split("s3", 0, 5 * b) for b in (0, 3, 7, 11, 15, 19)] == [
        "train", "val", "test", "test", "test", "val"]
    with pytest.raises(ValueError, match="s2"):
        dexycb_split("s2", 0, 0)


def test_a_damaged_sequence_and_a_missing_model_fail_their_frames_alone(dexycb_fixture, tmp_path):
    """A pose.npz that is not an archive fails its sequence (frame -1) with the reason;
    a missing YCB model fails each frame of its sequences; the import goes on."""
    import shutil

    root, mano, _ = dexycb_fixture
    bad = tmp_path / "dex-ycb"
    shutil.copytree(root, bad)
    (bad / DEXYCB_SUBJECT / "20200709_141754" / "pose.npz").write_bytes(b"not an archive")
    result = import_dexycb(bad, mano, default_settings())
    assert [r["side"] for r in result.rows] == ["left"]
    (skipped,) = result.skipped
    assert (skipped.source, skipped.frame) == (f"{DEXYCB_SUBJECT}/20200709_141754", -1)
    assert skipped.reason == "unreadable sequence (ValueError: not an .npz archive)"
    shutil.rmtree(bad / "models" / DEXYCB_OBJECT)
    result = import_dexycb(bad, mano, default_settings())
    assert result.rows == [] and result.skipped[-1].reason.startswith("YCB model not found: ")

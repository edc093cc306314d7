"""``forcelabel import oakink`` on a format-faithful OakInk fixture (tests/dataset_fixtures.py):
OakInk-Shape's part (a real and a virtual object whose mesh files stand off their
bounding-box-centred canonical frame, manotorch-style hand_param.pkl files, one damaged)
and OakInk-Image's (seq_all.json, general_info pickles of torch tensors seen by two
cameras, one damaged, the split files). No OakInk or MANO data is used."""

from __future__ import annotations

import hashlib

import numpy as np
import pyarrow.parquet as pq
import pytest

from dataset_fixtures import OAKINK_BETAS, OAKINK_OBJECT, OAKINK_VIRTUAL, posed_fake_mano
from forcelabel.cli import main
from forcelabel.config import default_settings
from forcelabel.datasets.kind import dataset_kind
from forcelabel.datasets.manifest import read_manifest, validate_manifest
from forcelabel.datasets.oakink import import_oakink, oakink_split
from forcelabel.hand.params import pose_params
from forcelabel.meshes import read_mesh, transform


@pytest.fixture(scope="module")
def imported(oakink_fixture, tmp_path_factory):
    root, mano, _ = oakink_fixture
    out = tmp_path_factory.mktemp("oakink_import") / "manifest.parquet"
    assert main(["import", "oakink", "--root", str(root), "--mano", str(mano), "--out", str(out)]) == 0
    return out


def test_a_grasp_is_the_hand_in_the_objects_canonical_frame(imported, oakink_fixture):
    """The object placed at its canonical frame (its mesh file shifted by minus its
    bounding box's centre, as the toolkit re-centres it), the hand where manotorch puts
    it (tsl the wrist joint), gravity -z of that frame; a damaged hand_param skipped with
    its reason."""
    _, mano, scenes = oakink_fixture
    assert validate_manifest(imported, default_settings()) == []
    (sample,) = [s for s in read_manifest(imported) if not s.sample_id.startswith("oakink_image_")]
    scene = scenes[f"{OAKINK_OBJECT}0001"]
    assert sample.sample_id == f"oakink_can_{OAKINK_OBJECT}_{OAKINK_OBJECT}0001" and sample.side == "right"
    v, _ = read_mesh(sample.object_mesh)
    assert np.abs(transform(v, sample.position, sample.quaternion) - scene.world_object()).max() < 1e-6
    want = posed_fake_mano(mano, "right", scene.global_orient, scene.hand_pose, scene.transl, OAKINK_BETAS)
    assert np.abs(pose_params(sample.mano).vertices - want.vertices).max() < 1e-5
    skipped = imported.with_name("manifest.skipped.tsv").read_text().splitlines()
    assert len(skipped) == 3 and skipped[2].startswith(
        f"shape/oakink_shape_v2/can/{OAKINK_OBJECT}/{OAKINK_OBJECT}0002/hand_param.pkl\t0\t")
    assert dataset_kind(str(oakink_fixture[0])) == "oakink"


def test_virtual_objects_and_the_md5_split(oakink_fixture):
    """import.oakink.virtual: the grasp transferred to the virtual object too, its id the
    virtual one; split by the md5 of the object id, 0-7 train, 8 val, 9 test."""
    settings = default_settings().updated({"import": {"oakink": {"virtual": True}}})
    rows = [r for r in import_oakink(oakink_fixture[0], oakink_fixture[1], settings).rows
            if not r["sample_id"].startswith("oakink_image_")]
    assert [r["object_id"] for r in rows] == [OAKINK_OBJECT, OAKINK_VIRTUAL]
    for r in rows:
        h = int(hashlib.md5(r["object_id"].encode()).hexdigest(), 16) % 10
        assert r["split"] == {8: "val", 9: "test"}.get(h, "train") == oakink_split(r["object_id"])
    # the same hand on both objects, placed alike
    assert rows[0]["mano_transl"] == rows[1]["mano_transl"] and rows[0]["obj_x"] == rows[1]["obj_x"]


def test_the_gravity_setting_turns_hand_and_object_together(oakink_fixture):
    """gravity +y of the canonical frame: hand and object turned by the quarter turn
    taking +y onto -z, the same rigid motion for both."""
    from scipy.spatial.transform import Rotation

    settings = default_settings().updated({"import": {"oakink": {"gravity": [0.0, 1.0, 0.0]}}})
    root, mano, _ = oakink_fixture
    rows = [r for r in import_oakink(root, mano, settings).rows if r["source"].startswith("shape/")]
    plain = [r for r in import_oakink(root, mano, default_settings()).rows if r["source"].startswith("shape/")]
    turn = Rotation.from_rotvec([-np.pi / 2, 0.0, 0.0]).as_matrix()  # +y -> -z
    np.testing.assert_allclose(turn @ [0.0, 1.0, 0.0], [0.0, 0.0, -1.0], atol=1e-12)
    np.testing.assert_allclose([rows[0][k] for k in ("obj_x", "obj_y", "obj_z")],
                               turn @ [plain[0][k] for k in ("obj_x", "obj_y", "obj_z")], atol=1e-9)


def test_oakink_image_frames_once_for_all_cameras_in_the_world(imported, oakink_fixture):
    """OakInk-Image: each frame read once (its least camera's general_info), the hand
    from its w-first quaternions and wrist position, the object by its canonical-to-world
    pose of the re-centred mesh; the split from the toolkit's split files; a damaged
    pickle skipped with its reason."""
    _, mano, scenes = oakink_fixture
    samples = [s for s in read_manifest(imported) if s.sample_id.startswith("oakink_image_")]
    assert [s.sample_id for s in samples] == [
        f"oakink_image_{OAKINK_OBJECT}_0002_0000_2021-10-01-10-00-00_0_00016",
        f"oakink_image_{OAKINK_OBJECT}_0002_0000_2021-10-01-10-00-00_0_00020"]
    rows = {r["sample_id"]: r for r in pq.read_table(imported).to_pylist()}
    assert [rows[s.sample_id]["split"] for s in samples] == ["train", "test"]
    assert rows[samples[0].sample_id]["source"].endswith("__16__0.pkl")  # camera 0, listed after camera 2
    for sample, frame in zip(samples, (16, 20)):
        scene = scenes[("image", frame)]
        v, _ = read_mesh(sample.object_mesh)
        assert np.abs(transform(v, sample.position, sample.quaternion) - scene.world_object()).max() < 1e-5
        want = posed_fake_mano(mano, "right", scene.global_orient, scene.hand_pose, scene.transl, OAKINK_BETAS)
        assert np.abs(pose_params(sample.mano).vertices - want.vertices).max() < 1e-5
    skipped = imported.with_name("manifest.skipped.tsv").read_text().splitlines()
    assert any("__24__0.pkl\t24\t" in line for line in skipped)


def test_torch_pickles_are_read_without_running_code(tmp_path):
    """TorchSafeUnpickler reads tensors (their storage with weights_only) and refuses any
    other callable, as SafeUnpickler does."""
    import pickle
    import shutil

    import torch

    from forcelabel.datasets.importing import TorchSafeUnpickler

    path = tmp_path / "t.pkl"
    path.write_bytes(pickle.dumps({"x": torch.arange(3.0)}, protocol=2))
    with open(path, "rb") as fh:
        assert TorchSafeUnpickler(fh).load()["x"].tolist() == [0.0, 1.0, 2.0]
    path.write_bytes(pickle.dumps({"x": shutil.copy}, protocol=2))
    with open(path, "rb") as fh, pytest.raises(pickle.UnpicklingError, match="refusing to load shutil.copy"):
        TorchSafeUnpickler(fh).load()

"""``forcelabel import ho3d`` on a format-faithful HO-3D fixture (tests/dataset_fixtures.py:
three meta pickles in an OpenGL camera's frame, one with None fields, a YCB-style
textured_simple.obj, the fake MANO with betas). No HO-3D, YCB or MANO data is used."""

from __future__ import annotations

import pickle
import shutil

import numpy as np
import pyarrow.parquet as pq
import pytest

from dataset_fixtures import HO3D_BETAS, HO3D_CAMERA, HO3D_NONE_FRAME, HO3D_OBJECT, posed_fake_mano
from forcelabel.cli import main
from forcelabel.config import default_settings
from forcelabel.datasets.ho3d import import_ho3d, meta_problem
from forcelabel.datasets.kind import dataset_kind
from forcelabel.datasets.manifest import read_manifest, validate_manifest
from forcelabel.hand.params import pose_params
from forcelabel.meshes import read_mesh, transform


@pytest.fixture
def settings():
    """The complete default settings (docs/method.md's values)."""
    return default_settings()


@pytest.fixture(scope="module")
def imported(ho3d_fixture, fake_mano, tmp_path_factory):
    root, ycb, _ = ho3d_fixture
    out = tmp_path_factory.mktemp("ho3d_import") / "manifest.parquet"
    args = ["import", "ho3d", "--root", str(root), "--ycb", str(ycb), "--mano", str(fake_mano), "--out", str(out)]
    assert main(args) == 0
    return out


def test_a_frame_with_none_fields_is_skipped_with_its_reason(imported):
    rows = pq.read_table(imported).to_pylist()
    assert [r["sample_id"] for r in rows] == ["ho3d_train_MC1_0000", "ho3d_train_MC1_0002"]
    skipped = imported.with_name("manifest.skipped.tsv").read_text().splitlines()
    assert skipped == ["source\tframe\treason",
                       f"train/MC1/meta/{HO3D_NONE_FRAME}.pkl\t1\thandPose, handTrans, handBeta are None"]
    assert meta_problem({"handPose": None, "handTrans": np.zeros(3), "handBeta": np.zeros(10), "objRot": None,
                         "objTrans": np.zeros(3), "objName": "x"}) == "handPose, objRot are None"
    assert not imported.with_name("manifest.split.yaml").exists()


def test_gravity_of_the_camera_frame_becomes_minus_z(imported, ho3d_fixture, fake_mano, settings):
    """The fixture was seen by a camera whose down (-y) is the world's: imported, hand
    and object are the world's scene again (z up), moved only by a translation."""
    _, _, scenes = ho3d_fixture
    cam_rot, cam_t = HO3D_CAMERA
    shift = cam_rot.T @ cam_t  # Q = C^T: the imported scene is the world's + C^T t_c
    assert validate_manifest(imported, settings) == []
    for sample in read_manifest(imported):
        scene = scenes[sample.sample_id[-4:]]
        assert sample.object_id == HO3D_OBJECT and sample.side == "right" and sample.mano.v_template is None
        assert np.allclose(sample.mano.betas, HO3D_BETAS, atol=1e-6)
        v, _ = read_mesh(sample.object_mesh)
        world = scene.world_object() + shift
        assert np.abs(transform(v, sample.position, sample.quaternion) - world).max() < 1e-5
        want = posed_fake_mano(fake_mano, "right", scene.global_orient, scene.hand_pose, scene.transl,
                               HO3D_BETAS).vertices + shift
        assert np.abs(pose_params(sample.mano).vertices - want).max() < 1e-5
        # the camera frame itself, unturned, would put gravity along the object's axis
        assert abs(sample.quaternion[0]) > 0.5  # the can stands (a turn about z alone, 0.3 rad)


def test_the_gravity_setting_and_the_stride(ho3d_fixture, fake_mano, settings):
    root, ycb, _ = ho3d_fixture
    # as if -z forward were down
    settings = settings.updated({"import": {"ho3d": {"gravity_camera": [0.0, 0.0, -1.0]}}})
    rows = import_ho3d(root, ycb, fake_mano, settings).rows
    turned = {r["sample_id"]: r for r in rows}
    settings = settings.updated({"import": {"ho3d": {"gravity_camera": [0.0, -1.0, 0.0]}}})
    plain = {r["sample_id"]: r for r in import_ho3d(root, ycb, fake_mano, settings).rows}
    for sid, r in turned.items():
        # a camera -z down differs from the default -y down by a quarter turn about x
        assert not np.allclose(r["mano_transl"], plain[sid]["mano_transl"])
        assert np.isclose(r["obj_z"], -plain[sid]["obj_y"]) and np.isclose(r["obj_y"], plain[sid]["obj_z"])
    settings = settings.updated({"import": {"ho3d": {"frame_stride": 2}}})
    result = import_ho3d(root, ycb, fake_mano, settings)
    assert [r["sample_id"] for r in result.rows] == ["ho3d_train_MC1_0000", "ho3d_train_MC1_0002"]
    assert result.counts["frames left out by the stride"] == 1


def test_missing_ycb_model_and_foreign_pickles_are_skipped(ho3d_fixture, fake_mano, settings, tmp_path):
    root, ycb, _ = ho3d_fixture
    bad = tmp_path / "HO3D"
    shutil.copytree(root, bad)
    meta = pickle.loads((bad / "train" / "MC1" / "meta" / "0000.pkl").read_bytes())
    meta["objName"] = "019_pitcher_base"
    (bad / "train" / "MC1" / "meta" / "0000.pkl").write_bytes(pickle.dumps(meta, protocol=2))
    (bad / "train" / "MC1" / "meta" / "0002.pkl").write_bytes(pickle.dumps({"handPose": shutil.copy}))
    result = import_ho3d(bad, ycb, fake_mano, settings)
    assert result.rows == []
    reasons = {s.source: s.reason for s in result.skipped}
    assert reasons["train/MC1/meta/0000.pkl"] == (
        f"YCB model not found: {ycb.resolve()}/models/019_pitcher_base/textured_simple.obj")
    assert reasons["train/MC1/meta/0002.pkl"].startswith(
        "unreadable meta (UnpicklingError: refusing to load shutil.copy")


def test_dataset_kind(ho3d_fixture, grab_fixture, tmp_path):
    assert dataset_kind("demo") == "demo"
    assert dataset_kind(str(ho3d_fixture[0])) == "ho3d"
    assert dataset_kind(str(grab_fixture[0])) == "grab" and dataset_kind(str(grab_fixture[0] / "grab")) == "grab"
    assert dataset_kind(str(tmp_path / "m.tsv")) == "manifest"
    with pytest.raises(ValueError, match="neither a GRAB root"):
        dataset_kind(str(tmp_path))

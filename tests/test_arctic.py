"""``forcelabel import arctic`` on a format-faithful ARCTIC fixture (tests/dataset_fixtures.py:
raw_seqs/s01/box_grab_01.{mano,object}.npy as the toolkit's loader reads them, both hands
relative to MANO's mean, the object's translation in millimetres, an articulated
template in millimetres with its parts.json). No ARCTIC or MANO data is used."""

from __future__ import annotations

import math

import numpy as np
import pyarrow.parquet as pq
import pytest
from scipy.spatial.transform import Rotation

from dataset_fixtures import ARCTIC_ANGLE, ARCTIC_BETAS, posed_fake_mano
from forcelabel.cli import main
from forcelabel.config import default_settings
from forcelabel.datasets.arctic import articulated, import_arctic, read_template
from forcelabel.datasets.kind import dataset_kind
from forcelabel.datasets.manifest import read_manifest, validate_manifest
from forcelabel.hand.params import pose_params
from forcelabel.meshes import read_mesh, transform

STRIDE = {"import": {"arctic": {"frame_stride": 2}}}


@pytest.fixture(scope="module")
def imported(arctic_fixture, fake_mano, tmp_path_factory):
    root, _ = arctic_fixture
    folder = tmp_path_factory.mktemp("arctic_import")
    (folder / "stride.yaml").write_text("import: {arctic: {frame_stride: 2}}\n")
    out = folder / "manifest.parquet"
    assert main(["import", "arctic", "--root", str(root), "--mano", str(fake_mano), "--out", str(out),
                 "--config", str(folder / "stride.yaml")]) == 0
    return out


def test_single_hand_frames_of_the_hand_that_touches(imported, arctic_fixture):
    """Frames 10, 12, 14 read (trim 10, stride 2): the right hand touches in 10 and 12,
    alone (the left 0.6 m off); in 14 neither does: left out."""
    rows = pq.read_table(imported).to_pylist()
    assert [(r["sample_id"], r["side"], r["frame"]) for r in rows] == [
        ("arctic_s01_box_grab_01_00010_right", "right", 10), ("arctic_s01_box_grab_01_00012_right", "right", 12)]
    assert {r["object_id"] for r in rows} == {"box_+11.0deg"} and {r["split"] for r in rows} == {"train"}
    assert dataset_kind(str(arctic_fixture[0])) == "arctic"


def test_the_object_frozen_at_its_articulation_and_the_hand_as_smplx_poses_it(imported, arctic_fixture, fake_mano):
    """The written mesh is the template (mm -> m) with its parts.json-0 vertices turned
    by the frame's angle (rounded to 1 degree) about -z through its origin, placed by the
    frame's rotation and translation (mm -> m); the hand is smplx's (the mean added)."""
    root, scenes = arctic_fixture
    assert validate_manifest(imported, default_settings()) == []
    vertices, _, moving = read_template(root, "box")
    assert 0 < moving.sum() < len(moving)
    for sample in read_manifest(imported):
        right, _ = scenes[int(sample.sample_id.split("_")[-2])]
        v, _ = read_mesh(sample.object_mesh)
        frozen = articulated(vertices, moving, math.radians(round(math.degrees(ARCTIC_ANGLE))))
        np.testing.assert_allclose(v, frozen, atol=1e-6)
        assert np.abs(transform(v, sample.position, sample.quaternion)
                      - (frozen @ right.rotation.T + right.position)).max() < 1e-5
        want = posed_fake_mano(fake_mano, "right", right.global_orient, right.hand_pose, right.transl, ARCTIC_BETAS)
        assert np.abs(pose_params(sample.mano).vertices - want.vertices).max() < 1e-5


def test_articulation_turns_about_minus_z():
    """A point at +x turned by +90 degrees about -z goes to -y; a fixed one stays."""
    pts = np.array([[1.0, 0.0, 0.5], [1.0, 0.0, 0.0]])
    out = articulated(pts, np.array([True, False]), math.pi / 2)
    np.testing.assert_allclose(out, [[0.0, -1.0, 0.5], [1.0, 0.0, 0.0]], atol=1e-12)
    np.testing.assert_allclose(Rotation.from_rotvec([0.0, 0.0, -math.pi / 2]).apply(pts[0]), out[0], atol=1e-12)


def test_a_damaged_sequence_fails_alone_and_the_protocol_gives_the_split(arctic_fixture, fake_mano, tmp_path):
    import json
    import shutil

    root, _ = arctic_fixture
    bad = tmp_path / "data"
    shutil.copytree(root, bad)
    shutil.copy(bad / "raw_seqs" / "s01" / "box_grab_01.mano.npy", bad / "raw_seqs" / "s01" / "box_use_01.mano.npy")
    (bad / "raw_seqs" / "s01" / "box_use_01.object.npy").write_bytes(b"not an npy file")
    (bad / "splits_json").mkdir()
    (bad / "splits_json" / "protocol_p1.json").write_text(json.dumps({"train": [], "val": ["s01/box_grab_01"],
                                                                     "test": []}))
    result = import_arctic(bad, fake_mano, tmp_path / "out" / "manifest.parquet",
                           default_settings().updated(STRIDE))
    assert [r["split"] for r in result.rows] == ["val", "val"]
    (skipped,) = result.skipped
    assert (skipped.source, skipped.frame) == ("raw_seqs/s01/box_use_01", -1)
    assert skipped.reason.startswith("unreadable sequence (")


def test_a_hand_touches_within_the_distance_of_the_surface_not_only_of_a_vertex():
    """A point 4 mm above the middle of a 10 cm box's face (5 cm from every vertex)
    touches within 5 mm, not within 3 mm; a point 1 m away never."""
    import trimesh

    from forcelabel.datasets.arctic import touches

    box = trimesh.creation.box((0.1, 0.1, 0.1))
    above = np.array([[0.0, 0.0, 0.054]])
    assert touches(box, above, 0.005) and not touches(box, above, 0.003)
    assert not touches(box, np.array([[1.0, 0.0, 0.0]]), 0.005)

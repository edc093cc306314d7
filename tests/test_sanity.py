"""Label-sanity measures and flags, and what a label file records it was made from."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh

from forcelabel.config import Settings, default_settings
from forcelabel.datasets.manifest import Sample
from forcelabel.files import save_npz
from forcelabel.labelling.hull_error import HullError
from forcelabel.labelling.hull_file import save_hulls
from forcelabel.labelling.label_shard import is_labelled
from forcelabel.labelling.sanity import (
    depth_in_convex,
    flags,
    hulls_penetration,
    largest_extent,
    mesh_penetration,
    normal_force_ratio,
)
from forcelabel.labelling.settings import label_inputs


@pytest.fixture
def settings() -> Settings:
    """The complete default settings (docs/method.md's values)."""
    return default_settings()


def test_depth_inside_a_convex_hull_is_the_distance_to_its_nearest_face():
    box = trimesh.creation.box(extents=(0.2, 0.1, 0.06))  # faces at x = +-0.1, y = +-0.05, z = +-0.03
    points = np.array([[0.0, 0.0, 0.0], [0.09, 0.0, 0.0], [0.0, 0.04, 0.01], [0.3, 0.0, 0.0], [0.1, 0.0, 0.0]])
    np.testing.assert_allclose(depth_in_convex(points, box.vertices, box.faces), [0.03, 0.01, 0.01, 0.0, 0.0],
                               atol=1e-12)
    assert hulls_penetration(points, [(box.vertices, box.faces)]) == pytest.approx(0.03)
    assert hulls_penetration(points + [1.0, 0, 0], [(box.vertices, box.faces)]) == 0.0


def test_hull_depth_tried_on_a_few_planes_first_is_the_whole_hulls():
    from forcelabel.labelling.sanity import _FIRST_PLANES, _hull_depth

    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.05)  # 5 120 faces
    assert len(sphere.faces) > 2 * _FIRST_PLANES
    points = np.random.default_rng(0).uniform(-0.06, 0.06, size=(2000, 3))
    full = depth_in_convex(points, sphere.vertices, sphere.faces)
    assert 0 < (full > 0).sum() < len(points)  # inside and outside both
    np.testing.assert_array_equal(_hull_depth(points, sphere.vertices, sphere.faces), full)


def test_mesh_penetration_is_the_deepest_vertex_inside_a_closed_mesh():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.05)
    inside = np.array([[0.0, 0.0, 0.045], [0.0, 0.03, 0.0], [0.2, 0.0, 0.0]])  # 5 mm, 2 cm deep, outside
    depth = mesh_penetration(inside, sphere.vertices, sphere.faces)
    assert depth == pytest.approx(0.02, abs=2e-4)  # the icosphere's faces lie a little inside r
    assert mesh_penetration(inside[2:], sphere.vertices, sphere.faces) == 0.0
    assert mesh_penetration(inside, sphere.vertices, sphere.faces[1:]) is None  # open: inside is undefined


def test_force_ratio_extent_and_flags(settings):
    assert normal_force_ratio(np.array([4.0, 5.81]), 1.0, [0.0, 0.0, -9.81]) == pytest.approx(1.0)
    assert normal_force_ratio(np.zeros(0), 1.0, [0.0, 0.0, -9.81]) == 0.0
    assert largest_extent(np.array([[0, 0, 0], [0.1, 0.3, -0.2]])) == pytest.approx(0.3)
    s = settings.sanity
    fine = dict(penetration=0.002, hull_penetration=0.004, normal_force_ratio=2.0, object_size=0.12, hand_size=0.18)
    assert flags(fine, s) == []
    assert flags({**fine, "penetration": 0.089, "hull_penetration": 0.09}, s) == ["penetration", "hull_penetration"]
    assert flags({**fine, "normal_force_ratio": 180.0 / 9.81}, s) == ["normal_force"]  # the audit's 180 N on 1 kg
    assert flags({**fine, "object_size": 120.0}, s) == ["object_scale"]  # a mesh in millimetres
    assert flags({**fine, "hand_size": 180.0}, s) == ["hand_scale"]
    assert flags({**fine, "penetration": float("nan"), "object_size": None}, s) == []  # not measured
    assert s.as_dict() == {"max_penetration_m": 0.01, "max_hull_penetration_m": 0.01, "max_normal_force_ratio": 10.0,
                 "object_size_m": [0.005, 1.5], "hand_size_m": [0.05, 0.5]}


def _sample(tmp: Path, **kw) -> Sample:
    values = dict(sample_id="s", hand_mesh=tmp / "hand.ply", hand_labels=tmp / "labels.txt", side="right",
                  object_id="box", object_mesh=tmp / "box.ply", obj_x=0.0, obj_y=0.0, obj_z=0.1,
                  obj_qw=1.0, obj_qx=0.0, obj_qy=0.0, obj_qz=0.0)
    values.update(kw)
    return Sample(**values)


def test_a_label_records_the_content_of_what_made_it(tmp_path, settings):
    """A shard job's 'labelled already' holds only for the same hand mesh and labels
    (by content, not name), object, object hulls (by geometry), side, pose and label
    settings; the object's CoACD settings count only through the hulls they make."""
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    sphere.export(tmp_path / "hand.ply")
    (tmp_path / "labels.txt").write_text("\n".join(str(k % 16) for k in range(len(sphere.vertices))) + "\n")
    box = trimesh.creation.box((0.05, 0.05, 0.05))
    hulls = tmp_path / "hulls.npz"
    save_hulls(hulls, [(box.vertices, box.faces)], error=HullError(0.0, 0.0, 0.0), threshold=0.05)
    sample = _sample(tmp_path)
    inputs = label_inputs(sample, "k1", hulls, settings)
    label = tmp_path / "label.npz"
    save_npz(label, dampratio=np.array(1.0), inputs=np.array(inputs))
    assert is_labelled(label, inputs)
    assert json.loads(inputs)["side"] == "right"

    # the same content under another name: the same inputs
    shutil.copy(tmp_path / "hand.ply", tmp_path / "renamed.ply")
    assert label_inputs(_sample(tmp_path, hand_mesh=tmp_path / "renamed.ply"), "k1", hulls, settings) == inputs
    # a time limit does not change a label
    slow = settings.updated({"decompose": {"object": {"timeout_s": 6000}}})
    assert label_inputs(sample, "k1", hulls, slow) == inputs
    # nor another accuracy bound or threshold that made the same hulls (their recorded
    # error and threshold aside): the label is made from the hulls
    bound = settings.updated({"decompose": {"object": {"accuracy": {"max_error_m": 0.0001}, "threshold": 0.02}}})
    same = tmp_path / "same.npz"
    save_hulls(same, [(box.vertices, box.faces)], error=HullError(0.001, 0.0, 0.0), threshold=0.02)
    assert label_inputs(sample, "k1", same, bound) == inputs

    moved = sphere.copy()
    moved.vertices = moved.vertices + [0.01, 0.0, 0.0]
    moved.export(tmp_path / "hand.ply")  # moved 1 cm, in place
    changed = [label_inputs(sample, "k1", hulls, settings)]
    sphere.export(tmp_path / "hand.ply")
    assert label_inputs(sample, "k1", hulls, settings) == inputs
    changed.append(label_inputs(sample, "k2", hulls, settings))  # another object
    finer = tmp_path / "finer.npz"  # other hulls of the same object
    save_hulls(finer, [(box.vertices * 0.999, box.faces)], error=HullError(0.0, 0.0, 0.0), threshold=0.05)
    changed.append(label_inputs(sample, "k1", finer, settings))
    changed.append(label_inputs(sample, "k1", tmp_path / "no-hulls.npz", settings))
    changed.append(label_inputs(_sample(tmp_path, obj_z=0.1000001), "k1", hulls, settings))
    changed.append(label_inputs(_sample(tmp_path, side="left"), "k1", hulls, settings))
    finer = settings.updated({"sweep": {"fine": {"n": 21}}})
    changed.append(label_inputs(sample, "k1", hulls, finer))
    for other in changed:
        assert other != inputs and not is_labelled(label, other)
    # a failure record is never "labelled", nor a missing or damaged file
    save_npz(tmp_path / "failed.npz", failed_stage=np.array("sweep"), failed_reason=np.array("x"),
             inputs=np.array(inputs))
    assert not is_labelled(tmp_path / "failed.npz", inputs)
    assert not is_labelled(tmp_path / "none.npz", inputs)
    (tmp_path / "torn.npz").write_bytes(label.read_bytes()[:40])
    assert not is_labelled(tmp_path / "torn.npz", inputs)

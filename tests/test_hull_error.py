"""The decomposition error as lengths (labelling.hull_error), and the object stage
that reruns CoACD finer until its hulls follow the mesh within a bound."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh
from test_decompose import fast_settings, object_settings, u_shape

from forcelabel.failures import Failure, write_failure
from forcelabel.labelling.decompose_object import cache_key, decompose_to_accuracy, run_decompose_object
from forcelabel.labelling.hull_error import HullError, hull_error
from forcelabel.labelling.hull_file import load_hulls, read_hull_error, save_hulls
from forcelabel.labelling.hulls import convex_hull

N_POINTS = 10_000


def _arrays(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def test_a_convex_mesh_that_is_its_own_hull_has_no_error():
    box = trimesh.creation.box(extents=(0.1, 0.06, 0.2))
    error = hull_error(*_arrays(box), [_arrays(box)], N_POINTS)
    assert error.worst_m < 1e-9


def test_one_hull_over_a_u_shape_buries_its_notch_and_bridges_it():
    """The U (notch s wide and deep, height h) as one convex hull: the notch's floor
    lies h/2 deep in the hull at mid-height (nearest faces: top and bottom), and the
    face that bridges the notch stands s/2 off the mesh at its middle (nearest: the
    notch's walls)."""
    s, h = 0.03, 0.04
    mesh = u_shape(s, h)
    hull = convex_hull(np.asarray(mesh.vertices))
    error = hull_error(*_arrays(mesh), [hull], N_POINTS)
    assert error.inside_m == pytest.approx(h / 2, abs=5e-4)
    assert error.outside_m == pytest.approx(s / 2, abs=5e-4)
    assert error.uncovered_m < 1e-9  # the hull holds the mesh
    # a quantile below 1 is smaller, and the same draws give the same numbers
    lower = hull_error(*_arrays(mesh), [hull], N_POINTS, quantile=0.5)
    assert lower.inside_m < error.inside_m and lower.outside_m < error.outside_m
    assert hull_error(*_arrays(mesh), [hull], N_POINTS) == error


def test_the_faces_two_pieces_share_are_not_the_union_surface():
    """Two halves of a box, cut through its middle: the union's surface is the box's,
    so the cut faces (on the box's inside, 3 cm from its surface) count for nothing."""
    box = trimesh.creation.box(extents=(0.06, 0.06, 0.06))
    halves = [convex_hull(np.asarray(trimesh.creation.box(extents=(0.06, 0.06, 0.03)).vertices) + [0, 0, dz])
              for dz in (0.015, -0.015)]
    error = hull_error(*_arrays(box), halves, N_POINTS)
    assert error.worst_m < 1e-9


def test_a_hull_that_cuts_a_corner_off_leaves_it_uncovered():
    box = trimesh.creation.box(extents=(0.06, 0.06, 0.06))
    corner = np.asarray(box.vertices)[np.argmax(box.vertices.sum(axis=1))]
    cut = np.vstack([box.vertices[np.any(box.vertices != corner, axis=1)], corner - [0.01, 0, 0],
                     corner - [0, 0.01, 0], corner - [0, 0, 0.01]])
    error = hull_error(*_arrays(box), [convex_hull(cut)], N_POINTS)
    # the corner's tip lies 1 cm / sqrt(3) from the cut's plane; points drawn near it a little less
    assert 0.8 * 0.01 / np.sqrt(3) < error.uncovered_m <= 0.01 / np.sqrt(3) + 1e-9
    assert error.inside_m < 1e-9


def test_coacd_reruns_at_the_finer_thresholds_until_the_hulls_follow_the_mesh():
    mesh = _arrays(u_shape())
    coarse = fast_settings(threshold=0.5, accuracy={"max_error_m": None}).decompose.object
    hulls, error, threshold = decompose_to_accuracy(mesh, coarse)
    assert (len(hulls), threshold) == (1, 0.5) and error.outside_m > 0.01  # measured, not bounded

    bounded = fast_settings(threshold=0.5, accuracy={"max_error_m": 0.003, "finer_thresholds": [0.3, 0.05]})
    hulls, error, threshold = decompose_to_accuracy(mesh, bounded.decompose.object)
    assert threshold == 0.05 and len(hulls) >= 3 and error.worst_m <= 0.003

    # a bound no threshold meets: the most accurate hulls, not the last
    unmet = fast_settings(threshold=0.05, accuracy={"max_error_m": 1e-6, "finer_thresholds": [0.3]})
    _, error_unmet, threshold = decompose_to_accuracy(mesh, unmet.decompose.object)
    assert threshold == 0.05 and error_unmet == error


def test_the_object_stage_records_the_error_with_the_hulls(tmp_path: Path):
    u_shape().export(tmp_path / "u.ply")
    settings = fast_settings(threshold=0.5, accuracy={"max_error_m": 0.003, "finer_thresholds": [0.05]})
    out = tmp_path / "u.npz"
    result = run_decompose_object(tmp_path / "u.ply", out, settings, cache_dir=tmp_path / "cache")
    assert result.failure is None and result.n_hulls >= 3
    error, threshold = read_hull_error(out)
    assert threshold == 0.05 and 0 < error.worst_m <= 0.003
    hulls, _ = load_hulls(out)
    mesh = trimesh.load(tmp_path / "u.ply", process=False)
    assert hull_error(*_arrays(mesh), hulls, N_POINTS) == pytest.approx(error)
    # the bound is part of the cache key: a new one redoes the hulls
    obj = settings.decompose.object
    assert cache_key(tmp_path / "u.ply", obj) != cache_key(
        tmp_path / "u.ply", object_settings(settings, accuracy={"max_error_m": 0.002}))


def test_hull_files_without_an_error_read_as_none(tmp_path: Path):
    hull = convex_hull(np.random.default_rng(0).normal(size=(20, 3)))
    save_hulls(tmp_path / "hand.npz", [hull], part_ids=[0])
    assert read_hull_error(tmp_path / "hand.npz") is None
    write_failure(tmp_path / "failed.npz", Failure("decompose_object", "bad mesh"))
    assert read_hull_error(tmp_path / "failed.npz") is None
    save_hulls(tmp_path / "object.npz", [hull], error=HullError(0.001, 0.002, 0.0), threshold=0.03)
    assert read_hull_error(tmp_path / "object.npz") == (HullError(0.001, 0.002, 0.0), 0.03)

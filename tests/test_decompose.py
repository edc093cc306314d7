"""Convex decomposition: hand part hulls, CoACD on objects, the hull cache, failures."""

from __future__ import annotations

import logging
import os
import shutil
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from forcelabel.config import DecomposeObjectSettings, Settings, default_settings
from forcelabel.failures import Failure, StageFailure
from forcelabel.hand.parts import PART_NAMES
from forcelabel.labelling.coacd_run import coacd_hulls, coacd_params, decompose_object_isolated
from forcelabel.labelling.decompose_hand import hand_part_hulls, run_decompose_hand
from forcelabel.labelling.decompose_object import ObjectResult, cache_key, object_mesh_for_coacd, run_decompose_object
from forcelabel.labelling.hull_file import load_hulls, save_hulls
from forcelabel.labelling.hulls import mirror_hulls

SETTINGS = default_settings()
N_PARTS = SETTINGS.hand.n_parts
MIN_VERTICES = SETTINGS.decompose.hand.min_part_vertices


@pytest.fixture
def settings() -> Settings:
    """The complete default settings (docs/method.md's values)."""
    return default_settings()


def fast_settings(**object_params) -> Settings:
    """The default settings with CoACD made coarse, so a test runs in well under 1 s."""
    coarse = dict(preprocess_resolution=30, resolution=500, mcts_iterations=20, cache=None)
    return SETTINGS.updated({"decompose": {"object": {**coarse, **object_params}}})


def object_settings(settings: Settings, **changes) -> DecomposeObjectSettings:
    """The ``decompose.object`` section of ``settings`` with ``changes``."""
    return settings.updated({"decompose": {"object": changes}}).decompose.object


def u_shape(s: float = 0.03, h: float = 0.04) -> trimesh.Trimesh:
    """A U-shaped prism (area 5 s^2, height h): non-convex, exact volume 5 s^2 h."""
    poly = np.array([(0, 0), (3, 0), (3, 2), (2, 2), (2, 1), (1, 1), (1, 2), (0, 2)], float) * s
    caps = [(0, 1, 4), (0, 4, 5), (1, 2, 4), (2, 3, 4), (0, 5, 7), (5, 6, 7)]
    n = len(poly)
    vertices = np.vstack([np.c_[poly, np.zeros(n)], np.c_[poly, np.full(n, h)]])
    faces = []
    for a, b, c in caps:
        (x1, y1), (x2, y2) = poly[b] - poly[a], poly[c] - poly[a]
        ccw = x1 * y2 - y1 * x2 > 0
        a, b, c = (a, b, c) if ccw else (a, c, b)
        faces += [(a, c, b), (a + n, b + n, c + n)]  # bottom faces down, top up
    for i in range(n):
        j = (i + 1) % n
        faces += [(i, j, j + n), (i, j + n, i + n)]
    mesh = trimesh.Trimesh(vertices, np.array(faces), process=False)
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume == pytest.approx(5 * s * s * h)
    return mesh


def inside_hull(points: np.ndarray, verts: np.ndarray, faces: np.ndarray, tol: float) -> np.ndarray:
    """Points on the inner side of every face plane of an outward-wound convex hull."""
    tri = verts[faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    dist = np.einsum("fk,pfk->pf", normals, points[:, None, :] - tri[None, :, 0, :])
    return (dist <= tol).all(axis=1)


def sector_labels(vertices: np.ndarray) -> np.ndarray:
    """16 compact parts: sectors of the azimuth around z."""
    az = np.arctan2(vertices[:, 1], vertices[:, 0])
    return np.minimum(((az + np.pi) / (2 * np.pi) * N_PARTS).astype(np.int64), N_PARTS - 1)


# ---------------------------------------------------------------------------- hand


def test_part_hulls_contain_their_vertices():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    v = sphere.vertices * [1.0, 0.6, 1.4]  # not a sphere: an ellipsoid hand stand-in
    labels = sector_labels(v)
    hulls, problems = hand_part_hulls(v, labels, N_PARTS, MIN_VERTICES)
    assert problems == []
    assert len(hulls) == N_PARTS
    for part, (hv, hf) in enumerate(hulls):
        assert hv.dtype == np.float64 and hf.dtype == np.int64
        pts = v[labels == part]
        assert inside_hull(pts, hv, hf, tol=1e-12).all()
        # hull vertices are part vertices; the hull is closed and outward
        assert np.isin(hv.view("f8,f8,f8"), pts.view("f8,f8,f8")).all()
        mesh = trimesh.Trimesh(hv, hf, process=False)
        assert mesh.is_watertight and mesh.is_winding_consistent
        assert mesh.volume > 0
        assert mesh.volume == pytest.approx(trimesh.convex.convex_hull(pts).volume, rel=1e-9)
        # points of other parts far from this sector lie outside
        others = v[(labels - part) % N_PARTS == N_PARTS // 2]
        assert not inside_hull(others, hv, hf, tol=1e-9).any()


def test_part_with_too_few_or_coplanar_vertices_is_reported():
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.05)
    v = sphere.vertices.copy()
    labels = sector_labels(v)
    idx1 = np.flatnonzero(labels == 1)
    labels[idx1[2:]] = 0  # Index1 keeps 2 vertices
    idx5 = np.flatnonzero(labels == 5)
    v[idx5, 2] = 0.0  # Middle2 flattened onto z = 0: coplanar
    hulls, problems = hand_part_hulls(v, labels, N_PARTS, MIN_VERTICES)
    assert hulls[1] is None and hulls[5] is None
    assert sum(h is None for h in hulls) == 2
    assert len(problems) == 2
    assert "part 1 (Index1) has 2 vertices, fewer than the 4" in problems[0]
    assert "part 5 (Middle2)" in problems[1] and "no volume" in problems[1]
    assert PART_NAMES[1] == "Index1"


def test_run_decompose_hand_left_is_mirrored(tmp_path: Path):
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    labels = sector_labels(sphere.vertices)
    v = sphere.vertices + [0.02, 0.0, 0.0]
    trimesh.Trimesh(v, sphere.faces, process=False).export(tmp_path / "hand.ply")
    np.save(tmp_path / "labels.npy", labels)
    right, left = tmp_path / "right.npz", tmp_path / "left.npz"
    assert (
        run_decompose_hand(tmp_path / "hand.ply", tmp_path / "labels.npy", "right", right, SETTINGS)
        is None
    )
    assert (
        run_decompose_hand(tmp_path / "hand.ply", tmp_path / "labels.npy", "left", left, SETTINGS)
        is None
    )
    r_hulls, r_parts = load_hulls(right)
    l_hulls, l_parts = load_hulls(left)
    np.testing.assert_array_equal(r_parts, np.arange(N_PARTS))
    np.testing.assert_array_equal(l_parts, np.arange(N_PARTS))
    for (rv, rf), (lv, lf), (mv, mf) in zip(r_hulls, l_hulls, mirror_hulls(r_hulls)):
        assert trimesh.Trimesh(lv, lf, process=False).volume > 0
        # the same hull, mirrored (vertex sets equal)
        a = np.round(lv, 12)[np.lexsort(np.round(lv, 12).T)]
        b = np.round(mv, 12)[np.lexsort(np.round(mv, 12).T)]
        np.testing.assert_array_equal(a, b)
    # byte-reproducible
    again = tmp_path / "again.npz"
    run_decompose_hand(tmp_path / "hand.ply", tmp_path / "labels.npy", "left", again, SETTINGS)
    assert again.read_bytes() == left.read_bytes()


def test_run_decompose_hand_bad_inputs_write_failures(tmp_path: Path):
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    labels = sector_labels(sphere.vertices)
    sphere.export(tmp_path / "hand.ply")
    np.save(tmp_path / "labels.npy", labels)
    np.save(tmp_path / "short.npy", labels[:-1])
    sparse = labels.copy()
    sparse[sparse == 13] = 0
    np.save(tmp_path / "sparse.npy", sparse)
    bad = sphere.vertices.copy()
    bad[0] = np.inf
    trimesh.Trimesh(bad, sphere.faces, process=False).export(tmp_path / "nan.ply")
    (tmp_path / "corrupt.ply").write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement vertex 9\n"
    )

    cases = {
        "short.npy": ("hand.ply", "161 labels for a hand mesh of 162 vertices", "short.npy"),
        "sparse.npy": ("hand.ply", "part 13 (Thumb1) has 0 vertices", "hand.ply"),
        "nan": ("nan.ply", "non-finite vertex coordinates", "nan.ply"),
        "corrupt": ("corrupt.ply", "unreadable mesh", "corrupt.ply"),
        "missing": ("missing.ply", "file not found", "missing.ply"),
    }
    for name, (mesh, cause, named) in cases.items():
        lab = name if name.endswith(".npy") else "labels.npy"
        out = tmp_path / f"out_{name}.npz"
        failure = run_decompose_hand(tmp_path / mesh, tmp_path / lab, "right", out, SETTINGS)
        assert isinstance(failure, Failure), name
        assert load_hulls(out) == failure
        assert failure.stage == "decompose_hand"
        assert cause in failure.reason, failure.reason
        assert str(tmp_path / named) in failure.reason, failure.reason


def test_hull_file_round_trip(tmp_path: Path):
    hulls = [
        (np.random.default_rng(0).random((5, 3)), np.array([[0, 1, 2], [2, 3, 4]])),
        (np.eye(3), np.array([[0, 1, 2]])),
    ]
    save_hulls(tmp_path / "h.npz", hulls, part_ids=[3, 7])
    got, parts = load_hulls(tmp_path / "h.npz")
    np.testing.assert_array_equal(parts, [3, 7])
    assert parts.dtype == np.int64
    for (a, b), (c, d) in zip(hulls, got):
        np.testing.assert_array_equal(a, c)
        np.testing.assert_array_equal(b, d)
        assert c.dtype == np.float64 and d.dtype == np.int64
    save_hulls(tmp_path / "h2.npz", hulls)
    assert load_hulls(tmp_path / "h2.npz")[1] is None
    save_hulls(tmp_path / "h3.npz", hulls, part_ids=[3, 7])
    assert (tmp_path / "h3.npz").read_bytes() == (tmp_path / "h.npz").read_bytes()


# ---------------------------------------------------------------------------- object


def test_coacd_splits_a_u_shape_and_keeps_its_volume():
    mesh = u_shape()
    params = coacd_params(fast_settings().decompose.object)
    hulls = coacd_hulls(mesh.vertices, mesh.faces, params)
    assert len(hulls) >= 3  # the U has three convex pieces
    for v, f in hulls:
        assert v.dtype == np.float64 and f.dtype == np.int64
        assert trimesh.Trimesh(v, f, process=False).is_convex
    # union volume by a grid of points: inside any hull
    lo, hi = mesh.bounds
    n = 60
    axes = [lo[k] + (np.arange(n) + 0.5) / n * (hi[k] - lo[k]) for k in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    inside_any = np.zeros(len(grid), bool)
    for v, f in hulls:
        inside_any |= inside_hull(grid, v, f, tol=0.0)
    cell = np.prod((hi - lo) / n)
    union = inside_any.sum() * cell
    assert union == pytest.approx(mesh.volume, rel=0.03)
    # and the hulls do not stick out of the mesh
    assert mesh.contains(grid[inside_any][::7]).mean() > 0.97
    total = sum(trimesh.Trimesh(v, f, process=False).volume for v, f in hulls)
    assert total == pytest.approx(mesh.volume, rel=0.05)


def test_isolated_coacd_is_bit_identical_and_cached_by_content(tmp_path: Path, caplog):
    u_shape().export(tmp_path / "u.ply")
    settings = fast_settings()
    cache = tmp_path / "cache"
    a, b = tmp_path / "a.npz", tmp_path / "b.npz"
    caplog.set_level(logging.INFO, logger="forcelabel.labelling.decompose_object")

    first = run_decompose_object(tmp_path / "u.ply", a, settings, cache_dir=cache)
    assert isinstance(first, ObjectResult)
    assert first.failure is None and not first.cache_hit and first.n_hulls >= 3
    assert caplog.text.count("CoACD run for object key") == 1
    assert list(cache.glob("*.npz")) == [cache / f"{first.key}.npz"]
    assert [p.name for p in (cache / "locks").iterdir()] == [f"{first.key}.lock"]
    assert (cache / f"{first.key}.npz").read_bytes() == a.read_bytes()

    # same input, no cache: CoACD runs again and gives the same bytes
    run_decompose_object(tmp_path / "u.ply", b, settings, cache_dir=None)
    assert caplog.text.count("CoACD run for object key") == 2
    assert b.read_bytes() == a.read_bytes()

    # a renamed copy is a cache hit: CoACD does not start
    shutil.copy(tmp_path / "u.ply", tmp_path / "renamed_copy.ply")
    c = tmp_path / "c.npz"
    start = time.monotonic()
    hit = run_decompose_object(tmp_path / "renamed_copy.ply", c, settings, cache_dir=cache)
    assert hit.cache_hit and hit.key == first.key and hit.n_hulls == first.n_hulls
    assert time.monotonic() - start < 0.5
    assert caplog.text.count("CoACD run for object key") == 2
    assert caplog.text.count("cache hit for object key") == 1
    assert c.read_bytes() == a.read_bytes()

    # the key covers CoACD's parameters, not the time limit
    assert cache_key(tmp_path / "u.ply", object_settings(settings, timeout_s=1)) == first.key
    assert cache_key(tmp_path / "u.ply", object_settings(settings, threshold=0.1)) != first.key
    assert cache_key(tmp_path / "u.ply", object_settings(settings, seed=1)) != first.key

    hulls, parts = load_hulls(a)
    assert parts is None and len(hulls) == first.n_hulls


def _children(pid: int) -> set[int]:
    kids = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        kids |= {int(k) for k in text}
    return kids


def test_timeout_gives_a_failure_record_and_no_orphan(tmp_path: Path):
    u_shape().export(tmp_path / "u.ply")
    settings = fast_settings(timeout_s=0.01)
    out = tmp_path / "out.npz"
    before = _children(os.getpid())
    result = run_decompose_object(tmp_path / "u.ply", out, settings, cache_dir=tmp_path / "cache")
    assert result.failure is not None
    failure = load_hulls(out)
    assert failure == result.failure
    assert failure.stage == "decompose_object"
    assert "CoACD ran past its 0.01 s time limit (decompose.object.timeout_s, CPU seconds)" in failure.reason
    assert str(tmp_path / "u.ply") in failure.reason
    assert not list((tmp_path / "cache").glob("*.npz"))
    assert _children(os.getpid()) == before
    with pytest.raises(StageFailure, match="time limit"):
        decompose_object_isolated(object_mesh_for_coacd(tmp_path / "u.ply"), coacd_params(settings.decompose.object),
                                  0.01)
    # a child that fails (here: CoACD given a bad argument) is reported with its error
    bad = dict(coacd_params(settings.decompose.object), resolution="coarse")
    with pytest.raises(StageFailure, match="CoACD exited with status 1 on .*u.ply: .*Error"):
        decompose_object_isolated(object_mesh_for_coacd(tmp_path / "u.ply"), bad, 60, mesh_path=tmp_path / "u.ply")
    assert _children(os.getpid()) == before


def test_bad_object_meshes_give_failure_records(tmp_path: Path):
    settings = fast_settings()
    (tmp_path / "corrupt.ply").write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement vertex 9\n"
    )
    (tmp_path / "empty.obj").write_text("")
    box = trimesh.creation.box()
    v = box.vertices.copy()
    v[2, 2] = np.nan
    trimesh.Trimesh(v, box.faces, process=False).export(tmp_path / "nan.obj")
    cases = {
        "corrupt.ply": "unreadable mesh",
        "empty.obj": "empty mesh: no vertices",
        "nan.obj": "non-finite vertex",
        "missing.stl": "file not found",
    }
    for name, cause in cases.items():
        out = tmp_path / f"{name}.npz"
        result = run_decompose_object(tmp_path / name, out, settings, cache_dir=tmp_path / "cache")
        failure = load_hulls(out)
        assert isinstance(failure, Failure) and failure == result.failure
        assert failure.stage == "decompose_object"
        assert cause in failure.reason and str(tmp_path / name) in failure.reason, failure.reason
    assert not (tmp_path / "cache").exists() or not list((tmp_path / "cache").glob("*.npz"))


# ---------------------------------------------------------------------------- limits


CHILD = """
import sys, time
from pathlib import Path
from forcelabel.files import write_bytes_atomic
write_bytes_atomic(Path(sys.argv[1]), repr(time.process_time()).encode())  # "CoACD starts"
end = time.monotonic() + float(sys.argv[3])
if sys.argv[2] == "busy":
    while time.monotonic() < end:
        pass
else:
    time.sleep(float(sys.argv[3]))
"""


def _watched(tmp_path: Path, kind: str, seconds: float, cpu_limit: float, wall_limit=None):
    import subprocess
    import sys

    from forcelabel.labelling.coacd_run import _kill, _watch

    started = tmp_path / f"started-{kind}"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(started), kind, str(seconds)], start_new_session=True)
    t0 = time.monotonic()
    try:
        _watch(proc, started, tmp_path / "m.ply", cpu_limit, wall_limit)
    except StageFailure as err:
        wall = time.monotonic() - t0
        _kill(proc)
        return err, wall
    return None, time.monotonic() - t0


def test_time_limit_counts_cpu_seconds_and_keeps_fractions(tmp_path: Path):
    """decompose.object.timeout_s is CPU time from CoACD's start: a child that waits
    (as one on a loaded machine) outlives it by far; one that computes is stopped
    once it has used that much CPU (0.4 s, not rounded to 0 or 1)."""
    err, wall = _watched(tmp_path, "sleep", 1.5, cpu_limit=0.4)
    assert err is None and wall > 1.4
    err, wall = _watched(tmp_path, "busy", 60.0, cpu_limit=0.4)
    assert err is not None and err.stage == "decompose_object"
    assert "CoACD ran past its 0.4 s time limit (decompose.object.timeout_s, CPU seconds)" in err.reason
    assert 0.4 <= wall < 30.0  # (the machine's load decides how long 0.4 CPU seconds take)
    # the wall-clock backstop stops a child that stalls
    err, wall = _watched(tmp_path, "sleep", 30.0, cpu_limit=10.0, wall_limit=0.5)
    assert "wall-clock limit of 0.5 s (decompose.object.wall_timeout_s" in err.reason
    assert 0.5 <= wall < 5.0


def test_object_meshes_are_read_merged_hands_in_file_order(tmp_path: Path):
    """An STL stores every triangle's own vertices: the object is given to CoACD as the
    closed surface it is (8 vertices for a box), a hand keeps its file's vertex order
    (its part labels are per vertex)."""
    from forcelabel.labelling.decompose_object import object_mesh_for_coacd
    from forcelabel.meshes import open_edges, read_mesh

    box = trimesh.creation.box(extents=(0.05, 0.06, 0.07))
    box.export(tmp_path / "box.stl")
    loose, faces = read_mesh(tmp_path / "box.stl")
    assert len(loose) == 36 and open_edges(faces) == 36  # 12 loose triangles
    vertices, faces = object_mesh_for_coacd(tmp_path / "box.stl")
    assert len(vertices) == 8 and len(faces) == 12 and open_edges(faces) == 0
    assert trimesh.Trimesh(vertices, faces).volume == pytest.approx(0.05 * 0.06 * 0.07)
    np.testing.assert_array_equal(loose, trimesh.load(tmp_path / "box.stl", process=False).vertices)


def test_too_large_and_open_object_meshes(tmp_path: Path, caplog):
    """A mesh of more faces than decompose.object.max_faces is refused before CoACD
    with the fix in the reason; an open one is decomposed with a warning in the log."""
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.05)  # 5120 faces
    sphere.export(tmp_path / "big.ply")
    settings = fast_settings(max_faces=5000)
    out = tmp_path / "big.npz"
    start = time.monotonic()
    result = run_decompose_object(tmp_path / "big.ply", out, settings, cache_dir=tmp_path / "cache")
    assert time.monotonic() - start < 5.0
    assert result.failure == load_hulls(out)
    assert result.failure.stage == "decompose_object"
    assert "the mesh has 5120 faces, more than decompose.object.max_faces = 5000" in result.failure.reason
    assert "simplify it first" in result.failure.reason and str(tmp_path / "big.ply") in result.failure.reason

    box = trimesh.creation.box(extents=(0.05, 0.06, 0.07))
    trimesh.Trimesh(box.vertices, box.faces[1:], process=False).export(tmp_path / "open.ply")
    caplog.set_level(logging.WARNING, logger="forcelabel.labelling.decompose_object")
    # (an open box costs CoACD minutes: its time limit cuts it short, the warning is logged first)
    result = run_decompose_object(tmp_path / "open.ply", tmp_path / "open.npz", fast_settings(timeout_s=0.05), None)
    assert "is not a closed surface (3 open edges after merging its vertices)" in caplog.text
    assert "time limit" in result.failure.reason


def test_a_hull_too_large_for_mujoco_is_reduced_before_it_sees_it(tmp_path: Path, settings):
    """MuJoCo reads at most 200 000 faces from an STL: unreduced, a hand part of 101 000
    hull vertices fails the scene (the failure naming the scene's own folder). The
    scene stage reduces every hull to scene.max_hull_vertices first; the reduced hull
    lies inside the original and within a fraction of a millimetre of it."""
    from forcelabel.datasets.manifest import Sample
    from forcelabel.labelling.hulls import convex_hull, reduce_hull
    from forcelabel.labelling.sanity import depth_in_convex
    from forcelabel.labelling.scene import run_scene, write_scene

    rng = np.random.default_rng(0)
    points = rng.normal(size=(101_000, 3))
    points = 0.01 * points / np.linalg.norm(points, axis=1, keepdims=True) + [0.0, 0.0, 0.1]
    big = convex_hull(points)
    assert len(big[1]) > 200_000
    tiny = convex_hull(rng.normal(size=(8, 3)) * 0.005 + [0.0, 0.05, 0.1])
    hand = [big] + [tiny] * (N_PARTS - 1)
    box = trimesh.creation.box(extents=(0.04, 0.04, 0.04))
    with pytest.raises(StageFailure) as err:  # what MuJoCo says without the reduction
        write_scene(tmp_path / "raw", hand, list(range(N_PARTS)), [(box.vertices, box.faces)],
                    np.zeros(3), np.array([1.0, 0, 0, 0]), settings, "raw")
    assert "200000" in err.value.reason and str(tmp_path / "raw" / "meshes") in err.value.reason
    assert ".tmp" not in err.value.reason  # the scene's own folder, not the temporary one

    small = reduce_hull(big, 256)
    assert len(small[0]) == 256
    assert depth_in_convex(small[0], *big).min() >= 0.0  # inside the original (its vertices are big's)
    assert np.isin(small[0].view("f8,f8,f8"), big[0].view("f8,f8,f8")).all()
    outside = trimesh.Trimesh(*small).nearest.signed_distance(big[0][::50])  # the original's vertices
    assert np.abs(outside).max() < 0.1 * 0.01  # within a tenth of the part's radius
    save_hulls(tmp_path / "hand.npz", hand, part_ids=np.arange(N_PARTS))
    save_hulls(tmp_path / "object.npz", [(box.vertices, box.faces)])
    sample = Sample("s", tmp_path / "h.ply", tmp_path / "h.txt", "right", "box", tmp_path / "b.ply",
                    0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    cfg = settings.updated({"scene": {"max_hull_vertices": 256}})
    model = run_scene(sample, tmp_path / "hand.npz", tmp_path / "object.npz", tmp_path / "scene", cfg)
    assert model is not None and model.nmesh == N_PARTS + 1
    assert model.mesh_vertnum.max() <= 256

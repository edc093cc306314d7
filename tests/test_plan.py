"""``forcelabel plan`` and its signed distance grid, on real meshes and real files.

The grid's sign and accuracy against the closed forms of a box and a sphere; a plan
of the CI box mesh that ``validate`` accepts, whose hands touch the object as the
planner's squeeze fixes (judged with trimesh's exact distance, not the grid), byte
for byte the same for the same seed; a left-hand plan the exact mirror of a right one;
user errors as one line and exit 2.
"""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from forcelabel.config import Settings, load_settings
from forcelabel.datasets.manifest import validate_manifest
from forcelabel.datasets.plan import load_object, write_plan
from forcelabel.datasets.sdf import grid_sdf, repair
from forcelabel.meshes import REFLECT, mirror_left, mirror_pose, read_mesh, transform

ROOT = Path(__file__).resolve().parents[1]
BOX = ROOT / ".test" / "two-meshes" / "data" / "objects" / "box.ply"
KINDS = ("power", "precision", "weak")
PER_OBJECT = 3


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "forcelabel.cli", *args], capture_output=True, text=True)


def _near_surface(mesh: trimesh.Trimesh, n: int, band_m: float) -> np.ndarray:
    """n points (n, 3) m within band_m of the surface, both sides, and a few far."""
    rng = np.random.default_rng(1)
    pts, face = trimesh.sample.sample_surface(mesh, n, seed=2)
    return pts + rng.uniform(-band_m, band_m, (n, 1)) * mesh.face_normals[face]


@pytest.fixture(scope="module")
def settings():
    return load_settings(None)


def _grid(mesh: trimesh.Trimesh, settings: Settings):
    s = settings.plan.sdf
    return grid_sdf(repair(mesh.vertices, mesh.faces).mesh, s.spacing_m, s.padding_m, s.band_m, s.max_nodes)


def test_grid_sdf_of_a_box_is_the_closed_form(settings):
    half = np.array([0.03, 0.045, 0.06])
    mesh = trimesh.creation.box(extents=2 * half)
    sdf = _grid(mesh, settings)
    pts = np.vstack([_near_surface(mesh, 4000, 0.004),
                     np.random.default_rng(3).uniform(-0.08, 0.08, (2000, 3))])  # inside, outside, off the grid
    d = np.abs(pts) - half
    exact = np.linalg.norm(np.maximum(d, 0.0), axis=1) + np.minimum(d.max(axis=1), 0.0)
    got = sdf(pts)
    band = np.abs(exact) <= 0.004
    # exact on the faces, within a grid step's interpolation at the edges and corners
    assert np.median(np.abs(got - exact)[band]) < 1e-5
    assert np.abs(got - exact)[band].max() < 0.6 * settings.plan.sdf.spacing_m
    # farther out an upper bound, within about a grid step on the grid
    on_grid = (np.abs(pts) <= half + settings.plan.sdf.padding_m).all(axis=1)
    assert (got[~band] >= exact[~band] - 1e-6).all()
    far = ~band & on_grid
    assert far.sum() > 100 and (got[far] - exact[far]).max() < 2 * settings.plan.sdf.spacing_m
    assert (np.sign(got) == np.sign(exact))[np.abs(exact) > 1e-4].all()
    assert sdf(np.zeros((1, 3)))[0] == pytest.approx(-0.03, abs=1e-4)


def test_grid_sdf_of_a_sphere_is_the_closed_form(settings):
    radius = 0.04
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    sdf = _grid(mesh, settings)
    pts = _near_surface(mesh, 4000, 0.004)
    exact = np.linalg.norm(pts, axis=1) - radius  # the ideal sphere; the facets lie within 0.1 mm of it
    got = sdf(pts)
    assert (np.sign(got) == np.sign(exact))[np.abs(exact) > 3e-4].all()
    assert np.abs(got - exact).max() < 3e-4
    assert sdf(np.zeros((1, 3)))[0] == pytest.approx(-radius, abs=3e-4)


def test_grid_sdf_of_a_mesh_with_a_hole_keeps_its_sign(settings):
    """A sphere with a missing patch, larger than trimesh fills: the majority vote
    of the three ray directions still tells inside from outside."""
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=0.04)
    keep = mesh.triangles_center[:, 2] < 0.039  # a cap of about 9 mm across cut off the top
    holed = trimesh.Trimesh(mesh.vertices, mesh.faces[keep], process=False)
    mended = repair(holed.vertices, holed.faces)
    assert not mended.watertight and "majority vote" in mended.note
    s = settings.plan.sdf
    sdf = grid_sdf(mended.mesh, s.spacing_m, s.padding_m, s.band_m, s.max_nodes)
    pts = _near_surface(mesh, 3000, 0.004)
    pts = pts[pts[:, 2] < 0.03]  # away from the hole
    exact = np.linalg.norm(pts, axis=1) - 0.04
    got = sdf(pts)
    assert (np.sign(got) == np.sign(exact))[np.abs(exact) > 3e-4].all()


def _plan(out: Path, mesh: Path, settings: Settings, side: str = "right", seed: int = 0) -> Path:
    lines: list[str] = []
    manifest = write_plan(out, [mesh], settings, PER_OBJECT, KINDS, side, seed, progress=lines.append)
    assert any(line.startswith(f"plan: object 1/1 {mesh.stem}: {PER_OBJECT} {side} grasps") for line in lines)
    return manifest


@pytest.fixture(scope="module")
def right_plan(tmp_path_factory, settings):
    return _plan(tmp_path_factory.mktemp("right"), BOX, settings)


def _rows(manifest: Path) -> list[dict]:
    with open(manifest) as fh:
        return list(csv.DictReader(fh, delimiter="\t"))


def _pose(row: dict) -> tuple[np.ndarray, np.ndarray]:
    return (np.array([float(row[k]) for k in ("obj_x", "obj_y", "obj_z")]),
            np.array([float(row[k]) for k in ("obj_qw", "obj_qx", "obj_qy", "obj_qz")]))


def test_plan_writes_a_manifest_validate_accepts(right_plan, settings):
    assert validate_manifest(right_plan, settings) == []
    rows = _rows(right_plan)
    assert [r["sample_id"] for r in rows] == ["box_000_power", "box_001_precision", "box_002_weak"]
    assert {r["side"] for r in rows} == {"right"}
    result = _cli("validate", str(right_plan))
    assert result.returncode == 0, result.stderr


def test_planned_hands_touch_the_object(right_plan, settings):
    """Judged with trimesh's exact distance: no hand vertex deeper than the largest
    squeeze (plus the grid's error), and the power grasp's palm pressed in by a
    squeeze from the configured range."""
    lo, hi = settings.plan.squeeze_m
    tol = 0.5 * settings.plan.sdf.spacing_m
    base = right_plan.parent
    for row in _rows(right_plan):
        ov, of = read_mesh(base / row["object_mesh"])
        obj = trimesh.Trimesh(transform(ov, *_pose(row)), of, process=False)
        assert obj.bounds[0][2] == pytest.approx(0.0, abs=1e-9)  # it stands on z = 0
        hv, _ = read_mesh(base / row["hand_mesh"])
        least = (-trimesh.proximity.signed_distance(obj, hv)).min()
        assert least >= -hi - tol, row["sample_id"]
        if row["sample_id"].endswith("power"):
            assert least <= -lo + tol, row["sample_id"]
        assert least <= settings.plan.standoff_m + 0.03, row["sample_id"]  # near it, at worst a weak grasp's gap


def test_plan_same_seed_same_bytes(right_plan, tmp_path, settings):
    again = _plan(tmp_path / "again", BOX, settings)
    first = sorted(p.relative_to(right_plan.parent) for p in right_plan.parent.rglob("*") if p.is_file())
    assert first == sorted(p.relative_to(again.parent) for p in again.parent.rglob("*") if p.is_file())
    for rel in first:
        assert (right_plan.parent / rel).read_bytes() == (again.parent / rel).read_bytes(), rel


def _write_ply(path: Path, vertices: np.ndarray, faces: np.ndarray) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(trimesh.exchange.ply.export_ply(trimesh.Trimesh(vertices, faces, process=False),
                                                     encoding="binary"))
    return path


def test_left_plan_is_the_mirror_of_the_right(tmp_path, settings):
    """A left plan of a wedge (no mirror symmetry: its top leans towards +x and +y) is
    the mirror image of a right plan of the wedge's mirror image: the pipeline's
    mirroring (x -> -x of hand and object) of each left sample gives exactly the right
    grasp that was planned, and the left sample's object is the user's wedge itself."""
    base = np.array([[0, 0, 0], [0.06, 0, 0], [0.06, 0.05, 0], [0, 0.05, 0]], dtype=float)
    top = base[:, :2] * 0.7 + [0.025, 0.01]
    wedge = trimesh.convex.convex_hull(np.vstack([base, np.column_stack([top, np.full(4, 0.11)])]))
    v, f = np.asarray(wedge.vertices), np.asarray(wedge.faces)
    own = _write_ply(tmp_path / "own" / "wedge.ply", v, f)
    mirrored = _write_ply(tmp_path / "mirrored" / "wedge.ply", *mirror_left(v, f))
    right = _plan(tmp_path / "right", mirrored, settings)
    left = _plan(tmp_path / "left", own, settings, side="left")
    assert validate_manifest(left, settings) == []
    for rrow, lrow in zip(_rows(right), _rows(left), strict=True):
        assert lrow["side"] == "left" and lrow["sample_id"] == rrow["sample_id"]
        rv, rf = read_mesh(right.parent / rrow["hand_mesh"])
        lv, lf = read_mesh(left.parent / lrow["hand_mesh"])
        np.testing.assert_allclose(lv * REFLECT, rv, atol=1e-9)
        np.testing.assert_array_equal(lf[:, [0, 2, 1]], rf)
        pos, quat = mirror_pose(*_pose(lrow))
        np.testing.assert_allclose(pos, _pose(rrow)[0], atol=1e-9)
        np.testing.assert_allclose(quat, _pose(rrow)[1], atol=1e-12)
    np.testing.assert_allclose(read_mesh(left.parent / "objects" / "wedge.ply")[0], repair(v, f).mesh.vertices)
    # a right plan of the wedge itself is another grasp: the left one is no plain mirror of it
    plain = _plan(tmp_path / "plain", own, settings)
    lv, _ = read_mesh(left.parent / _rows(left)[0]["hand_mesh"])
    pv, _ = read_mesh(plain.parent / _rows(plain)[0]["hand_mesh"])
    assert np.abs(lv * REFLECT - pv).max() > 0.005


def test_plan_warns_on_a_millimetre_mesh(tmp_path, settings):
    mesh = trimesh.creation.box(extents=[55.0, 80.0, 130.0])  # a box in millimetres
    path = tmp_path / "box_mm.stl"
    mesh.export(path)
    _, warnings = load_object(path, settings)
    assert len(warnings) == 1 and "millimetres?" in warnings[0] and "box_mm.stl" in warnings[0]


@pytest.mark.parametrize("content", [None, b"not a mesh at all\n"])
def test_plan_of_a_missing_or_unreadable_mesh_is_one_line_exit_2(tmp_path, content):
    path = tmp_path / "cup.ply"
    if content is not None:
        path.write_bytes(content)
    result = _cli("plan", "--objects", str(BOX), str(path), "--out", str(tmp_path / "out"))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and str(path) in lines[0], result.stderr
    assert not (tmp_path / "out").exists()  # nothing half-written


@pytest.mark.slow
def test_a_planned_left_grasp_labels_end_to_end(tmp_path):
    """``forcelabel plan --side left`` then ``snakemake -j2 --config dataset=...`` (real
    Snakemake, CoACD, MuJoCo; CI's reduced sweep): the sample is labelled, simulated
    mirrored, and its contact points come back in the user's frame: on the left hand
    as written (not its mirror image) and on the box where the manifest places it."""
    import os

    import pyarrow.dataset as ds
    import yaml

    out = tmp_path / "grasps"
    result = _cli("plan", "--objects", str(BOX), "--out", str(out), "--per-object", "1", "--kinds", "power",
                  "--side", "left")
    assert result.returncode == 0, result.stderr
    assert "plan: object 1/1 box: 1 left grasps (1 power)" in result.stderr
    two = yaml.safe_load((ROOT / ".test" / "two-meshes" / "config.yaml").read_text())
    config = {key: two[key] for key in ("scene", "sweep", "shard")}
    config["results"] = str(tmp_path / "results")
    config["decompose"] = {"object": {"cache": str(tmp_path / "cache")}}
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(config))
    wd = tmp_path / "wd"
    wd.mkdir()
    (wd / "config.yaml").write_bytes((ROOT / "config.yaml").read_bytes())
    env = dict(os.environ, PATH=os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")]))
    proc = subprocess.run([sys.executable, "-m", "snakemake", "-s", str(ROOT / "Snakefile"), "-d", str(wd), "-j2",
                           "--configfile", str(tmp_path / "config.yaml"),
                           "--config", f"dataset={out / 'manifest.tsv'}"],
                          cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stdout[-6000:]
    (sample,) = ds.dataset(tmp_path / "results" / "labels" / "samples").to_table().to_pylist()
    assert sample["sample_id"] == "box_000_power" and sample["status"] == "labelled", sample["failed_reason"]
    assert sample["side"] == "left" and sample["mirrored"] and sample["n_contacts"] > 0
    contacts = ds.dataset(tmp_path / "results" / "labels" / "contacts").to_table().to_pylist()
    (row,) = _rows(out / "manifest.tsv")
    ov, of = read_mesh(out / row["object_mesh"])
    box = trimesh.Trimesh(transform(ov, *_pose(row)), of, process=False)  # as the manifest places it
    points = np.array([c["point_world"] for c in contacts])
    # the hand is held fixed: every contact lies on the left hand as the plan wrote it,
    # on the part it names, and not on the hand's mirror image
    hv, hf = read_mesh(out / row["hand_mesh"])
    labels = np.load(out / row["hand_labels"])
    hand = trimesh.Trimesh(hv, hf, process=False)
    mirror = trimesh.Trimesh(*mirror_left(hv, hf), process=False)
    _, on_hand, face = trimesh.proximity.closest_point(hand, points)
    _, on_mirror, _ = trimesh.proximity.closest_point(mirror, points)
    print(f"contacts {len(points)}: distance to the hand mm max {on_hand.max() * 1000:.2f}, "
          f"to its mirror image median {np.median(on_mirror) * 1000:.1f}")
    assert on_hand.max() < 0.004
    # on the hand, and nearer it than its mirror image (a planned grasp round the box's
    # centre is nearly symmetric, so its mirror image lies only millimetres away)
    assert np.median(on_mirror) > 2.0 * np.median(on_hand) and on_mirror.max() > 0.01
    parts = labels[hf[face, 0]]  # the nearest face's part (at a joint, neighbouring hulls overlap)
    assert np.mean(parts == np.array([c["part_id"] for c in contacts])) > 0.5
    # and on the user's box where the manifest places it, as it stands before it moves
    on_box = np.abs(trimesh.proximity.signed_distance(box, points))
    assert np.median(on_box) < 0.01


@pytest.mark.parametrize("args, cause", [(("--kinds", "power,firm"), "--kinds: firm"),
                                         (("--per-object", "0"), "--per-object: 0")])
def test_plan_with_a_bad_argument_is_one_line_exit_2(tmp_path, args, cause):
    result = _cli("plan", "--objects", str(BOX), "--out", str(tmp_path / "out"), *args)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and cause in lines[0], result.stderr
    assert not (tmp_path / "out").exists()

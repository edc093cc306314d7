"""``snakemake -j2 --config dataset=<root>``: each importer's fixture (GRAB, HO-3D,
DexYCB, OakInk, ARCTIC) imported and labelled end to end by a real Snakemake in a
subprocess (real CoACD, MuJoCo, Parquet), with the reduced sweep of CI's
.test/two-meshes config and the fake MANO of tests/dataset_fixtures.py as
hand.mano_path."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.dataset as ds
import pytest
import trimesh
import yaml

from dataset_fixtures import GRAB_EXPECTED, HO3D_OBJECT
from forcelabel.meshes import read_mesh
from projects import run_env

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
TWO_MESHES = yaml.safe_load((REPO / ".test" / "two-meshes" / "config.yaml").read_text())


def _snakemake(root: Path, *args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "snakemake", "-s", str(REPO / "Snakefile"), "-d", str(root / "wd"),
           "--configfile", str(root / "config.yaml"), *args]
    return subprocess.run(cmd, cwd=root, env=run_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          timeout=600)


def _project(root: Path, mano: Path | None) -> Path:
    config = {key: TWO_MESHES[key] for key in ("scene", "sweep", "shard")}
    config["results"] = str(root / "results")
    config["decompose"] = {"object": {"cache": str(root / "cache")}}
    if mano is not None:
        config["hand"] = {"mano_path": str(mano)}
    root.mkdir(parents=True, exist_ok=True)
    (root / "config.yaml").write_text(yaml.safe_dump(config))
    (root / "wd").mkdir(exist_ok=True)
    shutil.copy(REPO / "config.yaml", root / "wd" / "config.yaml")
    return root


def _labels_and_metrics(results: Path) -> tuple[str, str]:
    """The run's targets but the report (the GRAB run's test reads one): the labels' summary and
    the dataset's grasp metrics."""
    return str(results / "summary.md"), str(results / "metrics" / "dataset" / "summary.json")


#: the 3 mm contact margin, and rounding: a contact point lies this near its object's surface
ON_SURFACE_M = 0.0035


def _farthest_contact_m(results: Path, mesh_path: Path) -> float:
    """The farthest labelled contact point (the object's frame) from the mesh's surface, m."""
    mesh = trimesh.Trimesh(*read_mesh(mesh_path))
    points = np.array(ds.dataset(results / "labels" / "contacts").to_table(columns=["point_object"])
                      .column("point_object").to_pylist())
    return float(trimesh.proximity.closest_point(mesh, points)[1].max())


def _grasp_statuses(results: Path) -> list[str]:
    """The dataset's grasps' metric statuses, in the table's order."""
    metrics = ds.dataset(results / "metrics" / "dataset" / "grasps", format="parquet").to_table().to_pylist()
    return [m["status"] for m in metrics]


@pytest.fixture(scope="module")
def grab_run(grab_fixture, fake_mano, tmp_path_factory):
    root = _project(tmp_path_factory.mktemp("grab_run"), fake_mano)
    proc = _snakemake(root, "-j2", "--config", f"dataset={grab_fixture[0]}")
    assert proc.returncode == 0, proc.stdout[-6000:]
    return root, proc.stdout


def test_snakemake_labels_a_grab_root_end_to_end(grab_run):
    root, output = grab_run
    results = root / "results"
    samples = ds.dataset(results / "labels" / "samples").to_table().to_pylist()
    want = sorted(f"grab_s1_{stem}_{frame:05d}" for stem, frame, _ in GRAB_EXPECTED)
    assert sorted(s["sample_id"] for s in samples) == want
    assert all(s["status"] == "labelled" for s in samples), [s["failed_reason"] for s in samples]
    sides = {s["sample_id"]: (s["side"], s["mirrored"]) for s in samples}
    for stem, frame, side in GRAB_EXPECTED:
        assert sides[f"grab_s1_{stem}_{frame:05d}"] == (side, side == "left")
    assert all(s["n_contacts"] > 0 for s in samples)
    assert "- samples: 5; labelled 5, failed 0" in (results / "summary.md").read_text()
    assert "single-hand frames kept (every n-th): 5" in (results / "logs" / "import.log").read_text()
    assert (results / "import" / "manifest.skipped.tsv").read_text() == "source\tframe\treason\n"
    assert (results / "report" / "index.html").is_file()
    # the grasp metrics pose the MANO hands as the labeller did: every grasp scored
    metrics = ds.dataset(results / "metrics" / "dataset" / "grasps", format="parquet").to_table().to_pylist()
    assert sorted(m["sample_id"] for m in metrics) == want
    assert all(m["status"] == "scored" and m["sd_cm"] >= 0 for m in metrics), [m["failed_reason"] for m in metrics]


def test_labels_lie_on_the_objects_as_grab_placed_them(grab_run, grab_fixture):
    """Every contact point, left hands' too (simulated mirrored, written back), lies on
    the object in GRAB's own frame: within the 3 mm margin of its surface."""
    root, _ = grab_run
    contacts = ds.dataset(root / "results" / "labels" / "contacts").to_table().to_pylist()
    meshes = {}
    for name in ("toothpaste", "cylindermedium"):
        v, f = read_mesh(grab_fixture[0] / "tools" / "object_meshes" / "contact_meshes" / f"{name}.ply")
        meshes[name] = trimesh.Trimesh(v, f, process=False)
    for side in ("right", "left"):
        mine = [c for c in contacts if c["side"] == side]
        assert mine
        for obj in {c["object_id"] for c in mine}:
            points = np.array([c["point_object"] for c in mine if c["object_id"] == obj])
            _, dist, _ = trimesh.proximity.closest_point(meshes[obj], points)
            assert dist.max() < ON_SURFACE_M, (side, obj, dist.max())


def test_stable_samples_hold_their_object_against_gravity(grab_run):
    """Where the sweep found a hold, the hand's labelled forces carry the 1 kg object's
    weight: their sum is m g (within 2 %), in GRAB's frame, left hands included."""
    root, _ = grab_run
    samples = ds.dataset(root / "results" / "labels" / "samples").to_table().to_pylist()
    contacts = ds.dataset(root / "results" / "labels" / "contacts").to_table().to_pylist()
    stable = [s for s in samples if s["stable"]]
    assert {s["side"] for s in stable} == {"right", "left"}
    for s in stable:
        force = np.sum([c["force_world"] for c in contacts if c["sample_id"] == s["sample_id"]], axis=0)
        assert np.linalg.norm(force - [0.0, 0.0, 9.81]) < 0.02 * 9.81, (s["sample_id"], force)


def test_a_grab_root_without_mano_stops_before_any_job(grab_fixture, tmp_path):
    root = _project(tmp_path, None)
    proc = _snakemake(root, "-n", "--config", f"dataset={grab_fixture[0]}")
    assert proc.returncode != 0
    assert "is a grab root: set hand.mano_path" in proc.stdout


def test_an_ho3d_root_is_imported_and_labelled_by_the_workflow(ho3d_fixture, fake_mano, tmp_path):
    """`snakemake -j2 --config dataset=<HO-3D root>` with `import.ho3d.ycb_path`: the
    import rule, then the labelling rules every dataset goes through; the two annotated
    frames labelled and scored, their contact points (the object's frame) within the
    3 mm margin of the YCB model; without the YCB folder the run stops before any job."""
    root = _project(tmp_path, fake_mano)
    config = yaml.safe_load((root / "config.yaml").read_text())
    config["import"] = {"ho3d": {"ycb_path": str(ho3d_fixture[1])}}
    (root / "config.yaml").write_text(yaml.safe_dump(config))
    target = str(root / "results" / "manifest.parquet")  # the prepared manifest: import, then prepare
    proc = _snakemake(root, "-n", "-p", target, "--config", f"dataset={ho3d_fixture[0]}")
    assert proc.returncode == 0, proc.stdout[-4000:]
    assert re.search(r"^Job \d+: import_dataset: ", proc.stdout, re.M), proc.stdout
    assert re.search(r"^Job \d+: prepare_manifest: ", proc.stdout, re.M), proc.stdout
    assert f"forcelabel import ho3d --root {ho3d_fixture[0]} --mano {fake_mano} --ycb {ho3d_fixture[1]}" in proc.stdout
    results = root / "results"
    proc = _snakemake(root, "-j2", *_labels_and_metrics(results), "--config", f"dataset={ho3d_fixture[0]}")
    assert proc.returncode == 0, proc.stdout[-6000:]
    samples = ds.dataset(results / "labels" / "samples").to_table().to_pylist()
    assert sorted(s["sample_id"] for s in samples) == ["ho3d_train_MC1_0000", "ho3d_train_MC1_0002"]
    assert all(s["status"] == "labelled" and s["n_contacts"] > 0 for s in samples), [
        s["failed_reason"] for s in samples]
    assert _farthest_contact_m(results, ho3d_fixture[1] / "models" / HO3D_OBJECT / "textured_simple.obj") < ON_SURFACE_M
    assert _grasp_statuses(results) == ["scored", "scored"]
    del config["import"]
    (root / "config.yaml").write_text(yaml.safe_dump(config))
    proc = _snakemake(root, "-n", "--config", f"dataset={ho3d_fixture[0]}")
    assert proc.returncode != 0 and "is an HO-3D root: set import.ho3d.ycb_path" in proc.stdout


def test_snakemake_labels_a_dexycb_root_end_to_end(dexycb_fixture, tmp_path):
    """`snakemake -j2 --config dataset=<DexYCB root>`: each sequence's grasp frame
    imported (the fixture's PCA basis, the subject's betas, gravity from the AprilTag),
    labelled, the left hand simulated mirrored, every grasp scored; every contact point
    (the object's frame) within the 3 mm margin of the grasped can's surface."""
    from forcelabel.datasets.manifest import read_manifest

    root, mano, _ = dexycb_fixture
    project = _project(tmp_path, mano)
    results = project / "results"
    proc = _snakemake(project, "-j2", *_labels_and_metrics(results), "--config", f"dataset={root}")
    assert proc.returncode == 0, proc.stdout[-6000:]
    samples = ds.dataset(results / "labels" / "samples").to_table().to_pylist()
    assert sorted((s["side"], s["mirrored"], s["status"]) for s in samples) == [
        ("left", True, "labelled"), ("right", False, "labelled")], [s["failed_reason"] for s in samples]
    assert all(s["n_contacts"] > 0 for s in samples)
    manifest = {s.sample_id: s for s in read_manifest(results / "import" / "manifest.parquet")}
    contacts = ds.dataset(results / "labels" / "contacts").to_table(
        columns=["sample_id", "point_object"]).to_pylist()
    for sample_id, sample in manifest.items():
        mesh = trimesh.Trimesh(*read_mesh(sample.object_mesh))
        points = np.array([c["point_object"] for c in contacts if c["sample_id"] == sample_id])
        assert len(points) and trimesh.proximity.closest_point(mesh, points)[1].max() < ON_SURFACE_M, sample_id
    assert sorted(_grasp_statuses(results)) == ["scored", "scored"]


def test_snakemake_labels_an_oakink_root_end_to_end(oakink_fixture, tmp_path):
    """`snakemake -j2 --config dataset=<OakInk root>`: OakInk-Image's two readable frames
    and OakInk-Shape's readable grasp imported (the damaged ones skipped, listed),
    labelled and scored; their contact points (the object's frame) within the 3 mm
    margin of the object's surface."""
    root, mano, _ = oakink_fixture
    project = _project(tmp_path, mano)
    results = project / "results"
    proc = _snakemake(project, "-j2", *_labels_and_metrics(results), "--config", f"dataset={root}")
    assert proc.returncode == 0, proc.stdout[-6000:]
    samples = ds.dataset(results / "labels" / "samples").to_table().to_pylist()
    assert len(samples) == 3 and all(s["status"] == "labelled" and s["n_contacts"] > 0 for s in samples), [
        s["failed_reason"] for s in samples]
    assert sum(s["sample_id"].startswith("oakink_image_") for s in samples) == 2
    assert len((results / "import" / "manifest.skipped.tsv").read_text().splitlines()) == 3
    assert _farthest_contact_m(results, next((root / "shape" / "OakInkObjectsV2").glob("*/align/*.obj"))) < ON_SURFACE_M
    assert _grasp_statuses(results) == ["scored"] * 3


def test_snakemake_labels_an_arctic_root_end_to_end(arctic_fixture, fake_mano, tmp_path):
    """`snakemake -j2 --config dataset=<ARCTIC arctic_data/data>`: the single-hand frames
    imported with the box frozen at its articulation (its mesh written beside the
    manifest), labelled and scored; contact points (the object's frame) within the 3 mm
    margin of the frozen mesh."""
    root, _ = arctic_fixture
    project = _project(tmp_path, fake_mano)
    config = yaml.safe_load((project / "config.yaml").read_text())
    config["import"] = {"arctic": {"frame_stride": 2}}
    (project / "config.yaml").write_text(yaml.safe_dump(config))
    results = project / "results"
    proc = _snakemake(project, "-j2", *_labels_and_metrics(results), "--config", f"dataset={root}")
    assert proc.returncode == 0, proc.stdout[-6000:]
    samples = ds.dataset(results / "labels" / "samples").to_table().to_pylist()
    assert sorted(s["sample_id"] for s in samples) == ["arctic_s01_box_grab_01_00010_right",
                                                       "arctic_s01_box_grab_01_00012_right"]
    reasons = [s["failed_reason"] for s in samples]
    assert all(s["status"] == "labelled" and s["n_contacts"] > 0 for s in samples), reasons
    assert _farthest_contact_m(results, results / "import" / "objects" / "box_+11.0deg.ply") < ON_SURFACE_M
    assert _grasp_statuses(results) == ["scored", "scored"]

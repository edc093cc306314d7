"""The Python API (``forcelabel.label_sample``) gives the pipeline's label, bit for bit.

A two-row dataset (a grasp of CI's can, and a row whose hand mesh is missing) is
labelled once by real Snakemake in a subprocess; the API then labels the same rows,
from the manifest and from the mesh files alone, with the same config.
"""

from __future__ import annotations

import csv
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest
import yaml

import forcelabel
from forcelabel.config import load_settings
from forcelabel.tables import parquet_bytes

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / ".test" / "two-meshes" / "data"
SAMPLE = "can_power"
MISSING = "can_missing"


def _rows() -> list[dict]:
    with open(DATA / "manifest.tsv", newline="") as fh:
        rows = {r["sample_id"]: r for r in csv.DictReader(fh, delimiter="\t")}
    broken = dict(rows[SAMPLE], sample_id=MISSING, hand_mesh="hands/no_such_hand.ply")
    return [rows[SAMPLE], broken]


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    """(data folder, the run's settings, its samples table, its contacts shard's path)."""
    root = tmp_path_factory.mktemp("api")
    data = root / "data"
    shutil.copytree(DATA, data)
    rows = _rows()
    with open(data / "manifest.tsv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]), delimiter="\t", lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    test = yaml.safe_load((REPO / ".test" / "two-meshes" / "config.yaml").read_text())
    test.update(dataset=str(data / "manifest.tsv"), results=str(root / "results"), execution={"jobs": "shard"})
    test["decompose"] = {"object": {"cache": str(root / "cache")}}
    (root / "config.yaml").write_text(yaml.safe_dump(test))
    results = root / "results"
    targets = [str(results / "labels" / kind / "part-00000.parquet") for kind in ("samples", "contacts")]
    proc = subprocess.run(
        [sys.executable, "-m", "snakemake", "-s", str(REPO / "Snakefile"), "-d", str(root / "work"),
         "--configfile", str(root / "config.yaml"), "-j2", *targets],
        cwd=root, env={**os.environ, "PATH": os.pathsep.join([str(Path(sys.executable).parent), os.environ["PATH"]])},
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=900,
    )
    assert proc.returncode == 0, proc.stdout[-6000:]
    # the settings the run used: the repository's config.yaml under the test's
    settings = load_settings(REPO / "config.yaml").updated(test)
    return data, settings, pq.read_table(targets[0]), Path(targets[1])


def _pipeline(samples, contacts_shard: Path, sample_id):
    """The pipeline's row of ``sample_id`` and its contacts shard's bytes (the shard
    holds that sample's contacts only: the other row is a failed one)."""
    row = samples.filter(pc.equal(samples["sample_id"], sample_id)).to_pylist()
    assert len(row) == 1
    return row[0], contacts_shard.read_bytes()


def test_label_sample_of_a_manifest_row_is_the_pipelines(project, tmp_path):
    data, settings, samples, contacts = project
    row, table = _pipeline(samples, contacts, SAMPLE)
    assert row["status"] == "labelled" and row["n_contacts"] > 0  # a real label, not two empty ones
    label = forcelabel.label_sample(manifest=data / "manifest.tsv", sample_id=SAMPLE, config=settings,
                                    results=tmp_path / "results")
    assert label.sample == row
    assert parquet_bytes(label.contacts) == table  # the shard's very bytes
    # the kept scene is the one `forcelabel view` opens: the labelled dampratio in it
    assert (label.scene / "scene.xml").is_file()


def test_label_sample_of_mesh_files_is_the_pipelines(project):
    data, settings, samples, contacts = project
    row, table = _pipeline(samples, contacts, SAMPLE)
    label = forcelabel.label_sample(
        hand_mesh=data / "hands" / f"{SAMPLE}.ply", hand_labels=data / "hands" / "hand.labels.txt",
        object_mesh=data / "objects" / "can.ply", object_position=(0, 0, 0), object_quaternion=(1, 0, 0, 0),
        sample_id=SAMPLE, object_id="can", config=settings,
    )
    assert label.sample == row
    assert parquet_bytes(label.contacts) == table
    assert label.scene is None  # nothing kept


def test_a_sample_that_cannot_be_labelled_gives_the_pipelines_failed_row(project):
    data, settings, samples, contacts = project
    row, _ = _pipeline(samples, contacts, MISSING)
    assert row["status"] == "failed" and "no_such_hand.ply" in row["failed_reason"]
    label = forcelabel.label_sample(manifest=data / "manifest.tsv", sample_id=MISSING, config=settings)
    assert label.sample == row
    assert label.contacts.num_rows == 0
    written = pq.read_schema(contacts)
    assert label.contacts.schema.equals(written) and label.contacts.schema.metadata == written.metadata


def test_label_sample_names_what_is_missing(project):
    data, settings, _, _ = project
    with pytest.raises(ValueError, match="no sample 'nope'"):
        forcelabel.label_sample(manifest=data / "manifest.tsv", sample_id="nope", config=settings)
    with pytest.raises(ValueError, match="hand_mesh"):
        forcelabel.label_sample(object_mesh=data / "objects" / "can.ply")

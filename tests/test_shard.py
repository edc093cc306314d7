"""The shard tables and the run summary, from hand-made labels (no simulation)."""

import numpy as np
import pyarrow.dataset as ds
import pyarrow.parquet as pq
import pytest

from forcelabel.config import Settings, default_settings
from forcelabel.failures import Failure
from forcelabel.labelling.shard import CONTACTS_SCHEMA, SampleRecord, tables
from forcelabel.labelling.summary import run_summary
from forcelabel.tables import write_table
from helpers import label_arrays


@pytest.fixture
def settings() -> Settings:
    """The complete default settings (docs/method.md's values)."""
    return default_settings()


def _label(n_contacts, displacement, settings):
    rng = np.random.default_rng(n_contacts)
    frame = np.stack([np.eye(3)] * n_contacts)
    force = np.abs(rng.normal(size=(n_contacts, 3)))
    return label_arrays(**{
        "dampratio": np.array(1.5),
        "displacement": np.array([0.0, 0.0, -displacement]),
        "displacement_norm": np.array(displacement),
        "label_frame": np.array(7),
        "label_time": np.array(7 * settings.scene.timestep_s),
        "stable": np.array(displacement < settings.label.d_th_m),
        "weight": np.array(min(1.0, 0.05 / displacement)),
        "coarse_dampratios": np.array([0.5, 1.0, 2.0]),
        "coarse_displacements": np.array([0.3, 0.1, np.inf]),
        "fine_dampratios": np.array([0.6, 0.8]),
        "fine_displacements": np.array([0.2, 0.1]),
        "point_world": rng.normal(size=(n_contacts, 3)),
        "point_object": rng.normal(size=(n_contacts, 3)),
        "frame": frame,
        "force_local": force,
        "force_world": force,
        "part": np.arange(n_contacts) % 16,
        "dist": -np.full(n_contacts, 1e-3),
    })


def _shard(settings):
    records = [SampleRecord("a", "mug", "right"), SampleRecord("b", "mug", "left"), SampleRecord("c", "box", "right")]
    fell = _label(2, 3.6, settings)
    fell.update(dampratio=np.array(0.8), dampratio_at_edge=np.array(True))  # the greatest candidate
    labels = [_label(3, 0.01, settings), {}, fell]
    failures = [None, Failure("decompose_hand", "file not found: b.ply"), None]
    return tables(records, labels, failures, settings)


def test_tables_rows_and_columns(settings):
    samples, contacts = _shard(settings)
    rows = samples.to_pydict()
    assert rows["sample_id"] == ["a", "b", "c"]
    assert rows["status"] == ["labelled", "failed", "labelled"]
    assert rows["failed_stage"] == [None, "decompose_hand", None]
    assert rows["stable"] == [True, None, False]
    assert rows["n_contacts"] == [3, 0, 2]
    cols = contacts.to_pydict()
    assert cols["sample_id"] == ["a"] * 3 + ["c"] * 2
    assert cols["contact_index"] == [0, 1, 2, 0, 1]
    assert cols["normal_force"] == [f[0] for f in cols["f_local"]]
    assert contacts.schema.field("point_world").metadata[b"unit"] == b"m"
    assert contacts.schema.field("f_local").metadata[b"unit"] == b"N"
    assert contacts.schema.metadata[b"forcelabel.table"] == b"contacts"
    assert contacts.schema.remove_metadata().equals(CONTACTS_SCHEMA.remove_metadata())


def test_written_shards_are_reproducible_and_summarised(tmp_path, settings):
    for run in ("one", "two"):
        samples, contacts = _shard(settings)
        write_table(tmp_path / run / "samples" / "part-00000.parquet", samples)
        write_table(tmp_path / run / "contacts" / "part-00000.parquet", contacts)
    for table in ("samples", "contacts"):
        one = (tmp_path / "one" / table / "part-00000.parquet").read_bytes()
        assert one == (tmp_path / "two" / table / "part-00000.parquet").read_bytes()
    assert pq.read_table(tmp_path / "one" / "samples").num_rows == 3
    stray = tmp_path / "one" / "samples" / "part-00009.parquet"
    stray.write_bytes((tmp_path / "one" / "samples" / "part-00000.parquet").read_bytes())
    text = run_summary(
        [tmp_path / "one" / "samples" / "part-00000.parquet"],
        [tmp_path / "one" / "contacts" / "part-00000.parquet"],
        tmp_path / "summary.md",
        report="results/report/index.html",
    )
    assert "samples: 3; labelled 2, failed 1" in text
    # it ends with what to look at: the flagged counts, then the report
    *_, stray_line, flagged, report = text.splitlines()
    assert flagged == ("- flagged: 0 labelled with no contacts; 1 with r at the top of the range, 0 at the bottom; "
                       "0 with label-sanity flags; 1 failed (decompose_hand 1)")
    assert report == "- report: results/report/index.html (open it in a browser)"
    assert stray_line.startswith("- WARNING: files in the labels folders")
    assert "stable: 1 of 2 labelled (50.0 %)" in text
    assert "1 x decompose_hand: file not found: b.ply" in text
    assert "contact labels: 5" in text
    assert "damping ratio at the edge of the searched range: 1 of 2 (1 at the top, 0 at the bottom" in text
    assert str(stray) in text  # a leftover shard is named
    assert ds.dataset(tmp_path / "one" / "contacts").count_rows() == 5


def test_the_flagged_line_counts_each_kind():
    from forcelabel.labelling.summary import flagged_line

    samples = {
        "status": ["labelled", "labelled", "labelled", "failed", "failed", "failed"],
        "n_contacts": [0, 7, 0, 0, 0, 0],
        "dampratio_at_edge": [True, True, False, None, None, None],
        "dampratio": [10.0, 0.001, 1.0, 0.0, 0.0, 0.0],
        "fine_dampratios": [[1.0, 10.0], [0.001, 0.01], [0.5, 2.0], [], [], []],
        "flagged": [False, True, True, None, None, None],
        "failed_stage": [None, None, None, "sweep", "manifest", "sweep"],
    }
    assert flagged_line(samples) == (
        "- flagged: 2 labelled with no contacts; 1 with r at the top of the range, 1 at the bottom; "
        "2 with label-sanity flags; 3 failed (manifest 1, sweep 2)"
    )

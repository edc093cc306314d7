"""Bad input through the real workflow (.test/two-meshes and faulty rows beside it):
every bad input costs its own sample alone, a changed input is relabelled, and two
runs sharing a CoACD cache decompose each object once. Real Snakemake in
subprocesses, real CoACD, MuJoCo and Parquet (docs/failures.md).

One clean reference run of the six samples, then the faulty dataset (two of those six
and a faulty row per kind of fault) run twice at once, in the per-stage mode
(``execution.jobs: sample``, up to the summary) and the default shard mode (the whole
run: its grasp metrics and report too), sharing one fresh CoACD cache. In each, every
faulty sample has its failed row (stage and reason), and every clean sample's row is
byte-identical to the reference's. Then, in both projects, a corrupt object mesh is
repaired in place and a hand mesh is moved 1 cm in place, ``forcelabel retry`` and
Snakemake run again (up to the summary): the repaired sample is labelled, the moved
hand relabelled (as a fresh run labels it), and nothing else.
"""

from __future__ import annotations

import csv
import io
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest
import trimesh
import yaml

from projects import (
    LABEL_COLUMNS,
    MANIFEST,
    MANIFEST_NAME,
    PER_SHARD,
    RUN_TIMEOUT_S,
    SAMPLE_IDS,
    TEST_DATA,
    Project,
    executed_jobs,
    forcelabel_retry,
    make_project,
    mtimes,
    read_table,
    run_env,
    stray_files,
)

pytestmark = pytest.mark.slow

#: Faulty sample -> (its failed stage, what its reason says).
FAULTS = {
    "lost_box": ("decompose_object", "file not found: {data}/objects/lost.ply"),  # 1
    "mended_box": ("decompose_object", "unreadable mesh"),  # 2 (repaired in place later)
    "bad_quat": ("manifest", "manifest row 5, obj_qw: quaternion (obj_qw, obj_qx, obj_qy, obj_qz) is not a "
                 "unit quaternion: norm 1.00499"),  # 9
    "twin_can": ("manifest", "manifest row 6, object_mesh: object id 'can' names a different mesh than on "
                 "row 1 ({data}/objects/can.ply"),  # 9
    "torus": ("decompose_object", "CoACD ran past its 0.4 s time limit (decompose.object.timeout_s, "
              "CPU seconds) on {data}/objects/torus.ply"),  # 4, 10
    "huge": ("decompose_object", "the mesh has 20480 faces, more than decompose.object.max_faces = 10000: "
             "simplify it first"),  # 9
    "open_box": ("decompose_object", "CoACD ran past its 0.4 s time limit"),  # 9 (and a warning)
}
#: Labelled samples whose labels the sanity checks must flag (item 8).
FLAGGED = {
    "deep_box": {"penetration", "hull_penetration"},  # the hand 3 cm inside the box
    "mm_box": {"object_scale", "penetration", "hull_penetration"},  # the box in millimetres
}
#: The moved hand's twin: can_power's hand moved 1 cm, from the start (a fresh run's label).
MOVED, MOVED_TWIN = "can_power", "moved_can"
#: The clean samples beside the faulty ones (a grasp of each object, rows 1 and 2):
#: their rows must be the reference run's, byte for byte.
CLEAN = ("can_power", "box_power")
#: The faulty run's settings: a fractional CoACD time limit, a small size limit.
FAULTY_CONFIG = "decompose:\n  object: {timeout_s: 0.4, max_faces: 10000}\n"


# ----------------------------------------------------------------------------- helpers


def faulty_data(root: Path) -> Path:
    """The two-meshes data, a faulty row per kind of fault, two rows the sanity
    checks flag and the moved hand's twin, under ``root/data``."""
    from forcelabel.meshes import read_mesh

    data = root / "data"
    shutil.copytree(TEST_DATA, data)
    hands, objects = data / "hands", data / "objects"
    v, f = read_mesh(hands / f"{MOVED}.ply")
    trimesh.Trimesh(v + [0.01, 0.0, 0.0], f, process=False).export(hands / f"{MOVED}_moved.ply")
    trimesh.creation.torus(0.05, 0.015).export(objects / "torus.ply")  # CoACD: seconds, not 0.4 s
    trimesh.creation.icosphere(subdivisions=5, radius=0.05).export(objects / "huge.ply")  # 20480 faces
    bv, bf = read_mesh(objects / "box.ply")
    trimesh.Trimesh(bv, bf[1:], process=False).export(objects / "open.ply")  # a face missing
    trimesh.Trimesh(bv * 1000.0, bf, process=False).export(objects / "box_mm.ply")
    (objects / "mended.ply").write_bytes(np.random.default_rng(1).bytes(4096))
    box_power = dict(MANIFEST[SAMPLE_IDS.index("box_power")])

    def row(sample_id, **values):
        return {**box_power, "sample_id": sample_id, **values}

    rows = [dict(r) for r in MANIFEST if r["sample_id"] in CLEAN] + [
        row("lost_box", object_id="lost", object_mesh="objects/lost.ply"),
        row("mended_box", object_id="mended", object_mesh="objects/mended.ply"),
        row("bad_quat", obj_qx="0.1"),
        row("twin_can", object_id="can"),
        row("torus", object_id="torus", object_mesh="objects/torus.ply"),
        row("huge", object_id="huge", object_mesh="objects/huge.ply"),
        row("open_box", object_id="open", object_mesh="objects/open.ply"),
        row("deep_box", obj_x="0.03"),
        row("mm_box", object_id="box_mm", object_mesh="objects/box_mm.ply"),
        {**MANIFEST[SAMPLE_IDS.index(MOVED)], "sample_id": MOVED_TWIN, "hand_mesh": f"hands/{MOVED}_moved.ply"},
    ]
    with open(data / MANIFEST_NAME, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(MANIFEST[0]), delimiter="\t", lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
    return data


def row_bytes(results: Path) -> dict[str, bytes]:
    """Sample id -> the bytes (Arrow IPC) of its samples row and its contact rows."""
    samples, contacts = read_table(results, "samples"), read_table(results, "contacts")
    out = {}
    for sample_id in samples.column("sample_id").to_pylist():
        buf = io.BytesIO()
        for table in (samples, contacts):
            mine = table.filter(pc.equal(table["sample_id"], sample_id)).combine_chunks()
            with pa.ipc.new_stream(buf, mine.schema) as writer:
                writer.write_table(mine)
        out[sample_id] = buf.getvalue()
    return out


def label_of(results: Path, sample_id: str) -> tuple[dict, list[dict]]:
    """A sample's label without its ids: its samples row and its contacts (exact values)."""
    ids = ("sample_id", "object_id")
    (row,) = [r for r in read_table(results, "samples").to_pylist() if r["sample_id"] == sample_id]
    contacts = [r for r in read_table(results, "contacts").to_pylist() if r["sample_id"] == sample_id]
    strip = lambda r: {k: v for k, v in r.items() if k not in ids}  # noqa: E731
    return strip(row), [strip(c) for c in contacts]


@dataclass
class Run:
    """A project and what its first run left: outputs, rows, logs, label-file mtimes."""

    project: Project
    mode: str
    data: Path
    extra: Path
    output: str = ""
    rows: dict = field(default_factory=dict)
    bytes: dict = field(default_factory=dict)
    object_logs: str = ""
    shard_logs: str = ""
    label_mtimes: dict = field(default_factory=dict)

    def command(self, *args: str, targets: tuple[str, ...] | None = None) -> list[str]:
        """Snakemake with ``args`` and the faulty config, up to ``targets`` (files in
        the results; None: this mode's :data:`TARGETS`)."""
        names = TARGETS[self.mode] if targets is None else targets
        return self.project.command(*args, *(str(self.project.results / n) for n in names), configfiles=(self.extra,))


#: What each mode's runs make: the per-stage mode the labels (its grasp metrics and
#: report are the shard mode's code), the shard mode everything.
TARGETS = {"sample": ("summary.md",), "shard": ()}


def faulty_run(root: Path, mode: str, cache: Path) -> Run:
    data = faulty_data(root)
    project = make_project(root, data=data, cache=cache)
    extra = root / "faulty.yaml"
    extra.write_text(FAULTY_CONFIG + f"execution:\n  jobs: {mode}\n")
    return Run(project, mode, data, extra)


def record(run: Run, output: str) -> None:
    results = run.project.results
    run.output = output
    run.rows = {r["sample_id"]: r for r in read_table(results, "samples").to_pylist()}
    run.bytes = row_bytes(results)
    run.object_logs = run.project.logs("decompose_object")
    run.shard_logs = run.project.logs("label_shard")
    run.label_mtimes = mtimes(sorted((results / "work" / "labels").glob("*.npz")))


# ---------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def reference(two_meshes_run) -> Project:
    """The clean run of the six two-meshes samples (shared: fixtures.two_meshes_run)."""
    return two_meshes_run


@pytest.fixture(scope="module")
def faulty(tmp_path_factory, reference) -> dict[str, Run]:
    """The faulty dataset in both modes, run at the same time, one fresh cache."""
    cache = tmp_path_factory.mktemp("shared") / "cache"
    runs = {mode: faulty_run(tmp_path_factory.mktemp(f"faulty-{mode}"), mode, cache) for mode in ("sample", "shard")}
    procs = {
        mode: subprocess.Popen(
            run.command("-j2"), cwd=run.project.root, env=run_env(),
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )
        for mode, run in runs.items()
    }
    for mode, proc in procs.items():
        output, _ = proc.communicate(timeout=2 * RUN_TIMEOUT_S)
        assert proc.returncode == 0, f"{mode}:\n{output[-6000:]}"
        record(runs[mode], output)
    return runs


@pytest.fixture(scope="module")
def repaired(faulty) -> dict[str, tuple[Run, str, str]]:
    """After the first runs: the corrupt object mesh repaired in place (the box's
    bytes), the moved hand's mesh moved in place, `forcelabel retry`, Snakemake again up
    to the summary. Mode -> (run, retry's output, the second run's output)."""
    retries, procs = {}, {}
    for mode, run in faulty.items():
        objects, hands = run.data / "objects", run.data / "hands"
        shutil.copy(objects / "box.ply", objects / "mended.ply")
        shutil.copy(hands / f"{MOVED}_moved.ply", hands / f"{MOVED}.ply")
        retries[mode] = forcelabel_retry(run.project.results)
        assert retries[mode].returncode == 0, retries[mode].stdout
        procs[mode] = subprocess.Popen(  # both at once, as the first runs
            run.command("-j2", targets=("summary.md",)), cwd=run.project.root, env=run_env(),
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )
    out = {}
    for mode, proc in procs.items():
        again, _ = proc.communicate(timeout=RUN_TIMEOUT_S)
        assert proc.returncode == 0, f"{mode}:\n{again[-6000:]}"
        out[mode] = (faulty[mode], retries[mode].stdout, again)
    return out


# ------------------------------------------------------------------------------- tests


@pytest.mark.parametrize("mode", ["sample", "shard"])
def test_each_bad_input_fails_its_sample_alone(reference, faulty, mode):
    """Items 1, 4, 9: a missing object mesh, a corrupt one, a bad quaternion, an object
    id naming a second mesh, CoACD past a fractional time limit, a mesh too large, an
    open mesh: each is its sample's failed row, stage and reason; every clean sample's
    row is the reference's, byte for byte."""
    run = faulty[mode]
    data = str(run.data)
    for sample_id, (stage, reason) in FAULTS.items():
        row = run.rows[sample_id]
        assert row["status"] == "failed", (sample_id, row)
        assert row["failed_stage"] == stage, (sample_id, row["failed_stage"], row["failed_reason"])
        assert reason.format(data=data) in row["failed_reason"], (sample_id, row["failed_reason"])
        assert all(row[name] is None for name in LABEL_COLUMNS) and row["n_contacts"] == 0
        assert row["flags"] is None and row["flagged"] is None
    assert "give each object mesh its own object id" in run.rows["twin_can"]["failed_reason"]
    reference_bytes = row_bytes(reference.results)
    for sample_id in CLEAN:
        assert run.bytes[sample_id] == reference_bytes[sample_id], sample_id
    assert [r for r in run.rows.values() if r["status"] == "labelled"] == [
        run.rows[s] for s in [*CLEAN, *FLAGGED, MOVED_TWIN]
    ]
    # (the clean rows show that the box and the can, 0.07 CPU s of CoACD, passed the 0.4 s
    # limit: rounded to 0, as a Snakemake resource once was, it failed every object)
    # the open mesh was named in its log before CoACD rebuilt it
    assert "open.ply is not a closed surface (3 open edges after merging its vertices)" in run.object_logs
    # the run said which rows its manifest fails before any job
    assert "2 manifest row(s) cannot be labelled and will be failed rows" in run.output
    assert "bad_quat, twin_can" in run.output
    summary = (run.project.results / "summary.md").read_text()
    assert "- samples: 12; labelled 5, failed 7" in summary
    assert stray_files(run.project.results) == []


def test_the_grasp_metrics_score_around_the_failed_samples(faulty):
    """A failed sample is a failed metrics row, the box in mm is scored without its voxel
    IV (too large to voxelise), and the run goes on (the whole run, shard mode)."""
    import pyarrow.dataset as ds

    run = faulty["shard"]
    metrics = {r["sample_id"]: r for r in ds.dataset(run.project.results / "metrics" / "dataset" / "grasps",
                                                     format="parquet").to_table().to_pylist()}
    assert sorted(metrics) == sorted(run.rows)
    assert {s for s, r in metrics.items() if r["status"] != "scored"} == set(FAULTS)
    assert metrics["mm_box"]["iv_voxel_cm3"] is None and "no voxel IV" in metrics["mm_box"]["notes"]


@pytest.mark.parametrize("mode", ["sample", "shard"])
def test_validate_reports_what_the_run_fails(faulty, mode):
    """The same causes from `forcelabel validate` as the run's failed rows (the object
    id naming two meshes, the quaternion, the missing and the corrupt meshes), and the
    open and the too-large meshes as warnings."""
    run = faulty[mode]
    proc = subprocess.run(
        [str(Path(sys.executable).parent / "forcelabel"), "validate", str(run.data / MANIFEST_NAME),
         "--config", str(_merged_config(run))],
        env=run_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, timeout=120,
    )
    assert proc.returncode != 0
    text = proc.stderr
    for sample_id in ("bad_quat", "twin_can"):
        cause = run.rows[sample_id]["failed_reason"].split(": ", 1)[1]  # after "manifest row N, column"
        assert cause in text, (sample_id, cause, text)
    assert f"(sample lost_box) object_mesh: file not found: {run.data}/objects/lost.ply" in text
    assert "(sample mended_box) object_mesh: unreadable mesh" in text
    assert "WARNING LINE 10 (sample open_box) object_mesh: not a closed surface (3 open edges)" in text
    assert "WARNING LINE 9 (sample huge) object_mesh: 20480 faces, more than decompose.object.max_faces = 10000" in text


def _merged_config(run: Run) -> Path:
    config = yaml.safe_load(run.project.config.read_text())
    config.update(yaml.safe_load(run.extra.read_text()))
    path = run.project.root / "merged.yaml"
    path.write_text(yaml.safe_dump(config))
    return path


@pytest.mark.parametrize("mode", ["sample", "shard"])
def test_sanity_flags_mark_wrong_labels_for_training_to_drop(faulty, mode):
    """Item 8: a hand 3 cm inside its box and a box in millimetres are labelled (the
    one in mm even 'stable') but flagged; the summary names them."""
    run = faulty[mode]
    for sample_id, expected in FLAGGED.items():
        row = run.rows[sample_id]
        assert row["status"] == "labelled" and row["flagged"] is True
        assert expected <= set(row["flags"]), (sample_id, row["flags"])
    # the box is axis-aligned: a hand vertex's depth inside it is its least distance to a face
    from forcelabel.meshes import read_mesh

    box, _ = read_mesh(run.data / "objects" / "box.ply")
    hand, _ = read_mesh(run.data / "hands" / "box_power.ply")
    for sample_id, shift in (("box_power", 0.0), ("deep_box", 0.03)):
        centre = (box.min(axis=0) + box.max(axis=0)) / 2 + [shift, 0.0, 0.0]
        depth = np.ptp(box, axis=0) / 2 - np.abs(hand - centre)
        assert run.rows[sample_id]["penetration"] == pytest.approx(np.maximum(depth.min(axis=1), 0).max(), abs=1e-9)
    assert run.rows["deep_box"]["penetration"] > 0.01 > run.rows["box_power"]["penetration"]
    assert run.rows["mm_box"]["object_size"] == pytest.approx(130.0)  # metres: 0.13 m in mm
    assert run.rows["mm_box"]["stable"] is True  # what made it a wrong label with no warning
    for sample_id in CLEAN:
        row = run.rows[sample_id]
        assert row["penetration"] < 0.01 and row["object_size"] == pytest.approx(0.12 if "can" in sample_id else 0.13)
        assert row["flagged"] == bool(row["flags"])
    flagged = sorted(s for s, r in run.rows.items() if r["flagged"])
    summary = (run.project.results / "summary.md").read_text()
    assert f"- label-sanity flags: {len(flagged)} of 5 labelled" in summary
    assert ", ".join(s for s in run.rows if run.rows[s]["flagged"]) in summary


def test_the_report_names_the_flagged_samples(faulty):
    """The report counts and lists the samples the sanity checks flag (shard mode: the
    whole run)."""
    import json

    run = faulty["shard"]
    flagged = sorted(s for s, r in run.rows.items() if r["flagged"])
    stats = json.loads((run.project.results / "report" / "statistics.json").read_text())
    assert stats["n_flagged"] == len(flagged)
    assert sorted(f["sample_id"] for f in stats["flagged_samples"]) == flagged
    assert 'id="n-flagged"' in (run.project.results / "report" / "index.html").read_text()


def test_two_runs_sharing_a_cache_decompose_each_object_once(faulty):
    """Item 7: the two faulty runs ran at once through one fresh cache: each object that
    CoACD decomposes was decomposed once in all, the other run took the cache entry.
    (The time-limited ones are not cached: a failure is retried, by either run.)"""
    import re

    logs = faulty["sample"].object_logs + faulty["shard"].object_logs
    ran = re.findall(r"CoACD run for object key (\S+)", logs)
    hits = re.findall(r"cache hit for object key (\S+)", logs)
    # the can, the box and the box in millimetres
    assert len(ran) == len(set(ran)) == 3, logs
    assert sorted(hits) == sorted(ran), logs
    cache = faulty["sample"].project.cache
    assert sorted(p.name.removesuffix(".npz") for p in cache.glob("*.npz")) == sorted(ran)
    assert not [p for p in cache.rglob("*") if ".tmp" in p.name]


@pytest.mark.parametrize("mode", ["sample", "shard"])
def test_repaired_object_and_moved_hand_are_relabelled_alone(reference, faulty, repaired, mode):
    """Items 2 and 3: a corrupt object mesh repaired in place is labelled after retry
    (the prepared manifest takes its new content key); a hand mesh moved 1 cm in place
    is relabelled, as a fresh run labels it, in the shard mode too; no other sample is
    relabelled and every other row is byte-identical to before."""
    from forcelabel.datasets.prepare import read_prepared
    from forcelabel.meshes import object_key

    run, retry, again = repaired[mode]
    results = run.project.results
    assert "mended_box: failed at decompose_object" in retry
    assert "now run snakemake again exactly as the run that wrote" in retry and "--configfile" in retry
    box_key = object_key(run.data / "objects" / "box.ply")
    assert read_prepared(results / "manifest.parquet").key("mended_box") == box_key

    rows = {r["sample_id"]: r for r in read_table(results, "samples").to_pylist()}
    assert rows["mended_box"]["status"] == "labelled"
    # the repaired mesh is the box, its hand box_power's: the box_power label, other ids
    assert label_of(results, "mended_box") == label_of(reference.results, "box_power")
    # the moved hand: relabelled, and as its twin (moved from the start) was labelled
    assert label_of(results, MOVED) == label_of(results, MOVED_TWIN)
    assert label_of(results, MOVED) != label_of(reference.results, MOVED)

    still = {s for s in FAULTS if s != "mended_box"}
    assert {s for s, r in rows.items() if r["status"] == "failed"} == still
    now = row_bytes(results)
    for sample_id, data in run.bytes.items():
        if sample_id not in (MOVED, "mended_box"):
            assert now[sample_id] == data, sample_id
    # no label file but the moved and the retried samples' was written again
    labels = results / "work" / "labels"
    untouched = [s for s in [*CLEAN, *FLAGGED, MOVED_TWIN] if s != MOVED]
    before = {k: v for k, v in run.label_mtimes.items() if Path(k).stem in untouched}
    assert len(before) == len(untouched)
    assert mtimes(sorted(labels / f"{s}.npz" for s in untouched)) == before
    assert mtimes([labels / f"{MOVED}.npz"]) != {k: v for k, v in run.label_mtimes.items() if Path(k).stem == MOVED}
    if mode == "shard":
        log = (results / "logs" / "label_shard" / "00000.log").read_text()  # the second run's
        kept = [s for s in list(run.rows)[:PER_SHARD] if s in untouched]  # shard 0's untouched samples
        assert f"{MOVED}: labelled," in log and log.count("labelled already") == len(kept) >= 1, log
    else:
        relabelled = {w for rule, w in executed_jobs(again) if rule == "label"}
        assert f"sample={MOVED}" in relabelled and f"sample={MOVED_TWIN}" not in relabelled
        assert not {f"sample={s}" for s in untouched} & relabelled
    assert stray_files(results) == []


BAD_TABLES = {
    "header only": ("", ["no samples: the manifest has a header row and no data rows"]),
    "sample id starting with '-'": (
        "-rf\thands/can_power.ply\thands/hand.labels.txt\tright\tcan\tobjects/can.ply\t0\t0\t0\t1\t0\t0\t0\n",
        ["LINE 2 (sample -rf) sample_id: bad value '-rf'", "not starting with '-'"],
    ),
}


@pytest.mark.parametrize("mode", ["sample", "shard"])
@pytest.mark.parametrize("case", sorted(BAD_TABLES))
def test_a_table_that_cannot_be_read_stops_before_any_job(tmp_path, case, mode):
    """Items 5 and 6: a header-only manifest, a sample id that starts with '-' (an
    option to every per-stage command): `validate` says so, and the run stops before
    any job with the same message."""
    body, messages = BAD_TABLES[case]
    data = tmp_path / "data"
    shutil.copytree(TEST_DATA, data)
    header = (TEST_DATA / MANIFEST_NAME).read_text().splitlines()[0]
    (data / MANIFEST_NAME).write_text(header + "\n" + body)
    validate = subprocess.run(
        [str(Path(sys.executable).parent / "forcelabel"), "validate", str(data / MANIFEST_NAME)],
        env=run_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, timeout=120,
    )
    assert validate.returncode != 0
    for message in messages:
        assert message in validate.stderr, validate.stderr
    project = make_project(tmp_path, data=data)
    extra = tmp_path / "mode.yaml"
    extra.write_text(f"execution:\n  jobs: {mode}\n")
    proc = project.snakemake("-j2", configfiles=(extra,))
    assert proc.returncode != 0
    for message in messages:
        assert message in proc.stdout, proc.stdout
    assert "Job stats" not in proc.stdout and not executed_jobs(proc.stdout)
    assert not project.results.exists()


def test_results_moves_the_coacd_cache_unless_one_is_set(tmp_path):
    """Item 10: with no decompose.object.cache, `--config results=DIR` puts the hull
    cache in DIR/cache/coacd (it stayed in the checkout's results/cache/coacd); a cache
    that is set stays where it is set."""
    project = make_project(tmp_path)
    config = yaml.safe_load(project.config.read_text())
    del config["decompose"]["object"]["cache"]
    project.config.write_text(yaml.safe_dump(config))
    elsewhere = tmp_path / "elsewhere"
    proc = project.snakemake("-n", "-p", "--config", f"results={elsewhere}")
    assert proc.returncode == 0, proc.stdout
    commands = [line for line in proc.stdout.splitlines() if "forcelabel decompose-object" in line]
    assert len(commands) == 2, proc.stdout
    assert all(f"--cache {elsewhere}/cache/coacd " in line for line in commands), commands
    shared = tmp_path / "shared-cache"
    extra = tmp_path / "cache.yaml"
    extra.write_text(f"decompose:\n  object:\n    cache: {shared}\n")
    proc = project.snakemake("-n", "-p", "--config", f"results={elsewhere}", configfiles=(extra,))
    assert proc.returncode == 0, proc.stdout
    assert all(f"--cache {shared} " in line for line in proc.stdout.splitlines() if "decompose-object" in line)
    assert not elsewhere.exists()  # a dry run writes nothing

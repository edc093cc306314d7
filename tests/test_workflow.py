"""The workflow end to end on CI's dataset (.test/two-meshes): real Snakemake in a
subprocess, real CoACD, MuJoCo and Parquet, no mocks.

One uninterrupted reference run is shared by the session (tests/fixtures.py); the
other scenarios (a second run, a corrupt mesh and its retry, a kill -9) must give its
bytes. The projects and the readers of a run are tests/projects.py.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.dataset as ds
import pyarrow.parquet as pq
import pytest
import trimesh

from projects import (
    JOB_MESSAGE,
    LABEL_COLUMNS,
    MANIFEST,
    N_SHARDS,
    PER_SHARD,
    REPO,
    RUN_TIMEOUT_S,
    SAMPLE_IDS,
    TEST_CONFIG,
    TEST_DATA,
    Project,
    executed_jobs,
    forcelabel_retry,
    job_stats,
    make_project,
    mtimes,
    processes_mentioning,
    read_table,
    run_env,
    shard_jobs_file,
    stray_files,
    table_bytes,
)

pytestmark = pytest.mark.slow


#: The sample whose hand mesh is corrupted, and the shard that holds it.
BROKEN = "box_weak"
BROKEN_SHARD = f"{SAMPLE_IDS.index(BROKEN) // PER_SHARD:05d}"


SAMPLES_COLUMNS = {  # name: unit, the documented samples table
    "sample_id": "", "object_id": "", "side": "", "mirrored": "", "status": "", "failed_stage": "",
    "failed_reason": "", "dampratio": "", "dampratio_at_edge": "", "displacement": "m",
    "displacement_norm": "m", "label_frame": "", "label_time": "s", "object_position": "m",
    "object_quaternion": "", "com_object": "m", "stable": "", "weight": "", "n_contacts": "",
    "penetration": "m", "hull_penetration": "m", "normal_force_ratio": "", "object_size": "m", "hand_size": "m",
    "flags": "", "flagged": "",
    "coarse_dampratios": "", "coarse_displacements": "m", "fine_dampratios": "",
    "fine_displacements": "m",
}
CONTACTS_COLUMNS = {  # name: unit, the documented contacts table
    "sample_id": "", "object_id": "", "side": "", "mirrored": "", "contact_index": "", "part_id": "",
    "part_name": "", "point_world": "m", "point_object": "m", "o_local": "", "f_local": "N",
    "normal_force": "N", "force_world": "N", "torque_local": "N m", "torque_world": "N m", "distance": "m",
}


# ----------------------------------------------------------------------------- helpers






















def per_sample_outputs(results: Path, sample_id: str) -> list[Path]:
    return [results / "work" / "labels" / f"{sample_id}.npz", results / "scenes" / sample_id]


def summary_counts(text: str) -> dict[str, int]:
    m = re.search(r"^- samples: (\d+); labelled (\d+), failed (\d+)$", text, re.M)
    assert m, text
    counts = {"samples": int(m[1]), "labelled": int(m[2]), "failed": int(m[3])}
    if counts["labelled"]:
        m = re.search(r"^- stable: (\d+) of (\d+) labelled", text, re.M)
        counts["stable"] = int(m[1])
        m = re.search(r"^- contact labels: (\d+)$", text, re.M)
        counts["contacts"] = int(m[1])
    return counts






def copy_with_broken_hand(root: Path) -> Path:
    """A copy of the dataset under ``root/data`` with BROKEN's hand mesh replaced by
    garbage; the copy's folder."""
    data = root / "data"
    shutil.copytree(TEST_DATA, data)
    hand = data / "hands" / f"{BROKEN}.ply"
    assert hand.is_file()
    hand.write_bytes(np.random.default_rng(0).bytes(4096))
    return data




# ---------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def reference(two_meshes_run) -> Project:
    """The uninterrupted run of the two-meshes dataset, fresh cache (shared:
    fixtures.two_meshes_run)."""
    return two_meshes_run


@pytest.fixture(scope="module")
def corrupt(tmp_path_factory, reference) -> Project:
    """A copy of the dataset with BROKEN's hand mesh replaced by garbage, run into its
    own results with the reference's CoACD cache (a second dataset, same objects)."""
    root = tmp_path_factory.mktemp("corrupt")
    data = copy_with_broken_hand(root)
    project = make_project(root, data=data, cache=reference.cache)
    project.output = project.run().stdout
    project.object_logs = project.logs("decompose_object")
    return project


@pytest.fixture(scope="module")
def shard_run(tmp_path_factory, reference) -> tuple[Project, Path, str]:
    """The dataset labelled in the default execution (execution.jobs: shard: a job per
    shard), into its own results with the reference's CoACD cache, uninterrupted, up
    to ``all``: (project, its execution config, the run's output). The train test
    trains on these labels."""
    root = tmp_path_factory.mktemp("shard_run")
    project = make_project(root, cache=reference.cache)
    extra = shard_jobs_file(root)
    proc = project.snakemake("-j2", configfiles=(extra,))
    assert proc.returncode == 0, proc.stdout[-4000:]
    return project, extra, proc.stdout


# ------------------------------------------------------------------------------- tests


def test_dry_run_lists_every_job(tmp_path):
    project = make_project(tmp_path)
    proc = project.snakemake("-n")
    assert proc.returncode == 0, proc.stdout
    n = len(SAMPLE_IDS)
    n_objects = len({row["object_mesh"] for row in MANIFEST})
    assert (n, n_objects, N_SHARDS) == (6, 2, 2)
    expected = {
        "prepare_manifest": 1, "decompose_object": n_objects, "decompose_hand": n, "scene": n,
        "sweep": n, "label": n, "shard": N_SHARDS, "summary": 1, "grasp_metrics": N_SHARDS,
        "grasp_metrics_summary": 1, "report": 1, "all": 1,
    }
    expected["total"] = sum(expected.values())
    assert job_stats(proc.stdout) == expected
    # a dry-run writes nothing
    assert not project.results.exists() or not any(p.is_file() for p in project.results.rglob("*"))


def test_lint_is_clean_but_for_conda_and_every_job_says_one_line(tmp_path):
    """`snakemake --lint`: nothing but the conda/container lint (docs/development.md
    says why); every rule that runs a command has a log, a benchmark and a
    one-line message, and no param hard-codes a path prefix."""
    project = make_project(tmp_path)
    proc = project.snakemake("--lint")
    titles = set(re.findall(r"^\s+\* (.*):$", proc.stdout, re.M))
    assert titles == {"Specify a conda environment or container for each rule."}, proc.stdout
    # every rule that runs a command (forcelabel.resources.RULES) but one of shard and
    # label_shard (by execution.jobs), each with only that lint
    from forcelabel.resources import RULES

    assert proc.stdout.count("Lints for rule ") == len(RULES) - 1 == 21
    text = "\n".join(p.read_text() for p in sorted((REPO / "workflow" / "rules").glob("*.smk")))
    rules = re.split(r"^\s*(?:rule|checkpoint) ", text, flags=re.M)[1:]
    with_shell = [r for r in rules if re.search(r"^\s+shell:", r, re.M)]
    assert len(with_shell) == len(RULES)
    for rule in with_shell:
        name = rule.split(":")[0]
        for directive in ("log:", "benchmark:", "message:"):
            assert re.search(rf"^\s+{directive}", rule, re.M), (name, directive)
    # the dry-run shows each job as one line, not its input list
    dry = project.snakemake("-n")
    assert dry.returncode == 0, dry.stdout
    jobs = JOB_MESSAGE.findall(dry.stdout)
    assert len(jobs) == sum(n for rule, n in job_stats(dry.stdout).items() if rule not in ("all", "total"))
    assert all(len(line) < 200 for line in re.findall(r"^Job \d+: .*$", dry.stdout, re.M))
    assert not re.search(r"^    input: ", dry.stdout.split("rule all:")[0], re.M)  # no input list but the target's
    assert ("prepare_manifest", "") in executed_jobs(dry.stdout)


def test_run_labels_every_sample_with_units(reference):
    results = reference.results
    samples = read_table(results, "samples")
    contacts = read_table(results, "contacts")
    assert sorted(table_bytes(results)) == sorted(
        f"{t}/part-{k:05d}.parquet" for t in ("samples", "contacts") for k in range(N_SHARDS)
    )

    # a row per manifest row, in manifest order, with its manifest identity
    assert samples.column("sample_id").to_pylist() == SAMPLE_IDS
    assert samples.column("object_id").to_pylist() == [row["object_id"] for row in MANIFEST]
    assert samples.column("side").to_pylist() == [row["side"] for row in MANIFEST]
    # the CI dataset's grasps all get a label
    assert samples.column("status").to_pylist() == ["labelled"] * len(SAMPLE_IDS)
    assert samples.column("failed_stage").null_count == samples.num_rows
    assert samples.column("failed_reason").null_count == samples.num_rows
    for name in LABEL_COLUMNS:
        assert samples.column(name).null_count == 0, name

    # the schemas: columns, and each field's unit and description as field metadata
    for table, columns in ((samples, SAMPLES_COLUMNS), (contacts, CONTACTS_COLUMNS)):
        assert table.schema.names == list(columns)
        for field in table.schema:
            meta = {k.decode(): v.decode() for k, v in (field.metadata or {}).items()}
            assert meta.get("unit") == columns[field.name], field.name
            assert meta.get("description"), field.name
    for part in sorted((results / "labels").rglob("*.parquet")):
        meta = pq.read_schema(part).metadata
        assert meta[b"forcelabel.table"].decode() == part.parent.name

    # contacts: normal force N_j = f_local[0] >= 0; n_contacts rows per sample
    rows = contacts.to_pydict()
    assert contacts.num_rows > 0
    normal = np.array(rows["normal_force"])
    f_local = np.array(rows["f_local"])
    assert f_local.shape == (contacts.num_rows, 3)
    assert np.all(normal >= 0.0)
    assert np.array_equal(normal, f_local[:, 0])
    assert np.all(np.isfinite(np.array(rows["point_world"])))
    per_sample = dict(zip(samples.column("sample_id").to_pylist(), samples.column("n_contacts").to_pylist()))
    for sample_id, n in per_sample.items():
        index = [j for s, j in zip(rows["sample_id"], rows["contact_index"]) if s == sample_id]
        assert index == list(range(n)), sample_id
    assert set(rows["sample_id"]) <= set(SAMPLE_IDS)

    # the summary's counts are the tables'
    summary = (results / "summary.md").read_text()
    stable = samples.column("stable").to_pylist()
    assert summary_counts(summary) == {
        "samples": len(SAMPLE_IDS), "labelled": len(SAMPLE_IDS), "failed": 0,
        "stable": sum(stable), "contacts": contacts.num_rows,
    }
    assert summary in reference.output  # onsuccess prints it

    # the dataset's grasps scored by the field's metrics, a row each, in the report
    metrics = ds.dataset(results / "metrics" / "dataset" / "grasps", format="parquet").to_table().to_pylist()
    assert [m["sample_id"] for m in metrics] == SAMPLE_IDS
    assert all(m["status"] == "scored" and m["sd_cm"] >= 0 and m["label_displacement_cm"] is not None for m in metrics)
    by_id = {r["sample_id"]: r for r in samples.to_pylist()}
    for m in metrics:
        assert m["label_displacement_cm"] == pytest.approx(100 * by_id[m["sample_id"]]["displacement_norm"])
    import json

    grasp_summary = json.loads((results / "metrics" / "dataset" / "summary.json").read_text())
    assert grasp_summary["n_scored"] == len(SAMPLE_IDS)
    assert grasp_summary["label_stable_share"] == pytest.approx(sum(stable) / len(stable))
    page = (results / "report" / "index.html").read_text()
    assert 'id="grasp-metrics-table"' in page and "dataset grasps" in page

    # temp() intermediates are gone (shard.keep_intermediate is false), scenes kept
    for folder in ("hand_hulls", "sweep", "scenes"):
        assert not any(p.is_file() for p in (results / "work" / folder).rglob("*")), folder
    for sample_id in SAMPLE_IDS:
        assert (results / "scenes" / sample_id / "scene.xml").is_file()
    assert stray_files(results) == []


def test_finished_run_has_nothing_to_do(reference):
    proc = reference.snakemake("-n")
    assert proc.returncode == 0, proc.stdout
    assert "Nothing to be done" in proc.stdout


def test_shard_jobs_give_the_per_sample_jobs_bytes_and_resume_by_sample(reference, shard_run):
    """execution.jobs: shard: one job per shard, the same shards; a rerun of a shard
    job skips its samples that are labelled already. (The reference's CoACD cache:
    CoACD's once-per-object is test_coacd_runs_once_per_object_and_the_cache_is_shared's.)"""
    project, extra, output = shard_run
    assert job_stats(output) == {
        "prepare_manifest": 1, "decompose_object": 2, "label_shard": N_SHARDS,
        "summary": 1, "grasp_metrics": N_SHARDS, "grasp_metrics_summary": 1, "report": 1, "all": 1,
        "total": 7 + 2 * N_SHARDS,
    }
    assert table_bytes(project.results) == table_bytes(reference.results)
    assert (project.results / "scenes" / SAMPLE_IDS[0] / "scene.xml").exists()
    # each sample's progress line on the console (and in the shard's log), in shard order
    shards = [SAMPLE_IDS[k : k + PER_SHARD] for k in range(0, len(SAMPLE_IDS), PER_SHARD)]
    for ids in shards:
        for n, sample_id in enumerate(ids, start=1):
            eta = r", ETA \d+ s" if n < len(ids) else ""
            line = rf"^label_shard {n}/{len(ids)} {re.escape(sample_id)}: labelled, \d+\.\d s{eta}$"
            assert re.search(line, output, re.M), (line, output[-4000:])
            assert re.search(line, project.logs("label_shard"), re.M)
    # the run ends with the summary: the flagged counts, then the report's path
    assert re.search(r"^- flagged: \d+ labelled with no contacts; .*\n"
                     r"- report: .*index\.html \(open it in a browser\)$",
                     output, re.M), output[-2000:]
    # shard jobs forced to run again (as after a kill): they relabel nothing
    labels = project.results / "work" / "labels"
    before = mtimes(sorted(labels.glob("*.npz")))
    proc = project.snakemake("-j2", "--forcerun", "label_shard", "--until", "label_shard", configfiles=(extra,))
    assert proc.returncode == 0, proc.stdout[-4000:]
    assert mtimes(sorted(labels.glob("*.npz"))) == before
    logs = project.logs("label_shard")
    assert logs.count("labelled already") == len(SAMPLE_IDS) and ": labelled," not in logs
    assert table_bytes(project.results) == table_bytes(reference.results)


def test_coacd_runs_once_per_object_and_the_cache_is_shared(reference, corrupt):
    n_objects = len({row["object_mesh"] for row in MANIFEST})
    ran = re.findall(r"CoACD run for object key (\S+)", reference.logs("decompose_object"))
    assert len(ran) == n_objects == len(set(ran))
    assert "cache hit" not in reference.logs("decompose_object")
    assert sorted(p.name.removesuffix(".npz") for p in reference.cache.glob("*.npz")) == sorted(ran)

    # a second dataset (a copy elsewhere, same objects), into new results, same cache
    assert corrupt.results != reference.results and corrupt.cache == reference.cache
    hits = re.findall(r"cache hit for object key (\S+)", corrupt.object_logs)
    assert sorted(hits) == sorted(ran)
    assert "CoACD run" not in corrupt.object_logs
    for path in (reference.results / "work" / "object_hulls").glob("*.npz"):
        twin = corrupt.results / "work" / "object_hulls" / path.name
        assert twin.read_bytes() == path.read_bytes()


def test_corrupt_hand_mesh_fails_alone_and_retry_relabels_it_alone(reference, corrupt):
    results = corrupt.results
    samples = read_table(results, "samples").to_pylist()
    assert [row["sample_id"] for row in samples] == SAMPLE_IDS
    for row in samples:
        if row["sample_id"] == BROKEN:
            assert row["status"] == "failed"
            assert row["failed_stage"] == "decompose_hand"
            assert f"{BROKEN}.ply" in row["failed_reason"]
            assert all(row[name] is None for name in LABEL_COLUMNS)
            assert row["n_contacts"] == 0
        else:
            assert row["status"] == "labelled", row
            assert row["failed_stage"] is None and row["failed_reason"] is None
    assert BROKEN not in read_table(results, "contacts").column("sample_id").to_pylist()
    summary = (results / "summary.md").read_text()
    assert summary_counts(summary)["failed"] == 1
    assert f"forcelabel retry --results {results}" in summary

    # repair the mesh: the hand mesh is an input of decompose_hand, so the repaired
    # (newer) file already calls for the broken sample's chain, and nothing else
    shutil.copy(TEST_DATA / "hands" / f"{BROKEN}.ply", corrupt.root / "data" / "hands" / f"{BROKEN}.ply")
    proc = corrupt.snakemake("-n")
    assert proc.returncode == 0, proc.stdout
    assert job_stats(proc.stdout) == RETRY_JOBS, proc.stdout

    others = [s for s in SAMPLE_IDS if s != BROKEN]
    kept = [p for s in others for p in per_sample_outputs(results, s)]
    kept += [results / "work" / "object_hulls", results / "manifest.parquet"]
    kept += [results / "labels" / t / f"part-{k:05d}.parquet"
             for t in ("samples", "contacts") for k in range(N_SHARDS) if f"{k:05d}" != BROKEN_SHARD]
    before = mtimes(kept)
    assert len(before) > 2 * len(others)

    retry = forcelabel_retry(results)
    assert retry.returncode == 0, retry.stdout
    assert f"{BROKEN}: failed at decompose_hand" in retry.stdout
    for sample_id in others:
        assert sample_id not in retry.stdout

    proc = corrupt.run()
    # exactly the broken sample's chain, its shard and the summary ran
    assert job_stats(proc.stdout) == RETRY_JOBS
    for rule, wildcards in executed_jobs(proc.stdout):
        if rule in ("decompose_hand", "scene", "sweep", "label"):
            assert wildcards == f"sample={BROKEN}", (rule, wildcards)
        elif rule in ("shard", "grasp_metrics"):
            assert wildcards == f"shard={BROKEN_SHARD}"
        else:
            assert rule in ("summary", "grasp_metrics_summary", "report", "all"), rule
    assert mtimes(kept) == before  # no other sample's outputs were touched

    samples = read_table(results, "samples")
    assert samples.column("status").to_pylist() == ["labelled"] * len(SAMPLE_IDS)
    assert summary_counts((results / "summary.md").read_text())["failed"] == 0
    # the same input as the reference run now: the same bytes
    assert table_bytes(results) == table_bytes(reference.results)
    assert stray_files(results) == []


def test_shard_jobs_fail_a_corrupt_sample_alone_and_retry_redoes_it_alone(reference, tmp_path):
    """The default execution (execution.jobs: shard): a corrupt hand mesh fails its
    sample alone inside its shard job; after the repair, retry + rerun redoes that
    sample and no other, and the tables are the reference's bytes (runs up to the
    summary: the labels)."""
    data = copy_with_broken_hand(tmp_path)
    hand = data / "hands" / f"{BROKEN}.ply"
    project = make_project(tmp_path, data=data, cache=reference.cache)
    extra = shard_jobs_file(tmp_path)
    summary = str(project.results / "summary.md")
    proc = project.snakemake("-j2", summary, configfiles=(extra,))
    assert proc.returncode == 0, proc.stdout[-4000:]
    results = project.results
    rows = {row["sample_id"]: row for row in read_table(results, "samples").to_pylist()}
    assert rows[BROKEN]["status"] == "failed" and rows[BROKEN]["failed_stage"] == "decompose_hand"
    assert f"{BROKEN}.ply" in rows[BROKEN]["failed_reason"]
    assert [s for s, row in rows.items() if row["status"] == "labelled"] == [s for s in SAMPLE_IDS if s != BROKEN]

    shutil.copy(TEST_DATA / "hands" / f"{BROKEN}.ply", hand)
    # the repaired file alone calls for its shard: the hand files' state is the shard's param
    proc = project.snakemake("-n", summary, configfiles=(extra,))
    assert proc.returncode == 0, proc.stdout[-4000:]
    assert [w for rule, w in executed_jobs(proc.stdout) if rule == "label_shard"] == [f"shard={BROKEN_SHARD}"]
    labels = results / "work" / "labels"
    others = [labels / f"{s}.npz" for s in SAMPLE_IDS if s != BROKEN]
    before = mtimes(others)
    retry = forcelabel_retry(results)
    assert retry.returncode == 0, retry.stdout
    proc = project.snakemake("-j2", summary, configfiles=(extra,))
    assert proc.returncode == 0, proc.stdout[-4000:]
    assert [w for rule, w in executed_jobs(proc.stdout) if rule == "label_shard"] == [f"shard={BROKEN_SHARD}"]
    assert mtimes(others) == before  # no other sample was relabelled
    log = (results / "logs" / "label_shard" / f"{BROKEN_SHARD}.log").read_text()
    # the shard job's progress: its other samples kept, the broken one labelled now
    assert re.search(rf"^label_shard \d+/\d+ {BROKEN}: labelled, [\d.]+ s", log, re.M), log
    assert re.search(r"^label_shard \d+/\d+ \w+: labelled already$", log, re.M), log
    assert table_bytes(results) == table_bytes(reference.results)
    assert stray_files(results) == []


#: What retrying one sample runs: its chain, its shard, the summary.
RETRY_JOBS = {
    "decompose_hand": 1, "scene": 1, "sweep": 1, "label": 1, "shard": 1,
    "summary": 1, "grasp_metrics": 1, "grasp_metrics_summary": 1, "report": 1, "all": 1, "total": 10,
}


def test_kill_9_halfway_then_rerun_gives_the_reference_bytes(reference, tmp_path):
    """A second run, from scratch (its own results, a fresh CoACD cache) in the default
    execution (shard jobs), killed with SIGKILL halfway: the README's recovery
    (--unlock, rerun) finishes it, and its tables are the reference run's bytes (same
    input and config, same bytes, whatever the execution mode, the cache or the kill)."""
    project = make_project(tmp_path)
    assert project.cache != reference.cache
    shard_jobs = shard_jobs_file(tmp_path)
    labels = project.results / "work" / "labels"
    with open(tmp_path / "killed.log", "w") as log:
        proc = subprocess.Popen(
            project.command("-j2", configfiles=(shard_jobs,)), cwd=project.root, env=run_env(), stdout=log,
            stderr=subprocess.STDOUT, start_new_session=True,
        )
        try:
            deadline = time.monotonic() + RUN_TIMEOUT_S
            while len(list(labels.glob("*.npz"))) < 2:
                assert proc.poll() is None, "the run ended before it could be killed"
                assert time.monotonic() < deadline, "no labels in time"
                time.sleep(0.05)
        finally:
            try:
                os.killpg(proc.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            proc.wait()
    assert len(list(labels.glob("*.npz"))) < len(SAMPLE_IDS)
    assert not (project.results / "summary.md").exists()
    time.sleep(0.5)
    assert processes_mentioning(str(tmp_path)) == []  # the whole job tree died with it

    # Snakemake cannot tell a kill from a second instance: the plain rerun stops
    again = project.snakemake("-j2", configfiles=(shard_jobs,))
    assert again.returncode != 0
    assert "LockException" in again.stdout or "IncompleteFilesException" in again.stdout, again.stdout
    # the README's recovery: --unlock removes the dead run's lock; the jobs the kill
    # cut off are "incomplete", and the workflow's default profile (profiles/default)
    # reruns them without asking (rerun-incomplete: true)
    unlock = project.snakemake("--unlock")
    assert unlock.returncode == 0, unlock.stdout
    assert "Using workflow specific profile" in unlock.stdout
    rerun = project.snakemake("-j2", configfiles=(shard_jobs,))
    assert rerun.returncode == 0, rerun.stdout[-6000:]

    assert table_bytes(project.results) == table_bytes(reference.results)
    assert stray_files(project.results) == []
    assert list((project.workdir / ".snakemake" / "incomplete").iterdir()) == []
    for folder in ("hand_hulls", "sweep", "scenes"):
        assert not any(p.is_file() for p in (project.results / "work" / folder).rglob("*")), folder


BAD_CONFIGS = {
    "negative timestep": ("scene:\n  timestep_s: -1\n",
                          ["invalid config: scene.timestep_s: -1 is less than or equal to the minimum of 0"]),
    "misspelled key": ("scene:\n  timestep: 0.002\n",
                       ["invalid config: unknown key scene.timestep (did you mean scene.timestep_s?)"]),
    "misspelled section": ("senes:\n  timestep_s: 0.002\n",
                           ["invalid config: unknown key senes (did you mean scene?)"]),
    "no such demo object": ("dataset: demo\ndemo:\n  objects: [mug, ball_v03]\n",
                            ["invalid config: demo.objects: ball_v03 not among the demo's objects (with "
                             "demo.object_variants 1: mug, bottle, can, box, ball, bowl)"]),
}


@pytest.mark.parametrize("case", sorted(BAD_CONFIGS))
def test_bad_config_stops_before_any_job(tmp_path, case):
    text, messages = BAD_CONFIGS[case]
    project = make_project(tmp_path)
    bad = tmp_path / "bad.yaml"
    bad.write_text(text)
    proc = project.snakemake("-j2", configfiles=(bad,))
    _assert_stopped_before_any_job(project, proc, messages)


def test_bad_config_on_the_command_line_stops_before_any_job(tmp_path):
    project = make_project(tmp_path)
    proc = project.snakemake("-j2", "--config", "scene={timestep_s: -1}")
    # Snakemake reads nested --config values as strings: '-1' is no number
    _assert_stopped_before_any_job(project, proc, ["timestep_s"])


def _assert_stopped_before_any_job(project: Project, proc, messages) -> None:
    assert proc.returncode != 0, proc.stdout
    assert "invalid config: " in proc.stdout, proc.stdout
    assert len(proc.stdout.splitlines()) < 10, proc.stdout  # a few lines, not the whole config (959 lines)
    for message in messages:
        assert message in proc.stdout, proc.stdout
    assert "Job stats" not in proc.stdout and not executed_jobs(proc.stdout)
    assert not project.results.exists()


def test_train_target_maps_trains_and_evaluates(shard_run, tmp_path):
    """`snakemake -j2 train` on the labels of the shard jobs' run: per-point maps whose
    forces are the labels' normal forces, a trained model with every file, its
    evaluation on the held-out object; run again, nothing to do."""
    import json

    project, _, _ = shard_run
    extra = shard_jobs_file(tmp_path, train={"epochs": 2, "batch_size": 4}, points={"hand_samples": 5000})
    proc = project.snakemake("-j2", "train", configfiles=(extra,))
    assert proc.returncode == 0, proc.stdout[-6000:]
    model = project.results / "model"
    for name in ("model.pt", "config.json", "metrics.json", "loss.png", "eval.json", "report/index.html"):
        assert (model / name).is_file() and (model / name).stat().st_size > 0, name
    assert "Against the trivial answers" in (model / "report" / "index.html").read_text()
    epochs = json.loads((model / "metrics.json").read_text())
    epochs = epochs if isinstance(epochs, list) else epochs["epochs"]
    assert len(epochs) == 2 and all(np.isfinite(e["train_loss"]) for e in epochs)
    result = json.loads((model / "eval.json").read_text())
    objects = {row["object_id"] for row in MANIFEST}
    assert set(result["train_objects"]) | set(result["test_objects"]) == objects
    assert not set(result["train_objects"]) & set(result["test_objects"])

    # the maps carry the labels' forces: per sample, sum_i F_i = sum_j N_j
    points = ds.dataset(project.results / "labels" / "points").to_table(
        columns=["sample_id", "force", "points", "total_normal_force"]).to_pylist()
    contacts = read_table(project.results, "contacts").to_pylist()
    labelled = [r["sample_id"] for r in read_table(project.results, "samples").to_pylist() if r["status"] == "labelled"]
    assert sorted(r["sample_id"] for r in points) == sorted(labelled)
    for row in points:
        normal = sum(c["normal_force"] for c in contacts if c["sample_id"] == row["sample_id"])
        assert len(row["points"]) == TEST_CONFIG.get("points", {}).get("n_points", 2048)
        assert sum(row["force"]) == pytest.approx(normal, rel=1e-6, abs=1e-9)
        assert row["total_normal_force"] == pytest.approx(normal, rel=1e-9, abs=1e-12)

    again = project.snakemake("-j2", "train", configfiles=(extra,))
    assert again.returncode == 0 and "Nothing to be done" in again.stdout, again.stdout[-3000:]

    # `snakemake -j2 optimise`, reduced (a few iterations, 1 rotation x 2 draws): the
    # held-out object's grasps by both methods, their hands, labels, metrics and report
    reduced = tmp_path / "optimise.yaml"
    reduced.write_text(extra.read_text() + "optimise: {init_iterations: 5, iterations: 10, rotations: 1, draws: 2, "
                                            "w_pene_sweep: [3.0]}\n")
    proc = project.snakemake("-j2", "optimise", configfiles=(reduced,))
    assert proc.returncode == 0, proc.stdout[-6000:]
    assert "train_model" not in proc.stdout  # the trained model is reused
    _check_optimised(project.results, result["test_objects"])
    # the penetration sweep: each method again at w_pene 3, from the same keypoints,
    # labelled, scored and drawn beside the configured 0.5
    opt = project.results / "optimise"
    main = ds.dataset(opt / "grasps").to_table().to_pylist()
    swept = ds.dataset(opt / "w_pene" / "3" / "grasps").to_table().to_pylist()
    assert {r["w_pene"] for r in main} == {0.5} and {r["w_pene"] for r in swept} == {3.0}
    key = lambda r: (r["object_id"], r["method"], r["rotation"], r["draw"])  # noqa: E731
    assert sorted(map(key, swept)) == sorted(map(key, main))
    first = {key(r): r["keypoint_parts"] for r in main}
    assert all(first[key(r)] == r["keypoint_parts"] for r in swept)
    for method in ("force_aware", "baseline"):
        summary = json.loads((opt / "w_pene" / "3" / method / "metrics" / "summary.json").read_text())
        assert summary["n_grasps"] == 2 * len(result["test_objects"])
    page = (opt / "report" / "index.html").read_text()
    assert 'id="penetration-sweep-table"' in page and (opt / "report" / "penetration_sweep.png").is_file()
    assert page.count("<tr><th>force-aware</th>") == 2 and page.count("<tr><th>baseline</th>") == 2


def _check_optimised(results: Path, test_objects: list[str]) -> None:
    import json

    from forcelabel.config import default_settings
    from forcelabel.datasets.prepare import prepare
    from forcelabel.hand import make_hand

    opt = results / "optimise"
    rows = ds.dataset(opt / "grasps").to_table().to_pylist()
    assert sorted({r["object_id"] for r in rows}) == sorted(test_objects)
    assert sorted((r["object_id"], r["method"], r["rotation"], r["draw"]) for r in rows) == sorted(
        (o, m, 0, d) for o in test_objects for m in ("force_aware", "baseline") for d in (0, 1))
    hand = make_hand(default_settings())
    for r in rows:
        assert np.isfinite(r["loss_total"]) and r["loss_total"] >= 0
        w = np.array(r["keypoint_weights"])
        assert len(w) == len(r["keypoint_parts"]) and (len(w) == 0 or abs(w.sum() - 1) < 1e-6)
        sources = {"force_aware": ("force keypoints", "contact targets"), "baseline": ("contact targets",)}
        assert r["start"] in (sources[r["method"]] if len(w) else ("above the object",))
        # the hand mesh written is the pose in the table, in the object's world
        ply = trimesh.load(opt / r["method"] / "hands" / f"{r['sample_id']}.ply", process=False)
        posed = hand.pose(np.array(r["global_orient"]), np.array(r["hand_pose"]).reshape(15, 3), np.array(r["transl"]))
        np.testing.assert_allclose(ply.vertices, posed.vertices, atol=1e-6)
    for method in ("force_aware", "baseline"):
        for o in test_objects:
            # the manifest is the labeller's own input, and every grasp has its label row
            prepared = prepare(opt / method / "manifest" / f"{o}.tsv")
            labelled = pq.read_table(opt / method / "labels" / "samples" / f"{o}.parquet").to_pylist()
            assert sorted(s.sample_id for s in prepared.samples) == sorted(r["sample_id"] for r in labelled)
        summary = json.loads((opt / method / "metrics" / "summary.json").read_text())
        assert summary["n_grasps"] == 2 * len(test_objects)
        assert summary["sd_cm"]["n"] + summary["n_failed"] == summary["n_grasps"]
    page = (opt / "report" / "index.html").read_text()
    assert "force-aware" in page and "baseline" in page and "dataset grasps" in page


def test_demo_families_config_plans_the_demo_of_36_objects(tmp_path):
    """.test/demo-families (docs/training.md) is a valid config whose `train` target
    plans the demo, its labelling and the training, writing nothing."""
    results = tmp_path / "results"
    override = tmp_path / "here.yaml"
    override.write_text(f"results: {results}\ndecompose: {{object: {{cache: {tmp_path / 'cache'}}}}}\n")
    proc = subprocess.run(
        [sys.executable, "-m", "snakemake", "-s", str(REPO / "Snakefile"), "-d", str(tmp_path / "wd"), "-n",
         "--configfile", str(REPO / ".test/demo-families/config.yaml"), str(override), "--", "train"],
        env=run_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=RUN_TIMEOUT_S,
    )
    assert proc.returncode == 0, proc.stdout[-4000:]
    stats = job_stats(proc.stdout)
    assert stats["demo"] == 1 and stats["train_model"] == 1 and stats["evaluate_model"] == 1, stats
    assert not results.exists()
    from forcelabel.config import load_settings

    demo = load_settings(REPO / ".test/demo-families/config.yaml").demo
    assert demo.n_grasps == 360 and demo.object_variants == 6


def test_demo_large_config_plans_a_training_set_of_2000_tilted_grasps(tmp_path):
    """.test/demo-large (docs/training.md): at least 2 000 grasps of at least 60 objects,
    tilted; its `train` target plans the demo, the labelling and the training."""
    from forcelabel.config import load_settings

    config = REPO / ".test/demo-large/config.yaml"
    demo = load_settings(config).demo
    assert demo.n_grasps >= 2000 and 6 * demo.object_variants >= 60 and demo.tilt_deg > 0
    override = tmp_path / "here.yaml"
    override.write_text(f"results: {tmp_path / 'results'}\n")
    proc = subprocess.run(
        [sys.executable, "-m", "snakemake", "-s", str(REPO / "Snakefile"), "-d", str(tmp_path / "wd"), "-n",
         "--configfile", str(config), str(override), "--", "train"],
        env=run_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=RUN_TIMEOUT_S,
    )
    assert proc.returncode == 0, proc.stdout[-4000:]
    stats = job_stats(proc.stdout)
    assert stats["demo"] == 1 and stats["train_model"] == 1, stats

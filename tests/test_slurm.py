"""forcelabel on SLURM (profiles/slurm, docs/scaling.md), with the real executor
plugin: what a shard job asks sbatch for (no scheduler needed), and on a live
scheduler, CI's dataset labelled through the profile with the local run's bytes, and
a shard job cancelled halfway (scancel) that the same command resumes.

The live tests need a SLURM that answers ``sinfo``: CI's ``.ci/run`` starts a
single-node one on the loopback (``.ci/slurm start``, Debian's SLURM 22.05, no job
accounting, so status queries go through squeue); elsewhere they are skipped, saying
why. They submit to the default partition with no account.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import time
from pathlib import Path

import pytest
import yaml

from forcelabel.config import default_settings, load_settings
from forcelabel.resources import LOCAL, job_resources
from projects import (
    REPO,
    SAMPLE_IDS,
    TEST_CONFIG,
    Project,
    executed_jobs,
    make_project,
    mtimes,
    read_table,
    run_env,
    shard_jobs_file,
    table_bytes,
)

pytestmark = pytest.mark.slow

PROFILE = REPO / "profiles" / "slurm"
#: The test cluster's settings on top of the profile: no accounting, so squeue
#: answers the status queries; the first status check after a second, not 40.
LIVE_ARGS = ("--profile", str(PROFILE), "--slurm-status-command", "squeue",
             "--slurm-init-seconds-before-status-checks", "1")
SLURM_TIMEOUT_S = 1200
#: The Snakefile's localrules: they run where Snakemake runs, never as SLURM jobs.
LOCAL_RULES = set(LOCAL)


def no_scheduler() -> str | None:
    """Why no SLURM scheduler can run the live tests here, or None when one answers."""
    if shutil.which("sinfo") is None or shutil.which("sbatch") is None:
        return "no SLURM on this machine (no sinfo, sbatch); .ci/slurm install && .ci/slurm start runs one"
    try:
        proc = subprocess.run(["sinfo", "--noheader", "--format=%t"], capture_output=True, text=True, timeout=30)
    except subprocess.TimeoutExpired:
        return "sinfo did not answer in 30 s"
    if proc.returncode != 0:
        reason = (proc.stderr.strip().splitlines() or ["no message"])[-1]
        return f"no SLURM scheduler answers (sinfo: {reason}); .ci/slurm start runs a single-node one"
    if not {"idle", "mix", "alloc"} & set(proc.stdout.split()):
        return f"no SLURM node is up (sinfo: {' '.join(proc.stdout.split()) or 'no node'})"
    return None


NO_SCHEDULER = no_scheduler()
live = pytest.mark.skipif(NO_SCHEDULER is not None, reason=f"live SLURM tests: {NO_SCHEDULER}")


def project_config(project: Project, *extra: Path) -> dict:
    """The complete config a project's run sees: the two-meshes config and ``extra``."""
    merged = yaml.safe_load(project.config.read_text())
    for path in extra:
        for key, value in yaml.safe_load(path.read_text()).items():
            merged[key] = {**merged.get(key, {}), **value} if isinstance(value, dict) else value
    return load_settings(merged)


def run_id(output: str) -> str:
    """The SLURM run ID of an executor's output (its jobs' name)."""
    m = re.search(r"SLURM run ID: (\S+)", output)
    assert m, output[-3000:]
    return m[1]


def squeue(name: str, states: str = "all") -> list[dict[str, str]]:
    """The jobs of SLURM job name ``name`` squeue still knows: id, state, comment (the
    plugin writes rule_<rule>_wildcards_<wildcards>), memory, time limit, CPUs."""
    proc = subprocess.run(
        ["squeue", "--noheader", f"--states={states}", f"--name={name}", "--format=%i|%T|%k|%m|%l|%C"],
        capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    keys = ("id", "state", "comment", "memory", "time", "cpus")
    return [dict(zip(keys, line.split("|"))) for line in proc.stdout.splitlines() if line.strip()]


def cancel_run(name: str) -> None:
    """scancel every job of the run ``name`` that is still queued or running."""
    subprocess.run(["scancel", f"--name={name}"], capture_output=True, timeout=60)


def minutes(limit: str) -> int:
    """A SLURM time limit ([D-]HH:MM:SS or MM:SS) in minutes."""
    days, _, rest = limit.rpartition("-")
    parts = [int(p) for p in rest.split(":")]
    while len(parts) < 3:
        parts.insert(0, 0)
    h, m, s = parts
    return (int(days or 0) * 24 + h) * 60 + m + (1 if s else 0)


# ------------------------------------------------------ the profile, no scheduler


def test_the_workflow_profile_holds_no_site_setting():
    """profiles/default is read on every run and overrides a site profile key by key:
    it must hold none of a site's settings (executor, jobs, resources, partition)."""
    workflow = yaml.safe_load((REPO / "profiles" / "default" / "profile.yaml").read_text())
    site = yaml.safe_load((PROFILE / "profile.yaml").read_text())
    assert site["executor"] == "slurm" and site["jobs"] >= 1 and site["latency-wait"] >= 1
    assert not set(workflow) & set(site), set(workflow) & set(site)
    site_keys = {"executor", "jobs", "cores", "default-resources", "set-resources", "set-threads", "resources",
                 "latency-wait", "local-cores"}
    assert not {k for k in workflow if k in site_keys or k.startswith("slurm-")}


@pytest.mark.skipif(shutil.which("sacct") is None,
                    reason="the SLURM executor plugin runs sacct before it submits: no SLURM client on this machine "
                           "(.ci/run installs one: .ci/slurm install)")
def test_a_shard_job_asks_sbatch_for_its_memory_time_and_cores(two_meshes_run, tmp_path):
    """The sbatch command of a label_shard job, as the executor plugin builds it from
    the rule's resources and a site's copy of the profile (its partition filled in),
    read from the plugin's report of a submission that no scheduler takes (SLURM_CONF
    names a file of no cluster, or SLURM is not installed). (The objects' hulls: the
    reference run's CoACD cache.)"""
    project = make_project(tmp_path, cache=two_meshes_run.cache)
    shard_jobs = shard_jobs_file(tmp_path)
    first = project.snakemake("-j2", "--until", "prepare_manifest", "decompose_object", configfiles=(shard_jobs,))
    assert first.returncode == 0, first.stdout[-4000:]
    site = tmp_path / "site"
    site.mkdir()
    profile = yaml.safe_load((PROFILE / "profile.yaml").read_text())
    profile["default-resources"]["slurm_partition"] = "compute"
    (site / "profile.yaml").write_text(yaml.safe_dump(profile))
    no_cluster = tmp_path / "no-cluster.conf"
    no_cluster.write_text("# no cluster here\n")
    env = {**run_env(), "SLURM_CONF": str(no_cluster)}
    target = project.results / "labels" / "samples" / "part-00000.parquet"
    proc = subprocess.run(  # the first status check after a second: the plugin waits for it before it stops
        project.command("--profile", str(site), "--slurm-init-seconds-before-status-checks", "1", str(target),
                        configfiles=(shard_jobs,)),
        cwd=project.root, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=600,
    )
    assert proc.returncode != 0, proc.stdout[-4000:]
    calls = re.findall(r"sbatch call:\s*\n\s*(sbatch .*)", proc.stdout)
    assert len(calls) == 1, proc.stdout[-6000:]
    call = calls[0]
    assert not target.exists()

    req = job_resources(project_config(project, shard_jobs), "label_shard", 4)  # shard 00000: 4 samples
    assert req.threads == 2 and req.mem_mb > 0 and req.runtime_min >= 1
    assert re.search(rf"\s--mem {req.mem_mb}\s", call), call
    assert re.search(rf"\s-t {req.runtime_min}\s", call), call
    assert re.search(rf"\s--cpus-per-task={req.threads}\s", call), call
    assert re.search(r"\s-p compute\s", call), call
    assert "--comment rule_label_shard_wildcards_00000" in call, call
    assert "--gpus" not in call and "--gres" not in call
    # the job runs this rule's job alone, through the plugin's job step
    assert "--executor slurm-jobstep" in call and "label_shard:shard=00000" in call, call


# ------------------------------------------------------------ a live scheduler


@pytest.fixture(scope="module")
def local_reference(two_meshes_run) -> Project:
    """The two-meshes dataset labelled locally, as configured (a job per stage; shared:
    fixtures.two_meshes_run)."""
    return two_meshes_run


@live
def test_two_meshes_through_the_slurm_profile_gives_the_local_bytes(local_reference, tmp_path):
    """Every job of the two-meshes dataset in the default execution (a job per shard)
    runs as a SLURM job of the profile, each asking for its rule's memory, time and
    cores; the label tables are the local run's (a job per sample and stage), byte for
    byte. (What a per-sample rule's job asks for is tests/test_resources.py's; the
    decompose_object jobs hit the reference run's CoACD cache.)"""
    project = make_project(tmp_path, cache=local_reference.cache)
    shard_jobs = shard_jobs_file(tmp_path)
    proc = subprocess.run(
        project.command(*LIVE_ARGS, configfiles=(shard_jobs,)), cwd=project.root, env=run_env(),
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=SLURM_TIMEOUT_S,
    )
    name = run_id(proc.stdout)
    try:
        assert proc.returncode == 0, proc.stdout[-6000:]
        assert table_bytes(project.results) == table_bytes(local_reference.results)
        assert sorted(table_bytes(project.results)) == sorted(table_bytes(local_reference.results))

        ran = [rule for rule, _ in executed_jobs(proc.stdout) if rule != "all"]
        assert LOCAL_RULES - {"optimise_summary"} <= set(ran)  # `all` optimises nothing
        submitted = [rule for rule in ran if rule not in LOCAL_RULES]
        jobs = squeue(name)  # MinJobAge keeps finished jobs in squeue for minutes
        assert {j["state"] for j in jobs} == {"COMPLETED"}, jobs
        assert len(jobs) == len(submitted) == len(re.findall(r"has been submitted with SLURM jobid", proc.stdout))
        config = project_config(project, shard_jobs)
        per_shard = TEST_CONFIG["shard"]["samples_per_shard"]
        shards = {"shard_00000": per_shard, "shard_00001": len(SAMPLE_IDS) - per_shard}
        seen = set()
        for job in jobs:
            rule = re.fullmatch(r"rule_(\w+?)(?:_wildcards_(.*))?", job["comment"])
            assert rule, job
            name_, wildcards = rule[1], rule[2] or ""
            scope_samples = shards.get(f"shard_{wildcards}", len(SAMPLE_IDS))
            req = job_resources(config, name_, scope_samples)
            assert job["memory"] == f"{req.mem_mb}M", job
            assert minutes(job["time"]) == req.runtime_min, job
            assert int(job["cpus"]) == req.threads, job
            seen.add(name_)
        assert seen == {"decompose_object", "label_shard", "grasp_metrics", "report"}
    finally:
        cancel_run(name)


@pytest.fixture(scope="module")
def full_sweep(tmp_path_factory, two_meshes_run) -> Project:
    """The two-meshes data with the method's full sweep (25 + 20 candidates of 1 s), so
    that a shard job runs long enough to be cancelled halfway, labelled locally in
    shard jobs, uninterrupted, up to the summary (CoACD's hulls from the reference
    run's cache)."""
    root = tmp_path_factory.mktemp("full_sweep_local")
    project = make_project(root, cache=two_meshes_run.cache)
    project.config.write_text(yaml.safe_dump(full_sweep_config(project)))
    shard_jobs = shard_jobs_file(root)
    proc = project.snakemake("-j2", str(project.results / "summary.md"), configfiles=(shard_jobs,))
    assert proc.returncode == 0, proc.stdout[-4000:]
    return project


def full_sweep_config(project: Project) -> dict:
    config = yaml.safe_load(project.config.read_text())
    default = default_settings()
    config["scene"] = {**config.get("scene", {}), "duration_s": default.scene.duration_s}
    config["sweep"] = default.sweep.as_dict()
    return config


@live
def test_a_shard_job_cancelled_on_slurm_resumes_by_rerunning_the_same_command(full_sweep, tmp_path):
    """scancel a label_shard job after its first sample and before its last: the run
    (up to the summary) fails; the same command again finishes it, relabelling none of
    the samples the cancelled job had labelled, and the tables are an uninterrupted
    run's bytes."""
    project = make_project(tmp_path, cache=full_sweep.cache)
    project.config.write_text(yaml.safe_dump(full_sweep_config(project)))
    shard_jobs = shard_jobs_file(tmp_path)
    command = project.command(*LIVE_ARGS, str(project.results / "summary.md"), configfiles=(shard_jobs,))
    first_shard = SAMPLE_IDS[: TEST_CONFIG["shard"]["samples_per_shard"]]
    labels = project.results / "work" / "labels"
    log = tmp_path / "cancelled.log"
    name = None
    try:
        with open(log, "w") as out:
            run = subprocess.Popen(command, cwd=project.root, env=run_env(), stdout=out, stderr=subprocess.STDOUT)
            deadline = time.monotonic() + SLURM_TIMEOUT_S
            job = None
            while job is None:
                assert run.poll() is None, (
                    "the run ended before its shard job could be cancelled:\n" + log.read_text()[-4000:])
                assert time.monotonic() < deadline, "no shard job labelled a sample in time"
                done = [s for s in first_shard if (labels / f"{s}.npz").exists()]
                if name is None and "SLURM run ID" in log.read_text():
                    name = run_id(log.read_text())
                if name and 1 <= len(done) < len(first_shard):
                    running = [j for j in squeue(name, "RUNNING") if j["comment"] == "rule_label_shard_wildcards_00000"]
                    if running:
                        job = running[0]
                        subprocess.run(["scancel", job["id"]], check=True, timeout=60)
                time.sleep(0.1)
            assert run.wait(timeout=SLURM_TIMEOUT_S) != 0
        output = log.read_text()
        assert f"SLURM-job '{job['id']}' failed, SLURM status is: 'CANCELLED'" in output, output[-4000:]
        assert not (project.results / "summary.md").exists()
        assert squeue(name, "PENDING,RUNNING") == []  # the failed run left nothing behind
        kept = [labels / f"{s}.npz" for s in first_shard if (labels / f"{s}.npz").exists()]
        assert 1 <= len(kept) < len(first_shard), kept
        before = mtimes(kept)

        again = subprocess.run(command, cwd=project.root, env=run_env(), stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True, timeout=SLURM_TIMEOUT_S)
        name = run_id(again.stdout)
        assert again.returncode == 0, again.stdout[-6000:]
        assert "label_shard" in [rule for rule, _ in executed_jobs(again.stdout)]
        assert mtimes(kept) == before  # the cancelled job's labels were kept, not redone
        shard_log = (project.results / "logs" / "label_shard" / "00000.log").read_text()
        assert shard_log.count("labelled already") == len(kept), shard_log
        assert table_bytes(project.results) == table_bytes(full_sweep.results)
        assert read_table(project.results, "samples").column("status").to_pylist() == ["labelled"] * len(SAMPLE_IDS)
    finally:
        if name:
            cancel_run(name)

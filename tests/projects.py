"""Workflow runs for the tests: a project folder per run, Snakemake in a subprocess,
and readers of what a run leaves.

Every run is a *project*: a folder with its own config (the two-meshes config with
its results and cache moved there), results, CoACD cache and Snakemake working
directory (``-d``, so ``.snakemake/`` with its locks and metadata is the project's,
not the repository's; it holds a copy of the repository's ``config.yaml``, which the
Snakefile's ``configfile:`` reads as it does from the repository root).
"""

from __future__ import annotations

import csv
import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pyarrow.dataset as ds
import yaml

REPO = Path(__file__).resolve().parents[1]

TEST_DIR = REPO / ".test" / "two-meshes"

TEST_CONFIG = yaml.safe_load((TEST_DIR / "config.yaml").read_text())

TEST_DATA = TEST_DIR / "data"

MANIFEST_NAME = Path(TEST_CONFIG["dataset"]).name

with open(TEST_DATA / MANIFEST_NAME, newline="") as fh:
    MANIFEST = list(csv.DictReader(fh, delimiter="\t"))

SAMPLE_IDS = [row["sample_id"] for row in MANIFEST]

PER_SHARD = TEST_CONFIG["shard"]["samples_per_shard"]

N_SHARDS = -(-len(SAMPLE_IDS) // PER_SHARD)

RUN_TIMEOUT_S = 600

LABEL_COLUMNS = ("dampratio", "dampratio_at_edge", "displacement", "displacement_norm", "label_frame",
                 "label_time", "object_position", "object_quaternion", "com_object", "stable", "weight")


@dataclass
class Project:
    """One workflow run's folders: config, results, cache, Snakemake workdir."""

    root: Path
    config: Path
    results: Path
    cache: Path
    workdir: Path
    output: str = ""  # the first run's Snakemake output, where a fixture keeps it
    object_logs: str = ""  # its decompose_object logs, as they were after it

    def command(self, *args: str, configfiles: tuple[Path, ...] = ()) -> list[str]:
        return [
            sys.executable, "-m", "snakemake", "-s", str(REPO / "Snakefile"), "-d", str(self.workdir),
            "--configfile", str(self.config), *map(str, configfiles), *args,
        ]

    def snakemake(self, *args: str, configfiles: tuple[Path, ...] = ()) -> subprocess.CompletedProcess:
        """Run Snakemake; stdout and stderr together in ``.stdout``."""
        return subprocess.run(
            self.command(*args, configfiles=configfiles), cwd=self.root, env=run_env(),
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=RUN_TIMEOUT_S,
        )

    def run(self, *args: str) -> subprocess.CompletedProcess:
        """A real run (``-j2``) that must succeed."""
        proc = self.snakemake("-j2", *args)
        assert proc.returncode == 0, f"snakemake -j2 {' '.join(args)} failed:\n{proc.stdout[-6000:]}"
        return proc

    def logs(self, stage: str) -> str:
        return "".join(p.read_text() for p in sorted((self.results / "logs" / stage).glob("*.log")))


def run_env() -> dict[str, str]:
    """The environment of a run: this interpreter's ``forcelabel`` first on PATH."""
    env = dict(os.environ)
    env["PATH"] = os.pathsep.join([str(Path(sys.executable).parent), env.get("PATH", "")])
    return env


def shard_jobs_file(root: Path, **config) -> Path:
    """A config file ``root/shard_jobs.yaml`` of ``execution.jobs: shard`` (the default
    execution, over the two-meshes config's job per sample) and ``config``'s sections."""
    path = root / "shard_jobs.yaml"
    path.write_text(yaml.safe_dump({"execution": {"jobs": "shard"}, **config}))
    return path


def make_project(root: Path, data: Path = TEST_DATA, cache: Path | None = None) -> Project:
    """A project in ``root`` running the two-meshes config on ``data`` (a copy of
    .test/two-meshes/data), with its own results and, unless given, its own cache."""
    root.mkdir(parents=True, exist_ok=True)
    cache = cache or root / "cache"
    config = yaml.safe_load(yaml.safe_dump(TEST_CONFIG))
    config["dataset"] = str(data / MANIFEST_NAME)
    config["results"] = str(root / "results")
    config.setdefault("decompose", {}).setdefault("object", {})["cache"] = str(cache)
    (root / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    workdir = root / "wd"
    workdir.mkdir(exist_ok=True)
    shutil.copy(REPO / "config.yaml", workdir / "config.yaml")
    return Project(root, root / "config.yaml", root / "results", cache, workdir)


def job_stats(output: str) -> dict[str, int]:
    """The first 'Job stats' table of a Snakemake output: rule -> job count."""
    lines = output.splitlines()
    if "Job stats:" not in lines:
        return {}  # no job to run
    start = lines.index("Job stats:")
    assert lines[start + 1].split() == ["job", "count"] and set(lines[start + 2]) <= {"-", " "}
    counts = {}
    for line in lines[start + 3 :]:
        m = re.fullmatch(r"(\w+)\s+(\d+)", line.strip())
        if not m:
            break
        counts[m[1]] = int(m[2])
    return counts

#: A job's message line (common.smk job_message): rule, wildcards, what, its request.
JOB_MESSAGE = re.compile(r"^Job \d+: (\w+)((?: \w+=[^,:\s]+(?:,)?)*): .* \[([^\]]*)\]$", re.M)


def job_messages(output: str) -> list[tuple[str, str, dict[str, str]]]:
    """(rule, wildcards, request) of every job message of a Snakemake output, in order."""
    return [(m[1], m[2].strip(), dict(item.split("=", 1) for item in m[3].split(", ")))
            for m in JOB_MESSAGE.finditer(output)]


def executed_jobs(output: str) -> list[tuple[str, str]]:
    """The (rule, wildcards) of every job a Snakemake output shows being run: its
    message line, or (a target rule, which has none) its rule block."""
    jobs = [(m.start(), rule, w) for m, (rule, w, _) in zip(JOB_MESSAGE.finditer(output), job_messages(output))]
    blocks = re.finditer(r"^(?:local)?(?:rule|checkpoint) (\w+):\n((?:    .*\n?)*)", output, re.M)
    for m in blocks:
        w = re.search(r"^    wildcards: (.*)$", m[2], re.M)
        jobs.append((m.start(), m[1], w[1].strip() if w else ""))
    return [(rule, w) for _, rule, w in sorted(jobs)]


def table_bytes(results: Path) -> dict[str, bytes]:
    """The label tables' shard files: path relative to labels/ -> bytes."""
    labels = results / "labels"
    return {str(p.relative_to(labels)): p.read_bytes() for p in sorted(labels.rglob("*.parquet"))}


def read_table(results: Path, name: str):
    return ds.dataset(results / "labels" / name, format="parquet").to_table()


def mtimes(paths) -> dict[str, int]:
    """Every file under ``paths`` (files or folders): path -> mtime in ns."""
    out = {}
    for path in paths:
        files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
        for f in files:
            out[str(f)] = f.stat().st_mtime_ns
    return out


def stray_files(results: Path) -> list[str]:
    """Half-written files a stage or Snakemake may leave: temporaries by name."""
    return sorted(str(p) for p in results.rglob("*") if ".tmp" in p.name or p.name.endswith("~"))


def processes_mentioning(text: str) -> list[str]:
    """Command lines of live processes that mention ``text`` (a project's folder)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            state = next(line for line in (entry / "status").read_text().splitlines() if line.startswith("State:"))
        except (OSError, StopIteration):
            continue
        if text in cmdline and "zombie" not in state:
            found.append(cmdline)
    return found


def forcelabel_retry(results: Path) -> subprocess.CompletedProcess:
    """``forcelabel retry --results RESULTS``, stdout and stderr together."""
    return subprocess.run(
        [str(Path(sys.executable).parent / "forcelabel"), "retry", "--results", str(results)],
        env=run_env(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=120,
    )

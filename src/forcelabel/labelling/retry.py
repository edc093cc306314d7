"""Retrying failed samples: forget their outputs, so that the next run redoes them.

After the cause of a failure is fixed (a repaired mesh, a longer CoACD time limit),
``forcelabel retry`` removes the failed samples' stage outputs from the stage that
failed onwards, the shards that hold them and the run summary; ``snakemake -j2``
then reruns exactly those samples and rewrites those shards (from the kept label
files of their other samples) and the summary. Labelled samples are left untouched.

Removing the shards and the summary is what makes Snakemake redo anything: Snakemake
(9, as this workflow requires) rebuilds a missing intermediate file (a sample's scene
or label file) only when a job that needs it has to run, and a shard and summary that
are still in place and up to date need nothing.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pyarrow.dataset as ds

from forcelabel.datasets.prepare import read_prepared
from forcelabel.labelling.paths import SAMPLE_FILES, STAGE_OF

#: A sample's per-stage outputs, in pipeline order, relative to the results folder.
STAGE_OUTPUTS = tuple((STAGE_OF[name], template) for name, template in SAMPLE_FILES.items())

#: The run's outputs built from every shard, relative to the results folder.
RUN_OUTPUTS = ("summary.md",)


def _failed_samples(samples_dir: Path) -> dict[str, tuple[str, str]]:
    """Failed sample id -> (its failed stage, the file name of the shard holding it).

    A shard has the same file name in ``labels/samples/`` and ``labels/contacts/``.
    """
    out = {}
    for fragment in ds.dataset(samples_dir, format="parquet").get_fragments():
        table = fragment.to_table(columns=["sample_id", "status", "failed_stage"]).to_pydict()
        name = Path(fragment.path).name
        for sample_id, status, stage in zip(table["sample_id"], table["status"], table["failed_stage"]):
            if status == "failed":
                out[sample_id] = (stage, name)
    return out


def retry_failed(results: str | Path, dry_run: bool = False) -> list[tuple[str, str, list[Path]]]:
    """Remove the outputs of every failed sample from its failed stage on.

    Also removed: the shards (samples and contacts) that hold a failed sample, and
    the summary. Returns (sample id, failed stage, removed paths) per failed sample;
    a shard is listed with the first of its failed samples, the summary with the
    first failed sample.
    """
    results = Path(results)
    samples_dir = results / "labels" / "samples"
    if not samples_dir.exists():
        return []
    failed = _failed_samples(samples_dir)
    if not failed:
        return []
    prepared = read_prepared(results / "manifest.parquet")
    stages = [s for s, _ in STAGE_OUTPUTS]
    seen: set[Path] = set()

    def remove(path: Path, removed: list[Path]) -> None:
        if path in seen or not (path.exists() or path.is_symlink()):
            return
        seen.add(path)
        removed.append(path)
        if not dry_run:
            shutil.rmtree(path) if path.is_dir() and not path.is_symlink() else path.unlink()

    done = []
    for sample_id, (stage, shard_name) in failed.items():
        # a manifest row's failure is recorded by the sample's first stage, decompose_hand:
        # its object's hulls (other samples' too) are left alone
        stage_on = "decompose_hand" if stage == "manifest" else stage
        first = stages.index(stage_on) if stage_on in stages else 0
        removed: list[Path] = []
        for _, pattern in STAGE_OUTPUTS[first:]:
            remove(results / pattern.format(sample=sample_id, key=prepared.key(sample_id)), removed)
        for table in ("samples", "contacts"):
            remove(results / "labels" / table / shard_name, removed)
        for name in RUN_OUTPUTS:
            remove(results / name, removed)
        done.append((sample_id, stage, removed))
    return done

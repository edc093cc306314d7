"""Retrying failed samples: forget their outputs, so that the next run redoes them.

After the cause of a failure is fixed (a repaired mesh, a longer CoACD time limit),
``forcelabel retry`` removes the failed samples' stage outputs from the stage that
failed onwards, and ``snakemake -j2`` then reruns exactly those samples (and
rewrites the shards that hold them); labelled samples are left untouched.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pyarrow.dataset as ds

from forcelabel.prepare import read_prepared

#: A sample's per-stage outputs, in pipeline order, relative to the results folder.
STAGE_OUTPUTS = (
    ("decompose_object", "work/object_hulls/{key}.npz"),
    ("decompose_hand", "work/hand_hulls/{sample}.npz"),
    ("scene", "scenes/{sample}"),
    ("simulate", "work/sweep/{sample}.npz"),
    ("select", "work/labels/{sample}.npz"),
)


def retry_failed(results: str | Path, dry_run: bool = False) -> list[tuple[str, str, list[Path]]]:
    """Remove the outputs of every failed sample from its failed stage on.

    Returns (sample id, failed stage, removed paths) per failed sample.
    """
    results = Path(results)
    samples_dir = results / "labels" / "samples"
    if not samples_dir.exists():
        return []
    table = ds.dataset(samples_dir, format="parquet").to_table(
        columns=["sample_id", "status", "failed_stage"]
    ).to_pydict()
    prepared = read_prepared(results / "manifest.parquet")
    stages = [s for s, _ in STAGE_OUTPUTS]
    done = []
    for sample_id, status, stage in zip(table["sample_id"], table["status"], table["failed_stage"]):
        if status != "failed":
            continue
        first = stages.index(stage) if stage in stages else 0
        removed = []
        for _, pattern in STAGE_OUTPUTS[first:]:
            path = results / pattern.format(sample=sample_id, key=prepared.key(sample_id))
            if path.exists():
                removed.append(path)
                if not dry_run:
                    shutil.rmtree(path) if path.is_dir() else path.unlink()
        done.append((sample_id, stage, removed))
    return done

"""Stage 5 (rule ``label_shard``, ``forcelabel label-shard``): every per-sample stage
of a shard's samples (1, the hand, to 4), in one process, then its shard.

The per-sample rules (``execution.jobs: sample``) start one ``forcelabel`` process
per stage and sample, which costs more than the physics of a small object. By
default (``execution.jobs: shard``, docs/scaling.md) one job per shard runs the same
stage functions, in the same order, for each of its samples and writes the same
per-sample files, so that its shards are byte-identical to the per-sample rules'.
The object hulls come from rule ``decompose_object`` (once per object, not per
shard).

A sample whose label file is already there, made from the same inputs (the content
of its hand mesh and labels, its object and its hulls, its pose, the label settings:
:func:`forcelabel.labelling.settings.label_inputs`), is not redone: a job that was
killed resumes at the sample it was on, a retried shard redoes only its failed
samples, and a sample whose hand or object changed is labelled again, alone.
"""

from __future__ import annotations

import logging
import shutil
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from forcelabel.config import Settings
from forcelabel.failures import read_failure
from forcelabel.files import load_npz
from forcelabel.labelling.paths import sample_paths
from forcelabel.labelling.settings import label_inputs

log = logging.getLogger(__name__)

def is_labelled(path: Path, inputs: str) -> bool:
    """Whether ``path`` holds a label (not a failure record) made from ``inputs``
    (:func:`forcelabel.labelling.settings.label_inputs`)."""
    if not path.is_file():
        return False
    try:
        arrays = load_npz(path)
    except Exception:  # a damaged file: redo it
        return False
    return "failed_stage" not in arrays and str(arrays.get("inputs", np.array(""))) == inputs


def release_memory() -> None:
    """Empty MuJoCo's asset cache, which would otherwise keep every scene's meshes.

    MuJoCo keeps each mesh file it decodes in a process-wide cache (500 MB by default)
    so that loading the same file again is quick. A shard job loads each scene's
    meshes once and never again, so without this the cache would grow by a scene's
    meshes a sample; emptied after each sample the job's memory stays flat.
    """
    import mujoco

    mujoco.mj_clearCache(mujoco.mj_getCache())


@dataclass(frozen=True)
class _Scened:
    """A sample whose scene is made: its place n in the shard, its manifest Sample,
    file paths, label inputs, compiled model (None: the scene failed) and the seconds
    spent on it so far."""

    n: int
    sample: object
    paths: dict
    inputs: str
    model: object
    seconds: float


def label_samples(
    prepared,
    sample_ids: Iterable[str],
    results: str | Path,
    settings: Settings,
    nthread: int = 1,
    keep_intermediate: bool = False,
    keep_scenes: bool = True,
    progress: Callable[[str], None] | None = None,
) -> list[Path]:
    """Run every per-sample stage for ``sample_ids``; return their label files.

    ``prepared`` is the prepared manifest; the object hulls (rule decompose_object)
    must exist. Every stage runs with ``settings``. Hand hulls, the sweep's scenes and
    sweeps are removed after use unless ``keep_intermediate``; the scenes users open
    unless ``keep_scenes``.
    With ``sweep.backend: warp`` every sample's scene is made first, then all are
    searched at once on MuJoCo Warp (:func:`forcelabel.labelling.sweep_warp.search_scenes`),
    then each is labelled from the CPU's simulation of its chosen r.
    ``progress`` gets one line per sample (:func:`progress_line`: n of N, its outcome,
    seconds, the shard's ETA); default: the log.
    """
    import time

    from forcelabel.labelling.decompose_hand import run_decompose_hand
    from forcelabel.labelling.label import run_label
    from forcelabel.labelling.scene import run_scene
    from forcelabel.labelling.sweep import run_sweep

    report = progress if progress is not None else log.info
    warp = settings.sweep.backend == "warp"
    if warp:
        from forcelabel.labelling.sweep_warp import require_warp, search_scenes, sweeper

        require_warp()  # before any work: one line if it is not installed
    sample_ids = list(sample_ids)
    out = []
    spent: list[float] = []  # seconds of each sample labelled by this call
    waiting: list[_Scened] = []  # with the warp backend: the samples whose scenes wait for one search

    def finish(job: _Scened, found=None) -> None:
        t0 = time.perf_counter()
        paths, sample = job.paths, job.sample
        warp_sweep = sweeper(paths["work_scene"], settings, found, nthread) if warp else None
        run_sweep(paths["work_scene"], paths["sweep"], settings, nthread=nthread, model=job.model, sweeper=warp_sweep)
        run_label(paths["work_scene"], paths["sweep"], paths["labels"], paths["scene"], settings,
                   mirrored=sample.side == "left", model=job.model, sample=sample, inputs=job.inputs)
        if not keep_intermediate:
            _remove_intermediates(paths)
        if not keep_scenes:
            shutil.rmtree(paths["scene"], ignore_errors=True)
        release_memory()
        failure = read_failure(load_npz(paths["labels"]))
        spent.append(job.seconds + time.perf_counter() - t0)
        outcome = "labelled" if failure is None else f"failed at {failure.stage}: {failure.reason}"
        report(progress_line(job.n, len(sample_ids), sample.sample_id, outcome, spent[-1], spent))

    for n, sample_id in enumerate(sample_ids, start=1):
        t0 = time.perf_counter()
        sample = prepared.sample(sample_id)
        paths = sample_paths(results, sample_id, prepared.key(sample_id))
        out.append(paths["labels"])
        inputs = label_inputs(sample, prepared.key(sample_id), paths["object_hulls"], settings)
        if is_labelled(paths["labels"], inputs) and (paths["scene"].is_dir() or not keep_scenes):
            if not keep_intermediate:  # a run killed between the label and its clean-up left them
                _remove_intermediates(paths)
            report(progress_line(n, len(sample_ids), sample_id, "labelled already", None, spent))
            continue
        run_decompose_hand(sample.hand_mesh, sample.hand_labels, sample.side, paths["hand_hulls"], settings,
                           problem=prepared.problem(sample_id), mano=sample.mano)
        # the scene is compiled once, and its model handed on
        model = run_scene(sample, paths["hand_hulls"], paths["object_hulls"], paths["work_scene"], settings)
        job = _Scened(n, sample, paths, inputs, model, time.perf_counter() - t0)
        if warp:
            waiting.append(job)
        else:
            finish(job)
    if waiting:
        t0 = time.perf_counter()
        searched = [job for job in waiting if job.model is not None]  # a scene that failed has no model
        found = dict(zip([job.sample.sample_id for job in searched],
                         search_scenes([job.paths["work_scene"] for job in searched], settings)))
        share = (time.perf_counter() - t0) / len(waiting)
        for job in waiting:
            finish(replace(job, seconds=job.seconds + share), found=found.get(job.sample.sample_id))
    return out


def _remove_intermediates(paths: dict[str, Path]) -> None:
    """Remove a sample's hand hulls, sweep scene and sweep (its label keeps what they gave)."""
    paths["hand_hulls"].unlink(missing_ok=True)
    paths["sweep"].unlink(missing_ok=True)
    shutil.rmtree(paths["work_scene"], ignore_errors=True)


def progress_line(n: int, total: int, sample_id: str, outcome: str, seconds: float | None,
                  spent: list[float]) -> str:
    """One sample's progress line, ``label_shard 3/12 demo_007_bottle_power: labelled, 4.1 s, ETA 37 s``:
    its place in the shard, its outcome, its seconds (None: not redone) and the
    remaining samples' time at the mean of ``spent`` (the seconds of those labelled)."""
    line = f"label_shard {n}/{total} {sample_id}: {outcome}"
    if seconds is not None:
        line += f", {seconds:.1f} s"
    if spent and n < total:
        line += f", ETA {(total - n) * sum(spent) / len(spent):.0f} s"
    return line

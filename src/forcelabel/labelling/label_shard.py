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
import re
import shutil
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from forcelabel.config import Settings
from forcelabel.failures import read_failure
from forcelabel.files import load_npz
from forcelabel.labelling.paths import sample_paths
from forcelabel.labelling.settings import label_inputs

log = logging.getLogger(__name__)

#: A shard call's last log line: the samples it labelled, of how many, its wall seconds
#: and the seconds of their sweeps (the sweeps' share, %).
SUMMARY_LINE = "label_shard: %d of %d samples labelled in %.2f s, %.2f s of it in their sweeps (%.0f %%)"
_SUMMARY_PATTERN = re.compile(r"label_shard: (\d+) of (\d+) samples labelled in ([\d.]+) s, "
                              r"([\d.]+) s of it in their sweeps \((\d+) %\)")


@dataclass(frozen=True)
class ShardTiming:
    """What a :data:`SUMMARY_LINE` says: samples labelled of ``samples``, wall and
    sweep seconds."""

    labelled: int
    samples: int
    wall_s: float
    sweeps_s: float


def read_summary_lines(text: str) -> list[ShardTiming]:
    """Every :data:`SUMMARY_LINE` in ``text`` (a log, a process's stderr), in order."""
    return [ShardTiming(int(m[1]), int(m[2]), float(m[3]), float(m[4])) for m in _SUMMARY_PATTERN.finditer(text)]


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
    idle_helper: bool = False,
) -> list[Path]:
    """Run every per-sample stage for ``sample_ids``; return their label files.

    ``prepared`` is the prepared manifest; the object hulls (rule decompose_object)
    must exist. Every stage runs with ``settings``. Hand hulls, the sweep's scenes and
    sweeps are removed after use unless ``keep_intermediate``; the scenes users open
    unless ``keep_scenes``.

    On the CPU backend the stages run one after another; with ``idle_helper``
    (``execution.idle_helper``) this thread runs the sweeps (MuJoCo's ``nthread``
    threads) and a helper thread of Linux's idle class (:func:`background_thread`) makes
    the next sample's hand hulls and scene and labels the last one meanwhile, on the
    cores the sweep leaves idle (its candidates end unevenly). The helper takes only
    cores nothing else wants: where other programs hold them it all but stops, hence
    off by default. Each stage is the same function on the same inputs either way: the
    same bytes out.
    With ``sweep.backend: warp`` every sample's scene is made first, then all are
    searched at once on MuJoCo Warp (:func:`forcelabel.labelling.sweep_warp.search_scenes`),
    then each is labelled from the CPU's simulation of its chosen r.
    ``progress`` gets one line per sample, in the order of ``sample_ids``
    (:func:`progress_line`: n of N, its outcome, seconds, the shard's ETA); default: the log.
    At the end one log line says how many samples this call labelled, in how many wall
    seconds, and how many of those were the sweeps' (the rest: the other stages).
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
    out = [sample_paths(results, s, prepared.key(s))["labels"] for s in sample_ids]
    redone, since = 0, None  # samples labelled by this call, and when the first began
    swept = 0.0  # wall seconds in the sweeps (on the warp backend, the search too)
    started = time.perf_counter()

    def eta(n: int) -> float | None:
        """The rest of the shard at this call's pace so far (wall seconds); None before any."""
        if not redone:
            return None
        return (len(sample_ids) - n) * (time.perf_counter() - since) / redone

    def make_scene(n: int, sample_id: str) -> _Scened | None:
        """Stages 1-2 of a sample (its hand hulls, its scene); None where its label is current."""
        nonlocal since
        t0 = time.perf_counter()
        sample = prepared.sample(sample_id)
        paths = sample_paths(results, sample_id, prepared.key(sample_id))
        inputs = label_inputs(sample, prepared.key(sample_id), paths["object_hulls"], settings)
        if is_labelled(paths["labels"], inputs) and (paths["scene"].is_dir() or not keep_scenes):
            if not keep_intermediate:  # a run killed between the label and its clean-up left them
                _remove_intermediates(paths)
            return None
        if since is None:
            since = t0
        run_decompose_hand(sample.hand_mesh, sample.hand_labels, sample.side, paths["hand_hulls"], settings,
                           problem=prepared.problem(sample_id), mano=sample.mano)
        # the scene is compiled once, and its model handed on
        model = run_scene(sample, paths["hand_hulls"], paths["object_hulls"], paths["work_scene"], settings)
        return _Scened(n, sample, paths, inputs, model, time.perf_counter() - t0)

    def sweep(job: _Scened, found=None) -> float:
        """Stage 3 of a sample: its wall seconds."""
        nonlocal swept
        t0 = time.perf_counter()
        warp_sweep = sweeper(job.paths["work_scene"], settings, found, nthread) if warp else None
        run_sweep(job.paths["work_scene"], job.paths["sweep"], settings, nthread=nthread, model=job.model,
                  sweeper=warp_sweep)
        seconds = time.perf_counter() - t0
        swept += seconds
        return seconds

    def summary() -> None:
        """One log line: the samples this call labelled, its wall seconds and the sweeps' share."""
        if redone:
            wall = time.perf_counter() - started
            log.info(SUMMARY_LINE, redone, len(sample_ids), wall, swept, 100.0 * swept / wall if wall > 0 else 0.0)

    def label(job: _Scened, swept_s: float) -> None:
        """Stage 4 of a sample, its clean-up and its progress line."""
        nonlocal redone
        t0 = time.perf_counter()
        paths, sample = job.paths, job.sample
        run_label(paths["work_scene"], paths["sweep"], paths["labels"], paths["scene"], settings,
                  mirrored=sample.side == "left", model=job.model, sample=sample, inputs=job.inputs)
        if not keep_intermediate:
            _remove_intermediates(paths)
        if not keep_scenes:
            shutil.rmtree(paths["scene"], ignore_errors=True)
        release_memory()
        failure = read_failure(load_npz(paths["labels"]))
        redone += 1
        outcome = "labelled" if failure is None else f"failed at {failure.stage}: {failure.reason}"
        seconds = job.seconds + swept_s + time.perf_counter() - t0
        report(progress_line(job.n, len(sample_ids), sample.sample_id, outcome, seconds, eta(job.n)))

    def labelled_already(n: int) -> None:
        report(progress_line(n, len(sample_ids), sample_ids[n - 1], "labelled already", None, eta(n)))

    if warp:
        waiting = []  # the samples whose scenes wait for one search
        for n, sample_id in enumerate(sample_ids, start=1):
            job = make_scene(n, sample_id)
            if job is None:
                labelled_already(n)
            else:
                waiting.append(job)
        if waiting:
            t0 = time.perf_counter()
            searched = [job for job in waiting if job.model is not None]  # a scene that failed has no model
            found = dict(zip([job.sample.sample_id for job in searched],
                             search_scenes([job.paths["work_scene"] for job in searched], settings)))
            searching = time.perf_counter() - t0
            swept += searching
            for job in waiting:
                label(job, searching / len(waiting) + sweep(job, found.get(job.sample.sample_id)))
        summary()
        return out

    # one helper, first in first out: each sample's line follows the one before it
    with background_thread(idle_helper) as helper:
        lines = []
        scene = helper.submit(make_scene, 1, sample_ids[0]) if sample_ids else None
        for n in range(1, len(sample_ids) + 1):
            job = scene.result()
            if n < len(sample_ids):
                scene = helper.submit(make_scene, n + 1, sample_ids[n])  # beside this sweep
            if job is None:
                lines.append(helper.submit(labelled_already, n))
            else:
                lines.append(helper.submit(label, job, sweep(job)))  # beside the next sweep
        for done in lines:
            done.result()  # an error of the helper's is raised here
    summary()
    return out


@contextmanager
def background_thread(wanted: bool = True):
    """A single-thread executor whose thread runs in Linux's idle scheduling class
    (``SCHED_IDLE``), so that it takes only the cores nothing else wants; where that is
    not ``wanted`` or not granted, an executor that runs each task at once on the
    caller's thread (:class:`_Inline`). Yields the executor (``submit`` returns a Future)."""
    from concurrent.futures import ThreadPoolExecutor

    if not wanted:
        yield _Inline()
        return
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="label-helper") as pool:
        yield pool if pool.submit(_idle_class).result() else _Inline()


class _Inline:
    """An executor that runs each task at once on the caller's thread; a task's error is
    raised where its result is asked for, as a thread's would be."""

    @staticmethod
    def submit(fn, *args):
        from concurrent.futures import Future

        future = Future()
        try:
            future.set_result(fn(*args))
        except BaseException as err:
            future.set_exception(err)
        return future


def _idle_class() -> bool:
    """Put the calling thread (alone) in Linux's idle scheduling class; whether the
    system granted it."""
    import os

    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
        return True
    except (AttributeError, OSError):
        return False


def _remove_intermediates(paths: dict[str, Path]) -> None:
    """Remove a sample's hand hulls, sweep scene and sweep (its label keeps what they gave)."""
    paths["hand_hulls"].unlink(missing_ok=True)
    paths["sweep"].unlink(missing_ok=True)
    shutil.rmtree(paths["work_scene"], ignore_errors=True)


def progress_line(n: int, total: int, sample_id: str, outcome: str, seconds: float | None,
                  eta_s: float | None) -> str:
    """One sample's progress line, ``label_shard 3/12 demo_007_bottle_power: labelled, 4.1 s, ETA 37 s``:
    its place in the shard, its outcome, its seconds (None: not redone) and the
    estimated wall seconds left in the shard (None: no estimate yet)."""
    line = f"label_shard {n}/{total} {sample_id}: {outcome}"
    if seconds is not None:
        line += f", {seconds:.1f} s"
    if eta_s is not None and n < total:
        line += f", ETA {eta_s:.0f} s"
    return line

"""What each rule's job asks a scheduler for: threads, memory (MB), time (minutes).

The figures come from config ``resources:`` (docs/scaling.md): per rule, the
peak memory and the seconds of one job as its ``benchmark:`` file measured them, and
how they grow with what drives the rule:

========================  =====================================================
rule                      grows with
========================  =====================================================
import_dataset            nothing known before it runs (a GRAB or HO-3D root's
                          frames): a bound for a whole dataset
demo                      its grasps (``demo.n_grasps``)
prepare_manifest          the dataset's samples
decompose_object          nothing (one object); its time limit is added
decompose_hand, scene,    nothing (one sample)
label
sweep                     the sweep's simulated steps (:func:`sweep_ksteps`)
shard                     the shard's samples
label_shard               the shard's samples and each sample's sweep steps
summary, report           the dataset's samples
points                    the shard's samples x ``points.n_points``
train_model               the dataset's samples x ``points.n_points`` x epochs;
                          memory with a batch's points
evaluate_model            the dataset's samples x ``points.n_points`` x
                          ``train.eval_draws``; memory with a batch's points
model_report              nothing (the model and a few held-out samples)
grasp_metrics             the shard's samples (grasps)
grasp_metrics_summary     the dataset's samples
optimise_object           an object's grasps (``optimise.rotations`` x
                          ``optimise.draws``) by both methods (and again at each
                          ``optimise.w_pene_sweep`` weight): each batch's
                          and each grasp's ``optimise.init_iterations +
                          iterations`` steps, each grasp's labelling sweep;
                          memory with a batch's grasps
optimise_metrics          an object's grasps by one method
optimise_summary,         the generated grasps of one method (test objects x
optimise_report           rotations x draws)
========================  =====================================================

CPU-bound terms are CPU seconds (``cpu_s_*``: the benchmark's ``cpu_time``) divided
by the job's threads. Memory and time are then multiplied by ``resources.margin``
(nodes differ, and a job over its request is killed), and no job asks for less than
``resources.min_runtime_min``. Pure functions of the settings: the rules call
:func:`job_resources`, ``bench/cluster_plan.py`` sums them over a dataset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from forcelabel.config import Settings
from forcelabel.generation import METHODS
from forcelabel.labelling.coacd_run import coacd_thresholds

#: Every rule that runs a command, in pipeline order, and the samples its job's work
#: is counted in: "demo" (the demo's grasps), "dataset" (all samples), "shard" (the
#: shard's samples), "object" (the grasps generated for one test object by one
#: method: ``optimise.rotations`` x ``optimise.draws``), "generated" (those of every
#: test object) or "one" (none: a sample or an object). The aggregate targets
#: ``all``, ``train`` and ``optimise`` run nothing and are never submitted.
SCOPE = {
    "import_dataset": "one",
    "demo": "demo",
    "prepare_manifest": "dataset",
    "decompose_object": "one",
    "decompose_hand": "one",
    "scene": "one",
    "sweep": "one",
    "label": "one",
    "shard": "shard",
    "label_shard": "shard",
    "summary": "dataset",
    "report": "dataset",
    "points": "shard",
    "train_model": "dataset",
    "evaluate_model": "dataset",
    "model_report": "one",
    "grasp_metrics": "shard",
    "grasp_metrics_summary": "dataset",
    "optimise_object": "object",
    "optimise_metrics": "object",
    "optimise_summary": "generated",
    "optimise_report": "generated",
}
RULES = tuple(SCOPE)

#: The workflow's local rules (the Snakefile passes them to ``workflow.localrules``):
#: a second or two each, they run where Snakemake runs, never as a cluster job
#: (their requests still bound them there).
LOCAL = ("prepare_manifest", "summary", "grasp_metrics_summary", "optimise_summary")

#: The rules that run on ``resources.threads`` threads (the others on one).
THREADED = ("demo", "sweep", "label_shard", "train_model", "evaluate_model", "grasp_metrics", "optimise_object",
            "optimise_metrics")

#: The rules whose figures (config ``resources.<rule>``) hold ``mb_per_sample``: memory
#: that grows with the job's samples.
MB_PER_SAMPLE = ("summary", "report", "grasp_metrics_summary", "optimise_report")

#: The rules whose figures hold ``s_per_sample``: time that grows with the job's samples.
S_PER_SAMPLE = ("prepare_manifest", "shard", "label_shard", "summary", "report", "grasp_metrics_summary",
                "optimise_summary", "optimise_report")


@dataclass(frozen=True)
class JobResources:
    """One job's request: ``threads`` (cores), ``mem_mb`` (MB, the whole job),
    ``runtime_min`` (minutes of wall time), ``gpus`` (0: none)."""

    threads: int
    mem_mb: int
    runtime_min: int
    gpus: int = 0

    def resources(self) -> dict[str, int]:
        """As Snakemake's ``resources:`` (``runtime`` in minutes; ``gpu`` only when asked)."""
        out = {"mem_mb": self.mem_mb, "runtime": self.runtime_min}
        if self.gpus:
            out["gpu"] = self.gpus
        return out


def sweep_ksteps(settings: Settings) -> float:
    """Thousands of simulation steps in one sample's sweep: every coarse and fine
    candidate runs ``scene.duration_s / scene.timestep_s`` steps."""
    sweep, scene = settings.sweep, settings.scene
    candidates = sweep.coarse.n + sweep.fine.n
    return candidates * round(scene.duration_s / scene.timestep_s) / 1000.0


def threads(settings: Settings, rule: str) -> int:
    """The threads ``rule`` runs on."""
    _check(rule)
    return int(settings.resources.threads) if rule in THREADED else 1


def measured(settings: Settings, rule: str, samples: int = 1) -> tuple[float, float]:
    """(peak MB, wall seconds) that one job of ``rule`` on ``samples`` samples (a
    shard's, the dataset's or the demo's grasps, as the module docstring says; ignored
    by the per-sample rules) is expected to take, before the margin."""
    _check(rule)
    c = getattr(settings.resources, rule)
    n = max(int(samples), 0)
    cores = threads(settings, rule)
    kpoints = settings.points.n_points / 1000.0
    mem = float(c.mem_mb)
    if rule in MB_PER_SAMPLE:
        mem += c.mb_per_sample * n
    s = float(c.s)
    if rule in S_PER_SAMPLE:
        s += c.s_per_sample * n
    if rule == "sweep":
        s += c.cpu_s_per_kstep * sweep_ksteps(settings) / cores
    elif rule == "label_shard":
        s += n * c.cpu_s_per_kstep * sweep_ksteps(settings) / cores
    elif rule == "points":
        s += n * kpoints * c.s_per_kpoint
    elif rule in ("demo", "grasp_metrics", "optimise_metrics"):
        s += n * c.cpu_s_per_sample / cores
    elif rule == "optimise_object":
        opt = settings.optimise
        batches = math.ceil(n / opt.batch_size)
        kiterations = (opt.init_iterations + opt.iterations) / 1000.0
        mem += c.mb_per_batch_grasp * min(n, opt.batch_size)
        step = batches * c.cpu_s_per_batch_kiteration + n * c.cpu_s_per_grasp_kiteration
        runs = len(METHODS) * (1 + len(opt.w_pene_sweep))  # each method, and again at each swept weight
        s += runs * (kiterations * step + n * c.cpu_s_per_kstep * sweep_ksteps(settings)) / cores
    elif rule in ("train_model", "evaluate_model"):
        batch = min(n, settings.train.batch_size)
        mem += c.mb_per_batch_kpoint * batch * kpoints
        if rule == "train_model":
            s += c.cpu_s_per_kpoint_epoch * n * kpoints * train_epochs(settings) / cores
        else:
            s += c.cpu_s_per_kpoint_draw * n * kpoints * settings.train.eval_draws / cores
    return mem, s


def job_resources(settings: Settings, rule: str, samples: int = 1) -> JobResources:
    """What one job of ``rule`` on ``samples`` samples asks for: the measured memory and
    time of :func:`measured` times ``resources.margin`` (memory in whole MB, time in
    whole minutes, at least ``resources.min_runtime_min``), its threads, and for
    ``train_model`` the ``resources.train_gpus``. A ``decompose_object`` job adds
    CoACD's time limit, ``decompose.object.timeout_s``, once for each CoACD run it may
    make (:func:`forcelabel.labelling.coacd_run.coacd_thresholds`): a bound, not a
    measure."""
    res = settings.resources
    mem, s = measured(settings, rule, samples)
    seconds = res.margin * s
    if rule == "decompose_object":
        seconds += settings.decompose.object.timeout_s * len(coacd_thresholds(settings.decompose.object))
    runtime = max(int(res.min_runtime_min), math.ceil(seconds / 60.0))
    gpus = int(res.train_gpus) if rule == "train_model" else 0
    return JobResources(threads(settings, rule), math.ceil(res.margin * mem), runtime, gpus)


def train_epochs(settings: Settings) -> int:
    """The epochs ``train_model`` runs: ``train.epochs``; the built-in demo (dataset
    "demo") trains ``demo.train_epochs`` (unless null)."""
    if settings.dataset == "demo" and settings.demo.train_epochs:
        return int(settings.demo.train_epochs)
    return int(settings.train.epochs)


def _check(rule: str) -> None:
    if rule not in RULES:
        raise KeyError(f"no resources for rule {rule!r}: config resources has {', '.join(RULES)}")

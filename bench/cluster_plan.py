"""The cluster plan of a large dataset: its jobs, what each asks for, the core-hours.

For N samples over a number of distinct objects, in the default ``execution.jobs:
shard``, it lists every rule's jobs with their threads, memory and time requests
(config ``resources:``, forcelabel.resources: the rules' measured benchmarks scaled
by each job's work, times ``resources.margin``), the core-hours the jobs are expected
to hold (their measured time, no margin, times their threads) and the core-hours
they ask the scheduler for (the local rules run where Snakemake runs, not as
jobs); the labelling's jobs include the grasp metrics of every shard. ``--train`` adds the maps, the training and its
evaluation. ``--dag`` also times the dry-run of that DAG (bench/dag_scale.py's
synthetic manifest). docs/scaling.md quotes its output.

    python bench/cluster_plan.py [--samples 100000] [--objects 50] [--train] [--dag] [--config my.yaml]
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

from forcelabel.config import Settings, load_settings  # noqa: E402
from forcelabel.datasets.prepare import shard_size  # noqa: E402
from forcelabel.resources import LOCAL, SCOPE, job_resources, measured  # noqa: E402


def plan(settings: Settings, n_samples: int, n_objects: int, train: bool) -> list[tuple[str, int, int]]:
    """(rule, jobs, samples of each job) of a dataset's shard-job DAG; the last shard's
    fewer samples are counted as a full one's (an upper bound)."""
    per_shard = shard_size(n_samples, settings.shard.samples_per_shard, settings.shard.max_shards)
    shards = math.ceil(n_samples / per_shard)
    rules = [("prepare_manifest", 1, n_samples), ("decompose_object", n_objects, 1),
             ("label_shard", shards, min(per_shard, n_samples)), ("summary", 1, n_samples),
             ("grasp_metrics", shards, min(per_shard, n_samples)), ("grasp_metrics_summary", 1, n_samples),
             ("report", 1, n_samples)]
    if train:
        rules += [("points", shards, min(per_shard, n_samples)), ("train_model", 1, n_samples),
                  ("evaluate_model", 1, n_samples)]
    return rules


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, default=100_000)
    parser.add_argument("--objects", type=int, default=50)
    parser.add_argument("--config", help="a config file over the defaults (e.g. resources:, shard:)")
    parser.add_argument("--train", action="store_true", help="add points, train_model, evaluate_model")
    parser.add_argument("--dag", action="store_true", help="time the dry-run of the DAG (bench/dag_scale.py)")
    args = parser.parse_args()
    settings = load_settings(args.config).updated({"dataset": "manifest.tsv"})  # a user's: train.epochs, not the demo's
    print(f"{args.samples} samples, {args.objects} objects, "
          f"{shard_size(args.samples, settings.shard.samples_per_shard, settings.shard.max_shards)} samples a shard, "
          f"margin {settings.resources.margin}")
    print("| rule | jobs | threads | mem_mb | runtime (min) | expected core-h | requested core-h |")
    print("|---|---|---|---|---|---|---|")
    total_jobs = total_expected = total_requested = 0.0
    for rule, jobs, samples in plan(settings, args.samples, args.objects, args.train):
        assert rule in SCOPE
        req = job_resources(settings, rule, samples)
        _, seconds = measured(settings, rule, samples)
        expected = jobs * seconds * req.threads / 3600.0
        requested = jobs * req.runtime_min * req.threads / 60.0
        total_jobs += jobs
        total_expected += expected
        total_requested += requested
        where = " (local)" if rule in LOCAL else ""
        print(f"| {rule}{where} | {jobs} | {req.threads} | {req.mem_mb} | {req.runtime_min} "
              f"| {expected:.1f} | {requested:.1f} |")
    print(f"| all | {int(total_jobs)} | | | | {total_expected:.1f} | {total_requested:.1f} |")
    if args.dag:
        import dag_scale

        with tempfile.TemporaryDirectory(prefix="forcelabel-plan-") as tmp:
            tmp = Path(tmp)
            manifest = dag_scale.write_manifest(tmp / "data", args.samples, args.objects)
            results = tmp / "wd" / "results"
            results.mkdir(parents=True)
            extra = ["--", "all", "train"] if args.train else []
            seconds, mb, out = dag_scale.dry_run(manifest, results, "shard", extra)
            total = [line for line in out.splitlines() if line.startswith("total")]
            print(f"dry-run of the DAG: {seconds:.1f} s, {mb:.0f} MB peak; {total[-1] if total else '?'}")


if __name__ == "__main__":
    main()

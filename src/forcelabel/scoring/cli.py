"""``forcelabel grasp-metrics`` and ``forcelabel grasp-metrics-summary``, stage 9 (grasp
metrics): the field's metrics of every grasp of a manifest, and a set's summary."""

from __future__ import annotations

import argparse

from forcelabel.cliargs import add_max_shards, add_stage_config, shard_settings, stage_config


def _cmd_grasp_metrics(args: argparse.Namespace) -> int:
    from forcelabel.scoring.grasp_metrics import run_grasp_metrics

    seconds = run_grasp_metrics(
        args.manifest, args.out, shard_settings(args, stage_config(args)), hulls_dir=args.hulls, samples=args.samples,
        shard=args.shard, summary_out=args.summary, threads=args.threads,
    )
    print(args.out + "".join(f"\n  {k}: {v:.3f} s a grasp" for k, v in seconds.items()))
    return 0


def _cmd_grasp_metrics_summary(args: argparse.Namespace) -> int:
    from forcelabel.scoring.grasp_metrics import run_grasp_metrics_summary

    run_grasp_metrics_summary(args.metrics, args.out, stage_config(args))
    print(args.out)
    return 0


def add_grasp_metrics(sub) -> None:
    p = sub.add_parser("grasp-metrics", help="score every grasp of a manifest by the field's metrics (SD, PD, IV, CR)",
                       epilog="example:\n  forcelabel grasp-metrics --manifest my_grasps.tsv --out metrics.parquet"
                              " --summary summary.json")
    p.add_argument("--manifest", required=True, help="a manifest (.tsv, .parquet) or a prepared one")
    p.add_argument("--out", required=True, help="metrics table (.parquet), a row per grasp")
    p.add_argument("--summary", default=None, help="the set's summary (.json), with its diversity")
    p.add_argument("--hulls", default=None, metavar="DIR",
                   help="the labelling's object hulls (results/work/object_hulls); else the CoACD cache")
    p.add_argument("--samples", nargs="*", default=None,
                   help="the labelling's samples shards or folder: its displacement beside SD")
    p.add_argument("--shard", type=int, default=None, help="score only this shard of the manifest")
    add_max_shards(p)
    p.add_argument("--threads", type=int, default=1, help="threads of the SD simulations")
    add_stage_config(p)
    p.set_defaults(func=_cmd_grasp_metrics)


def add_grasp_metrics_summary(sub) -> None:
    p = sub.add_parser("grasp-metrics-summary",
                       help="the summary of a set's metrics shards (mean, std, shares, diversity)")
    p.add_argument("--metrics", nargs="+", required=True, help="metrics shards (.parquet)")
    p.add_argument("--out", required=True, help="summary (.json)")
    add_stage_config(p)
    p.set_defaults(func=_cmd_grasp_metrics_summary)


COMMANDS = {"grasp-metrics": add_grasp_metrics, "grasp-metrics-summary": add_grasp_metrics_summary}

"""``forcelabel report``, stage 6 (the label report): the report of a shard folder;
``forcelabel view``: a labelled sample in MuJoCo's viewer at its label frame;
``forcelabel model-report``: stage 8's page of a trained model."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from forcelabel.cliargs import add_config, add_stage_config, stage_config
from forcelabel.config import load_settings


def _cmd_report(args: argparse.Namespace) -> int:
    from forcelabel.report import ReportError, run_report

    try:
        metrics = {}
        for item in args.metrics or []:
            name, _, path = item.rpartition("=")
            metrics[name or Path(path).parent.name] = path
        sweep: dict[str, dict[float, str]] = {}
        for item in args.penetration_sweep or []:
            key, _, path = item.rpartition("=")
            name, _, weight = key.rpartition("@")
            try:
                sweep.setdefault(name, {})[float(weight)] = path
            except ValueError:
                raise ReportError(f"--penetration-sweep {item!r}: not NAME@WEIGHT=JSON") from None
        page = run_report(args.labels, args.out, scenes_dir=args.scenes, settings=stage_config(args), metrics=metrics,
                          title=args.title, penetration_sweep=sweep)
    except ReportError as err:  # the user's mistake (no shard folder there): one line, exit 2
        print(f"forcelabel report: {err}", file=sys.stderr)
        return 2
    print(page)
    return 0


def add_report(sub) -> None:
    p = sub.add_parser("report", help="the label report: the appendix's figures and one HTML page of a shard folder",
                       epilog="example:\n  forcelabel report --labels results/labels --out my_report")
    p.add_argument("--labels", required=True, metavar="DIR", help="labels folder (samples/ and contacts/)")
    p.add_argument("--out", required=True, metavar="DIR", help="report folder (index.html and the PNG figures)")
    p.add_argument("--scenes", default=None, metavar="DIR",
                   help="the samples' scene folders (default: scenes/ beside --labels)")
    p.add_argument("--title", default=None, help="the page's title (default: forcelabel label report)")
    p.add_argument("--metrics", nargs="*", default=None, metavar="NAME=JSON",
                   help="grasp-metrics summaries to show, each a set's name and its summary.json")
    p.add_argument("--penetration-sweep", nargs="*", default=None, metavar="NAME@WEIGHT=JSON",
                   help="a method's grasp-metrics summary at a penetration weight, drawn as SD against PD and IV")
    add_stage_config(p)
    p.set_defaults(func=_cmd_report)


def _cmd_view(args: argparse.Namespace) -> int:
    from forcelabel.report.data import DEFAULT_RESULTS
    from forcelabel.report.view import ViewError, describe, labelled_state, launch, view_settings

    try:
        state = labelled_state(args.sample, args.results or DEFAULT_RESULTS, args.scenes)
    except ViewError as err:
        print(f"forcelabel view: {err}", file=sys.stderr)
        return 2
    print(describe(state))
    if args.print:
        return 0
    try:
        launch(state, view_settings(state, load_settings(args.config).report))
    except ViewError as err:
        print(f"forcelabel view: {err}", file=sys.stderr)
        return 2
    return 0


VIEW_EPILOG = """example:
  forcelabel view demo_007_bottle_power         # results/scenes/demo_007_bottle_power/scene.xml
  forcelabel view can_power --results .test/two-meshes/results
  forcelabel view demo_007_bottle_power --print # say what it would open; no window

The viewer opens paused at the label frame (the keyframe 'label', with the chosen
damping ratio), the contact forces shown: they are the labelled ones.
Space plays the rest of the labelled run in real time and pauses it; Backspace
returns to the label frame. Force arrows follow the report's scale (the largest
contact force half the object's size: report.arrow_size_fraction)."""


def add_view(sub) -> None:
    p = sub.add_parser(
        "view", help="open a labelled sample in MuJoCo's viewer at its label frame",
        description="Open MuJoCo's viewer on a labelled sample's scene (RESULTS/scenes/SAMPLE/scene.xml), reset "
                    "to its label frame.",
        epilog=VIEW_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("sample", metavar="SAMPLE", help="the sample's id, as in the manifest (e.g. demo_007_bottle_power)")
    p.add_argument("--results", default=None, metavar="DIR",
                   help="the run's results folder (default: results, as config.yaml's results)")
    p.add_argument("--scenes", default=None, metavar="DIR",
                   help="the scene folders, where not RESULTS/scenes (default: RESULTS/scenes)")
    p.add_argument("--print", action="store_true",
                   help="print the scene and label frame it would open, and open no window (no display needed)")
    add_config(p)
    p.set_defaults(func=_cmd_view)


def _cmd_model_report(args: argparse.Namespace) -> int:
    from forcelabel.cliargs import torch_device
    from forcelabel.report.training import run_model_report

    print(run_model_report(args.model, args.points, args.out, threads=args.threads, device=torch_device(args)))
    return 0


def add_model_report(sub) -> None:
    from forcelabel.cliargs import add_device

    p = sub.add_parser("model-report", help="the trained model's page: its results against the trivial answers, "
                       "learning curves, force maps of held-out samples",
                       epilog="example:\n  forcelabel model-report --model results/model"
                              " --points results/labels/points/*.parquet --out results/model/report")
    p.add_argument("--model", required=True, help="model folder (with eval.json: forcelabel evaluate)")
    p.add_argument("--points", nargs="+", required=True, help="points shards")
    p.add_argument("--out", required=True, metavar="DIR", help="report folder (index.html and the PNGs)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    add_device(p)
    p.set_defaults(func=_cmd_model_report)


COMMANDS = {"report": add_report, "view": add_view, "model-report": add_model_report}

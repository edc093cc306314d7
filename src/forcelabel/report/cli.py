"""``forcelabel report``: the label report of a shard folder."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from forcelabel.cliargs import add_stage_config, stage_config


def _cmd_report(args: argparse.Namespace) -> int:
    from forcelabel.report import ReportError, run_report

    try:
        metrics = {}
        for item in args.metrics or []:
            name, _, path = item.rpartition("=")
            metrics[name or Path(path).parent.name] = path
        page = run_report(args.labels, args.out, scenes_dir=args.scenes, config=stage_config(args), metrics=metrics,
                          title=args.title)
    except ReportError as err:
        print(f"forcelabel report: {err}", file=sys.stderr)
        return 1
    print(page)
    return 0


def add_report(sub) -> None:
    p = sub.add_parser("report", help="the label report: the appendix's figures and one HTML page of a shard folder",
                       epilog="example:\n  forcelabel report --labels results/labels --out my_report")
    p.add_argument("--labels", required=True, metavar="DIR", help="labels folder (samples/ and contacts/)")
    p.add_argument("--out", required=True, metavar="DIR", help="report folder (index.html and the PNG figures)")
    p.add_argument("--scenes", default=None, metavar="DIR", help="the samples' scene folders (default: scenes/ beside --labels)")
    p.add_argument("--title", default=None, help="the page's title (default: forcelabel label report)")
    p.add_argument("--metrics", nargs="*", default=None, metavar="NAME=JSON",
                   help="grasp-metrics summaries to show, each a set's name and its summary.json")
    add_stage_config(p)
    p.set_defaults(func=_cmd_report)


COMMANDS = {"report": add_report}

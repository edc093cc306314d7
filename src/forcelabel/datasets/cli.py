"""The dataset phase's subcommands: ``validate``, ``demo`` and the ``prepare`` stage."""

from __future__ import annotations

import argparse
import sys

from forcelabel.cliargs import add_config, add_stage_config, stage_config
from forcelabel.config import load_config


def _cmd_validate(args: argparse.Namespace) -> int:
    from forcelabel.datasets.manifest import format_problems, validate_manifest

    config = load_config(args.config)
    warnings: list = []
    problems = validate_manifest(args.manifest, config, warnings)
    if warnings:
        print(format_problems(warnings, args.manifest, label="WARNING"), file=sys.stderr)
    if problems:
        print(format_problems(problems, args.manifest), file=sys.stderr)
        return 1
    print(f"{args.manifest}: OK")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from forcelabel.datasets.demo.dataset import write_demo

    config = stage_config(args)
    if args.seed is not None:
        config["demo"]["seed"] = args.seed
    if args.n_grasps is not None:
        config["demo"]["n_grasps"] = args.n_grasps
    if args.object_variants is not None:
        config["demo"]["object_variants"] = args.object_variants
    manifest = write_demo(args.out, config)
    print(manifest)
    return 0


def _cmd_prepare(args: argparse.Namespace) -> int:
    from forcelabel.datasets.prepare import prepare_manifest

    prepare_manifest(args.manifest, args.out)
    return 0


def add_validate(sub) -> None:
    p = sub.add_parser("validate", help="check a sample manifest and every file it names")
    p.add_argument("manifest", help="manifest file (.tsv or .parquet)")
    add_config(p)
    p.set_defaults(func=_cmd_validate)


def add_demo(sub) -> None:
    p = sub.add_parser("demo", help="write the built-in demo dataset (meshes + manifest)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: demo.seed)")
    p.add_argument("--n-grasps", type=int, default=None, help="grasps (default: demo.n_grasps)")
    p.add_argument("--object-variants", type=int, default=None,
                   help="shapes per object family (default: demo.object_variants)")
    add_stage_config(p)
    p.set_defaults(func=_cmd_demo)


def add_prepare(sub) -> None:
    p = sub.add_parser("prepare", help="stage 0: read a manifest, key objects by content")
    p.add_argument("--manifest", required=True)
    p.add_argument("--out", required=True, help="prepared manifest (.parquet)")
    p.set_defaults(func=_cmd_prepare)


COMMANDS = {"validate": add_validate, "demo": add_demo, "prepare": add_prepare}

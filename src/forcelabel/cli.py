"""The ``forcelabel`` command line: one subcommand per pipeline stage, plus tools.

Each subcommand parses its arguments and calls the stage module; the Snakemake rules
call these subcommands, so everything runs without Snakemake too.
"""

from __future__ import annotations

import argparse
import logging
import sys

from forcelabel.config import ConfigError, load_config

log = logging.getLogger("forcelabel")


def _add_config(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config",
        metavar="FILE",
        default=None,
        help="config YAML (default: the method's values, METHOD.md)",
    )


def _cmd_validate(args: argparse.Namespace) -> int:
    from forcelabel.manifest import format_problems, validate_manifest

    config = load_config(args.config)
    problems = validate_manifest(args.manifest, config)
    if problems:
        print(format_problems(problems, args.manifest), file=sys.stderr)
        return 1
    print(f"{args.manifest}: OK")
    return 0


def _cmd_hand_export(args: argparse.Namespace) -> int:
    from forcelabel.hand.export import export_hand

    config = load_config(args.config)
    written = export_hand(args.out, config, pose_path=args.pose)
    for path in written:
        print(path)
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="forcelabel", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("validate", help="check a sample manifest and every file it names")
    p.add_argument("manifest", help="manifest file (.tsv or .parquet)")
    _add_config(p)
    p.set_defaults(func=_cmd_validate)

    p = sub.add_parser("hand", help="the hand model")
    hand_sub = p.add_subparsers(dest="hand_command", required=True, metavar="HAND_COMMAND")
    p = hand_sub.add_parser("export", help="write the posed hand (mesh + part labels)")
    p.add_argument("--out", required=True, help="output mesh file (.ply, .obj, .stl)")
    p.add_argument(
        "--pose",
        default=None,
        help="pose file (.npy or .json): MANO layout, 3 global rotation + 45 joint "
        "rotations (axis-angle, rad) + 3 translation (m); default: the zero pose",
    )
    _add_config(p)
    p.set_defaults(func=_cmd_hand_export)

    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    try:
        return int(args.func(args) or 0)
    except ConfigError as err:
        print(f"forcelabel: invalid config: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

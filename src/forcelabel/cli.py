"""The ``forcelabel`` command line: one subcommand per pipeline stage, plus tools.

Each subcommand parses its arguments and calls the stage module; the Snakemake rules
call these subcommands, so everything runs without Snakemake too.
"""

from __future__ import annotations

import argparse
import logging
import sys

from forcelabel.config import ConfigError
from forcelabel.datasets import cli as datasets_cli
from forcelabel.generation import cli as generation_cli
from forcelabel.hand import cli as hand_cli
from forcelabel.labelling import cli as labelling_cli
from forcelabel.learning import cli as learning_cli
from forcelabel.report import cli as report_cli
from forcelabel.scoring import cli as scoring_cli

log = logging.getLogger("forcelabel")

#: The subcommands in the order ``forcelabel --help`` lists them, each defined by
#: its phase (``forcelabel.<phase>.cli``).
ORDER = (
    "validate", "view", "hand", "demo", "plan", "import", "report", "retry",
    # the pipeline's stages, as the Snakemake rules call them
    "prepare", "decompose-object", "decompose-hand", "mjcf", "simulate", "select", "shard",
    "label-shard", "points", "train", "evaluate", "predict", "summary",
    "grasp-metrics", "grasp-metrics-summary", "optimise",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="forcelabel", description=__doc__.splitlines()[0])
    from forcelabel.version import __version__

    parser.add_argument("--version", action="version", version=f"forcelabel {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    commands = {
        **datasets_cli.COMMANDS, **hand_cli.COMMANDS, **labelling_cli.COMMANDS,
        **learning_cli.COMMANDS, **generation_cli.COMMANDS, **report_cli.COMMANDS,
        **scoring_cli.COMMANDS,
    }
    for name in ORDER:
        commands[name](sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    from forcelabel.datasets.manifest import ManifestError

    try:
        return int(args.func(args) or 0)
    except ConfigError as err:
        print(f"forcelabel: invalid config: {err}", file=sys.stderr)
        return 2
    except ManifestError as err:
        print(f"forcelabel: invalid manifest: {err}", file=sys.stderr)
        return 2
    except Exception as err:  # a bug, not bad input: say where, keep the traceback
        import traceback

        where = f" (sample {args.sample})" if getattr(args, "sample", None) else ""
        print(f"forcelabel {args.command}{where}: {type(err).__name__}: {err}", file=sys.stderr)
        traceback.print_exc()
        return 1


if __name__ == "__main__":
    sys.exit(main())

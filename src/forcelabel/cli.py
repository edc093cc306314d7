"""The ``forcelabel`` command line: the user's commands, and one command per pipeline stage.

Each subcommand parses its arguments and calls the stage module; the Snakemake rules
call the stage commands, so everything runs without Snakemake too. ``forcelabel
--help`` lists the user's commands (:data:`USER`) and, apart, the stages (:data:`STAGES`).

A user's mistake (a bad config key, an unreadable manifest, a missing mesh or model
file, a model file holding more than weights) is one line on stderr naming the file
or key, exit code 2; a bug prints its traceback, exit code 1.
"""

from __future__ import annotations

import argparse
import logging
import os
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

#: The user's commands, in the order ``forcelabel --help`` lists them, each defined
#: by its phase (``forcelabel.<phase>.cli``).
USER = (
    "validate", "view", "demo", "plan", "import", "hand", "report", "retry",
    "train", "evaluate", "model-report", "predict", "optimise", "grasp-metrics",
)
#: The pipeline's stages, as the Snakemake rules call them (listed apart, in the epilog).
STAGES = (
    "prepare", "decompose-object", "decompose-hand", "scene", "sweep", "label", "shard",
    "label-shard", "summary", "points", "grasp-metrics-summary",
)
ORDER = USER + STAGES

DESCRIPTION = ("Label hand-object grasps with contact forces by physics simulation, "
               "train a force-aware grasp model, generate grasps.")


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Descriptions and epilogs as written (examples keep their lines); every option's
    default appended to its help unless the help says it already or there is none."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if (
            "default" in text
            or default in (None, False, argparse.SUPPRESS)
            or not (action.option_strings or action.nargs in (argparse.OPTIONAL, argparse.ZERO_OR_MORE))
        ):
            return text
        return text + " (default: %(default)s)"


class Parser(argparse.ArgumentParser):
    """An argument parser with :class:`HelpFormatter` (its subcommands' too)."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)


class _Unlisted:
    """The subparsers action as a stage command sees it: its parser is made, with its
    one-line help as its description, but left out of the command list (the stages
    are listed apart, in the epilog)."""

    def __init__(self, sub):
        self.sub = sub
        self.listed: list[tuple[str, str]] = []

    def add_parser(self, name: str, **kwargs):
        text = kwargs.pop("help", "") or ""
        kwargs.setdefault("description", text)
        self.listed.append((name, text))
        return self.sub.add_parser(name, **kwargs)


def commands() -> dict:
    """Every phase's subcommands: name -> the function that adds it to a subparsers action."""
    return {
        **datasets_cli.COMMANDS, **hand_cli.COMMANDS, **labelling_cli.COMMANDS,
        **learning_cli.COMMANDS, **generation_cli.COMMANDS, **report_cli.COMMANDS,
        **scoring_cli.COMMANDS,
    }


def build_parser() -> argparse.ArgumentParser:
    from forcelabel.version import __version__

    parser = Parser(prog="forcelabel", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"forcelabel {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND", title="commands",
                                parser_class=Parser)
    defined = commands()
    unplaced = sorted(set(defined) - set(ORDER))
    undefined = sorted(set(ORDER) - set(defined))
    if unplaced or undefined:  # a new command must be placed in USER or STAGES
        raise RuntimeError(f"forcelabel.cli: commands not in USER or STAGES: {unplaced}; not defined: {undefined}")
    for name in USER:
        defined[name](sub)
    stages = _Unlisted(sub)
    for name in STAGES:
        defined[name](stages)
    width = max(len(name) for name, _ in stages.listed)
    parser.epilog = (
        "pipeline stages (what the Snakemake rules run; each has --help too):\n"
        + "\n".join(f"  {name:<{width}}  {text}" for name, text in stages.listed)
        + "\n\nexample: forcelabel demo --out demo && forcelabel validate demo/manifest.tsv"
    )
    return parser


def user_error(err: BaseException) -> str | None:
    """The one-line message of a user's mistake (None: a bug, which keeps its traceback)."""
    from forcelabel.datasets.manifest import ManifestError
    from forcelabel.meshes import MeshError

    if isinstance(err, ConfigError):
        return f"invalid config: {err}"
    if isinstance(err, ManifestError):
        return f"invalid manifest: {err}"
    if isinstance(err, MeshError):
        return f"{err.path}: {err.cause}"
    warp = sys.modules.get("forcelabel.labelling.sweep_warp")  # sweep.backend: warp, not installed
    if warp is not None and isinstance(err, warp.WarpMissing):
        return str(err)
    train = sys.modules.get("forcelabel.learning.train")  # a model file's error (not imported here: torch)
    if train is not None and isinstance(err, train.ModelFileError):
        return f"{err.path}: {err.cause}"
    if isinstance(err, (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError)):
        # pyarrow's names the file in its message, not in .filename
        return f"{err.filename}: {err.strerror or type(err).__name__}" if err.filename else str(err).splitlines()[0]
    return None


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    where = f" (sample {args.sample})" if getattr(args, "sample", None) else ""
    try:
        return int(args.func(args) or 0)
    except Exception as err:
        message = user_error(err)
        if message is not None:
            print(f"forcelabel {args.command}{where}: {message}", file=sys.stderr)
            return 2
        import traceback  # a bug, not bad input: say where, keep the traceback

        print(f"forcelabel {args.command}{where}: {type(err).__name__}: {err}", file=sys.stderr)
        traceback.print_exc()
        return 1


def run() -> None:
    """The ``forcelabel`` command: :func:`main`, then the process ends at once with its
    exit status. Everything a command writes is closed by then; what is skipped is the
    interpreter's teardown of the modules it loaded (trimesh, scipy and pandas: 0.3 to
    0.6 s, in every job of a workflow)."""
    code = main()
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    run()

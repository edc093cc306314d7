"""Arguments shared by the ``forcelabel`` subcommands of every phase: the config.

A user's command reads ``--config FILE``; a stage command, as the Snakemake rules call
it, also takes ``--config-json`` (the config sections its rule passes, the rest the
schema's defaults).
"""

from __future__ import annotations

import argparse

from forcelabel.config import load_config


def add_config(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--config",
        metavar="FILE",
        default=None,
        help="config YAML (default: the method's values, docs/method.md)",
    )


def add_stage_config(p: argparse.ArgumentParser) -> None:
    add_config(p)
    p.add_argument(
        "--config-json",
        metavar="JSON",
        default=None,
        help="config sections as JSON, the rest defaults (what the Snakemake rules pass)",
    )


def stage_config(args: argparse.Namespace) -> dict:
    """The config of a stage command: --config-json (a rule's sections) or --config."""
    import json

    from forcelabel.config import validate_config

    if getattr(args, "config_json", None):
        return validate_config(json.loads(args.config_json))
    return load_config(args.config)


def add_device(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--device",
        choices=("auto", "cpu", "cuda"),
        default="auto",
        help="torch device; auto: the GPU when torch sees one, else the CPU",
    )


def torch_device(args: argparse.Namespace) -> str | None:
    """The ``--device`` as torch takes it (None for auto: the stage's own choice)."""
    device = getattr(args, "device", None)
    return None if device in (None, "auto") else device

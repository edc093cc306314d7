"""Arguments shared by the ``forcelabel`` subcommands of every phase: the config.

A user's command reads ``--config FILE``; a stage command, as the Snakemake rules call
it, also takes ``--config-json`` (the config sections its rule passes, the rest the
schema's defaults).
"""

from __future__ import annotations

import argparse

from forcelabel.config import Settings, load_settings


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


def stage_config(args: argparse.Namespace) -> Settings:
    """The settings of a stage command, validated: --config-json (a rule's sections,
    the rest the schema's defaults) or --config."""
    import json

    if getattr(args, "config_json", None):
        return load_settings(json.loads(args.config_json))
    return load_settings(args.config)


def add_max_shards(p: argparse.ArgumentParser) -> None:
    """``--max-shards``: the rules pass ``shard.max_shards`` as a resource, not in
    their config params: a change that leaves a dataset's shards as they were
    (every dataset under max_shards x samples_per_shard) reruns nothing."""
    p.add_argument("--max-shards", type=int, default=None, metavar="N",
                   help="shards grow past shard.samples_per_shard so that there are at most N, 0: no limit "
                        "(default: shard.max_shards)")


def shard_settings(args: argparse.Namespace, settings: Settings) -> Settings:
    """``settings`` with ``--max-shards`` (:func:`add_max_shards`) set, where given."""
    if getattr(args, "max_shards", None) is None:
        return settings
    return settings.updated({"shard": {"max_shards": args.max_shards or None}})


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

"""The labelling phase's subcommands: ``retry``, and the stages as the rules call them
(``decompose-object`` ... ``label-shard``, ``summary``)."""

from __future__ import annotations

import argparse
import sys

from forcelabel.cliargs import add_max_shards, add_stage_config, shard_settings, stage_config


def _sample(args: argparse.Namespace):
    from forcelabel.datasets.prepare import read_prepared

    return read_prepared(args.manifest).sample(args.sample)


def _prepared(args: argparse.Namespace):
    from forcelabel.datasets.prepare import read_prepared

    return read_prepared(args.manifest)


def _limits(args: argparse.Namespace) -> dict:
    """The ``decompose.object`` keys that ``decompose-object``'s options set: its time
    limits (``--cpu-limit-ms`` over ``--timeout-s``; ``--wall-limit-ms 0``: none) and
    its size and thickness limits."""
    changes: dict = {}
    if args.timeout_s is not None:
        changes["timeout_s"] = args.timeout_s
    if args.cpu_limit_ms is not None:
        changes["timeout_s"] = args.cpu_limit_ms / 1000.0
    if args.wall_limit_ms is not None:
        changes["wall_timeout_s"] = args.wall_limit_ms / 1000.0 if args.wall_limit_ms > 0 else None
    if args.max_faces is not None:
        changes["max_faces"] = args.max_faces
    if args.min_thickness_m is not None:
        changes["min_thickness_m"] = args.min_thickness_m
    return changes


def add_backend(p: argparse.ArgumentParser) -> None:
    """The sweep's backend options (the rules pass them as resources, not params: a
    label is the CPU's for its r on either backend, so a change relabels nothing)."""
    p.add_argument("--backend", choices=("cpu", "warp"), default=None,
                   help="the sweep's backend (default: sweep.backend)")
    p.add_argument("--warp-device", default=None,
                   help="the warp backend's device, e.g. cuda:0 or cpu; auto: the GPU where Warp sees one "
                        "(default: sweep.warp.device)")
    p.add_argument("--warp-tile-samples", type=int, default=None,
                   help="samples in one Warp model (default: sweep.warp.tile_samples)")
    p.add_argument("--warp-tile-gap-m", type=float, default=None,
                   help="free space between tiles, m (default: sweep.warp.tile_gap_m)")
    p.add_argument("--warp-contacts-per-sample", type=int, default=None,
                   help="contact room per sample and world (default: sweep.warp.contacts_per_sample)")
    p.add_argument("--warp-max-geom-pairs", type=int, default=None,
                   help="the most geom pairs of one Warp model (default: sweep.warp.max_geom_pairs)")
    p.add_argument("--warp-cpu-candidates", type=int, default=None,
                   help="Warp's best fine candidates simulated again on the CPU (default: sweep.warp.cpu_candidates)")


def backend_settings(args: argparse.Namespace, settings):
    """``settings`` with the sweep's backend options of ``args`` (:func:`add_backend`) set."""
    # each --warp-KEY option of add_backend sets sweep.warp.KEY
    warp = {name.removeprefix("warp_"): value for name, value in vars(args).items()
            if name.startswith("warp_") and value is not None}
    if warp.get("device") == "auto":
        warp["device"] = None
    changes: dict = {"warp": warp} if warp else {}
    if getattr(args, "backend", None):
        changes["backend"] = args.backend
    return settings.updated({"sweep": changes}) if changes else settings


def _cmd_decompose_object(args: argparse.Namespace) -> int:
    from forcelabel.labelling.decompose_object import run_decompose_object

    settings = stage_config(args)
    changes = _limits(args)
    if changes:
        settings = settings.updated({"decompose": {"object": changes}})
    run_decompose_object(args.mesh, args.out, settings, cache_dir=args.cache or None)
    return 0


def _cmd_decompose_hand(args: argparse.Namespace) -> int:
    from forcelabel.labelling.decompose_hand import run_decompose_hand

    prepared = _prepared(args)
    sample = prepared.sample(args.sample)
    run_decompose_hand(sample.hand_mesh, sample.hand_labels, sample.side, args.out, stage_config(args),
                       problem=prepared.problem(args.sample), mano=sample.mano)
    return 0


def _cmd_scene(args: argparse.Namespace) -> int:
    from forcelabel.labelling.scene import run_scene

    run_scene(_sample(args), args.hand_hulls, args.object_hulls, args.out, stage_config(args))
    return 0


def _cmd_sweep(args: argparse.Namespace) -> int:
    from forcelabel.labelling.sweep import run_sweep

    settings = backend_settings(args, stage_config(args))
    warp_sweep = None
    if settings.sweep.backend == "warp":
        from forcelabel.labelling.sweep_warp import require_warp, sweeper

        require_warp()
        warp_sweep = sweeper(args.scene, settings, nthread=args.threads)
    run_sweep(args.scene, args.out, settings, nthread=args.threads, sweeper=warp_sweep)
    return 0


def _cmd_label(args: argparse.Namespace) -> int:
    from forcelabel.labelling.label import run_label
    from forcelabel.labelling.settings import label_inputs

    prepared = _prepared(args)
    sample = prepared.sample(args.sample)
    settings = stage_config(args)
    run_label(args.scene, args.sweep, args.out, args.viewer_scene, settings, mirrored=sample.side == "left",
              sample=sample, inputs=label_inputs(sample, prepared.key(args.sample), args.object_hulls, settings))
    return 0


def _cmd_shard(args: argparse.Namespace) -> int:
    from forcelabel.labelling.shard import run_shard

    run_shard(args.manifest, args.labels, args.samples_out, args.contacts_out, stage_config(args))
    return 0


def _cmd_label_shard(args: argparse.Namespace) -> int:
    from forcelabel.datasets.prepare import read_shard
    from forcelabel.labelling.label_shard import label_samples
    from forcelabel.labelling.shard import run_shard

    settings = shard_settings(args, backend_settings(args, stage_config(args)))
    prepared = read_shard(args.manifest, args.shard, settings.shard.samples_per_shard, settings.shard.max_shards)
    labels = label_samples(
        prepared, prepared.ids, args.results, settings, nthread=args.threads,
        keep_intermediate=settings.shard.keep_intermediate, keep_scenes=settings.shard.keep_scenes,
        progress=lambda line: print(line, file=sys.stderr, flush=True),
        idle_helper=bool(args.idle_helper if args.idle_helper is not None else settings.execution.idle_helper),
    )
    run_shard(args.manifest, labels, args.samples_out, args.contacts_out, settings)
    return 0


def _cmd_summary(args: argparse.Namespace) -> int:
    from forcelabel.labelling.summary import run_summary

    text = run_summary(args.samples, args.contacts, args.out, results=args.results, report=args.report)
    print(text)
    return 0


def _cmd_retry(args: argparse.Namespace) -> int:
    from forcelabel.labelling.retry import retry_failed

    removed = retry_failed(args.results, dry_run=args.dry_run)
    for sample_id, stage, paths in removed:
        print(f"{sample_id}: failed at {stage}; {'would remove' if args.dry_run else 'removed'} "
              + ", ".join(str(p) for p in paths))
    if not removed:
        print("no failed samples")
    elif not args.dry_run:
        print(
            f"now run snakemake again exactly as the run that wrote {args.results} was started: the same "
            "--configfile and --config options (a bare `snakemake -j2` labels config.yaml's dataset into "
            "results/ instead); for example: snakemake -j2 --configfile my_dataset.yaml"
        )
    return 0


def add_retry(sub) -> None:
    p = sub.add_parser("retry", help="forget the failed samples' outputs so that the next run retries them",
                       epilog="example:\n  forcelabel retry --results results -n   # list them\n"
                              "  forcelabel retry --results results && snakemake -j2")
    p.add_argument("--results", default="results", help="results folder")
    p.add_argument("-n", "--dry-run", action="store_true", help="only list what would be removed")
    p.set_defaults(func=_cmd_retry)


def add_decompose_object(sub) -> None:
    p = sub.add_parser("decompose-object", help="stage 1: CoACD hulls of one object mesh")
    p.add_argument("--mesh", required=True, help="the object mesh (its own frame, m)")
    p.add_argument("--out", required=True, help="the hull file to write (.npz)")
    p.add_argument("--cache", default=None, help="hull cache folder (default: none)")
    p.add_argument("--timeout-s", type=float, default=None,
                   help="CoACD's time limit, CPU seconds (default: decompose.object.timeout_s)")
    p.add_argument("--cpu-limit-ms", type=int, default=None,
                   help="the same in milliseconds (what the rule passes: a Snakemake resource is an integer)")
    p.add_argument("--wall-limit-ms", type=int, default=None,
                   help="CoACD's wall-clock limit, ms; 0: none (default: decompose.object.wall_timeout_s)")
    p.add_argument("--max-faces", type=int, default=None,
                   help="refuse meshes of more faces (default: decompose.object.max_faces)")
    p.add_argument("--min-thickness-m", type=float, default=None,
                   help="refuse flatter meshes: zero volume (default: decompose.object.min_thickness_m)")
    add_stage_config(p)
    p.set_defaults(func=_cmd_decompose_object)


def add_decompose_hand(sub) -> None:
    p = sub.add_parser("decompose-hand", help="stage 1: the 16 part hulls of a sample's hand")
    p.add_argument("--manifest", required=True, help="prepared manifest")
    p.add_argument("--sample", required=True, help="the sample's id")
    p.add_argument("--out", required=True, help="the hull file to write (.npz)")
    add_stage_config(p)
    p.set_defaults(func=_cmd_decompose_hand)


def add_scene(sub) -> None:
    p = sub.add_parser("scene", help="stage 2: the sample's MuJoCo scene (MJCF)")
    p.add_argument("--manifest", required=True, help="prepared manifest")
    p.add_argument("--sample", required=True, help="the sample's id")
    p.add_argument("--hand-hulls", required=True, help="the hand's hull file (decompose-hand)")
    p.add_argument("--object-hulls", required=True, help="the object's hull file (decompose-object)")
    p.add_argument("--out", required=True, help="scene folder")
    add_stage_config(p)
    p.set_defaults(func=_cmd_scene)


def add_sweep(sub) -> None:
    p = sub.add_parser("sweep", help="stage 3: the coarse/fine damping-ratio sweep")
    p.add_argument("--scene", required=True, help="scene folder")
    p.add_argument("--out", required=True, help="the sweep file to write (.npz)")
    p.add_argument("--threads", type=int, default=1, help="threads of the candidates' simulations")
    add_backend(p)
    add_stage_config(p)
    p.set_defaults(func=_cmd_sweep)


def add_label(sub) -> None:
    p = sub.add_parser("label", help="stage 4: the label frame and contact labels")
    p.add_argument("--manifest", required=True, help="prepared manifest")
    p.add_argument("--sample", required=True, help="the sample's id")
    p.add_argument("--scene", required=True, help="the sweep's scene folder")
    p.add_argument("--sweep", required=True, help="the sweep file (sweep)")
    p.add_argument("--object-hulls", required=True, help="the object's hull file (in the label's inputs)")
    p.add_argument("--out", required=True, help="label file (.npz)")
    p.add_argument("--viewer-scene", required=True, help="the scene folder to open in MuJoCo's viewer (written)")
    add_stage_config(p)
    p.set_defaults(func=_cmd_label)


def add_shard(sub) -> None:
    p = sub.add_parser("shard", help="stage 5: Parquet shards of K samples' labels")
    p.add_argument("--manifest", required=True, help="prepared manifest")
    p.add_argument("--labels", nargs="+", required=True, help="the samples' label files")
    p.add_argument("--samples-out", required=True, help="the samples shard to write (.parquet)")
    p.add_argument("--contacts-out", required=True, help="the contacts shard to write (.parquet)")
    add_stage_config(p)
    p.set_defaults(func=_cmd_shard)


def add_label_shard(sub) -> None:
    p = sub.add_parser("label-shard", help="stages 1-5 for every sample of one shard, in one process")
    p.add_argument("--manifest", required=True, help="prepared manifest")
    p.add_argument("--shard", type=int, required=True, help="shard index")
    p.add_argument("--results", required=True, help="results folder (per-sample files go under it)")
    p.add_argument("--threads", type=int, default=1, help="threads of the sweep's simulations")
    p.add_argument("--idle-helper", type=int, choices=(0, 1), default=None,
                   help="1: the other stages beside the sweeps on an idle-class thread "
                        "(default: execution.idle_helper)")
    p.add_argument("--samples-out", required=True, help="the samples shard to write (.parquet)")
    p.add_argument("--contacts-out", required=True, help="the contacts shard to write (.parquet)")
    add_max_shards(p)
    add_backend(p)
    add_stage_config(p)
    p.set_defaults(func=_cmd_label_shard)


def add_summary(sub) -> None:
    p = sub.add_parser("summary", help="stage 5: summarise the labels of a run")
    p.add_argument("--samples", nargs="+", required=True, help="the samples shards")
    p.add_argument("--contacts", nargs="+", required=True, help="the contacts shards")
    p.add_argument("--out", required=True, help="summary file (.md)")
    p.add_argument("--results", default=None,
                   help="the run's results folder: swept for temporaries that killed writers left, "
                        "(default: none)")
    p.add_argument("--report", default=None, help="the label report's page, named at the summary's end (default: none)")
    p.set_defaults(func=_cmd_summary)


COMMANDS = {
    "retry": add_retry,
    "decompose-object": add_decompose_object,
    "decompose-hand": add_decompose_hand,
    "scene": add_scene,
    "sweep": add_sweep,
    "label": add_label,
    "shard": add_shard,
    "label-shard": add_label_shard,
    "summary": add_summary,
}

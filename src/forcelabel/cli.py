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


def _stage_config(args: argparse.Namespace) -> dict:
    """The config of a stage command: --config-json (a rule's sections) or --config."""
    import json

    from forcelabel.config import validate_config

    if getattr(args, "config_json", None):
        return validate_config(json.loads(args.config_json))
    return load_config(args.config)


def _add_stage_config(p: argparse.ArgumentParser) -> None:
    _add_config(p)
    p.add_argument(
        "--config-json",
        metavar="JSON",
        default=None,
        help="config sections as JSON, the rest defaults (what the Snakemake rules pass)",
    )


def _sample(args: argparse.Namespace):
    from forcelabel.prepare import read_prepared

    return read_prepared(args.manifest).sample(args.sample)


def _cmd_demo(args: argparse.Namespace) -> int:
    from forcelabel.demo.dataset import write_demo

    config = _stage_config(args)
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
    from forcelabel.prepare import prepare_manifest

    prepare_manifest(args.manifest, args.out)
    return 0


def _cmd_decompose_object(args: argparse.Namespace) -> int:
    from forcelabel.decompose import run_decompose_object

    config = _stage_config(args)
    if args.timeout_s is not None:
        config["decompose"]["object"]["timeout_s"] = args.timeout_s
    run_decompose_object(args.mesh, args.out, config, cache_dir=args.cache or None)
    return 0


def _cmd_decompose_hand(args: argparse.Namespace) -> int:
    from forcelabel.decompose import run_decompose_hand

    sample = _sample(args)
    run_decompose_hand(sample.hand_mesh, sample.hand_labels, sample.side, args.out, _stage_config(args))
    return 0


def _cmd_mjcf(args: argparse.Namespace) -> int:
    from forcelabel.scene import run_scene

    run_scene(_sample(args), args.hand_hulls, args.object_hulls, args.out, _stage_config(args))
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    from forcelabel.sweep import run_simulate

    run_simulate(args.scene, args.out, _stage_config(args), nthread=args.threads)
    return 0


def _cmd_select(args: argparse.Namespace) -> int:
    from forcelabel.select import run_select

    sample = _sample(args)
    run_select(args.scene, args.sweep, args.out, args.viewer_scene, _stage_config(args),
               mirrored=sample.side == "left")
    return 0


def _cmd_shard(args: argparse.Namespace) -> int:
    from forcelabel.shard import run_shard

    run_shard(args.manifest, args.labels, args.samples_out, args.contacts_out, _stage_config(args))
    return 0


def _cmd_label_shard(args: argparse.Namespace) -> int:
    from forcelabel.label import label_samples
    from forcelabel.prepare import read_prepared
    from forcelabel.shard import run_shard

    config = _stage_config(args)
    prepared = read_prepared(args.manifest)
    sample_ids = prepared.shards(config["shard"]["samples_per_shard"])[args.shard]
    labels = label_samples(
        prepared, sample_ids, args.results, config, nthread=args.threads,
        keep_intermediate=config["shard"]["keep_intermediate"], keep_scenes=config["shard"]["keep_scenes"],
    )
    run_shard(args.manifest, labels, args.samples_out, args.contacts_out, config)
    return 0


def _cmd_points(args: argparse.Namespace) -> int:
    from forcelabel.points import run_points

    run_points(args.manifest, args.samples, args.contacts, args.out, _stage_config(args))
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from forcelabel.train import run_train

    run_train(args.points, args.out, _stage_config(args), state_path=args.state, epochs=args.epochs,
              threads=args.threads, progress=not args.no_progress)
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from forcelabel.evaluate import run_evaluate

    print(run_evaluate(args.model, args.points, args.out, threads=args.threads))
    return 0


def _cmd_predict(args: argparse.Namespace) -> int:
    from forcelabel.predict import run_predict

    for path in run_predict(args.model, args.object, args.out, draws=args.draws, seed=args.seed):
        print(path)
    return 0


def _cmd_summary(args: argparse.Namespace) -> int:
    from forcelabel.summary import run_summary

    text = run_summary(args.samples, args.contacts, args.out)
    print(text)
    return 0


def _cmd_report(args: argparse.Namespace) -> int:
    from forcelabel.report import ReportError, run_report

    try:
        page = run_report(args.labels, args.out, scenes_dir=args.scenes, config=_stage_config(args))
    except ReportError as err:
        print(f"forcelabel report: {err}", file=sys.stderr)
        return 1
    print(page)
    return 0


def _cmd_retry(args: argparse.Namespace) -> int:
    from forcelabel.retry import retry_failed

    removed = retry_failed(args.results, dry_run=args.dry_run)
    for sample_id, stage, paths in removed:
        print(f"{sample_id}: failed at {stage}; {'would remove' if args.dry_run else 'removed'} "
              + ", ".join(str(p) for p in paths))
    if not removed:
        print("no failed samples")
    elif not args.dry_run:
        print("now run: snakemake -j2")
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

    p = sub.add_parser("demo", help="write the built-in demo dataset (meshes + manifest)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: demo.seed)")
    p.add_argument("--n-grasps", type=int, default=None, help="grasps (default: demo.n_grasps)")
    p.add_argument("--object-variants", type=int, default=None,
                   help="shapes per object family (default: demo.object_variants)")
    _add_stage_config(p)
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("report", help="the label report: the appendix's figures and one HTML page of a shard folder")
    p.add_argument("--labels", required=True, metavar="DIR", help="labels folder (samples/ and contacts/)")
    p.add_argument("--out", required=True, metavar="DIR", help="report folder (index.html and the PNG figures)")
    p.add_argument("--scenes", default=None, metavar="DIR", help="the samples' scene folders (default: scenes/ beside --labels)")
    _add_stage_config(p)
    p.set_defaults(func=_cmd_report)

    p = sub.add_parser("retry", help="forget the failed samples' outputs so that the next run retries them")
    p.add_argument("--results", default="results", help="results folder (default: results)")
    p.add_argument("-n", "--dry-run", action="store_true", help="only list what would be removed")
    p.set_defaults(func=_cmd_retry)

    # the pipeline's stages, as the Snakemake rules call them
    p = sub.add_parser("prepare", help="stage 0: read a manifest, key objects by content")
    p.add_argument("--manifest", required=True)
    p.add_argument("--out", required=True, help="prepared manifest (.parquet)")
    p.set_defaults(func=_cmd_prepare)

    p = sub.add_parser("decompose-object", help="stage 1: CoACD hulls of one object mesh")
    p.add_argument("--mesh", required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--cache", default=None, help="hull cache folder")
    p.add_argument("--timeout-s", type=float, default=None, help="CoACD time limit, s")
    _add_stage_config(p)
    p.set_defaults(func=_cmd_decompose_object)

    p = sub.add_parser("decompose-hand", help="stage 1: the 16 part hulls of a sample's hand")
    p.add_argument("--manifest", required=True, help="prepared manifest")
    p.add_argument("--sample", required=True)
    p.add_argument("--out", required=True)
    _add_stage_config(p)
    p.set_defaults(func=_cmd_decompose_hand)

    p = sub.add_parser("mjcf", help="stage 2: the sample's MJCF scene")
    p.add_argument("--manifest", required=True, help="prepared manifest")
    p.add_argument("--sample", required=True)
    p.add_argument("--hand-hulls", required=True)
    p.add_argument("--object-hulls", required=True)
    p.add_argument("--out", required=True, help="scene folder")
    _add_stage_config(p)
    p.set_defaults(func=_cmd_mjcf)

    p = sub.add_parser("simulate", help="stage 3: the coarse/fine damping-ratio sweep")
    p.add_argument("--scene", required=True, help="scene folder")
    p.add_argument("--out", required=True)
    p.add_argument("--threads", type=int, default=1)
    _add_stage_config(p)
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("select", help="stage 4: the label frame and contact labels")
    p.add_argument("--manifest", required=True, help="prepared manifest")
    p.add_argument("--sample", required=True)
    p.add_argument("--scene", required=True, help="the sweep's scene folder")
    p.add_argument("--sweep", required=True)
    p.add_argument("--out", required=True, help="label file (.npz)")
    p.add_argument("--viewer-scene", required=True, help="the scene folder to open in MuJoCo's viewer (written)")
    _add_stage_config(p)
    p.set_defaults(func=_cmd_select)

    p = sub.add_parser("shard", help="stage 5: Parquet shards of K samples' labels")
    p.add_argument("--manifest", required=True, help="prepared manifest")
    p.add_argument("--labels", nargs="+", required=True, help="the samples' label files")
    p.add_argument("--samples-out", required=True)
    p.add_argument("--contacts-out", required=True)
    _add_stage_config(p)
    p.set_defaults(func=_cmd_shard)

    p = sub.add_parser("label-shard", help="stages 1-5 for every sample of one shard, in one process")
    p.add_argument("--manifest", required=True, help="prepared manifest")
    p.add_argument("--shard", type=int, required=True, help="shard index")
    p.add_argument("--results", required=True, help="results folder (per-sample files go under it)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--samples-out", required=True)
    p.add_argument("--contacts-out", required=True)
    _add_stage_config(p)
    p.set_defaults(func=_cmd_label_shard)

    p = sub.add_parser("points", help="stage 7: per-point training maps of one label shard")
    p.add_argument("--manifest", required=True, help="prepared manifest")
    p.add_argument("--samples", required=True, help="samples shard")
    p.add_argument("--contacts", required=True, help="contacts shard")
    p.add_argument("--out", required=True, help="points shard (.parquet)")
    _add_stage_config(p)
    p.set_defaults(func=_cmd_points)

    p = sub.add_parser("train", help="stage 8: train the force-aware cVAE on points shards")
    p.add_argument("--points", nargs="+", required=True, help="points shards")
    p.add_argument("--out", required=True, help="model folder")
    p.add_argument("--state", default=None, help="training state file (resume from it)")
    p.add_argument("--epochs", type=int, default=None, help="default: train.epochs")
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_stage_config(p)
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser("evaluate", help="stage 8: the model on the held-out objects")
    p.add_argument("--model", required=True, help="model folder")
    p.add_argument("--points", nargs="+", required=True, help="points shards")
    p.add_argument("--out", required=True, help="eval.json")
    p.add_argument("--threads", type=int, default=None)
    p.set_defaults(func=_cmd_evaluate)

    p = sub.add_parser("predict", help="sample contact, part and force maps for an object mesh")
    p.add_argument("--model", required=True, help="model folder")
    p.add_argument("--object", required=True, help="object mesh (its own frame, m)")
    p.add_argument("--out", required=True, help="output folder (Parquet + a coloured PLY per map)")
    p.add_argument("--draws", type=int, default=5, help="latent draws")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_cmd_predict)

    p = sub.add_parser("summary", help="stage 6: summarise the labels of a run")
    p.add_argument("--samples", nargs="+", required=True, help="the samples shards")
    p.add_argument("--contacts", nargs="+", required=True, help="the contacts shards")
    p.add_argument("--out", required=True, help="summary file (.md)")
    p.set_defaults(func=_cmd_summary)

    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    from forcelabel.manifest import ManifestError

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

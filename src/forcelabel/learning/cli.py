"""The learning phase's subcommands: ``points``, ``train``, ``evaluate``, ``predict``."""

from __future__ import annotations

import argparse
import sys

from forcelabel.cliargs import add_config, add_device, add_stage_config, stage_config, torch_device


def _cmd_points(args: argparse.Namespace) -> int:
    from forcelabel.learning.points import run_points

    run_points(args.manifest, args.samples, args.contacts, args.out, stage_config(args))
    return 0


def _cmd_train(args: argparse.Namespace) -> int:
    from forcelabel.learning.train import run_train

    try:
        run_train(args.points, args.out, stage_config(args), state_path=args.state, epochs=args.epochs,
                  threads=args.threads, progress=not args.no_progress, device=torch_device(args),
                  snapshot=args.snapshot)
    except ValueError as err:  # --snapshot of no matching state
        print(f"forcelabel train: {err}", file=sys.stderr)
        return 1
    return 0


def _cmd_evaluate(args: argparse.Namespace) -> int:
    from forcelabel.learning.evaluate import run_evaluate

    print(run_evaluate(args.model, args.points, args.out, threads=args.threads, device=torch_device(args),
                       settings=stage_config(args)))
    return 0


def _cmd_predict(args: argparse.Namespace) -> int:
    from forcelabel.datasets.manifest import scale_warnings
    from forcelabel.learning.predict import run_predict
    from forcelabel.meshes import read_mesh

    vertices, _ = read_mesh(args.object)
    for warning in scale_warnings(vertices, None, stage_config(args)):
        print(f"forcelabel predict: WARNING {args.object}: {warning}", file=sys.stderr)
    for path in run_predict(args.model, args.object, args.out, draws=args.draws, seed=args.seed,
                            device=torch_device(args)):
        print(path)
    return 0


def add_points(sub) -> None:
    p = sub.add_parser("points", help="stage 7: per-point training maps of one label shard")
    p.add_argument("--manifest", required=True, help="prepared manifest")
    p.add_argument("--samples", required=True, help="samples shard")
    p.add_argument("--contacts", required=True, help="contacts shard")
    p.add_argument("--out", required=True, help="points shard (.parquet)")
    add_stage_config(p)
    p.set_defaults(func=_cmd_points)


def add_train(sub) -> None:
    p = sub.add_parser("train", help="train the force-aware cVAE on points shards (stage 8)",
                       epilog="example:\n  forcelabel train --points results/labels/points/*.parquet --out model"
                              " --device cpu")
    p.add_argument("--points", nargs="+", required=True, help="points shards")
    p.add_argument("--out", required=True, help="model folder")
    p.add_argument("--state", default=None, help="training state file (resume from it; default: in --out)")
    p.add_argument("--epochs", type=int, default=None, help="epochs (default: train.epochs)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--snapshot", action="store_true",
                   help="write the model of the training state as it is (its best epoch so far), without training:"
                        " a run in progress goes on; evaluate it with forcelabel evaluate")
    add_device(p)
    add_stage_config(p)
    p.set_defaults(func=_cmd_train)


def add_evaluate(sub) -> None:
    p = sub.add_parser("evaluate", help="the model's losses and maps on its held-out objects (stage 8)",
                       epilog="example:\n  forcelabel evaluate --model results/model"
                              " --points results/labels/points/*.parquet --out eval.json")
    p.add_argument("--model", required=True, help="model folder")
    p.add_argument("--points", nargs="+", required=True, help="points shards")
    p.add_argument("--out", required=True, help="the evaluation to write (.json)")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    add_device(p)
    add_stage_config(p)
    p.set_defaults(func=_cmd_evaluate)


def add_predict(sub) -> None:
    p = sub.add_parser("predict", help="sample contact, part and force maps for an object mesh",
                       epilog="example:\n  forcelabel predict --model results/model --object mug.obj --out mug_maps")
    p.add_argument("--model", required=True, help="model folder")
    p.add_argument("--object", required=True, help="object mesh (its own frame, m)")
    p.add_argument("--out", required=True, help="output folder (Parquet + a coloured PLY per map)")
    p.add_argument("--draws", type=int, default=5, help="latent draws")
    p.add_argument("--seed", type=int, default=0, help="random seed of the points and draws")
    add_device(p)
    add_config(p)
    p.set_defaults(func=_cmd_predict)


COMMANDS = {"points": add_points, "train": add_train, "evaluate": add_evaluate, "predict": add_predict}

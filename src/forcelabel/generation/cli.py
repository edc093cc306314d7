"""``forcelabel optimise``: grasps generated for an object by the trained model."""

from __future__ import annotations

import argparse

from forcelabel.cliargs import add_device, add_stage_config, stage_config, torch_device


def _cmd_optimise(args: argparse.Namespace) -> int:
    import torch

    from forcelabel.generation.optimise import optimise_object

    if args.threads:
        torch.set_num_threads(int(args.threads))
    seconds = optimise_object(
        args.model, args.object_id, args.mesh, args.hulls, args.out, stage_config(args), device=torch_device(args),
        progress=not args.no_progress, label=not args.no_label,
    )
    for method, s in seconds.items():
        print(f"{args.object_id} {method}: {s:.2f} s a grasp")
    return 0


def add_optimise(sub) -> None:
    p = sub.add_parser("optimise", help="generate grasps for an object: the force-aware method and the baseline",
                       epilog="example:\n  forcelabel optimise --model results/model --object-id mug --mesh mug.obj"
                              " --out mug_grasps")
    p.add_argument("--model", required=True, help="model folder (results/model)")
    p.add_argument("--object-id", required=True, help="the object's id (in file names and the grasps' ids)")
    p.add_argument("--mesh", required=True, help="the object's mesh, its own frame, metres")
    p.add_argument("--hulls", default=None, help="its CoACD hull file (the labelling's), to label the grasps")
    p.add_argument("--out", required=True, help="the stage's folder (results/optimise)")
    add_device(p)
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--no-label", action="store_true", help="do not label the generated grasps")
    add_stage_config(p)
    p.set_defaults(func=_cmd_optimise)


COMMANDS = {"optimise": add_optimise}

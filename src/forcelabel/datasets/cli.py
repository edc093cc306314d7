"""The subcommands of stage 0, the dataset: ``demo`` (rule ``demo``), ``import`` (GRAB,
HO-3D, DexYCB, OakInk, ARCTIC: rule ``import_dataset``) and ``prepare`` (rule ``prepare_manifest``), and the
user's ``validate`` and ``plan`` (grasps of the user's meshes)."""

from __future__ import annotations

import argparse
import sys

from forcelabel.cliargs import add_config, add_stage_config, stage_config
from forcelabel.config import load_settings


def _cmd_validate(args: argparse.Namespace) -> int:
    from forcelabel.datasets.manifest import format_problems, validate_manifest

    settings = load_settings(args.config)
    warnings: list = []
    problems = validate_manifest(args.manifest, settings, warnings, unreadable="raise")
    if warnings:
        print(format_problems(warnings, args.manifest, label="WARNING"), file=sys.stderr)
    if problems:
        print(format_problems(problems, args.manifest), file=sys.stderr)
        return 1
    print(f"{args.manifest}: OK")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    from forcelabel.datasets.demo.dataset import write_demo

    settings = stage_config(args)
    given = {"seed": args.seed, "n_grasps": args.n_grasps, "object_variants": args.object_variants}
    overrides = {key: value for key, value in given.items() if value is not None}
    if overrides:
        settings = settings.updated({"demo": overrides})
    manifest = write_demo(args.out, settings, workers=args.threads)
    print(manifest)
    return 0


def _cmd_plan(args: argparse.Namespace) -> int:
    from forcelabel.datasets.plan import PlanError, write_plan

    settings = load_settings(args.config)
    per_object = args.per_object if args.per_object is not None else settings.plan.per_object
    kinds = None if args.kinds is None else tuple(k.strip() for k in args.kinds.split(",") if k.strip())
    try:
        manifest = write_plan(args.out, args.objects, settings, per_object, kinds, args.side, args.seed)
    except PlanError as err:
        print(f"forcelabel plan: {err}", file=sys.stderr)
        return 2
    print(manifest)
    return 0


def add_plan(sub) -> None:
    p = sub.add_parser(
        "plan", help="plan grasps of your own object meshes: a manifest ready to label",
        description="Plan power, precision and weak grasps of each object mesh (metres, its own frame) "
        "with the built-in hand, as the demo's are, and write hands, objects and manifest.tsv into --out.",
        epilog="example:\n  forcelabel plan --objects my_meshes/ --out my_grasps --per-object 12\n"
        "  snakemake -j2 --config dataset=my_grasps/manifest.tsv")
    p.add_argument("--objects", required=True, nargs="+", metavar="DIR|MESH",
                   help="mesh files (.ply .obj .stl .off, metres) or folders of them")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (manifest.tsv, hands/, objects/)")
    p.add_argument("--per-object", type=int, default=None, metavar="N",
                   help="grasps per mesh (default: plan.per_object, 12)")
    p.add_argument("--kinds", default=None, metavar="K,K",
                   help="grasp kinds among power, precision, weak, comma-separated, taken in turn "
                   "(default: the demo's mix, 60 %% power, 22 %% precision, 18 %% weak)")
    p.add_argument("--side", choices=("right", "left"), default="right",
                   help="right or left hands (left: planned on the mirror image, default: right)")
    p.add_argument("--seed", type=int, default=0, help="random seed; the same seed gives the same bytes (default: 0)")
    add_config(p)
    p.set_defaults(func=_cmd_plan)


def _cmd_prepare(args: argparse.Namespace) -> int:
    from forcelabel.datasets.prepare import prepare_manifest

    prepare_manifest(args.manifest, args.out)
    return 0


def _cmd_import(args: argparse.Namespace) -> int:
    from forcelabel.datasets.importing import write_import

    settings = stage_config(args)
    overrides = {} if getattr(args, "frame_stride", None) is None else {"frame_stride": args.frame_stride}
    if args.dataset == "ho3d" and args.gravity is not None:
        overrides["gravity_camera"] = args.gravity
    if overrides:
        settings = settings.updated({"import": {args.dataset: overrides}})
    try:
        if args.dataset == "grab":
            from forcelabel.datasets.grab import import_grab

            imported = import_grab(args.root, args.mano, settings)
        elif args.dataset == "dexycb":
            from forcelabel.datasets.dexycb import import_dexycb

            imported = import_dexycb(args.root, args.mano, settings)
        elif args.dataset == "oakink":
            from forcelabel.datasets.oakink import import_oakink

            imported = import_oakink(args.root, args.mano, settings)
        elif args.dataset == "arctic":
            from forcelabel.datasets.arctic import import_arctic

            imported = import_arctic(args.root, args.mano, args.out, settings)
        else:
            from forcelabel.datasets.ho3d import import_ho3d

            imported = import_ho3d(args.root, args.ycb, args.mano, settings)
    except (OSError, ValueError) as err:  # no dataset or no MANO there: nothing to import
        print(f"forcelabel import {args.dataset}: {err}", file=sys.stderr)
        return 1
    written = write_import(args.out, imported)
    print(imported.summary())
    for reason in sorted({s.reason for s in imported.skipped})[:10]:
        n = sum(s.reason == reason for s in imported.skipped)
        print(f"skipped ({n}): {reason}")
    for path in written:
        print(path)
    return 0


#: Each importer's subcommand: its help, its --root's help, the example's root, and
#: whether it takes --frame-stride (OakInk's grasps are not all frames of a sequence).
IMPORTERS = {
    "grab": ("GRAB: grab/s*/*.npz sequences, every n-th single-hand frame",
             "the GRAB folder holding grab/ and tools/", "--root ~/data/GRAB", True),
    "ho3d": ("HO-3D v2/v3: <subset>/<sequence>/meta/*.pkl frames",
             "the HO-3D folder holding train/ (and evaluation/)", "--root ~/data/HO3D_v3 --ycb ~/data/YCB", True),
    "dexycb": ("DexYCB: <subject>/<sequence>/pose.npz, each sequence's grasp frame",
               "the DexYCB folder holding the subjects, calibration/ and models/", "--root ~/data/dex-ycb", True),
    "oakink": ("OakInk: image/anno frames and shape/oakink_shape_v2 grasps",
               "the OakInk folder holding image/ and shape/", "--root ~/data/OakInk", False),
    "arctic": ("ARCTIC: raw_seqs/<subject>/<sequence>.{mano,object}.npy, single-hand frames",
               "ARCTIC's arctic_data/data folder (raw_seqs/, meta/)", "--root ~/arctic_data/data", True),
}


def add_import(sub) -> None:
    p = sub.add_parser("import", help="a GRAB, HO-3D, DexYCB, OakInk or ARCTIC download as a manifest of MANO hands",
                       epilog="example:\n  forcelabel import grab --root ~/data/GRAB --mano ~/mano"
                              " --out grab/manifest.parquet")
    kinds = p.add_subparsers(dest="dataset", required=True, metavar="DATASET")
    for name, (help_, root_help, example, strided) in IMPORTERS.items():
        q = kinds.add_parser(name, help=help_, epilog=f"example:\n  forcelabel import {name} {example}"
                             f" --mano ~/mano --out {name}/manifest.parquet")
        q.add_argument("--root", required=True, help=root_help)
        if name == "ho3d":
            q.add_argument("--ycb", required=True, help="the YCB folder holding models/<name>/textured_simple.obj")
            q.add_argument("--gravity", type=float, nargs=3, default=None, metavar=("X", "Y", "Z"),
                           help="gravity's direction in the OpenGL camera frame (default: import.ho3d.gravity_camera)")
        q.add_argument("--mano", required=True, help="your MANO folder (MANO_RIGHT.pkl, MANO_LEFT.pkl)")
        q.add_argument("--out", required=True, help="the manifest to write (.parquet)")
        if strided:
            q.add_argument("--frame-stride", type=int, default=None,
                           help="keep every n-th frame (default: import.<dataset>.frame_stride)")
        add_stage_config(q)
        q.set_defaults(func=_cmd_import)


def add_validate(sub) -> None:
    p = sub.add_parser(
        "validate", help="check a sample manifest and every file it names",
        description="Check a sample manifest and every file it names: problems (exit code 1) and warnings "
        "(an implausible scale, a hand that touches nothing: validate in the config), each on one line "
        "naming the file's line (the header is line 1).",
        epilog="example:\n  forcelabel validate my_grasps.tsv",
    )
    p.add_argument("manifest", help="manifest file (.tsv or .parquet)")
    add_config(p)
    p.set_defaults(func=_cmd_validate)


def add_demo(sub) -> None:
    p = sub.add_parser("demo", help="write the built-in demo dataset (meshes + manifest)",
                       epilog="example:\n  forcelabel demo --out demo && forcelabel validate demo/manifest.tsv")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: demo.seed)")
    p.add_argument("--n-grasps", type=int, default=None, help="grasps (default: demo.n_grasps)")
    p.add_argument("--object-variants", type=int, default=None,
                   help="shapes per object family (default: demo.object_variants)")
    p.add_argument("--threads", type=int, default=1,
                   help="processes that plan the grasps (the same bytes for any number)")
    add_stage_config(p)
    p.set_defaults(func=_cmd_demo)


def add_prepare(sub) -> None:
    p = sub.add_parser("prepare", help="stage 0 (rule prepare_manifest): read a manifest, key objects by content")
    p.add_argument("--manifest", required=True, help="the user's manifest (.tsv or .parquet)")
    p.add_argument("--out", required=True, help="prepared manifest (.parquet)")
    p.set_defaults(func=_cmd_prepare)


COMMANDS = {"validate": add_validate, "demo": add_demo, "plan": add_plan, "import": add_import, "prepare": add_prepare}

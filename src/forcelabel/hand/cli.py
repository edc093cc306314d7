"""``forcelabel hand``: the hand model's subcommands."""

from __future__ import annotations

import argparse
import sys

from forcelabel.cliargs import add_config
from forcelabel.config import load_settings


def _cmd_hand_export(args: argparse.Namespace) -> int:
    from forcelabel.hand.export import export_hand, read_pose

    settings = load_settings(args.config)
    try:  # a pose file or an output name that cannot be used: the user's, one line
        if args.pose is not None:
            read_pose(args.pose)
        written = export_hand(args.out, settings, pose_path=args.pose)
    except ValueError as err:
        if not str(err).startswith((str(args.pose), str(args.out))):
            raise  # not about the user's files: a bug
        print(f"forcelabel hand export: {err}", file=sys.stderr)
        return 2
    for path in written:
        print(path)
    return 0


def add_hand(sub) -> None:
    p = sub.add_parser("hand", help="the hand model",
                       epilog="example:\n  forcelabel hand export --out hand.ply --pose pose.json")
    hand_sub = p.add_subparsers(dest="hand_command", required=True, metavar="HAND_COMMAND")
    p = hand_sub.add_parser("export", help="write the posed hand (mesh + part labels)",
                            epilog="example:\n  forcelabel hand export --out hand.ply --pose pose.json")
    p.add_argument("--out", required=True, help="output mesh file (.ply, .obj, .stl)")
    p.add_argument(
        "--pose",
        default=None,
        help="pose file (.npy or .json): MANO layout, 3 global rotation + 45 joint "
        "rotations (axis-angle, rad) + 3 translation (m); default: the zero pose",
    )
    add_config(p)
    p.set_defaults(func=_cmd_hand_export)


COMMANDS = {"hand": add_hand}

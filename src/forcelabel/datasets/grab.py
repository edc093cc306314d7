"""Stage 0 (rule ``import_dataset``, ``forcelabel import grab``): a GRAB download as a
manifest of MANO hands (docs/datasets.md).

GRAB (Taheri et al. 2020) unpacks into a root holding ``grab/s1 .. s10/<object>_<intent>
[_<n>].npz`` (one file per sequence, 120 fps) and ``tools/`` (object and subject
meshes). Each key of a sequence file is a 0-d object array (``np.load(...,
allow_pickle=True)[key].item()``):

- ``rhand`` / ``lhand``: ``params`` with ``global_orient`` (T, 3), ``fullpose`` (T, 45,
  the full joint pose with a flat mean; ``hand_pose`` (T, 24) is its PCA, unused
  here), ``transl`` (T, 3), and ``vtemp``, the subject's hand template (a mesh of
  MANO's 778 vertices, a path relative to the root);
- ``object``: ``params`` with ``transl`` (T, 3) and ``global_orient`` (T, 3), and
  ``object_mesh``, ``tools/object_meshes/contact_meshes/<object>.ply``. GRAB places
  the object with row vectors, ``v @ R(global_orient) + transl``: its rotation is
  R^T, and the manifest's quaternion is R^T's;
- ``contact``: ``object`` (T, N_obj) int8, per object vertex the body part touching
  it: 0 none, 22 the right palm and 41-55 its fingers, 21 the left palm and 26-40 its
  fingers, any other code another body part (GRAB's ``contact_ids``).

Frames are kept where one hand alone touches the object (with ``import.grab.
keep_body_contact`` false, also no other body part), and of those every
``import.grab.frame_stride``-th (10) of each sequence, in frame order, from the first.
A left-hand frame stays a left hand (``side: left``, posed with MANO_LEFT.pkl): the
labeller simulates its mirror image and writes its labels back in GRAB's frames
(docs/outputs.md). Metres; GRAB's world has z up, gravity along ``import.grab.
gravity`` (-z), turned onto -z if a user says otherwise. ``split`` is GRAB's own:
:data:`GRAB_SPLITS`, train for every other object.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from forcelabel.config import Settings
from forcelabel.datasets.importing import (
    Imported,
    Skipped,
    gravity_turn,
    hand_params,
    object_pose,
    read_npz,
    row,
)

log = logging.getLogger(__name__)

#: GRAB's split by object (Taheri et al. 2020, GrabNet's): every other object is train.
GRAB_SPLITS: dict[str, tuple[str, ...]] = {
    "test": ("mug", "wineglass", "camera", "binoculars", "fryingpan", "toothpaste"),
    "val": ("apple", "toothbrush", "elephant", "hand"),
}

#: GRAB's contact codes (``tools/utils.py`` ``contact_ids``) of each hand: palm, fingers.
RIGHT_HAND_CODES = (22, *range(41, 56))
LEFT_HAND_CODES = (21, *range(26, 41))
SIDE_CODES = {"right": RIGHT_HAND_CODES, "left": LEFT_HAND_CODES}
_SIDE_KEY = {"right": "rhand", "left": "lhand"}


def grab_split(object_name: str) -> str:
    """GRAB's split of an object: ``test``, ``val`` or ``train``."""
    for split, names in GRAB_SPLITS.items():
        if object_name in names:
            return split
    return "train"


# ---------------------------------------------------------------------------- pure core


def hand_contacts(contact_object: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Who touches the object in each frame: (right (T,), left (T,), other (T,)) bool,
    from GRAB's ``contact.object`` (T, N_obj) codes."""
    codes = np.asarray(contact_object)
    if codes.ndim != 2:
        raise ValueError(f"contact.object has shape {codes.shape}, expected (T, N_obj)")
    right = np.isin(codes, RIGHT_HAND_CODES).any(axis=1)
    left = np.isin(codes, LEFT_HAND_CODES).any(axis=1)
    other = ((codes != 0) & ~np.isin(codes, RIGHT_HAND_CODES + LEFT_HAND_CODES)).any(axis=1)
    return right, left, other


def select_frames(
    right: np.ndarray, left: np.ndarray, other: np.ndarray, stride: int, keep_body_contact: bool = False,
) -> tuple[list[tuple[int, str]], dict[str, int]]:
    """The frames to label: (frame, side) of every ``stride``-th frame where one hand
    alone touches the object (and no other body part unless ``keep_body_contact``),
    in frame order, and counts of the frames by what became of them."""
    right, left, other = (np.asarray(a, dtype=bool) for a in (right, left, other))
    single = right ^ left
    if not keep_body_contact:
        single &= ~other
    candidates = np.flatnonzero(single)
    kept = candidates[::stride]
    counts = {
        "frames": int(len(right)),
        "frames touched by no hand": int((~right & ~left).sum()),
        "frames touched by both hands": int((right & left).sum()),
        "single-hand frames also touched by another body part": int(((right ^ left) & other).sum()),
        "single-hand frames": int(len(candidates)),
        "single-hand frames kept (every n-th)": int(len(kept)),
    }
    if keep_body_contact:
        counts.pop("single-hand frames also touched by another body part")
    return [(int(k), "right" if right[k] else "left") for k in kept], counts


def grab_object_pose(global_orient: np.ndarray, transl: np.ndarray, turn: np.ndarray | None = None):
    """The manifest pose of a GRAB object frame: GRAB's ``v @ R(global_orient) + transl``
    is world = R^T u + transl, so (position (3,) m, the quaternion (4,) of Q R^T)."""
    from scipy.spatial.transform import Rotation

    r = Rotation.from_rotvec(np.asarray(global_orient, dtype=np.float64)).as_matrix()
    return object_pose(r.T, transl, np.eye(3) if turn is None else turn)


# ---------------------------------------------------------------------------- files


def grab_root(path: str | Path) -> Path:
    """The GRAB root (the folder holding ``grab/`` and ``tools/``) of ``path``, which
    may name the root or its ``grab`` folder."""
    path = Path(path).expanduser()
    if (path / "grab").is_dir():
        return path
    if any(path.glob("s*/*.npz")):
        return path.parent
    raise ValueError(f"{path}: not a GRAB root (no grab/s*/*.npz under it)")


def is_grab_root(path: str | Path) -> bool:
    """Whether ``path`` is a GRAB root or its ``grab`` folder."""
    path = Path(path)
    return any((path / "grab").glob("s*/*.npz")) or any(path.glob("s*/*.npz"))


def sequence_files(root: Path) -> list[Path]:
    """Every sequence file ``grab/s*/*.npz`` of a root, sorted by subject and name."""
    return sorted((root / "grab").glob("s*/*.npz"), key=lambda p: (p.parent.name, p.name))


def read_sequence(path: Path) -> dict[str, Any]:
    """A GRAB sequence file: each key's 0-d object array unpacked (``.item()``), read
    as ``np.load(path, allow_pickle=True)`` reads it but unpickling numpy arrays and
    builtins alone (:func:`~forcelabel.datasets.importing.read_npz`)."""
    try:
        arrays = read_npz(path)
    except ValueError as err:
        raise ValueError(f"not a sequence file: {err}") from None
    return {k: (v.item() if isinstance(v, np.ndarray) and v.shape == () else v) for k, v in arrays.items()}


def _params(seq: dict, key: str, names: tuple[str, ...], n_frames: int) -> dict[str, np.ndarray]:
    part = seq.get(key)
    if not isinstance(part, dict) or not isinstance(part.get("params"), dict):
        raise ValueError(f"no {key}.params")
    out = {}
    widths = {"global_orient": 3, "transl": 3, "fullpose": 45}
    for name in names:
        if name not in part["params"]:
            raise ValueError(f"no {key}.params.{name}")
        arr = np.asarray(part["params"][name], dtype=np.float64)
        if arr.shape != (n_frames, widths[name]):
            raise ValueError(f"{key}.params.{name} has shape {arr.shape}, expected ({n_frames}, {widths[name]})")
        out[name] = arr
    return out


def import_grab(root: str | Path, mano: str | Path, settings: Settings) -> Imported:
    """Read every sequence of a GRAB root into manifest rows (``import.grab``:
    frame_stride, keep_body_contact, gravity, splits).

    A sequence that cannot be read, lacks a key, has a mis-shaped or non-finite
    parameter, a missing object mesh or a template that is not MANO's is skipped with
    its cause; a frame with a non-finite value is skipped alone.
    """
    from forcelabel.hand.params import mano_model

    grab = settings.import_.grab
    root = grab_root(root)
    mano = Path(mano).expanduser().resolve()
    for side in ("right", "left"):  # a MANO folder that does not load stops the import here
        mano_model(mano, side)
    turn = gravity_turn(grab.gravity)
    stride = int(grab.frame_stride)
    splits = set(grab.splits)
    out = Imported(test_objects=GRAB_SPLITS["test"])
    files = sequence_files(root)
    if not files:
        raise ValueError(f"{root}: no sequence files grab/s*/*.npz")
    try:
        from tqdm import tqdm

        files_iter = tqdm(files, desc="GRAB sequences", unit="seq", mininterval=1.0)
    except ImportError:  # pragma: no cover
        files_iter = files
    for path in files_iter:
        source = str(path.relative_to(root))
        try:
            rows, counts = _sequence_rows(path, source, root, mano, turn, stride, bool(grab.keep_body_contact),
                                          splits, out)
        except Exception as err:  # a bad sequence costs itself alone
            reason = f"{type(err).__name__}: {err}" if not isinstance(err, (ValueError, OSError)) else str(err)
            out.skipped.append(Skipped(source, -1, reason))
            log.error("GRAB %s: skipped: %s", source, reason)
            continue
        out.rows += rows
        for what, n in counts.items():
            out.count(what, n)
    return out


def _sequence_rows(path, source, root, mano, turn, stride, keep_body_contact, splits, out):
    from forcelabel.hand.params import mano_model

    seq = read_sequence(path)
    obj = seq.get("object")
    if not isinstance(obj, dict) or "object_mesh" not in obj:
        raise ValueError("no object.object_mesh")
    name = str(seq.get("obj_name") or path.stem.split("_")[0])
    split = grab_split(name)
    if split not in splits:
        return [], {f"sequences of a split not imported ({split})": 1}
    object_mesh = (root / str(obj["object_mesh"])).resolve()
    if not object_mesh.is_file():
        raise ValueError(f"object mesh not found: {object_mesh}")
    contact = seq.get("contact")
    if not isinstance(contact, dict) or "object" not in contact:
        raise ValueError("no contact.object")
    right, left, other = hand_contacts(contact["object"])
    n_frames = len(right)
    oparams = _params(seq, "object", ("global_orient", "transl"), n_frames)
    hands = {}
    for side, key in _SIDE_KEY.items():
        params = _params(seq, key, ("global_orient", "fullpose", "transl"), n_frames)
        vtemp = seq[key].get("vtemp")
        if not vtemp:
            raise ValueError(f"no {key}.vtemp")
        template = (root / str(vtemp)).resolve()
        hand = mano_model(mano, side, template)  # a template that is not MANO's raises here
        hands[side] = (params, template, hand.rest_root())
    frames, counts = select_frames(right, left, other, stride, keep_body_contact)
    sbj = str(seq.get("sbj_id") or path.parent.name)
    rows = []
    for frame, side in frames:
        params, template, root_joint = hands[side]
        values = [params["global_orient"][frame], params["fullpose"][frame], params["transl"][frame],
                  oparams["global_orient"][frame], oparams["transl"][frame]]
        if not all(np.isfinite(v).all() for v in values):
            out.skipped.append(Skipped(source, frame, "non-finite hand or object parameters"))
            continue
        position, quaternion = grab_object_pose(oparams["global_orient"][frame], oparams["transl"][frame], turn)
        go, transl = hand_params(params["global_orient"][frame], params["transl"][frame], root_joint, turn)
        rows.append(row(
            f"grab_{sbj}_{path.stem}_{frame:05d}", side, name, object_mesh, position, quaternion, go,
            params["fullpose"][frame], transl, mano, split, source, frame, v_template=template,
        ))  # fmt: skip
    return rows, {"sequences": 1, **counts}


__all__ = [
    "GRAB_SPLITS",
    "LEFT_HAND_CODES",
    "RIGHT_HAND_CODES",
    "grab_object_pose",
    "grab_root",
    "grab_split",
    "hand_contacts",
    "import_grab",
    "is_grab_root",
    "read_sequence",
    "select_frames",
    "sequence_files",
]

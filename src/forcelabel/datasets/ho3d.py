"""Stage 0 (rule ``import_dataset``, ``forcelabel import ho3d``): an HO-3D (v2 or v3)
download as a manifest of MANO hands (docs/datasets.md).

HO-3D (Hampali et al. 2020) unpacks into a root holding ``train/<sequence>/meta/
<frame>.pkl`` (and ``evaluation/...``), one pickled dict per frame; the YCB objects
lie apart, ``models/<objName>/textured_simple.obj`` (metres). A meta dict holds

- ``handPose`` (48,): MANO's full pose with a flat mean, the global rotation first
  (3) then the 15 joints (45), axis-angle, rad; ``handTrans`` (3,) m; ``handBeta``
  (10,) the shape; HO-3D's hands are right hands;
- ``objRot`` (3, 1), a Rodrigues vector placing the object as ``v @ R^T + t``, that
  is world = R u + t; ``objTrans`` (3,) m; ``objName`` the YCB name;
- in some frames (every evaluation frame, a few training ones) None for these:
  such a frame is skipped, with the fields that were None as its reason.

HO-3D's frame is an OpenGL camera's (x right, y up, -z forward) and knows no
gravity: ``import.ho3d.gravity_camera`` is the gravity direction in that frame (the
camera's down, -y, by default), and every frame is turned by the least rotation
taking it onto -z, hand and object together (the hand through its parameters: its
global rotation turns about its shaped wrist joint, so the turn needs the MANO model).
Every ``import.ho3d.frame_stride``-th frame of a sequence is kept; ``split`` is
``test`` (forcelabel's use of HO-3D, as the paper's: held-out YCB objects) and the
HO-3D subset is in ``source``.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from forcelabel.config import Settings
from forcelabel.datasets.importing import (
    Imported,
    SafeUnpickler,
    Skipped,
    gravity_turn,
    hand_params,
    object_pose,
    row,
)

log = logging.getLogger(__name__)

#: The meta fields a frame needs, and their sizes.
META_FIELDS = {"handPose": 48, "handTrans": 3, "handBeta": 10, "objRot": 3, "objTrans": 3}
YCB_MESH = "textured_simple.obj"


def is_ho3d_root(path: str | Path) -> bool:
    """Whether ``path`` holds HO-3D's ``<subset>/<sequence>/meta/*.pkl``."""
    return any(Path(path).glob("*/*/meta/*.pkl"))


def meta_files(root: Path, subsets: list[str]) -> list[tuple[str, str, Path]]:
    """(subset, sequence, meta file) of every frame of ``subsets``, sorted."""
    out = []
    for subset in subsets:
        for path in sorted((root / subset).glob("*/meta/*.pkl")):
            out.append((subset, path.parent.parent.name, path))
    return out


def read_meta(path: Path) -> dict[str, Any]:
    """An HO-3D meta file as a dict (numpy arrays and builtins alone are unpickled)."""
    with open(path, "rb") as fh:
        meta = SafeUnpickler(fh).load()
    if not isinstance(meta, dict):
        raise ValueError(f"not an HO-3D meta (a pickled {type(meta).__name__}, not a dict)")
    return meta


def meta_problem(meta: dict[str, Any]) -> str | None:
    """Why a frame cannot be used (None fields, wrong sizes, non-finite values), or None."""
    missing = [k for k in (*META_FIELDS, "objName") if k not in meta]
    if missing:
        return f"no {', '.join(missing)}"
    none = [k for k in (*META_FIELDS, "objName") if meta[k] is None]
    if none:
        return f"{', '.join(none)} {'is' if len(none) == 1 else 'are'} None"
    for key, size in META_FIELDS.items():
        arr = np.asarray(meta[key])
        if arr.size != size:
            return f"{key} has {arr.size} values, expected {size}"
        if not np.issubdtype(arr.dtype, np.number) or not np.isfinite(arr.astype(np.float64)).all():
            return f"{key} holds a non-finite value"
    return None


def ho3d_object_pose(obj_rot: np.ndarray, obj_trans: np.ndarray, turn: np.ndarray):
    """The manifest pose of an HO-3D object: world = Q (R u + t), R = Rodrigues(objRot):
    (position Q t (3,) m, the quaternion (4,) of Q R)."""
    from scipy.spatial.transform import Rotation

    r = Rotation.from_rotvec(np.asarray(obj_rot, dtype=np.float64).reshape(3)).as_matrix()
    return object_pose(r, np.asarray(obj_trans, dtype=np.float64).reshape(3), turn)


def import_ho3d(root: str | Path, ycb: str | Path, mano: str | Path, settings: Settings) -> Imported:
    """Read every frame of an HO-3D root into manifest rows (``import.ho3d``:
    frame_stride, gravity_camera, subsets); YCB models from ``ycb``."""
    from forcelabel.hand.params import mano_model

    ho3d = settings.import_.ho3d
    root, ycb = Path(root).expanduser(), Path(ycb).expanduser().resolve()
    mano = Path(mano).expanduser().resolve()
    hand = mano_model(mano, "right")  # a MANO folder that does not load stops the import here
    turn = gravity_turn(ho3d.gravity_camera)
    stride = int(ho3d.frame_stride)
    files = meta_files(root, list(ho3d.subsets))
    if not files:
        raise ValueError(f"{root}: no meta files {'|'.join(ho3d.subsets)}/<sequence>/meta/*.pkl")
    out = Imported()
    index: dict[str, int] = {}
    for subset, sequence, path in files:
        source = str(path.relative_to(root))
        frame = index.get(f"{subset}/{sequence}", 0)
        index[f"{subset}/{sequence}"] = frame + 1
        out.count("frames")
        if frame % stride:
            out.count("frames left out by the stride")
            continue
        try:
            meta = read_meta(path)
        except Exception as err:
            out.skipped.append(Skipped(source, frame, f"unreadable meta ({type(err).__name__}: {err})"))
            continue
        problem = meta_problem(meta)
        if problem is None:
            mesh = ycb / "models" / str(meta["objName"]) / YCB_MESH
            if not mesh.is_file():
                problem = f"YCB model not found: {mesh}"
        if problem is not None:
            out.skipped.append(Skipped(source, frame, problem))
            log.warning("HO-3D %s: skipped: %s", source, problem)
            continue
        pose = np.asarray(meta["handPose"], dtype=np.float64).reshape(48)
        betas = np.asarray(meta["handBeta"], dtype=np.float64).reshape(10)
        position, quaternion = ho3d_object_pose(meta["objRot"], meta["objTrans"], turn)
        go, transl = hand_params(pose[:3], np.asarray(meta["handTrans"], np.float64).reshape(3),
                                 hand.rest_root(betas), turn)
        name = str(meta["objName"])
        stem = path.stem
        out.rows.append(row(
            f"ho3d_{subset}_{sequence}_{stem}", "right", name, mesh, position, quaternion, go, pose[3:], transl,
            mano, "test", source, int(stem) if stem.isdigit() else frame, betas=betas,
        ))  # fmt: skip
        out.count("frames kept")
    return out


__all__ = ["META_FIELDS", "ho3d_object_pose", "import_ho3d", "is_ho3d_root", "meta_files", "meta_problem",
           "read_meta"]

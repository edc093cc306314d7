"""Stage 0 (rule ``import_dataset``, ``forcelabel import arctic``): ARCTIC's single-hand
frames as a manifest of MANO hands, each articulated object frozen at its frame's
articulation (docs/datasets.md).

ARCTIC (Fan et al. 2023) unpacks into ``arctic_data/data/`` holding ``raw_seqs/<subject>/
<object>_<action>_<nn>.{mano,object}.npy`` and ``meta/object_vtemplates/<object>/``, read
as the toolkit's loader reads them:

- ``*.mano.npy``: a pickled dict ``{"right": ..., "left": ...}``, each ``rot`` (T, 3) and
  ``pose`` (T, 45) axis-angle (rad; the pose relative to MANO's mean, smplx's
  ``flat_hand_mean`` false), ``trans`` (T, 3) m, ``shape`` (10,);
- ``*.object.npy`` (T, 7): the articulation angle (rad), the object's rotation
  (axis-angle) and its translation in millimetres;
- ``object_vtemplates/<object>/mesh.obj`` (millimetres) and ``parts.json`` (a 0 or 1 per
  vertex): the vertices marked 0 turn by the articulation angle about -z through the
  template's origin (the toolkit's ``ObjectTensors``), the others stay.

Each kept frame's object is written frozen at its articulation, the angle rounded to
``import.arctic.angle_step_deg`` so that frames share meshes (and their hulls), into
``objects/`` beside the manifest, in metres; its object id is the object's name and that
angle (``box_+12.0deg``). ARCTIC records both hands: a frame is a
sample of the hand that touches the object, kept where exactly one of the two lies
within ``import.arctic.contact_distance_m`` of it (as GRAB's single-hand frames); a
left hand stays a left hand. Every ``import.arctic.frame_stride``-th frame is read,
past the first and last ``import.arctic.trim_frames`` (as the toolkit's images are).
The world is the motion capture's, taken as z up (``import.arctic.gravity``: ARCTIC
states none). ``split``: the sequence's in ``splits_json/protocol_<p>.json``
(``import.arctic.protocol``) where that file is there, else ``train``.
"""

from __future__ import annotations

import json
import logging
import math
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
    read_npy_stream,
    row,
)

log = logging.getLogger(__name__)

HANDS = ("right", "left")


def is_arctic_root(path: str | Path) -> bool:
    """Whether ``path`` holds ARCTIC's ``raw_seqs/`` and ``meta/object_vtemplates/``."""
    path = Path(path)
    return (path / "raw_seqs").is_dir() and (path / "meta" / "object_vtemplates").is_dir()


def read_npy(path: Path) -> Any:
    """An ``.npy`` file's array (:func:`forcelabel.datasets.importing.read_npy_stream`: an
    object array unpickled safely); a 0-d object array gives its one item."""
    with open(path, "rb") as fh:
        arr = read_npy_stream(fh)
    return arr.item() if isinstance(arr, np.ndarray) and arr.shape == () else arr


def articulated(vertices_m: np.ndarray, moving: np.ndarray, angle_rad: float) -> np.ndarray:
    """The template's vertices (V, 3) m with the ``moving`` ones (V,) bool turned by
    ``angle_rad`` about -z through the origin (the toolkit's articulation)."""
    c, s = math.cos(-angle_rad), math.sin(-angle_rad)  # about -z: minus the angle about +z
    turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    out = np.array(vertices_m, dtype=np.float64, copy=True)
    out[moving] = out[moving] @ turn.T
    return out


def touches(mesh, points: np.ndarray, distance_m: float) -> bool:
    """Whether any of ``points`` (n, 3) m lies within ``distance_m`` of ``mesh``'s surface
    (a trimesh): the points near a vertex (within the distance and the longest edge)
    measured exactly, the rest too far to touch."""
    import trimesh

    reach = distance_m + float(mesh.edges_unique_length.max())
    near = mesh.kdtree.query(points, distance_upper_bound=reach)[0] < reach  # the mesh's own cached tree
    if not near.any():
        return False
    return bool(trimesh.proximity.closest_point(mesh, points[near])[1].min() <= distance_m)


def read_template(root: Path, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """An object's template: vertices (V, 3) m, faces (F, 3), the moving vertices (V,) bool."""
    from forcelabel.meshes import read_mesh

    folder = root / "meta" / "object_vtemplates" / name
    v, f = read_mesh(folder / "mesh.obj")
    parts = np.asarray(json.loads((folder / "parts.json").read_text()))
    if parts.shape != (len(v),):
        raise ValueError(f"object {name}: parts.json has {parts.size} values for {len(v)} vertices")
    return np.asarray(v, dtype=np.float64) / 1000.0, np.asarray(f), parts == 0


def protocol_splits(root: Path, protocol: str) -> dict[str, str]:
    """``"<subject>/<sequence>"`` -> its split in ``splits_json/protocol_<protocol>.json`` ({} without it)."""
    path = root / "splits_json" / f"protocol_{protocol}.json"
    if not path.is_file():
        return {}
    return {seq: split for split, seqs in json.loads(path.read_text()).items() for seq in seqs}


def import_arctic(root: str | Path, mano: str | Path, out: str | Path, settings: Settings) -> Imported:
    """Read ARCTIC's sequences under ``root`` (``arctic_data/data``) into manifest rows
    (``import.arctic``), writing each frozen object mesh into ``objects/`` beside
    ``out``; a sequence whose files cannot be read is skipped whole (frame -1)."""
    import trimesh
    from scipy.spatial.transform import Rotation

    from forcelabel.files import write_bytes_atomic
    from forcelabel.hand.params import ManoParams, mano_model, pose_params
    from forcelabel.meshes import ply_bytes

    arc = settings.import_.arctic
    root, mano = Path(root).expanduser().resolve(), Path(mano).expanduser().resolve()
    objects_dir = Path(out).resolve().parent / "objects"
    models = {side: mano_model(mano, side) for side in HANDS}  # a MANO that does not load stops here
    files = sorted((root / "raw_seqs").glob("*/*.mano.npy"))
    if not files:
        raise ValueError(f"{root}: no ARCTIC sequences (raw_seqs/<subject>/<sequence>.mano.npy)")
    splits = protocol_splits(root, arc.protocol)
    turn = gravity_turn(arc.gravity)
    step = math.radians(float(arc.angle_step_deg))
    templates: dict[str, Any] = {}
    result = Imported()
    for path in files:
        subject, sequence = path.parent.name, path.name[: -len(".mano.npy")]
        source = f"raw_seqs/{subject}/{sequence}"
        name = sequence.split("_")[0]
        try:
            hands = read_npy(path)
            obj = np.asarray(read_npy(path.with_name(f"{sequence}.object.npy")), dtype=np.float64)
            if name not in templates:
                templates[name] = read_template(root, name)
            if not isinstance(hands, dict) or any(side not in hands for side in HANDS):
                raise ValueError("the mano file holds no right and left hands")
            n = len(obj)
            if obj.shape != (n, 7) or not np.isfinite(obj).all():
                raise ValueError(f"object poses of shape {obj.shape}, expected (T, 7) and finite")
            params = {side: {k: np.asarray(hands[side][k], dtype=np.float64) for k in ("rot", "pose", "trans", "shape")}
                      for side in HANDS}
            for side, p in params.items():
                if p["rot"].shape != (n, 3) or p["pose"].shape != (n, 45) or p["trans"].shape != (n, 3):
                    raise ValueError(f"{side} hand of {p['rot'].shape[0]} frames or of the wrong sizes, "
                                     f"the object of {n}")
                p["shape"] = p["shape"].reshape(-1, 10)[0]
        except Exception as err:
            reason = f"unreadable sequence ({type(err).__name__}: {err})"
            result.skipped.append(Skipped(source, -1, reason))
            log.warning("ARCTIC %s: skipped: %s", source, reason)
            continue
        vertices, faces, moving = templates[name]
        split = splits.get(f"{subject}/{sequence}", "train")
        trim, stride = int(arc.trim_frames), int(arc.frame_stride)
        frames = range(trim, n - trim, stride)
        result.count("frames", n)
        for f in frames:
            angle = round(float(obj[f, 0]) / step) * step if step > 0 else float(obj[f, 0])
            rot = Rotation.from_rotvec(obj[f, 1:4]).as_matrix()
            trans = obj[f, 4:7] / 1000.0
            frozen = articulated(vertices, moving, angle)
            world = trimesh.Trimesh(frozen @ rot.T + trans, faces, process=False)
            touching = []
            for side in HANDS:
                p = params[side]
                full = p["pose"][f] + models[side].hands_mean  # flat_hand_mean false: the mean added
                posed = pose_params(ManoParams(side, tuple(p["rot"][f]), tuple(full), tuple(p["trans"][f]),
                                               tuple(p["shape"]), None, mano))
                if touches(world, np.asarray(posed.vertices), float(arc.contact_distance_m)):
                    touching.append((side, full))
            if len(touching) != 1:
                result.count("frames with both hands or none touching")
                continue
            side, full = touching[0]
            object_id = f"{name}_{math.degrees(angle):+.1f}deg"  # one id a frozen shape
            mesh = objects_dir / f"{object_id}.ply"
            if not mesh.exists():
                write_bytes_atomic(mesh, ply_bytes(frozen, faces))
            p = params[side]
            position, quaternion = object_pose(rot, trans, turn)
            go, transl = hand_params(p["rot"][f], p["trans"][f], models[side].rest_root(p["shape"]), turn)
            result.rows.append(row(f"arctic_{subject}_{sequence}_{f:05d}_{side}", side, object_id, mesh, position,
                                   quaternion, go, full, transl, mano, split, source, f, betas=p["shape"]))
            result.count("single-hand frames kept")
    return result


__all__ = ["articulated", "import_arctic", "touches", "is_arctic_root", "protocol_splits", "read_npy", "read_template"]

"""Stage 0 (rule ``import_dataset``, ``forcelabel import oakink``): OakInk's grasps, both its
parts, as a manifest of MANO hands (docs/datasets.md).

OakInk-Image (``image/``) holds per-frame annotations of captured sequences, read as the
toolkit's ``OakInkImage`` reads them: ``anno/seq_all.json`` lists each frame of each
camera, ``[<sequence>/<timestamp>, subject flag, frame, camera]``; a frame is read once
for all its cameras, from ``anno/general_info/<info>.pkl`` (``info`` the entry's fields
joined by ``__``, ``/`` as ``__``): ``hand_anno`` with ``hand_pose`` (16, 4) quaternions
(w first; the global rotation, then MANO's 15 joints, flat mean) and ``hand_tsl`` (3,) m,
the wrist joint's position, and ``hand_shape`` (10,), all in the capture's world frame,
and ``obj_anno`` (4, 4), the object's canonical frame to the world. The pickles hold
torch tensors, read without running a file's code (:class:`TorchSafeUnpickler`). The
object is ``image/obj/<object id>.obj`` (or ``.ply``, the sequence id's first field),
re-centred on its bounding box as in OakInk-Shape. Right hands (the giver and, in a
handover, the receiver, each a sample); ``split`` from the toolkit's
``anno/split/<import.oakink.image_split>/seq_{train,test}.json`` where they are there,
else ``train``. The world's gravity is ``import.oakink.gravity_world`` (OakInk states
none).

OakInk-Shape (Yang et al. 2022) holds grasps in each object's canonical frame, under
``shape/`` of an OakInk root, read as the toolkit's ``OakInkShape`` reads them:

- ``oakink_shape_v2/<category>/<object id>/<grasp id>/hand_param.pkl``, a grasp of a real
  object, with ``source.txt`` beside it, and ``.../<grasp id>/<virtual id>/
  hand_param.pkl``, the same grasp transferred to a virtual object; each a pickled dict
  of ``pose`` (48,) axis-angle (rad: the global rotation, then MANO's full pose,
  ``flat_hand_mean`` true), ``shape`` (10,) and ``tsl`` (3,) m, the wrist joint's
  position (manotorch's ``center_idx=0``); right hands;
- ``metaV2/object_id.json`` and ``metaV2/virtual_object_id.json``: each object id's
  ``name``, its mesh the one ``.obj`` or ``.ply`` of ``OakInkObjectsV2/<name>/align/``
  (``OakInkVirtualObjectsV2`` for virtual ones; with several, those named ``*align*``);
- the canonical frame is the mesh's re-centred on its bounding box's centre, as the
  loader does: the manifest places the mesh file as it is, shifted by minus that
  centre.

OakInk's canonical frames know no gravity: ``import.oakink.gravity`` is its direction in
that frame (a setting; every grasp is turned by the least rotation taking it onto -z,
hand and object together). ``split`` is the toolkit's: train, val or test as the md5 of
the object id (the virtual one for a transferred grasp) is 0-7, 8 or 9 modulo 10.
``import.oakink.virtual`` keeps the transferred grasps too.
"""

from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path

import numpy as np

from forcelabel.config import Settings
from forcelabel.datasets.importing import (
    Imported,
    SafeUnpickler,
    Skipped,
    TorchSafeUnpickler,
    gravity_turn,
    hand_params,
    object_pose,
    row,
)

log = logging.getLogger(__name__)

SHAPE = "shape"
GRASPS = "oakink_shape_v2"
PARAMS = "hand_param.pkl"
FIELDS = {"pose": 48, "shape": 10, "tsl": 3}
MESH_SUFFIXES = (".obj", ".ply")
#: OakInk-Image's annotations under the root, and its frame list
ANNO = Path("image") / "anno"
SEQ_ALL = ANNO / "seq_all.json"


def is_oakink_root(path: str | Path) -> bool:
    """Whether ``path`` holds OakInk-Shape (``shape/oakink_shape_v2/``, ``shape/metaV2/``)
    or OakInk-Image (``image/anno/seq_all.json``)."""
    shape = Path(path) / SHAPE
    return ((shape / GRASPS).is_dir() and (shape / "metaV2").is_dir()) or (Path(path) / SEQ_ALL).is_file()


def oakink_split(object_id: str) -> str:
    """The toolkit's split of an object id: the md5 of its bytes modulo 10, 0-7 train, 8 val, 9 test."""
    h = int(hashlib.md5(object_id.encode()).hexdigest(), 16) % 10
    return "train" if h < 8 else "val" if h == 8 else "test"


def grasp_files(root: Path, virtual: bool) -> list[tuple[str, str, str, str | None, Path]]:
    """(category, object id, grasp id, virtual id or None, hand_param.pkl) of every grasp, sorted."""
    out = []
    base = root / SHAPE / GRASPS
    for path in sorted(base.glob(f"*/*/*/{PARAMS}")):
        cat, oid, gid = path.relative_to(base).parts[:3]
        out.append((cat, oid, gid, None, path))
    if virtual:
        for path in sorted(base.glob(f"*/*/*/*/{PARAMS}")):
            cat, oid, gid, vid = path.relative_to(base).parts[:4]
            out.append((cat, oid, gid, vid, path))
    return out


def object_mesh(root: Path, names: dict, object_id: str, is_virtual: bool) -> Path:
    """The mesh of ``object_id`` (raises ValueError naming what is missing)."""
    entry = names.get(object_id)
    if not isinstance(entry, dict) or "name" not in entry:
        raise ValueError(f"object {object_id} is not in metaV2/{'virtual_' if is_virtual else ''}object_id.json")
    folder = root / SHAPE / ("OakInkVirtualObjectsV2" if is_virtual else "OakInkObjectsV2") / entry["name"] / "align"
    meshes = sorted(p for p in folder.glob("*") if p.suffix.lower() in MESH_SUFFIXES)
    if len(meshes) > 1:
        meshes = [p for p in meshes if "align" in p.stem]
    if len(meshes) != 1:
        raise ValueError(f"object {object_id}: {len(meshes)} meshes in {folder}, expected one")
    return meshes[0]


def read_params(path: Path) -> dict[str, np.ndarray]:
    """A grasp's hand_param.pkl (numpy arrays and builtins alone are unpickled), checked."""
    with open(path, "rb") as fh:
        params = SafeUnpickler(fh).load()
    if not isinstance(params, dict):
        raise ValueError(f"not an OakInk hand_param (a pickled {type(params).__name__}, not a dict)")
    out = {}
    for key, size in FIELDS.items():
        if key not in params:
            raise ValueError(f"no {key}")
        arr = np.asarray(params[key], dtype=np.float64).reshape(-1)
        if arr.size != size or not np.isfinite(arr).all():
            raise ValueError(f"{key} has {arr.size} values{'' if arr.size != size else ', not all finite'}, "
                             f"expected {size} finite ones")
        out[key] = arr
    return out


def bbox_centre(mesh: Path) -> np.ndarray:
    """The centre (3,) m of a mesh's bounding box, which the toolkit subtracts."""
    from forcelabel.meshes import read_mesh

    v, _ = read_mesh(mesh)
    return (v.min(axis=0) + v.max(axis=0)) / 2.0


def _numpy(value) -> np.ndarray:
    """A torch tensor's or an array's values as float64."""
    return np.asarray(value.numpy() if hasattr(value, "numpy") else value, dtype=np.float64)


def read_general_info(path: Path) -> dict[str, np.ndarray]:
    """An OakInk-Image frame's world annotation, checked: ``hand_pose`` (16, 4) w-first
    quaternions, ``hand_shape`` (10,), ``hand_tsl`` (3,) m, ``obj_anno`` (4, 4)."""
    with open(path, "rb") as fh:
        info = TorchSafeUnpickler(fh).load()
    if not isinstance(info, dict) or not isinstance(info.get("hand_anno"), dict) or "obj_anno" not in info:
        raise ValueError("not an OakInk general_info (no hand_anno and obj_anno)")
    hand = info["hand_anno"]
    out = {"hand_pose": _numpy(hand["hand_pose"]).reshape(-1), "hand_shape": _numpy(hand["hand_shape"]).reshape(-1),
           "hand_tsl": _numpy(hand["hand_tsl"]).reshape(-1), "obj_anno": _numpy(info["obj_anno"]).reshape(-1)}
    for key, size in (("hand_pose", 64), ("hand_shape", 10), ("hand_tsl", 3), ("obj_anno", 16)):
        if out[key].size != size or not np.isfinite(out[key]).all():
            raise ValueError(f"{key} has {out[key].size} values, expected {size} finite ones")
    return out


def image_frames(root: Path) -> list[tuple[str, int, int, int]]:
    """(``<sequence>/<timestamp>``, subject flag, frame, the least camera) of every frame
    of ``image/anno/seq_all.json``, once for all its cameras, in its order."""
    entries = json.loads((root / SEQ_ALL).read_text())
    first: dict[tuple, int] = {}
    for seq, flag, frame, cam in entries:
        key = (str(seq), int(flag), int(frame))
        first[key] = min(int(cam), first.get(key, int(cam)))
    return [(*key, cam) for key, cam in first.items()]


def image_splits(root: Path, split: str) -> dict[tuple, str]:
    """(sequence, flag, frame) -> train or test from the toolkit's split files ({} without them)."""
    out = {}
    for name in ("train", "test"):
        path = root / ANNO / "split" / split / f"seq_{name}.json"
        if path.is_file():
            for seq, flag, frame, *_ in json.loads(path.read_text()):
                out[(str(seq), int(flag), int(frame))] = name
    return out


def _skip(out: Imported, source: str, frame: int, err: Exception) -> None:
    """A frame or grasp left out for ``err``: its reason (a ValueError's own words, else
    the error's type too) recorded in ``out`` and logged."""
    reason = str(err) if isinstance(err, ValueError) else f"{type(err).__name__}: {err}"
    out.skipped.append(Skipped(source, frame, reason))
    log.warning("OakInk %s: skipped: %s", source, reason)


def _import_image(root: Path, mano: Path, hand, ok, out: Imported) -> None:
    """OakInk-Image's frames into ``out`` (module docstring)."""
    from scipy.spatial.transform import Rotation

    turn = gravity_turn(ok.gravity_world)
    splits = image_splits(root, ok.image_split)
    centres: dict[Path, np.ndarray] = {}
    for seq, flag, frame, cam in image_frames(root):
        info_str = "__".join(map(str, (seq, flag, frame, cam))).replace("/", "__")
        path = root / ANNO / "general_info" / f"{info_str}.pkl"
        source = str(path.relative_to(root))
        out.count("image frames")
        oid = seq.split("_")[0]
        try:
            info = read_general_info(path)
            meshes = [p for p in (root / "image" / "obj" / f"{oid}{s}" for s in MESH_SUFFIXES) if p.is_file()]
            if not meshes:
                raise ValueError(f"object {oid}: no image/obj/{oid}.obj or .ply")
            mesh = meshes[0]
            if mesh not in centres:
                centres[mesh] = bbox_centre(mesh)
        except Exception as err:
            _skip(out, source, frame, err)
            continue
        quats = info["hand_pose"].reshape(16, 4)
        aa = Rotation.from_quat(quats[:, [1, 2, 3, 0]]).as_rotvec()  # w first -> scipy's x, y, z, w
        betas = info["hand_shape"]
        pose = info["obj_anno"].reshape(4, 4)  # canonical (re-centred) -> world
        position, quaternion = object_pose(pose[:3, :3], pose[:3, :3] @ -centres[mesh] + pose[:3, 3], turn)
        root_joint = hand.rest_root(betas)
        go, transl = hand_params(aa[0], info["hand_tsl"] - root_joint, root_joint, turn)
        sample_id = f"oakink_image_{seq.replace('/', '_')}_{flag}_{frame:05d}"
        out.rows.append(row(sample_id, "right", oid, mesh, position, quaternion, go, aa[1:].reshape(45), transl,
                            mano, splits.get((seq, flag, frame), "train"), source, frame, betas=betas))
        out.count("image frames kept")


def import_oakink(root: str | Path, mano: str | Path, settings: Settings) -> Imported:
    """Read OakInk's grasps under ``root`` into manifest rows, OakInk-Image's frames
    (``image/``) and OakInk-Shape's grasps (``shape/``), whichever are there
    (``import.oakink``); a frame or grasp whose file or object cannot be read is skipped
    with the reason, the others go on."""
    from forcelabel.hand.params import mano_model

    ok = settings.import_.oakink
    root, mano = Path(root).expanduser().resolve(), Path(mano).expanduser().resolve()
    hand = mano_model(mano, "right")  # a MANO folder that does not load stops the import here
    if not is_oakink_root(root):
        raise ValueError(f"{root}: no OakInk-Shape ({SHAPE}/{GRASPS}/ and {SHAPE}/metaV2/) nor OakInk-Image "
                         "(image/anno/seq_all.json)")
    out = Imported()
    if (root / SEQ_ALL).is_file():
        _import_image(root, mano, hand, ok, out)
    if not (root / SHAPE / GRASPS).is_dir():
        return out
    meta = {}
    for kind in ("object_id", "virtual_object_id"):
        path = root / SHAPE / "metaV2" / f"{kind}.json"
        meta[kind] = json.loads(path.read_text()) if path.is_file() else {}
    turn = gravity_turn(ok.gravity)
    centres: dict[Path, np.ndarray] = {}
    for cat, oid, gid, vid, path in grasp_files(root, bool(ok.virtual)):
        source = str(path.relative_to(root))
        out.count("grasps")
        object_id = vid or oid
        try:
            params = read_params(path)
            mesh = object_mesh(root, meta["virtual_object_id" if vid else "object_id"], object_id, vid is not None)
            if mesh not in centres:
                centres[mesh] = bbox_centre(mesh)
        except Exception as err:
            _skip(out, source, 0, err)
            continue
        betas = params["shape"]
        # manotorch's center_idx 0: the wrist joint at tsl; smplx-style transl puts it at J0 + transl
        root_joint = hand.rest_root(betas)
        position, quaternion = object_pose(np.eye(3), -centres[mesh], turn)
        go, transl = hand_params(params["pose"][:3], params["tsl"] - root_joint, root_joint, turn)
        sample_id = "_".join(["oakink", cat, oid, gid] + ([vid] if vid else []))
        out.rows.append(row(sample_id, "right", object_id, mesh, position, quaternion, go, params["pose"][3:], transl,
                            mano, oakink_split(object_id), source, 0, betas=betas))
        out.count("grasps kept")
    return out


__all__ = ["grasp_files", "image_frames", "image_splits", "import_oakink", "is_oakink_root", "oakink_split",
           "read_general_info", "read_params"]

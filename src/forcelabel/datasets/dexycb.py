"""Stage 0 (rule ``import_dataset``, ``forcelabel import dexycb``): a DexYCB download as a
manifest of MANO hands (docs/datasets.md).

DexYCB (Chao et al. 2021) unpacks into a root holding ``<subject>/<sequence>/`` (ten
subjects, ``20200709-subject-01`` to ``20201022-subject-10``, a hundred sequences each,
one hand grasping one YCB object), ``calibration/`` and ``models/<class>/
textured_simple.obj`` (metres). forcelabel reads a sequence as the toolkit's
``SequenceLoader`` does, once for all its cameras:

- ``meta.yml``: ``ycb_ids`` (1-based YCB-Video classes, :data:`YCB_CLASSES`),
  ``ycb_grasp_ind`` (the grasped one among them), ``mano_sides`` (``right`` or ``left``),
  ``mano_calib`` (the subject's MANO shape: ``calibration/mano_<id>/mano.yml``,
  ``betas``), ``extrinsics`` (``calibration/extrinsics_<id>/extrinsics.yml``);
- ``pose.npz``: ``pose_m`` (T, 1, 51) the hand, per frame: 3 global axis-angle (rad),
  45 PCA coefficients of MANO's pose basis with ``flat_hand_mean`` false (the pose is
  ``coeffs @ hands_components + hands_mean``), the translation (m); all zero where no
  hand is annotated; ``pose_y`` (T, objects, 7) each object's rotation as a quaternion
  (x, y, z, w) and translation (m), ``[0, 0, 0, 1, 0, 0, 0]`` where it is not posed. Both
  in the master camera's frame (x right, y down, z forward), the extrinsics' world.

Gravity: the extrinsics' ``apriltag`` pose (a tag lying on the table, its z axis up:
the toolkit crops the scene to the tag's z > -0.1 m) puts it at -z of the tag, turned
into the camera frame (``import.dexycb.gravity_from_apriltag``); else
``import.dexycb.gravity_camera`` in the camera frame. Every frame is turned by the
least rotation taking gravity onto -z, hand and object together.

Frames (``import.dexycb.frames``): ``grasp``, each sequence's last frame whose index is
a multiple of 4 (the toolkit's grasp target: the hand holds the object), or ``all``,
every ``import.dexycb.frame_stride``-th frame. A left hand stays a left hand (posed with
MANO_LEFT.pkl). ``split`` is the toolkit's setup ``import.dexycb.split`` (s0: seen
subjects, s1: unseen subjects, s3: unseen grasped objects; s2, unseen cameras, does not
apply to frames read once for all cameras), by the subject's place in
:data:`SUBJECTS` and the sequence's in its subject's sorted folder.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from forcelabel.config import Settings
from forcelabel.datasets.importing import Imported, Skipped, gravity_turn, hand_params, object_pose, read_npz, row

log = logging.getLogger(__name__)

#: DexYCB's subjects, in the toolkit's order (their index decides the splits).
SUBJECTS = (
    "20200709-subject-01", "20200813-subject-02", "20200820-subject-03", "20200903-subject-04",
    "20200908-subject-05", "20200918-subject-06", "20200928-subject-07", "20201002-subject-08",
    "20201015-subject-09", "20201022-subject-10",
)  # fmt: skip
#: The YCB-Video classes that meta.yml's 1-based ``ycb_ids`` name.
YCB_CLASSES = (
    "002_master_chef_can", "003_cracker_box", "004_sugar_box", "005_tomato_soup_can", "006_mustard_bottle",
    "007_tuna_fish_can", "008_pudding_box", "009_gelatin_box", "010_potted_meat_can", "011_banana",
    "019_pitcher_base", "021_bleach_cleanser", "024_bowl", "025_mug", "035_power_drill", "036_wood_block",
    "037_scissors", "040_large_marker", "051_large_clamp", "052_extra_large_clamp", "061_foam_brick",
)  # fmt: skip
YCB_MESH = "textured_simple.obj"
#: An object's pose.npz entry where it is not posed: the identity quaternion (x, y, z, w), no shift.
UNPOSED = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
#: The toolkit's BOP targets are every this many frames; a sequence's last one is its grasp target.
TARGET_EVERY = 4
#: The setups whose splits forcelabel applies (the toolkit's s0, s1, s3).
SETUPS = ("s0", "s1", "s3")


def is_dexycb_root(path: str | Path) -> bool:
    """Whether ``path`` holds DexYCB's ``<subject>/<sequence>/pose.npz`` and ``calibration/``."""
    path = Path(path)
    return (path / "calibration").is_dir() and any(path.glob("*-subject-*/*/pose.npz"))


def dexycb_split(setup: str, subject: int, sequence: int) -> str:
    """The split (train, val or test) of the ``sequence``-th sequence (0..99, its place
    in the subject's sorted folder) of the ``subject``-th subject (0..9, in
    :data:`SUBJECTS`) in the toolkit's ``setup`` (s0, s1 or s3)."""
    if setup == "s0":  # seen subjects and objects: every fifth sequence held out
        if sequence % 5 != 4:
            return "train"
        return "val" if subject in (0, 1) else "test"
    if setup == "s1":  # unseen subjects
        return "val" if subject == 6 else "test" if subject in (7, 8) else "train"
    if setup == "s3":  # unseen grasped objects: blocks of five sequences, one object each
        block = sequence // 5
        return "val" if block in (3, 19) else "test" if block in (7, 11, 15) else "train"
    raise ValueError(f"DexYCB setup {setup!r}: forcelabel reads {', '.join(SETUPS)}")


def sequences(root: Path) -> list[tuple[int, str, int, Path]]:
    """(subject index, subject, sequence index, sequence folder) of every sequence of the
    subjects present, in the toolkit's order."""
    out = []
    for s, subject in enumerate(SUBJECTS):
        folder = root / subject
        if folder.is_dir():
            for i, name in enumerate(sorted(p.name for p in folder.iterdir())):
                out.append((s, subject, i, folder / name))
    return out


def read_yaml(path: Path) -> dict[str, Any]:
    """A DexYCB YAML file as a dict."""
    import yaml

    with open(path) as fh:
        data = yaml.safe_load(fh)
    if not isinstance(data, dict):
        raise ValueError(f"{path.name} is not a mapping")
    return data


def gravity_of(root: Path, meta: dict, settings) -> np.ndarray:
    """Gravity's direction (3,) in the sequence's camera frame (module docstring)."""
    if not settings.gravity_from_apriltag:
        return np.asarray(settings.gravity_camera, dtype=np.float64)
    ext = read_yaml(root / "calibration" / f"extrinsics_{meta['extrinsics']}" / "extrinsics.yml")
    tag = np.asarray(ext["extrinsics"]["apriltag"], dtype=np.float64).reshape(3, 4)
    return -tag[:, 2]


def sequence_frames(pose_m: np.ndarray, settings) -> list[int]:
    """The frames of a sequence of ``len(pose_m)`` frames that ``import.dexycb`` keeps."""
    n = len(pose_m)
    if settings.frames == "grasp":
        return [TARGET_EVERY * ((n - 1) // TARGET_EVERY)] if n else []
    return list(range(0, n, int(settings.frame_stride)))


def frame_problem(pose_m: np.ndarray, pose_y: np.ndarray) -> str | None:
    """Why a frame's hand (51,) and grasped object's pose (7,) cannot be used, or None."""
    if not np.isfinite(pose_m).all() or not np.isfinite(pose_y).all():
        return "a non-finite pose value"
    if not np.any(pose_m):
        return "no hand pose (pose_m all zero)"
    if np.array_equal(pose_y, UNPOSED):
        return "the grasped object is not posed"
    return None


def import_dexycb(root: str | Path, mano: str | Path, settings: Settings) -> Imported:
    """Read a DexYCB root into manifest rows (``import.dexycb``: frames, frame_stride,
    split, gravity); a sequence whose files cannot be read is skipped whole (frame -1),
    a frame without its hand or object alone."""
    from scipy.spatial.transform import Rotation

    from forcelabel.hand.params import mano_model

    dex = settings.import_.dexycb
    root, mano = Path(root).expanduser().resolve(), Path(mano).expanduser().resolve()
    if dex.split not in SETUPS:
        raise ValueError(f"import.dexycb.split {dex.split!r}: forcelabel reads {', '.join(SETUPS)} "
                         "(s2 splits by camera; a frame here is read once for all cameras)")
    hands = {side: mano_model(mano, side) for side in ("right", "left")}  # a MANO that does not load stops here
    found = sequences(root)
    if not found:
        raise ValueError(f"{root}: no DexYCB sequences (<subject>/<sequence>/pose.npz, subjects "
                         f"{SUBJECTS[0]} to {SUBJECTS[-1]})")
    out = Imported()
    for s, subject, i, folder in found:
        source = str(folder.relative_to(root))
        try:
            meta = read_yaml(folder / "meta.yml")
            poses = read_npz(folder / "pose.npz")
            pose_m = np.asarray(poses["pose_m"], dtype=np.float64)
            pose_y = np.asarray(poses["pose_y"], dtype=np.float64)
            grasped = int(meta["ycb_grasp_ind"])
            ycb_id = int(meta["ycb_ids"][grasped])
            side = str(meta["mano_sides"][0])
            betas = np.asarray(read_yaml(root / "calibration" / f"mano_{meta['mano_calib'][0]}" / "mano.yml")["betas"],
                               dtype=np.float64).reshape(10)
            gravity = gravity_of(root, meta, dex)
            if pose_m.ndim != 3 or pose_m.shape[2] != 51 or pose_y.ndim != 3 or pose_y.shape[2] != 7:
                raise ValueError(f"pose_m {pose_m.shape} and pose_y {pose_y.shape}, expected (T, 1, 51), (T, n, 7)")
            if side not in hands or not 1 <= ycb_id <= len(YCB_CLASSES) or not 0 <= grasped < pose_y.shape[1]:
                raise ValueError(f"meta.yml: mano_sides {side!r}, ycb_ids {meta['ycb_ids']}, ycb_grasp_ind {grasped}")
        except Exception as err:  # a damaged or foreign sequence: all its frames
            reason = f"unreadable sequence ({type(err).__name__}: {err})"
            out.skipped.append(Skipped(source, -1, reason))
            log.warning("DexYCB %s: skipped: %s", source, reason)
            continue
        name = YCB_CLASSES[ycb_id - 1]
        mesh = root / "models" / name / YCB_MESH
        hand, turn = hands[side], gravity_turn(gravity)
        split = dexycb_split(dex.split, s, i)
        out.count("frames", len(pose_m))
        kept = sequence_frames(pose_m, dex)
        out.count("frames left out by the frame choice", len(pose_m) - len(kept))
        for f in kept:
            problem = frame_problem(pose_m[f, 0], pose_y[f, grasped])
            if problem is None and not mesh.is_file():
                problem = f"YCB model not found: {mesh}"
            if problem is not None:
                out.skipped.append(Skipped(source, f, problem))
                continue
            hm, oy = pose_m[f, 0], pose_y[f, grasped]
            position, quaternion = object_pose(Rotation.from_quat(oy[:4]).as_matrix(), oy[4:], turn)
            go, transl = hand_params(hm[:3], hm[48:51], hand.rest_root(betas), turn)
            out.rows.append(row(
                f"dexycb_{subject}_{folder.name}_{f:06d}", side, name, mesh, position, quaternion, go,
                hand.pose_from_pca(hm[3:48]).reshape(45), transl, mano, split, source, f, betas=betas,
            ))  # fmt: skip
            out.count("frames kept")
    return out


__all__ = ["SETUPS", "SUBJECTS", "YCB_CLASSES", "dexycb_split", "frame_problem", "import_dexycb", "is_dexycb_root",
           "sequence_frames", "sequences"]

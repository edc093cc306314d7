"""``forcelabel hand export``: write the posed hand mesh and its per-vertex part labels.

A pose file holds 51 numbers in MANO's layout: 3 global axis-angle (rad, about the
wrist), 45 joint axis-angle (rad, joints 1..15, each relative to its parent) and 3
translation (m). It is a ``.npy`` array (any shape, 51 elements) or ``.json``: a list
of 51 numbers (nesting allowed) or an object with ``global_orient`` (3),
``hand_pose`` (45 or 15x3) and ``transl`` (3).
"""

from __future__ import annotations

import colorsys
import json
from pathlib import Path

import numpy as np

from forcelabel.config import Settings
from forcelabel.files import npy_bytes, write_bytes_atomic
from forcelabel.hand.parts import FINGERS, N_PARTS, PosedHand

MESH_FORMATS = (".ply", ".obj", ".stl", ".off")
POSE_SIZE = 51


def _part_colors() -> np.ndarray:
    """A fixed RGBA colour (uint8) per part: the palm grey, one hue per finger, its
    three segments darker towards the tip."""
    colors = np.zeros((N_PARTS, 4), dtype=np.uint8)
    colors[:, 3] = 255
    colors[0, :3] = 200
    for fi, chain in enumerate(FINGERS.values()):
        for seg, j in enumerate(chain):
            rgb = colorsys.hsv_to_rgb(fi / len(FINGERS), 0.8, 1.0 - 0.25 * seg)
            colors[j, :3] = np.round(np.array(rgb) * 255).astype(np.uint8)
    colors.setflags(write=False)
    return colors


PART_COLORS = _part_colors()
"""(16, 4) uint8 RGBA: the vertex colour of each part in exported ``.ply`` files."""


def read_pose(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Read a pose file: (global_orient (3,) rad, hand_pose (15, 3) rad, transl (3,) m)."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".npy":
        flat = np.load(path, allow_pickle=False).astype(np.float64).reshape(-1)
    elif suffix == ".json":
        data = json.loads(path.read_text())
        if isinstance(data, dict):
            try:
                parts = [data["global_orient"], data["hand_pose"], data["transl"]]
            except KeyError as err:
                raise ValueError(f"{path}: pose object lacks {err}") from None
            flat = np.concatenate([np.asarray(p, dtype=np.float64).reshape(-1) for p in parts])
        else:
            flat = np.asarray(data, dtype=np.float64).reshape(-1)
    else:
        raise ValueError(f"{path}: pose file must be .npy or .json")
    if flat.shape != (POSE_SIZE,):
        raise ValueError(f"{path}: a pose has {POSE_SIZE} numbers, found {flat.size}")
    if not np.all(np.isfinite(flat)):
        raise ValueError(f"{path}: pose holds a non-finite number")
    return flat[:3].copy(), flat[3:48].reshape(15, 3).copy(), flat[48:].copy()


def mesh_bytes(posed: PosedHand, file_type: str) -> bytes:
    """The posed hand mesh encoded as ``file_type`` (ply, obj, stl, off), deterministic.

    Vertices keep their order (PLY, OBJ, OFF), so the part labels index them; PLY also
    carries each vertex's part colour (:data:`PART_COLORS`). STL stores bare triangles.
    """
    mesh = posed.mesh()
    if file_type == "ply":
        mesh.visual.vertex_colors = PART_COLORS[posed.part_labels]
        data = mesh.export(file_type="ply", encoding="binary")
    elif file_type == "obj":
        data = mesh.export(file_type="obj", include_normals=False, include_color=False,
                           include_texture=False)  # fmt: skip
    else:
        data = mesh.export(file_type=file_type)
    return data.encode() if isinstance(data, str) else bytes(data)


def labels_path(out_path: str | Path) -> Path:
    """Where the labels of mesh ``out_path`` go: ``<stem>.labels.npy`` beside it."""
    out_path = Path(out_path)
    return out_path.with_name(out_path.stem + ".labels.npy")


def export_hand(
    out_path: str | Path, settings: Settings, pose_path: str | Path | None = None
) -> list[Path]:
    """Pose the configured hand and write its mesh and part labels.

    Args:
        out_path: mesh file; the format comes from the extension (.ply, .obj, .stl, .off).
        settings: the settings (``hand`` section used: :func:`~forcelabel.hand.make_hand`).
        pose_path: a pose file (see the module docstring), or None for the zero pose.

    Returns:
        The written paths: the mesh and ``<stem>.labels.npy`` (int64 (V,) part labels
        0..15, in the mesh's vertex order).
    """
    from forcelabel.hand import make_hand

    out_path = Path(out_path)
    suffix = out_path.suffix.lower()
    if suffix not in MESH_FORMATS:
        raise ValueError(f"{out_path}: mesh format must be one of {', '.join(MESH_FORMATS)}")
    hand = make_hand(settings)
    posed = hand.pose(*read_pose(pose_path)) if pose_path is not None else hand.pose()
    write_bytes_atomic(out_path, mesh_bytes(posed, suffix[1:]))
    lab = labels_path(out_path)
    write_bytes_atomic(lab, npy_bytes(np.asarray(posed.part_labels, dtype=np.int64)))
    return [out_path, lab]

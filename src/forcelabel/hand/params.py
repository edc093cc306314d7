"""Hands given by MANO parameters: posed with the user's own MANO when a stage needs them.

A dataset of 3 * 10^4 frames should not need 3 * 10^4 hand mesh files: a manifest row
may carry the MANO parameters of its hand instead (docs/input.md), and the
hand stage and the maps pose the user's MANO (``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl``,
:mod:`forcelabel.hand.mano`) when they run. :class:`ManoParams` holds one hand's
parameters; :func:`pose_params` poses it, :func:`mano_model` loads (and caches) the
model of a side, with

- a per-subject template (GRAB's ``vtemp``): a mesh in MANO's topology that replaces
  ``v_template`` (the joints are regressed from it);
- the community's fix of the left model's shape blend shapes
  (:func:`forcelabel.hand.mano.left_shapedirs_fixed`), applied whenever a left hand
  is loaded beside its right model, so that betas shape a left hand as the mirror
  image of the right one.

Poses are MANO's full poses with a flat mean (zero = the flat template, as smplx with
``flat_hand_mean=True``; GRAB's ``fullpose`` and HO-3D's ``handPose`` are such).

:func:`turn_params` moves a posed hand rigidly in the world by changing its
parameters alone (the importers use it to bring a dataset's gravity onto -z).
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from forcelabel.hand.parts import PosedHand

log = logging.getLogger(__name__)

SIDES = ("right", "left")


@dataclass(frozen=True)
class ManoParams:
    """The MANO parameters of one hand (world frame of its manifest row).

    Attributes:
        side: ``"right"`` or ``"left"``: which model poses it.
        global_orient: (3,) rad, axis-angle about the wrist (the root joint).
        hand_pose: (45,) rad, the 15 joints' axis-angle, full pose with a flat mean.
        transl: (3,) m, added last.
        betas: (n <= 10,) shape coefficients, or None (the template's shape).
        v_template: a mesh file of the subject's own template in MANO's topology
            (metres), or None (the model's).
        model: the folder holding ``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl`` (a file in it
            stands for the folder), or None: ``hand.mano_path`` of the config.
    """

    side: str
    global_orient: tuple[float, ...]
    hand_pose: tuple[float, ...]
    transl: tuple[float, ...]
    betas: tuple[float, ...] | None = None
    v_template: Path | None = None
    model: Path | None = None

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """(global_orient (3,), hand_pose (15, 3), transl (3,), betas (n,) or None), float64."""
        betas = None if self.betas is None else np.asarray(self.betas, dtype=np.float64)
        return (
            np.asarray(self.global_orient, dtype=np.float64),
            np.asarray(self.hand_pose, dtype=np.float64).reshape(15, 3),
            np.asarray(self.transl, dtype=np.float64),
            betas,
        )


def model_folder(model: str | Path | None, default: str | Path | None) -> Path:
    """The MANO folder of a row: its own ``model``, else the config's ``hand.mano_path``;
    a ``.pkl`` file stands for the folder that holds it."""
    path = model if model is not None else default
    if path is None or str(path) == "":
        raise ValueError(
            "the hand is given by MANO parameters but no MANO model is named: set hand.mano_path "
            "(the folder with your MANO_RIGHT.pkl and MANO_LEFT.pkl) or the manifest's mano_model column"
        )
    path = Path(path).expanduser()
    return path.parent if path.suffix.lower() == ".pkl" else path


def model_files(folder: Path, side: str) -> list[Path]:
    """The model files a hand of ``side`` is posed from: the side's own, and for a left
    hand the right one too (the shapedirs fix compares the two)."""
    from forcelabel.hand.mano import MANO_FILES

    if side not in SIDES:
        raise ValueError(f"side must be 'right' or 'left', got {side!r}")
    names = [MANO_FILES[side]] + ([MANO_FILES["right"]] if side == "left" else [])
    return [folder / name for name in names]


@functools.lru_cache(maxsize=8)
def _model(folder: Path, side: str):
    from forcelabel.hand.mano import MANO_FILES, left_shapedirs_fixed, load_mano

    hand = load_mano(folder / MANO_FILES[side], side=side)
    if side == "left":
        right_file = folder / MANO_FILES["right"]
        if right_file.is_file():
            fixed = left_shapedirs_fixed(hand, load_mano(right_file, side="right"))
            if fixed is not None:
                log.info("MANO_LEFT.pkl: shapedirs' x components negated (the known left-hand fix)")
                hand = fixed
        else:
            hand.unchecked_left = True
    return hand


@functools.lru_cache(maxsize=64)
def _template(path: Path) -> np.ndarray:
    from forcelabel.meshes import read_checked_mesh

    vertices, _ = read_checked_mesh(path)
    return vertices


def mano_model(folder: str | Path, side: str, v_template: str | Path | None = None):
    """The user's MANO model of ``side`` (a :class:`~forcelabel.hand.mano.ManoHand`),
    loaded once per process, left shapedirs fixed, ``v_template`` (a mesh file of
    MANO's vertex count) replacing the template when given.

    Raises FileNotFoundError for a missing model file, ValueError for a template whose
    vertex count is not the model's (and :class:`forcelabel.meshes.MeshError` for an
    unreadable one).
    """
    folder = Path(folder)
    hand = _model(folder, side)
    if v_template is None:
        return hand
    vertices = _template(Path(v_template))
    if vertices.shape != hand.v_template.shape:
        raise ValueError(
            f"template {v_template} has {len(vertices)} vertices, the MANO model {len(hand.v_template)}"
        )
    return _with_template(folder, side, Path(v_template))


@functools.lru_cache(maxsize=64)
def _with_template(folder: Path, side: str, v_template: Path):
    return _model(folder, side).replace(v_template=_template(v_template))


def pose_params(params: ManoParams, default_model: str | Path | None = None) -> PosedHand:
    """Pose a hand given by MANO parameters (numpy float64, world frame, metres).

    ``default_model`` is ``hand.mano_path``, used when the row names no model. Betas on
    a left hand need the right model beside the left (the shapedirs fix); without it
    they are refused rather than applied wrongly.
    """
    hand = mano_model(model_folder(params.model, default_model), params.side, params.v_template)
    go, hp, tr, betas = params.arrays()
    if betas is not None and params.side == "left" and getattr(hand, "unchecked_left", False):
        raise ValueError(
            "betas on a left hand need MANO_RIGHT.pkl beside MANO_LEFT.pkl (the left model's "
            "shapedirs are checked against the right's and fixed)"
        )
    return hand.pose(go, hp, tr, betas=betas)


# ---------------------------------------------------------------------------- moving a hand


def rotation_onto(direction: np.ndarray, target: np.ndarray) -> np.ndarray:
    """The least rotation (3, 3) taking unit ``direction`` onto unit ``target``
    (the half turn about an axis perpendicular to both when they are opposite)."""
    a = np.asarray(direction, dtype=np.float64)
    b = np.asarray(target, dtype=np.float64)
    if not (np.linalg.norm(a) > 0 and np.linalg.norm(b) > 0):
        raise ValueError("rotation_onto: a direction of length zero")
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s, c = float(np.linalg.norm(axis)), float(a @ b)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        # opposite: half a turn about the basis axis least aligned with a
        other = np.eye(3)[int(np.argmin(np.abs(a)))]
        axis = np.cross(a, other)
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]]) / s
    return np.eye(3) + s * k + (1.0 - c) * (k @ k)


def turn_params(
    global_orient: np.ndarray, transl: np.ndarray, root: np.ndarray, rotation: np.ndarray,
    shift: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The parameters of a hand moved rigidly by x -> Q x + s in the world.

    MANO turns the hand by ``global_orient`` about its rest root joint ``root`` (3,)
    m (:meth:`~forcelabel.hand.mano.ManoHand.rest_root`) and adds ``transl``; the
    moved hand is Q R(go) about the same root, translated by Q (root + t) + s - root.
    Returns (global_orient (3,) rad, transl (3,) m).
    """
    from scipy.spatial.transform import Rotation

    q = np.asarray(rotation, dtype=np.float64)
    root = np.asarray(root, dtype=np.float64)
    shift = np.zeros(3) if shift is None else np.asarray(shift, dtype=np.float64)
    turned = q @ Rotation.from_rotvec(np.asarray(global_orient, dtype=np.float64)).as_matrix()
    return Rotation.from_matrix(turned).as_rotvec(), q @ (root + np.asarray(transl, np.float64)) + shift - root


__all__ = [
    "ManoParams",
    "mano_model",
    "model_files",
    "model_folder",
    "pose_params",
    "rotation_onto",
    "turn_params",
]

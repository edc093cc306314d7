"""Stage 1, the hand (rule ``decompose_hand``, ``forcelabel decompose-hand``): the
convex hull of each of the hand's parts (docs/method.md 2).

The hand mesh (or a hand posed from its MANO parameters) is split by its part
labels into its 16 parts, a left hand mirrored to a right one first; each part's
hull goes to the sample's hand hull file (:mod:`forcelabel.labelling.hull_file`).
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from forcelabel.config import Settings
from forcelabel.failures import Failure, StageFailure, write_failure
from forcelabel.hand.parts import part_name
from forcelabel.labelling.hull_file import save_hulls
from forcelabel.labelling.hulls import Hull, convex_hull
from forcelabel.meshes import MeshError, label_problems, mirror_left, read_checked_mesh, read_labels

log = logging.getLogger(__name__)


def hand_part_hulls(
    vertices: np.ndarray, labels: np.ndarray, n_parts: int, min_vertices: int
) -> tuple[list[Hull | None], list[str]]:
    """The convex hull of each hand part's vertices (docs/method.md 2).

    Returns one (vertices, faces) per part, or None for a part with fewer than
    ``min_vertices`` vertices or whose vertices span no volume, and a problem string
    for each such part.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    labels = np.asarray(labels)
    hulls: list[Hull | None] = []
    problems: list[str] = []
    for part in range(n_parts):
        points = vertices[labels == part]
        name = f"part {part} ({part_name(part)})"
        if len(points) < min_vertices:
            hulls.append(None)
            problems.append(
                f"{name} has {len(points)} vertices, fewer than the "
                f"{min_vertices} a hull needs (decompose.hand.min_part_vertices)"
            )
            continue
        try:
            hulls.append(convex_hull(points))
        except ValueError as err:
            hulls.append(None)
            problems.append(f"{name}: its {len(points)} vertices span no volume ({err})")
    return hulls, problems


def run_decompose_hand(
    hand_mesh: str | Path,
    hand_labels: str | Path,
    side: str,
    out_path: str | Path,
    settings: Settings,
    problem: str | None = None,
    mano=None,
) -> Failure | None:
    """Hand stage: part hulls of the (left: mirrored) hand mesh, written to ``out_path``.

    The hand has ``settings.hand.n_parts`` parts, each of at least
    ``settings.decompose.hand.min_part_vertices`` vertices.

    ``mano`` (:class:`forcelabel.hand.params.ManoParams`), for a hand given by its
    MANO parameters, is posed with the user's MANO (``hand.mano_path`` unless the row
    names a model) instead of reading ``hand_mesh`` and ``hand_labels``.
    A bad input writes a failure record (stage ``decompose_hand``) and returns it.
    ``problem``: why the sample's manifest row cannot be labelled
    (:meth:`forcelabel.datasets.prepare.Prepared.problem`); the sample's first stage,
    this one records it as its failure, stage ``manifest``, reading nothing.
    """
    n_parts = int(settings.hand.n_parts)
    min_vertices = int(settings.decompose.hand.min_part_vertices)
    if problem:
        failure = Failure("manifest", problem)
        log.error("hand %s: %s", "MANO parameters" if mano is not None else hand_mesh, problem)
        write_failure(out_path, failure)
        return failure
    try:
        if side not in ("right", "left"):
            raise StageFailure("decompose_hand", f"side {side!r} is neither 'right' nor 'left'")
        try:
            if mano is not None:
                vertices, faces, labels = _posed_mano(mano, settings.hand.mano_path)
                hand_mesh = hand_labels = "MANO parameters"
            else:
                vertices, faces = read_checked_mesh(hand_mesh)
                labels = read_labels(hand_labels)
        except MeshError as err:
            raise StageFailure("decompose_hand", str(err)) from None
        problems = label_problems(labels, len(vertices), n_parts)
        if problems:
            raise StageFailure("decompose_hand", f"{'; '.join(problems)}: {hand_labels}")
        if side == "left":
            vertices, faces = mirror_left(vertices, faces)
        hulls, problems = hand_part_hulls(vertices, labels, n_parts, min_vertices)
        if problems:
            raise StageFailure("decompose_hand", f"{'; '.join(problems)}: {hand_mesh}")
    except StageFailure as err:
        failure = Failure(err.stage, err.reason)
        log.error("hand %s: %s", hand_mesh, err.reason)
        write_failure(out_path, failure)
        return failure
    save_hulls(out_path, hulls, part_ids=np.arange(n_parts))
    return None


def _posed_mano(mano, mano_path: str | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A hand given by MANO parameters, posed with the MANO model of the row or else
    ``mano_path`` (``hand.mano_path``): vertices (V, 3) m, faces, part labels."""
    from forcelabel.hand.params import pose_params

    try:
        posed = pose_params(mano, mano_path)
    except MeshError:
        raise
    except Exception as err:  # a missing, foreign or mismatched model or template
        raise StageFailure("decompose_hand", f"cannot pose the MANO hand: {err}") from None
    return posed.vertices, posed.faces, posed.part_labels

"""The hand models: the built-in procedural hand and the user's own MANO.

:func:`make_hand` picks one from ``hand.model`` of the settings. Both offer the same
interface (:class:`~forcelabel.hand.kinematics.HandModel`): ``pose(global_orient,
hand_pose, transl) -> PosedHand`` in numpy float64 and a differentiable
``forward_torch``. Poses use MANO's layout: 3 global axis-angle + 15 x 3 joint axis-angle
(rad) + 3 translation (m). Parts follow MANO's joint order (:mod:`.parts`).
:mod:`.params` poses hands that a manifest gives by their MANO parameters.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from forcelabel.hand.parts import N_PARTS, PARENTS, PART_NAMES, PosedHand, children, descendants

if TYPE_CHECKING:
    from forcelabel.config import Settings
    from forcelabel.hand.kinematics import HandModel
    from forcelabel.hand.procedural import ProceduralHand


def __getattr__(name: str):
    # the models need torch, which costs seconds to import: the labelling stages only
    # need the part names, so the models load on first use
    if name == "HandModel":
        from forcelabel.hand.kinematics import HandModel

        return HandModel
    if name == "ProceduralHand":
        from forcelabel.hand.procedural import ProceduralHand

        return ProceduralHand
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def make_hand(settings: Settings) -> "HandModel":
    """The hand model ``settings.hand`` asks for.

    ``hand.model`` is ``"procedural"`` (the built-in hand, from ``hand.procedural``)
    or ``"mano"`` (the user's own model files at ``hand.mano_path``: a
    ``MANO_RIGHT.pkl`` or a folder holding it).
    """
    hand = settings.hand
    if hand.model == "procedural":
        from forcelabel.hand.procedural import ProceduralHand

        return ProceduralHand(hand.procedural)
    if hand.model == "mano":
        from forcelabel.hand.mano import load_mano

        if not hand.mano_path:
            raise ValueError("hand.model is 'mano' but hand.mano_path is not set")
        return load_mano(hand.mano_path)
    raise ValueError(f"hand.model: unknown model {hand.model!r} (procedural | mano)")


__all__ = [
    "N_PARTS",
    "PARENTS",
    "PART_NAMES",
    "HandModel",
    "PosedHand",
    "ProceduralHand",
    "children",
    "descendants",
    "make_hand",
]

"""The built-in demo dataset: its objects, its grasp planner and its measures.

``KINDS``: the grasp kinds the planner makes, which end a planned sample's id
(``demo_007_bottle_power``): power, precision, weak.
"""

KINDS = ("power", "precision", "weak")


def grasp_kind(sample_id: str) -> str | None:
    """The grasp kind that ends a planned sample's id, or None if it names none."""
    kind = sample_id.rsplit("_", 1)[-1]
    return kind if kind in KINDS else None

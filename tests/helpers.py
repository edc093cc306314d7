"""Helpers shared by the tests: hand-made label arrays as the label stage writes them."""

from __future__ import annotations

import numpy as np


def label_arrays(**arrays) -> dict[str, np.ndarray]:
    """Label arrays (``forcelabel.labelling.label.label_arrays``' keys) of a hand-made sample:
    ``arrays`` over defaults for what a test leaves out (the object unturned at the
    origin with its centre of mass there, no contact torques, r inside its range)."""
    n = len(arrays["part"])
    defaults = {
        "dampratio_at_edge": np.array(False),
        "mirrored": np.array(False),
        "object_position": np.zeros(3),
        "object_quaternion": np.array([1.0, 0.0, 0.0, 0.0]),
        "com_object": np.zeros(3),
        "torque_local": np.zeros((n, 3)),
        "torque_world": np.zeros((n, 3)),
    }
    return {**defaults, **arrays}

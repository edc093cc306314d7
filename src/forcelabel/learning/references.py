"""What the held-out labels themselves allow: each held-out grasp's contact map against
the other labelled grasps of the same object (stage 8, ``forcelabel evaluate``).

A model drawn from its prior does not know which grasp a held-out sample is; it knows
the object (and gravity). So no such map can beat, on average, the best map that
knows the object's grasps and not the grasp. For sample k of an object with other
grasps j (its reference pool), each grasp's contact values C_j are carried onto
sample k's points by nearest point in the object's frame (each sample has its own
surface points), and sample k's contact map C_k is compared with:

- ``median``: the per-point median of the C_j, the map that minimises the mean
  |C^ - C| over the object's grasps (the L1 error's best answer at each point): a
  reference for any map that ignores the grasp, the model's at z = 0 included;
- ``draw``: each C_j in turn, mean of the errors: what a draw from the object's
  own distribution of grasps scores (a perfect generative model's draw);
- ``nearest``: the C_j closest to C_k: what a map that knew the grasp from the
  object's other grasps alone could reach.

These are references, not predictors: they use the held-out labels, of other grasps of
the same object only (never the sample's own).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from scipy.spatial import cKDTree

#: The names of :func:`contact_references`' results, in eval.json as ``contact_mae_object_<name>``.
REFERENCES = ("median", "draw", "nearest")


def reference_pool(n: int, size: int) -> np.ndarray:
    """The indices (m,) of at most ``size`` of an object's ``n`` samples, evenly
    spread over their order: the grasps every sample of the object is compared with."""
    if n <= size:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, size).round().astype(int))


def reference_maps(points: Sequence[np.ndarray], contacts: Sequence[np.ndarray]) -> list[tuple[cKDTree, np.ndarray]]:
    """The reference grasps of an object, each a (tree of its points (N_j, 3) m, its
    contact map (N_j,)) pair, for :func:`reference_errors`."""
    return [(cKDTree(np.asarray(p, dtype=np.float64)), np.asarray(c, dtype=np.float64))
            for p, c in zip(points, contacts)]


def reference_errors(points: np.ndarray, contact: np.ndarray, references: Sequence[tuple[cKDTree, np.ndarray]],
                     own: int | None = None) -> dict[str, float]:
    """The reference errors (:data:`REFERENCES`) of one sample: its ``points`` (N, 3)
    m and ``contact`` (N,) against the grasps of ``references``
    (:func:`reference_maps`) but the one at index ``own`` (the sample itself, if it is
    one of them): each the mean |C^ - C| over its points; NaN with no other grasp."""
    others = [ref for j, ref in enumerate(references) if j != own]
    if not others:
        return {name: float("nan") for name in REFERENCES}
    c = np.asarray(contact, dtype=np.float64)
    carried = np.stack([values[tree.query(points)[1]] for tree, values in others])
    errors = np.abs(carried - c).mean(-1)
    return {"median": float(np.abs(np.median(carried, axis=0) - c).mean()),
            "draw": float(errors.mean()), "nearest": float(errors.min())}


def contact_references(points: Sequence[np.ndarray], contacts: Sequence[np.ndarray],
                       pool: Sequence[int]) -> dict[str, np.ndarray]:
    """The reference errors (:data:`REFERENCES`) of each sample of one object.

    ``points`` (n of (N_k, 3), metres, the object's frame) and ``contacts`` (n of
    (N_k,), in [0, 1]) of the object's n samples; ``pool`` the indices of the samples
    whose maps are the references (a sample is never its own). Returns, per name, the
    mean |C^ - C_k| over sample k's points, (n,); NaN for a sample with no other
    grasp in the pool.
    """
    pool = [int(j) for j in pool]
    references = reference_maps([points[j] for j in pool], [contacts[j] for j in pool])
    out = {name: np.full(len(points), np.nan) for name in REFERENCES}
    for k, (p, c) in enumerate(zip(points, contacts)):
        errors = reference_errors(p, c, references, pool.index(k) if k in pool else None)
        for name in REFERENCES:
            out[name][k] = errors[name]
    return out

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

from typing import Callable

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


def _errors(points: np.ndarray, contact: np.ndarray, references: list[tuple[cKDTree, np.ndarray]]) -> dict:
    """The reference errors of one sample (``points`` (N, 3) m, ``contact`` (N,))
    against ``references``, (tree of a grasp's points, its contact map) pairs: each the
    mean |C^ - C| over its points; NaN with no reference."""
    if not references:
        return {name: float("nan") for name in REFERENCES}
    c = np.asarray(contact, dtype=np.float64)
    carried = np.stack([values[tree.query(points)[1]] for tree, values in references])
    errors = np.abs(carried - c).mean(-1)
    return {"median": float(np.abs(np.median(carried, axis=0) - c).mean()),
            "draw": float(errors.mean()), "nearest": float(errors.min())}


def contact_references(read: Callable[[int], tuple[np.ndarray, np.ndarray]], n: int,
                       pool_size: int) -> dict[str, np.ndarray]:
    """The reference errors (:data:`REFERENCES`) of each of one object's ``n`` samples.

    ``read(k)`` gives sample k's points (N_k, 3) (metres, the object's frame) and
    contact map (N_k,) in [0, 1]; the references are the samples of
    :func:`reference_pool` (``pool_size``), read once and held, the others read as
    they come (an object's samples are never all in memory), and a sample is never its
    own. Returns, per name, the mean |C^ - C_k| over sample k's points, (n,); NaN for
    a sample with no other grasp in the pool.
    """
    pool = [int(j) for j in reference_pool(n, pool_size)]
    held = {j: read(j) for j in pool}
    trees = {j: (cKDTree(np.asarray(p, dtype=np.float64)), np.asarray(c, dtype=np.float64))
             for j, (p, c) in held.items()}
    out = {name: np.full(n, np.nan) for name in REFERENCES}
    for k in range(n):
        points, contact = held[k] if k in held else read(k)
        errors = _errors(points, contact, [ref for j, ref in trees.items() if j != k])
        for name in REFERENCES:
            out[name][k] = errors[name]
    return out

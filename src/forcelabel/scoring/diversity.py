"""Stage 9, grasp metrics: the diversity of a set of grasps (docs/method.md 9), k-means
of their hand joints.

Each grasp gives 21 joints (16 + 5 finger tips), (G, 63), in the object's own frame
(a left hand's mirrored to a right hand's, x -> -x, as the labels are learnt);
whitened (each coordinate over its standard deviation), clustered by k-means with
``k`` clusters (20) and a fixed seed. The entropy -sum p ln p of the cluster shares
(at most ln k: ln 20 = 2.996) and the mean distance of a grasp to its assigned centre
(whitened units, the "cluster size") are its diversity.

The joints of a grasp given as a mesh are read off its part labels
(:func:`hand_joints`): the centroid of each part's vertices (16) and each finger's tip,
the vertex of its distal part farthest from its middle part's centroid (5). Every set
compared (the dataset's grasps, generated ones) is read the same way.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: (distal, middle) part of each finger in MANO's order: index, middle, pinky, ring, thumb.
_TIPS = ((3, 2), (6, 5), (9, 8), (12, 11), (15, 14))


def hand_joints(vertices: np.ndarray, labels: np.ndarray, n_parts: int = 16) -> np.ndarray:
    """21 joints (21, 3) m of a part-labelled hand mesh: part centroids, then tips."""
    v = np.asarray(vertices, dtype=np.float64)
    labels = np.asarray(labels)
    centroids = np.array([v[labels == k].mean(axis=0) if (labels == k).any() else np.full(3, np.nan)
                          for k in range(n_parts)])
    tips = []
    for distal, middle in _TIPS:
        pts = v[labels == distal]
        if not len(pts):
            tips.append(np.full(3, np.nan))
            continue
        tips.append(pts[np.argmax(np.linalg.norm(pts - centroids[middle], axis=1))])
    return np.concatenate([centroids, np.array(tips)])


@dataclass(frozen=True)
class Diversity:
    """entropy (nats), cluster_size (whitened distance), k the clusters used, counts (k,)."""

    entropy: float
    cluster_size: float
    k: int
    counts: list[int]


def diversity(features: np.ndarray, k: int, seed: int) -> Diversity:
    """The diversity of grasps ``features`` (G, 63): k-means (k-means++ start, ``seed``)
    on the whitened features; ``k`` is capped at G."""
    from scipy.cluster.vq import kmeans2, whiten

    x = np.asarray(features, dtype=np.float64)
    x = x[np.isfinite(x).all(axis=1)]
    if len(x) == 0:
        return Diversity(float("nan"), float("nan"), 0, [])
    std = x.std(axis=0)
    x = whiten(x) if (std > 0).all() else x / np.where(std > 0, std, 1.0)
    k = int(min(k, len(x)))
    centres, assign = kmeans2(x, k, minit="++", seed=np.random.default_rng(seed))
    counts = np.bincount(assign, minlength=k)
    p = counts[counts > 0] / len(x)
    size = float(np.linalg.norm(x - centres[assign], axis=1).mean())
    return Diversity(float(-(p * np.log(p)).sum()), size, k, counts.tolist())

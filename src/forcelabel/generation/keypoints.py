"""Keypoints from the predicted maps (docs/method.md 8b): which hand parts push where.

From a sample's maps on the object's points p_i (normals n_i, contact C_i, part h_i,
force F_i, N), in the world frame (gravity down, the centre of mass at the origin):

1. the contact set M = {C_i > C_th} (C_th ``optimise.keypoint_contact_threshold``, or
   the model's own); per part k its points P_k = M with h_i = k, clustered by the
   normal-fixed distance |p - q| + w (1 - n_p . n_q) (``optimise.cluster_linkage``,
   single or average, cut at ``optimise.cluster_distance_m``; a part of fewer than
   ``optimise.cluster_min_points`` points is one cluster); each part keeps the cluster
   whose force, with the other parts' strongest, leaves the least stability residual;
2. per part, its force T_k = sum F_i (-n_i) (into the object), its point
   x_k = sum F_i p_i / sum F_i, and its target y_k = x_k - d T_k / |T_k|, d =
   ``optimise.target_offset_m`` (5 mm) outside the surface;
3. the ``optimise.n_keypoints`` parts (fewer if fewer touch) whose forces, each with
   friction mu, balance gravity best: the least residual of the training's stability
   loss (:func:`forcelabel.learning.model.losses.stability_loss`), every subset in one
   batch. Their weights w_k are their shares of the chosen parts' force
   (``optimise.keypoint_weights: force``), or 1 each and the palm
   ``optimise.palm_weight`` (``uniform``, the method's authors'), normalised to sum 1.

The baseline of the paper has no force branch: :func:`contact_targets` gives its
initial targets from the contact and part maps alone.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch

from forcelabel.config import OptimiseSettings

#: :class:`Keypoints` chosen by the force map (:func:`force_keypoints`)
FROM_FORCES = "force keypoints"
#: :class:`Keypoints` of the contact and part maps alone (:func:`contact_targets`)
FROM_CONTACT = "contact targets"


@dataclass
class Keypoints:
    """Chosen parts (K,), their targets (K, 3) m, weights (K,) summing to 1, forces
    (K, 3) N into the object, force points (K, 3) m, the stability residual, and what
    chose them (``source``: :data:`FROM_FORCES` or :data:`FROM_CONTACT`)."""

    parts: np.ndarray
    targets: np.ndarray
    weights: np.ndarray
    forces: np.ndarray
    points: np.ndarray
    residual: float
    source: str = FROM_FORCES


@dataclass(frozen=True)
class Stability:
    """What the stability residual needs, the trained model's own: gravity (3,) m/s^2,
    the object's mass (kg), friction mu, the friction solve's iterations and its cone
    ("box" or "disk"; :func:`forcelabel.learning.model.losses.stability_loss`)."""

    gravity_m_s2: Sequence[float]
    mass_kg: float
    mu: float
    iterations: int
    cone: str


#: The palm's part index (MANO's order, :data:`forcelabel.hand.PART_NAMES`).
PALM = 0


def _clusters(points: np.ndarray, normals: np.ndarray, w: float, cut: float, linkage_method: str = "single",
              min_points: int = 0) -> np.ndarray:
    """Cluster labels (n,) by the normal-fixed distance, ``linkage_method`` ("single" or
    "average") cut at ``cut``; one cluster for fewer than ``min_points`` points."""
    from scipy.cluster.hierarchy import fcluster, linkage
    from scipy.spatial.distance import squareform

    if len(points) == 1 or len(points) < min_points:
        return np.zeros(len(points), dtype=np.int64)
    d = np.linalg.norm(points[:, None] - points[None], axis=-1) + w * (1.0 - normals @ normals.T)
    d = np.maximum((d + d.T) / 2, 0.0)
    np.fill_diagonal(d, 0.0)
    return fcluster(linkage(squareform(d, checks=False), linkage_method), cut, criterion="distance") - 1


def _part_force(p: np.ndarray, n: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T (3,), x (3,)) of a set of points carrying forces f along -n."""
    total = (f[:, None] * -n).sum(axis=0)
    x = (f[:, None] * p).sum(axis=0) / max(f.sum(), 1e-12)
    return total, x


def residuals(x: np.ndarray, t: np.ndarray, stability: Stability) -> np.ndarray:
    """Stability residual (S,) of S sets of part forces: x (S, K, 3) m, t (S, K, 3) N."""
    from forcelabel.learning.model.losses import stability_loss

    x = torch.as_tensor(x, dtype=torch.float64)
    t = torch.as_tensor(t, dtype=torch.float64)
    mag = t.norm(dim=-1)
    normals = -t / mag.clamp_min(1e-12)[..., None]
    gravity = torch.as_tensor(stability.gravity_m_s2, dtype=torch.float64).expand(x.shape[0], 3)
    return stability_loss(x, normals, mag, gravity, stability.mass_kg, stability.mu,
                          stability.iterations, stability.cone).numpy()


def force_keypoints(points, normals, contact, part, force, optimise_settings: OptimiseSettings,
                    stability: Stability, *, contact_threshold: float, normal_weight: float) -> Keypoints:
    """The keypoints of one sample's maps (see the module docstring): points (N, 3) m,
    normals (N, 3), contact (N,), part (N,), force (N,) N. ``optimise_settings`` gives
    the clustering cut, the number of keypoints and the target offset;
    ``contact_threshold`` and ``normal_weight`` are the points settings the model
    trained with."""
    points, normals = np.asarray(points, np.float64), np.asarray(normals, np.float64)
    contact, part, force = np.asarray(contact), np.asarray(part), np.asarray(force, np.float64)
    c_th = optimise_settings.keypoint_contact_threshold
    in_contact = (contact > (contact_threshold if c_th is None else float(c_th))) & (force > 0)
    candidates: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
    for k in np.unique(part[in_contact]):
        idx = np.flatnonzero(in_contact & (part == k))
        labels = _clusters(points[idx], normals[idx], normal_weight, optimise_settings.cluster_distance_m,
                           optimise_settings.cluster_linkage, int(optimise_settings.cluster_min_points))
        candidates[int(k)] = [_part_force(points[idx[labels == c]], normals[idx[labels == c]],
                                          force[idx[labels == c]]) for c in np.unique(labels)]
    if not candidates:
        return Keypoints(np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3)),
                         float("nan"))
    # each part's strongest cluster, then the one that best completes the others
    chosen = {k: max(c, key=lambda tx: np.linalg.norm(tx[0])) for k, c in candidates.items()}
    for k, options in candidates.items():
        if len(options) > 1:
            others = [chosen[j] for j in sorted(chosen) if j != k]
            xs = np.array([[o[1] for o in others] + [x] for _, x in options])
            ts = np.array([[o[0] for o in others] + [t] for t, _ in options])
            chosen[k] = options[int(np.argmin(residuals(xs, ts, stability)))]
    parts = sorted(chosen)
    k = min(int(optimise_settings.n_keypoints), len(parts))
    subsets = list(itertools.combinations(parts, k))
    xs = np.array([[chosen[j][1] for j in s] for s in subsets])
    ts = np.array([[chosen[j][0] for j in s] for s in subsets])
    res = residuals(xs, ts, stability)
    best = int(np.argmin(res))
    sel = np.array(subsets[best], dtype=np.int64)
    t, x = ts[best], xs[best]
    mag = np.linalg.norm(t, axis=1)
    targets = x - optimise_settings.target_offset_m * t / np.maximum(mag, 1e-12)[:, None]
    return Keypoints(sel, targets, keypoint_weights(sel, mag, optimise_settings), t, x, float(res[best]))


def keypoint_weights(parts: np.ndarray, force_n: np.ndarray, optimise_settings: OptimiseSettings) -> np.ndarray:
    """The weights (K,) of chosen ``parts`` (K,) whose forces are ``force_n`` (K,) N,
    summing to 1: their force shares (``optimise.keypoint_weights: force``), or 1 each
    with the palm at ``optimise.palm_weight`` (``uniform``)."""
    if optimise_settings.keypoint_weights == "uniform":
        w = np.where(np.asarray(parts) == PALM, float(optimise_settings.palm_weight), 1.0)
    else:
        w = np.asarray(force_n, dtype=np.float64)
    return w / w.sum() if w.sum() > 0 else np.full(len(w), 1.0 / max(1, len(w)))


def contact_targets(points, normals, contact, part, optimise_settings: OptimiseSettings, *,
                    contact_threshold: float) -> Keypoints:
    """The baseline's initial targets, from the contact and part maps alone (points
    (N, 3) m, normals (N, 3), contact (N,), part (N,)): for the ``optimise.n_keypoints``
    parts of largest contact (sum of C_i over their points with C_i > C_th,
    ``contact_threshold``), the C-weighted centroid of those points moved
    ``optimise.target_offset_m`` out along their mean normal; weights by contact. No
    forces: ``forces`` are zero."""
    points, normals = np.asarray(points, np.float64), np.asarray(normals, np.float64)
    contact, part = np.asarray(contact, np.float64), np.asarray(part)
    in_contact = contact > contact_threshold
    mass = {int(k): float(contact[in_contact & (part == k)].sum()) for k in np.unique(part[in_contact])}
    parts = sorted(sorted(mass, key=lambda k: -mass[k])[: int(optimise_settings.n_keypoints)])
    targets, weights, centres = [], [], []
    for k in parts:
        sel = in_contact & (part == k)
        c = contact[sel]
        centre = (c[:, None] * points[sel]).sum(0) / c.sum()
        normal = (c[:, None] * normals[sel]).sum(0)
        normal /= max(np.linalg.norm(normal), 1e-12)
        centres.append(centre)
        targets.append(centre + optimise_settings.target_offset_m * normal)
        weights.append(mass[k])
    w = np.array(weights, dtype=np.float64)
    n = len(parts)
    return Keypoints(np.array(parts, dtype=np.int64), np.array(targets).reshape(n, 3),
                     w / w.sum() if n else w, np.zeros((n, 3)), np.array(centres).reshape(n, 3), float("nan"),
                     FROM_CONTACT)

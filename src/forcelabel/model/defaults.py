"""The settings of stages 7-9 (points, train, evaluate) that ``config.yaml`` does not
hold yet, with their defaults, in one place.

``config.yaml`` and its schema hold METHOD.md's numbers of sections ``points`` and
``train`` (n_points, normal_weight, contact_threshold, force_classes; epochs,
learning_rate, batch_size, w_rec, w_stability, friction_mu, frame_stride). Everything
else the per-point maps, the model and its training need is here; :func:`settings`
merges a config section over these defaults, so a config that holds a key wins.
No module reads these keys any other way. Importing this module imports no torch.
"""

from __future__ import annotations

import copy
from typing import Any

#: Defaults of keys beyond those of ``config.yaml``, by config section.
DEFAULTS: dict[str, dict[str, Any]] = {
    "points": {
        # surface sampling: the seed of sample s is derived from (seed, sample_id)
        "seed": 0,
        # the contact-map function, ContactGen's (= ContactOpt's capsule, method 0):
        # a capsule along the object point's outward normal from top_m (outside) to
        # bottom_m (inside), radius radius_m; C = clip(radius / dist(q, axis), 0, 1)
        # with q the hand's nearest surface point
        "contact": {"capsule_top_m": 0.0005, "capsule_bottom_m": -0.0015, "capsule_radius_m": 0.003},
        # force classes: force_classes - 1 geometric edges from force_min_n to
        # force_max_n; class 0 is F < force_min_n (no force), the last F >= force_max_n
        "force_min_n": 0.002,
        "force_max_n": 5.0,
        # hand surface samples for the nearest-point search (exact for points nearer
        # than exact_within_m)
        "hand_samples": 50000,
        "exact_within_m": 0.01,
    },
    "train": {
        "seed": 0,
        # KL weight, ContactGen's: linear from kl_min to kl_max over all training steps,
        # robust KL sqrt(1 + KL^2) - 1 per branch
        "kl_min": 1.0e-7,
        "kl_max": 0.05,
        "robust_kl": True,
        # weights of the part and force terms inside the reconstruction loss
        # (ContactGen: part 0.5); contact points weigh 1 + contact_weight * C_i
        "w_part": 0.5,
        "w_force": 1.0,
        "contact_weight": 5.0,
        # the stability loss: friction cone solve iterations (FISTA)
        "stability_iterations": 50,
        # split by object id: round(test_fraction * n_objects) objects held out
        # (at least one each side), drawn with split_seed; or test_objects by name
        "test_fraction": 0.2,
        "split_seed": 0,
        "test_objects": None,
        # augmentation: a random rotation about the vertical (gravity) axis, angle
        # uniform in [-rotation_deg, rotation_deg]; rotation "none" turns it off
        "rotation": "vertical",
        "rotation_deg": 180.0,
        "grad_clip": 10.0,
        # the model
        "model": {
            "hidden": 32,          # channels of the point features (ContactGen: 64)
            "latent": 16,          # latent size of each cVAE (ContactGen: 16)
            "neurons": 128,        # width of the latent heads (ContactGen: 256)
            "sa_points": [512, 128],
            "sa_radius_m": [0.02, 0.04],
            "sa_neighbours": [32, 32],
        },
        "eval_draws": 5,
    },
    "demo": {
        # the built-in demo (config dataset "demo") trains this many epochs, so that
        # `snakemake -j2 train` of a fresh clone takes minutes; None: train.epochs
        "train_epochs": 30,
    },
}


def _merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for key, value in (over or {}).items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def settings(config: dict, section: str) -> dict:
    """``config[section]`` over this module's defaults for that section (a copy)."""
    return _merge(DEFAULTS.get(section, {}), config.get(section, {}) or {})

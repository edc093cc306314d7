"""Stage 8 (rule ``evaluate_model``, ``forcelabel evaluate``): the trained model on the
held-out objects, beside the average predictor.

For each held-out sample (objects the model never saw; no augmentation), against
its labels (:mod:`forcelabel.learning.points`), with the contact points those with
C_i > C_th:

- contact-map error: mean |C^_i - C_i| over all points, the maps drawn from the prior
  (z = 0, and the mean over ``draws`` random draws); beside the all-zero map;
- part accuracy: share of contact points whose predicted part is the label's, the
  part stage given the true contact map (its posterior mean as z_c), z_h = 0 and
  drawn;
- force error: mean |F^_i - F_i| (N) over the contact points, the force stage given
  the true contact and part maps, z_f = 0 and drawn, F^_i the expected force of its
  class probabilities; beside the *average predictor* of the appendix's Fig. 7,
  which gives each contact point the mean force of its part over the training set's
  contact points. Also over all points (F^_i = 0 off the contact points for both),
  and over the stable held-out samples alone.

- part-force error (the headline): for each hand part k in contact (true maps), its
  force T_k = sum_{i: h_i = k, C_i > C_th} F_i (N; the labels' normal forces on that
  part, since each N_j is shared over its affinity set), against the model's sum of
  F^_i over the same points, beside the average predictor that gives part k its
  mean T_k over the training samples in which k touches; mean over the parts of a
  sample. A per-point force is N_j / |A_j|: which points of a region carry it
  follows from the nearest-label assignment, so the per-point errors are dominated
  by a few single-point sets; the part's force is what a grasp is made of.

Each result is also judged against the trivial answers it must beat (:data:`JUDGED`,
:func:`judge`: the all-zero and the training mean map, the majority part, no force, the
majority force bin), said in words in the printout and in ``verdicts``; and against the
margins a model that learns reaches beyond them (``evaluate.targets``, :func:`targets`:
the contact error a share below the all-zero map's, the part accuracy some points above
the majority part's, the part-force error a share below the average predictor's and
below no force's), each met or not, in ``targets``.

What the latents carry: the contact and part maps decoded at the posterior means the
encoders give from the true maps (``*_posterior``), the latents' KL to the prior
(``kl_contact_nats``, ``kl_part_nats``), and the mean contact value predicted and
labelled; a latent whose KL is under ``evaluate.collapse_nats`` is said, in words, to
have collapsed (``collapsed``): its map is then one map a shape, whatever the grasp.

What the labels allow: each held-out contact map against up to
``evaluate.reference_grasps`` other grasps of its object (:mod:`.references`,
``contact_mae_object_*``); the contact target's line says when even their median map,
the best map that ignores the grasp, misses it. With ``evaluate.tilt_deg`` above 0 the
held-out samples are judged again turned whole, gravity with them, tilted up to that
angle (``tilted``: its metrics, verdicts and targets).

Each error is a mean over samples of the per-sample mean over its points or parts (a
sample with no contact point counts only in the all-point errors). The force errors are
also given weighted by the samples' weights (``weighted_*``: the labels' own trust,
min(1, label.d_th_m / displacement), the weight the model trained with), beside the
average predictor of the weighted training means as well. The result goes to
``eval.json`` and is printed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from forcelabel.config import Settings, load_settings
from forcelabel.learning.dataset import ROTATION_TILT, PointsDataset, batches, load_batch, scan, shard_paths
from forcelabel.learning.points import force_class
from forcelabel.learning.references import REFERENCES, contact_references

N_PARTS = 16


@dataclass
class AveragePredictor:
    """The average predictor of the appendix's Fig. 7 and the trivial answers, from the
    training set: ``point_forces`` (16,) N, each part's mean F_i over its contact points;
    ``weighted_point_forces`` (16,) N, the same with each point weighing its sample's
    weight; ``part_totals`` (16,) N, each part's mean force T_k (the sum of F_i over its
    contact points) over the samples in which it touches (a part that never touches
    gets the mean over all contact points, or all parts' totals); ``mean_contact``, the
    mean C_i over every point (the training mean map, the same at every point: the
    objects differ, so no map is shared point for point); ``majority_part``, the most
    common part of the contact points; ``majority_force_class``, the most common force
    class of the contact points (-1 without bin edges)."""

    point_forces: np.ndarray
    weighted_point_forces: np.ndarray
    part_totals: np.ndarray
    mean_contact: float = 0.0
    majority_part: int = 0
    majority_force_class: int = -1


def average_predictor(dataset: PointsDataset, contact_threshold: float, n_parts: int = N_PARTS,
                      edges: np.ndarray | None = None) -> AveragePredictor:
    """:class:`AveragePredictor` of ``dataset``, streamed in one pass; ``edges`` the
    force bins' edges (N) for the majority force class."""
    sums, counts = np.zeros(n_parts), np.zeros(n_parts)
    wsums, wcounts = np.zeros(n_parts), np.zeros(n_parts)
    tsums, tcounts = np.zeros(n_parts), np.zeros(n_parts)
    contact_sum, n_points = 0.0, 0
    classes = np.zeros(0 if edges is None else len(edges) + 1)
    for k in range(len(dataset)):
        s = dataset.read(k)
        contact_sum += float(np.sum(s["contact"], dtype=np.float64))
        n_points += int(s["contact"].size)
        mask = s["contact"] > contact_threshold
        part, force, w = s["part"][mask], s["force"][mask], float(s["weight"])
        if edges is not None:
            classes += np.bincount(force_class(force, edges), minlength=len(classes))
        np.add.at(sums, part, force)
        np.add.at(counts, part, 1)
        np.add.at(wsums, part, w * force)
        np.add.at(wcounts, part, w)
        present = np.bincount(part, minlength=n_parts) > 0
        tsums[present] += part_totals(s["force"], s["part"], mask, n_parts)[present]
        tcounts[present] += 1

    def means(total, count):
        overall = total.sum() / count.sum() if count.sum() else 0.0
        return np.where(count > 0, total / np.maximum(count, 1), overall)

    return AveragePredictor(means(sums, counts), means(wsums, wcounts), means(tsums, tcounts),
                            mean_contact=contact_sum / max(n_points, 1), majority_part=int(np.argmax(counts)),
                            majority_force_class=int(np.argmax(classes)) if len(classes) else -1)


def part_totals(force: np.ndarray, part: np.ndarray, mask: np.ndarray, n_parts: int = N_PARTS) -> np.ndarray:
    """Per-part sums (n_parts,) of ``force`` (N) over the points of ``mask``."""
    return np.bincount(part[mask], weights=force[mask].astype(np.float64), minlength=n_parts)


def _mean(values: list[float]) -> float | None:
    values = [v for v in values if v is not None and np.isfinite(v)]
    return float(np.mean(values)) if values else None


def _wmean(values: list, weights: list) -> float | None:
    pairs = [(v, w) for v, w in zip(values, weights) if v is not None and np.isfinite(v)]
    if not pairs or sum(w for _, w in pairs) <= 0:
        return None
    return float(sum(v * w for v, w in pairs) / sum(w for _, w in pairs))


def _masked_mae(pred: np.ndarray, true: np.ndarray, mask: np.ndarray) -> float | None:
    return float(np.abs(pred[mask] - true[mask]).mean()) if mask.any() else None


class _Tally:
    """The per-sample values of each metric (and each value's sample weight), in the
    order the samples are read."""

    def __init__(self):
        self.per: dict[str, list] = {}
        self.weights: dict[str, list] = {}

    def add(self, name: str, value, weight: float = 1.0) -> None:
        self.per.setdefault(name, []).append(value)
        self.weights.setdefault(name, []).append(weight)

    def means(self) -> dict[str, float | None]:
        """Each metric's mean over its samples (``weighted_*``: weighted by theirs), by name."""
        return {k: (_wmean(v, self.weights[k]) if k.startswith("weighted_") else _mean(v))
                for k, v in sorted(self.per.items())}


def _draws(model, b: dict, draws: int, gen: torch.Generator) -> dict:
    """A batch's maps drawn from the model: each stage at z = 0 (``*0``) and ``draws``
    times from ``gen``; the part stage given the true contact map, the force stage the
    true contact and part maps. Each value a :meth:`ForceCVAE.sample` result ((B, N)
    maps), or a list of ``draws`` of them."""
    args = (b["xyz"], b["normals"], b["gravity"])
    out = {"prior0": model.sample(*args, zero=True)}
    out["priors"] = [model.sample(*args, generator=gen) for _ in range(draws)]
    out["part0"] = model.sample(*args, contact=b["contact"], zero=True)
    out["parts"] = [model.sample(*args, generator=gen, contact=b["contact"]) for _ in range(draws)]
    out["force0"] = model.sample(*args, contact=b["contact"], part=b["part"], zero=True)
    out["forces"] = [model.sample(*args, generator=gen, contact=b["contact"], part=b["part"]) for _ in range(draws)]
    out["posterior"] = model.posterior(*args, b["contact"], b["part"])
    return out


def _add_sample(tally: _Tally, b: dict, r: int, drawn: dict, entry, c_th: float, average: AveragePredictor) -> None:
    """Sample ``r`` of batch ``b`` (its true maps, (N,) each) against its maps drawn
    (:func:`_draws`) and the average predictor: its values of every metric (module
    docstring) added to ``tally``; ``entry`` its :class:`~forcelabel.learning.dataset.Entry`
    (stable, weight), ``c_th`` the contact threshold."""
    avg, avg_w, avg_part = average.point_forces, average.weighted_point_forces, average.part_totals
    add = tally.add
    c = b["contact"][r].cpu().numpy()
    h = b["part"][r].cpu().numpy()
    f = b["force"][r].cpu().numpy().astype(np.float64)
    cls = b["force_class"][r].cpu().numpy()
    mask = c > c_th
    stable = entry.stable
    weight = entry.weight

    def np_(res, key):
        return res[key][r].cpu().numpy()

    add("contact_mae_z0", float(np.abs(np_(drawn["prior0"], "contact") - c).mean()))
    add("contact_mae_draws", float(np.mean([np.abs(np_(p, "contact") - c).mean() for p in drawn["priors"]])))
    add("contact_mae_zero_map", float(np.abs(c).mean()))
    add("contact_mae_mean_map", float(np.abs(average.mean_contact - c).mean()))
    add("contact_mean_model_z0", float(np_(drawn["prior0"], "contact").mean()))
    add("contact_mean_labelled", float(c.mean()))
    post = drawn.get("posterior")
    if post is not None:  # the maps the latents of the true maps decode: what the latents carry
        add("contact_mae_posterior", float(np.abs(np_(post, "contact") - c).mean()))
        add("kl_contact_nats", float(post["kl_contact"][r]))
        add("kl_part_nats", float(post["kl_part"][r]))
        if mask.any():
            add("part_accuracy_posterior", float((np_(post, "part")[mask] == h[mask]).mean()))
    if mask.any():
        add("part_accuracy_z0", float((np_(drawn["part0"], "part")[mask] == h[mask]).mean()))
        add("part_accuracy_draws", float(np.mean([(np_(p, "part")[mask] == h[mask]).mean() for p in drawn["parts"]])))
        add("part_accuracy_majority", float((h[mask] == average.majority_part).mean()))
    f_avg = np.where(mask, avg[h], 0.0)
    f_avg_w = np.where(mask, avg_w[h], 0.0)
    f0 = np.where(mask, np_(drawn["force0"], "force"), 0.0)
    fd = [np.where(mask, np_(p, "force"), 0.0) for p in drawn["forces"]]
    add("weighted_force_mae_model_z0", _masked_mae(f0, f, mask), weight)
    add("weighted_force_mae_model_draws", _mean([_masked_mae(x, f, mask) for x in fd]), weight)
    add("weighted_force_mae_average", _masked_mae(f_avg, f, mask), weight)
    add("weighted_force_mae_average_weighted", _masked_mae(f_avg_w, f, mask), weight)
    present = np.unique(h[mask])
    true_t = part_totals(f, h, mask)[present]

    def part_mae(pred_force):
        return float(np.abs(part_totals(pred_force, h, mask)[present] - true_t).mean())

    for subset in ("", "stable_") if stable else ("",):
        add(f"{subset}force_mae_model_z0", _masked_mae(f0, f, mask))
        add(f"{subset}force_mae_model_draws", _mean([_masked_mae(x, f, mask) for x in fd]))
        add(f"{subset}force_mae_average", _masked_mae(f_avg, f, mask))
        add(f"{subset}force_mae_zero", _masked_mae(np.zeros_like(f), f, mask))
        add(f"{subset}force_mae_all_model_z0", float(np.abs(f0 - f).mean()))
        add(f"{subset}force_mae_all_average", float(np.abs(f_avg - f).mean()))
        if mask.any():
            add(f"{subset}part_force_mae_model_z0", part_mae(f0))
            add(f"{subset}part_force_mae_model_draws", _mean([part_mae(x) for x in fd]))
            add(f"{subset}part_force_mae_average", float(np.abs(avg_part[present] - true_t).mean()))
            add(f"{subset}part_force_mae_zero", float(np.abs(true_t).mean()))
    if mask.any():
        add("force_class_accuracy_z0", float((np_(drawn["force0"], "force_class")[mask] == cls[mask]).mean()))
        add("force_class_accuracy_majority", float((cls[mask] == average.majority_force_class).mean()))


def _ratios(metrics: dict) -> tuple[float | None, float | None, float | None]:
    """(part-force, per-point force, weighted per-point force) error ratios of the model
    to the average predictor (the weighted one to the better of its two); None where a
    metric is missing or the predictor's error is 0."""
    ratio = None
    if metrics.get("force_mae_model_z0") is not None and metrics.get("force_mae_average"):
        ratio = metrics["force_mae_model_z0"] / metrics["force_mae_average"]
    part_ratio = None
    if metrics.get("part_force_mae_model_z0") is not None and metrics.get("part_force_mae_average"):
        part_ratio = metrics["part_force_mae_model_z0"] / metrics["part_force_mae_average"]
    ratio_w = None
    if metrics.get("weighted_force_mae_model_z0") is not None and metrics.get("weighted_force_mae_average"):
        ratio_w = metrics["weighted_force_mae_model_z0"] / min(
            metrics["weighted_force_mae_average"], metrics["weighted_force_mae_average_weighted"]
        )
    return part_ratio, ratio, ratio_w


def held_out(meta: dict, points) -> tuple[PointsDataset, list, PointsDataset, AveragePredictor]:
    """What a trained model is judged on, from its checkpoint's ``meta`` and the points
    shards ``points``: the training split's dataset, the held-out entries and their
    dataset (the model's force bins), and the training split's :class:`AveragePredictor`;
    flagged labels left out as the model trained."""
    edges = np.asarray(meta["force_bin_edges"])
    split = meta["split"]
    entries = scan(shard_paths(points))
    if meta["train"].get("drop_flagged", False):
        entries = [e for e in entries if not e.flagged]
    train_ds = PointsDataset([e for e in entries if e.object_id in split["train_objects"]])
    test_entries = [e for e in entries if e.object_id in split["test_objects"]]
    average = average_predictor(train_ds, float(meta["points"]["contact_threshold"]), edges=edges)
    return train_ds, test_entries, PointsDataset(test_entries, edges=edges), average


@torch.no_grad()
def evaluate(model_dir, points, draws: int | None = None, seed: int = 0, device=None,
             settings: Settings | None = None) -> dict:
    """The evaluation of the model in ``model_dir`` on the held-out samples of ``points``
    (module docstring): ``draws`` latent draws a sample (None: the model's
    ``train.eval_draws``) from a generator seeded by ``seed``, on ``device``, judged by
    the ``evaluate`` settings of ``settings`` (None: the method's). Returns what
    eval.json holds."""
    from forcelabel.learning.predict import load_model

    model, meta = load_model(model_dir, device)
    dev = meta["device"]
    split = meta["split"]
    c_th = float(meta["points"]["contact_threshold"])
    # the checkpoint's train settings, as the version that trained it wrote them
    draws = int(meta["train"].get("eval_draws", 5) if draws is None else draws)
    train_ds, test_entries, test_ds, average = held_out(meta, points)
    avg, avg_w, avg_part = average.point_forces, average.weighted_point_forces, average.part_totals

    judging = load_settings(settings).evaluate
    tally = _model_tally(model, test_ds, test_entries, draws, seed, dev, c_th, average)
    _add_references(tally, test_ds, int(judging.reference_grasps))
    metrics = tally.means()
    part_ratio, ratio, ratio_w = _ratios(metrics)
    per = tally.per
    counts = _counts(tally)
    result = {
        "train_objects": split["train_objects"],
        "test_objects": split["test_objects"],
        "n_train_samples": len(train_ds),
        "n_test_samples": len(test_ds),
        "n_test_samples_stable": int(sum(e.stable for e in test_entries)),
        "n_test_samples_with_contact": len(per.get("force_mae_average", [])),
        "contact_threshold": c_th,
        "draws": draws,
        "average_predictor_part_forces_n": avg.tolist(),
        "average_predictor_weighted_part_forces_n": avg_w.tolist(),
        "average_predictor_part_totals_n": avg_part.tolist(),
        "metrics": metrics,
        "n_samples": counts,
        "average_predictor_mean_contact": average.mean_contact,
        "average_predictor_majority_part": average.majority_part,
        "average_predictor_majority_force_class": average.majority_force_class,
        "verdicts": judge(metrics, counts),
        "targets": targets(metrics, judging.targets),
        "collapse_nats": float(judging.collapse_nats),
        "collapsed": collapsed(metrics, float(judging.collapse_nats)),
        "part_force_error_ratio_model_to_average": part_ratio,
        "force_error_ratio_model_to_average": ratio,
        "weighted_force_error_ratio_model_to_best_average": ratio_w,
    }
    tilt = float(judging.tilt_deg)
    if tilt > 0:
        tilted_ds = PointsDataset(test_entries, ROTATION_TILT, 180.0, int(seed), edges=test_ds.edges, tilt_deg=tilt)
        tilted = _model_tally(model, tilted_ds, test_entries, draws, seed, dev, c_th, average)
        t_metrics, t_counts = tilted.means(), _counts(tilted)
        result["tilted"] = {
            "tilt_deg": tilt,
            "metrics": t_metrics,
            "n_samples": t_counts,
            "verdicts": judge(t_metrics, t_counts),
            "targets": targets(t_metrics, judging.targets),
            "part_force_error_ratio_model_to_average": _ratios(t_metrics)[0],
        }
    return result


def _model_tally(model, ds: PointsDataset, entries: list, draws: int, seed: int, device, c_th: float,
                 average: AveragePredictor) -> _Tally:
    """Every metric of the model on the samples of ``ds`` (``entries`` theirs), its
    draws from a generator seeded by ``seed``."""
    tally = _Tally()
    gen = torch.Generator(device=device).manual_seed(int(seed))
    for idx in batches(len(ds), 16, 0, 0, shuffle=False):
        b = load_batch(ds, idx, device)
        drawn = _draws(model, b, draws, gen)
        for r, k in enumerate(idx):
            _add_sample(tally, b, r, drawn, entries[int(k)], c_th, average)
    return tally


def _add_references(tally: _Tally, ds: PointsDataset, pool_size: int) -> None:
    """The contact-map errors of what the held-out labels allow
    (:mod:`forcelabel.learning.references`) added to ``tally`` as
    ``contact_mae_object_<name>``, each object's samples against at most
    ``pool_size`` of its other grasps."""
    by_object: dict[str, list[int]] = {}
    for k, e in enumerate(ds.entries):
        by_object.setdefault(e.object_id, []).append(k)
    for _, ks in sorted(by_object.items()):
        def read(j, ks=ks):
            s = ds.read(ks[j])
            return s["points"], s["contact"]

        refs = contact_references(read, len(ks), pool_size)
        for name in REFERENCES:
            for v in refs[name]:
                tally.add(f"contact_mae_object_{name}", float(v))


def _counts(tally: _Tally) -> dict[str, int]:
    """The number of samples each metric of ``tally`` is a mean over."""
    return {k: int(sum(v is not None and bool(np.isfinite(v)) for v in values))
            for k, values in sorted(tally.per.items())}


#: What each of the model's results is judged against (module docstring): (name, the
#: model's metric, whether higher is better, [(trivial answer, its metric)]).
JUDGED = (
    ("contact map error", "contact_mae_z0", False,
     [("the all-zero map", "contact_mae_zero_map"), ("the training mean map", "contact_mae_mean_map")]),
    ("part accuracy on contact points", "part_accuracy_z0", True, [("the majority part", "part_accuracy_majority")]),
    ("part-force error", "part_force_mae_model_z0", False,
     [("the average predictor", "part_force_mae_average"), ("no force", "part_force_mae_zero")]),
    ("per-point force error", "force_mae_model_z0", False,
     [("the average predictor", "force_mae_average"), ("no force", "force_mae_zero")]),
    ("force-bin accuracy", "force_class_accuracy_z0", True, [("the majority bin", "force_class_accuracy_majority")]),
)


def judge(metrics: dict, counts: dict) -> list[str]:
    """Each of the model's results against its trivial answers (:data:`JUDGED`), in
    words: one line each, saying whether it beats every one of them, over how many
    held-out samples."""
    lines = []
    for name, key, higher, baselines in JUDGED:
        model = metrics.get(key)
        if model is None:
            lines.append(f"{name}: not measured (no held-out sample with contact points)")
            continue
        beaten, missed = [], []
        for label, bkey in baselines:
            base = metrics.get(bkey)
            if base is None:
                continue
            (beaten if (model > base if higher else model < base) else missed).append(f"{label} ({base:.4g})")
        n = counts.get(key, 0)
        if missed:
            verdict = f"does NOT beat {' or '.join(missed)}" + (f"; beats {', '.join(beaten)}" if beaten else "")
        else:
            verdict = f"beats {' and '.join(beaten)}"
        lines.append(f"{name}: the model's {model:.4g} {verdict} (over {n} held-out samples)")
    return lines


def targets(metrics: dict, wanted) -> list[dict]:
    """The model's results against the margins of ``wanted`` (the
    ``evaluate.targets`` settings): for each, ``name``, ``target`` (in words),
    ``measured`` (the margin reached: a share below, or points above, the trivial
    answer; None where not measured), ``met`` (bool, None where not measured) and
    ``line``, the sentence the printout gives.

    - contact map: 1 - model / all-zero map error >= ``contact_error_below_zero_map``;
    - part accuracy: model - majority part accuracy >= ``part_accuracy_above_majority``;
    - part force: 1 - model / average predictor error >= ``part_force_error_below_average``,
      and the model's error below no force's.

    The contact target also has ``reference``: the same margin of the median map of the
    objects' own other grasps (``contact_mae_object_median``; None where not measured).
    """
    out = []

    def one(name, target, measured, met, said, **extra):
        line = (f"{name}: not measured (no held-out sample with contact points)" if measured is None else
                f"{name}: {said}: {'meets' if met else 'does NOT meet'} its target ({target})")
        out.append({"name": name, "target": target, "measured": measured, "met": met, "line": line, **extra})

    m = metrics.get
    want = float(wanted.contact_error_below_zero_map)
    model, zero = m("contact_mae_z0"), m("contact_mae_zero_map")
    below = None if model is None or not zero else 1.0 - model / zero
    median = m("contact_mae_object_median")
    reach = None if median is None or not zero else 1.0 - median / zero
    said = "" if below is None else f"{model:.4g}, {_share_of(below)} the all-zero map's {zero:.4g}"
    if below is not None and reach is not None and reach < want:
        said += (f" (out of reach of any map that ignores the grasp: the median map of the object's own other grasps "
                 f"is {_share_of(reach)} it)")
    one("contact map error", f"{100 * want:.0f} % below the all-zero map's", below,
        None if below is None else below >= want, said, reference=reach)
    want = float(wanted.part_accuracy_above_majority)
    model, majority = m("part_accuracy_z0"), m("part_accuracy_majority")
    above = None if model is None or majority is None else model - majority
    one("part accuracy on contact points", f"{100 * want:.0f} points above the majority part's", above,
        None if above is None else above >= want,
        "" if above is None else f"{100 * model:.1f} %, {abs(100 * above):.1f} points "
                                 f"{'above' if above >= 0 else 'below'} the majority part's "
                                 f"{100 * majority:.1f} %")
    want = float(wanted.part_force_error_below_average)
    model, average, none = m("part_force_mae_model_z0"), m("part_force_mae_average"), m("part_force_mae_zero")
    below = None if model is None or not average else 1.0 - model / average
    under_none = below is not None and (none is None or model < none)
    one("part-force error", f"{100 * want:.0f} % below the average predictor's and below no force's", below,
        None if below is None else bool(below >= want and under_none),
        "" if below is None else f"{model:.4g} N, {_share_of(below)} the average predictor's {average:.4g} N"
                                 + ("" if none is None else f", {'below' if model < none else 'NOT below'} no "
                                                            f"force's {none:.4g} N"))
    return out


def _share_of(below: float) -> str:
    """A margin in words: '33.3 % below' (>= 0) or '11.3 % above' (< 0)."""
    return f"{100 * below:.1f} % below" if below >= 0 else f"{-100 * below:.1f} % above"


def _relative(ratio: float) -> str:
    """A ratio of errors in words: '2.6 % lower' (< 1) or '2.2 % higher'."""
    return f"{100 * (1 - ratio):.1f} % lower" if ratio <= 1 else f"{100 * (ratio - 1):.1f} % higher"


def collapsed(metrics: dict, floor_nats: float) -> list[str]:
    """A line in words for each latent whose mean KL on the held-out samples is under
    ``floor_nats`` (``evaluate.collapse_nats``): its map does not depend on it."""
    lines = []
    for name, key in (("contact", "kl_contact_nats"), ("part", "kl_part_nats")):
        kl = metrics.get(key)
        if kl is not None and kl < floor_nats:
            lines.append(f"the {name} latent has collapsed ({kl:.3g} nats, under {floor_nats:g}): the model's "
                         f"{name} map is one map a shape, whatever the grasp (posterior collapse)")
    return lines


def format_eval(result: dict) -> str:
    m = result["metrics"]

    def f(key, unit=""):
        return _value(m, key, unit)

    lines = [
        f"held-out objects {', '.join(result['test_objects'])}: {result['n_test_samples']} samples "
        f"({result['n_test_samples_stable']} stable); trained on {result['n_train_samples']} samples of "
        f"{', '.join(result['train_objects'])}",
        f"contact-map error (mean |C^ - C|): model z=0 {f('contact_mae_z0')}, "
        f"draws {f('contact_mae_draws')}; all-zero map {f('contact_mae_zero_map')}, "
        f"training mean map {f('contact_mae_mean_map')}",
        f"part accuracy on contact points: z=0 {f('part_accuracy_z0')}, draws {f('part_accuracy_draws')}; "
        f"majority part {f('part_accuracy_majority')}",
        f"part-force error (N, each part's sum over its contact points): model z=0 "
        f"{f('part_force_mae_model_z0')}, draws {f('part_force_mae_model_draws')}; average predictor "
        f"{f('part_force_mae_average')}; all-zero {f('part_force_mae_zero')}",
        f"  stable samples only: model z=0 {f('stable_part_force_mae_model_z0')}; average predictor "
        f"{f('stable_part_force_mae_average')}",
        f"force error on contact points (N): model z=0 {f('force_mae_model_z0')}, draws "
        f"{f('force_mae_model_draws')}; average predictor {f('force_mae_average')}; no force {f('force_mae_zero')}",
        f"  stable samples only: model z=0 {f('stable_force_mae_model_z0')}; average predictor "
        f"{f('stable_force_mae_average')}",
        f"  all points: model z=0 {f('force_mae_all_model_z0')}; average predictor {f('force_mae_all_average')}",
        f"  weighted by the samples' weights: model z=0 {f('weighted_force_mae_model_z0')}, draws "
        f"{f('weighted_force_mae_model_draws')}; average predictor {f('weighted_force_mae_average')}, "
        f"of weighted means {f('weighted_force_mae_average_weighted')}",
    ]
    lines.append(f"force-bin accuracy on contact points: z=0 {f('force_class_accuracy_z0')}; majority bin "
                 f"{f('force_class_accuracy_majority')}")
    lines.append(f"the latents, from the true maps (posterior means): KL contact {f('kl_contact_nats')}, part "
                 f"{f('kl_part_nats')} nats; contact-map error {f('contact_mae_posterior')} (prior z=0 "
                 f"{f('contact_mae_z0')}); part accuracy {f('part_accuracy_posterior')} (z=0 {f('part_accuracy_z0')}); "
                 f"mean C {f('contact_mean_model_z0')} (labelled {f('contact_mean_labelled')})")
    if m.get("contact_mae_object_median") is not None:
        lines.append(f"what the held-out labels allow (each sample against its object's other grasps): contact-map "
                     f"error of their median map {f('contact_mae_object_median')} (the best map that ignores the "
                     f"grasp), of one of them drawn {f('contact_mae_object_draw')} (a perfect generative draw), of "
                     f"the nearest {f('contact_mae_object_nearest')}")
    lines.extend(collapsed(m, result.get("collapse_nats", 0.0)))
    r = result.get("part_force_error_ratio_model_to_average")
    if r is not None:
        lines.append(f"model / average predictor part-force error: {r:.3f} ({_relative(r)})")
    r = result.get("force_error_ratio_model_to_average")
    if r is not None:
        lines.append(f"model / average predictor per-point force error: {r:.3f} ({_relative(r)})")
    r = result.get("weighted_force_error_ratio_model_to_best_average")
    if r is not None:
        lines.append(f"  weighted, model / the better average predictor: {r:.3f} ({_relative(r)})")
    verdicts = result.get("verdicts") or judge(m, result.get("n_samples", {}))
    lines.append("against the trivial answers:")
    lines.extend(f"  {v}" for v in verdicts)
    if result.get("targets"):
        lines.append("against the targets of a model that learns (evaluate.targets):")
        lines.extend(f"  {t['line']}" for t in result["targets"])
    tilted = result.get("tilted")
    if tilted:
        tm = tilted["metrics"]
        r = tilted.get("part_force_error_ratio_model_to_average")
        lines.append(f"the held-out samples turned whole (gravity with them), tilted up to {tilted['tilt_deg']:g} "
                     f"degrees: contact-map error {_value(tm, 'contact_mae_z0')}, part accuracy "
                     f"{_value(tm, 'part_accuracy_z0')}, part-force error {_value(tm, 'part_force_mae_model_z0', ' N')}"
                     + ("" if r is None else f" ({_relative(r)} than the average predictor's)"))
        lines.extend(f"  {v}" for v in tilted["verdicts"])
    return "\n".join(lines)


def _value(metrics: dict, key: str, unit: str = "") -> str:
    v = metrics.get(key)
    return "n/a" if v is None else f"{v:.4g}{unit}"


@torch.no_grad()
def force_map_examples(model_dir, points, n: int = 4, device=None) -> list[dict]:
    """The appendix's Fig. 7 for the ``n`` held-out samples with the most contact
    points (ties by sample id): each one's ``sample_id``, points ``xyz`` (N, 3) m (its
    object's frame) and the force (N,) N at each: ``true`` (the label), ``model`` (the
    force stage at z = 0 given the true contact and part maps) and ``average`` (the
    average predictor), both zero off the contact points."""
    from forcelabel.learning.predict import load_model

    model, meta = load_model(model_dir, device)
    c_th = float(meta["points"]["contact_threshold"])
    _, _, test_ds, average = held_out(meta, points)
    counts = [(-(int((test_ds.read(k)["contact"] > c_th).sum())), test_ds.entries[k].sample_id, k)
              for k in range(len(test_ds))]
    chosen = [k for _, _, k in sorted(counts)[:n]]
    if not chosen:
        return []
    b = load_batch(test_ds, chosen, meta["device"])
    out = model.sample(b["xyz"], b["normals"], b["gravity"], contact=b["contact"], part=b["part"], zero=True)
    examples = []
    for r, k in enumerate(chosen):
        mask = b["contact"][r].cpu().numpy() > c_th
        h = b["part"][r].cpu().numpy()
        examples.append({
            "sample_id": test_ds.entries[k].sample_id,
            "xyz": b["xyz"][r].cpu().numpy().astype(np.float64),
            "true": b["force"][r].cpu().numpy().astype(np.float64),
            "model": np.where(mask, out["force"][r].cpu().numpy(), 0.0),
            "average": np.where(mask, average.point_forces[h], 0.0),
        })
    return examples


def run_evaluate(model_dir, points, out_path, draws=None, seed: int = 0, threads: int | None = None,
                 device=None, settings: Settings | None = None) -> str:
    """Edge of the stage: evaluate on ``device`` (a torch device name; None: the GPU
    when torch sees one), judged by ``settings`` (None: the method's), write
    ``out_path`` (JSON), return the printout."""
    from forcelabel.files import write_json_atomic

    if threads:
        torch.set_num_threads(int(threads))
    result = evaluate(model_dir, points, draws, seed, device=device, settings=settings)
    write_json_atomic(out_path, result)
    return format_eval(result)

"""Stage 8's report (``forcelabel model-report``, rule ``model_report``): how the model
trained and what it predicts on the held-out objects, one self-contained page
(``results/model/report/index.html``, PNGs embedded) beside ``eval.json``.

- the learning curves: each loss term per epoch, on the training, validation and
  held-out samples (:func:`forcelabel.learning.train.loss_figure`, as loss.png);
- each result against the trivial answers it must beat, in words and as a table
  (:data:`forcelabel.learning.evaluate.JUDGED`);
- the appendix's Fig. 7: for held-out samples, the labelled force map beside the
  model's and the average predictor's, drawn on the object's points
  (:func:`force_maps`).

Figures are pure (arrays in, matplotlib figures out, as :mod:`forcelabel.report.figures`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from forcelabel.report.figures import new_figure, png_bytes, style
from forcelabel.report.html import CSS, esc, figure, value


def force_maps(examples: Sequence[dict]):
    """The appendix's Fig. 7 (a Figure): a row per held-out sample, its object's points
    (``xyz`` (N, 3) m) coloured by the force (N) at each point: ``true`` (the label),
    ``model`` and ``average`` (the average predictor), each (N,) N, one colour scale
    for the figure; points without force grey."""
    from matplotlib import colormaps
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize

    columns = (("true", "labelled"), ("model", "model"), ("average", "average predictor"))
    top = max([float(np.max(e[k])) for e in examples for k, _ in columns] + [1e-6])
    norm = Normalize(0.0, top)
    cmap = colormaps["viridis"]
    with style():
        fig = new_figure(9.0, 2.8 * max(len(examples), 1) + 0.6)
        for r, e in enumerate(examples):
            xyz = np.asarray(e["xyz"])
            for c, (key, title) in enumerate(columns):
                ax = fig.add_subplot(len(examples), 3, 3 * r + c + 1, projection="3d")
                f = np.asarray(e[key])
                on = f > 0
                ax.scatter(*xyz[~on].T, s=1, c="#d0d0d0", depthshade=False)
                ax.scatter(*xyz[on].T, s=6, c=cmap(norm(f[on])), depthshade=False)
                ax.set_title(f"{title}: {f.sum():.2f} N" if r == 0 else f"{f.sum():.2f} N", fontsize=8)
                ax.set_axis_off()
                ax.view_init(elev=20, azim=-60)
                ax.set_box_aspect(np.ptp(xyz, axis=0) + 1e-9)
            fig.text(0.01, 1 - (r + 0.5) / len(examples) * (1 - 0.6 / fig.get_figheight()), e["sample_id"],
                     rotation=90, va="center", fontsize=7)
        bar = fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=fig.axes, shrink=0.6, pad=0.02)
        bar.set_label("force at the point (N)")
    return fig


def _num(value) -> str:
    """A metric as shown on the page, four significant digits ("n/a" for None)."""
    return "n/a" if value is None else f"{value:.4g}"


def _judged_table(result: dict) -> list[str]:
    from forcelabel.learning.evaluate import JUDGED

    m, n = result["metrics"], result.get("n_samples", {})
    rows = ["<table><tr><th>result</th><th>held-out samples</th><th>model</th><th>trivial answers</th></tr>"]
    for name, key, higher, baselines in JUDGED:
        trivial = "; ".join(f"{esc(label)} {value(bkey, m.get(bkey), _num(m.get(bkey)))}" for label, bkey in baselines)
        better = "higher" if higher else "lower"
        rows.append(f"<tr><td>{esc(name)} ({better} is better)</td><td class=num>{n.get(key, 0)}</td>"
                    f"<td class=num>{value(key, m.get(key), _num(m.get(key)))}</td><td>{trivial}</td></tr>")
    rows.append("</table>")
    return rows


def page(result: dict, figures: dict[str, bytes], best_epoch: int | None, epochs_run: int) -> str:
    """The page: the held-out samples, each result's verdict in words and the table
    beside the trivial answers, the learning curves and Fig. 7."""
    out = ["<!doctype html><html><head><meta charset=utf-8><title>forcelabel: the trained model</title>",
           f"<style>{CSS}</style></head><body>", "<h1>The trained model</h1>",
           f"<p>Trained on {result['n_train_samples']} samples of {len(result['train_objects'])} objects; "
           f"{epochs_run} epochs run, the weights of epoch {best_epoch or epochs_run} kept. Held out: "
           f"{result['n_test_samples']} samples ({result['n_test_samples_stable']} stable) of "
           f"{esc(', '.join(result['test_objects']))}.</p>",
           "<h2>Against the trivial answers</h2>", "<ul>"]
    out += [f"<li>{esc(v)}</li>" for v in result.get("verdicts", [])]
    out += ["</ul>", *_judged_table(result)]
    if result.get("targets"):
        out += ["<h2>Against the targets of a model that learns</h2>",
                "<p>The margins beyond the trivial answers that <code>evaluate.targets</code> asks for.</p><ul>"]
        out += [f"<li>{esc(t['line'])}</li>" for t in result["targets"]]
        out += ["</ul>"]
    m = result.get("metrics", {})
    if m.get("kl_contact_nats") is not None:
        out += ["<h2>What the latents carry</h2>",
                "<p>The maps decoded at the latents the encoders give from the true maps, beside the prior's "
                "(z = 0), and each latent's KL to the prior (nats), on the held-out samples.</p>",
                "<table><tr><th></th><th>from the true maps</th><th>prior (z = 0)</th></tr>",
                f"<tr><td>contact-map error</td><td>{_num(m.get('contact_mae_posterior'))}</td>"
                f"<td>{_num(m.get('contact_mae_z0'))}</td></tr>",
                f"<tr><td>part accuracy on contact points</td><td>{_num(m.get('part_accuracy_posterior'))}</td>"
                f"<td>{_num(m.get('part_accuracy_z0'))}</td></tr>",
                f"<tr><td>KL, contact / part latent (nats)</td><td colspan=2>{_num(m.get('kl_contact_nats'))} / "
                f"{_num(m.get('kl_part_nats'))}</td></tr>",
                f"<tr><td>mean C, model / labelled</td><td colspan=2>{_num(m.get('contact_mean_model_z0'))} / "
                f"{_num(m.get('contact_mean_labelled'))}</td></tr></table>"]
        out += [f"<p><b>{esc(line)}</b></p>" for line in result.get("collapsed", [])]
    if m.get("contact_mae_object_median") is not None:
        out += ["<h2>What the labels allow</h2>",
                "<p>Each held-out contact map against the other labelled grasps of its object (carried to its "
                "points by nearest point): no map that ignores the grasp beats their median on average, and a "
                "draw from a perfect generative model scores like one of them drawn.</p>",
                "<table><tr><th>contact-map error</th><th>held-out samples</th><th></th></tr>"]
        for label, key in (("the model, z = 0", "contact_mae_z0"), ("the all-zero map", "contact_mae_zero_map"),
                           ("the median of the object's other grasps", "contact_mae_object_median"),
                           ("one of them drawn", "contact_mae_object_draw"),
                           ("the nearest of them", "contact_mae_object_nearest")):
            out.append(f"<tr><td>{esc(label)}</td><td class=num>{result.get('n_samples', {}).get(key, 0)}</td>"
                       f"<td class=num>{_num(m.get(key))}</td></tr>")
        out.append("</table>")
    tilted = result.get("tilted")
    if tilted:
        out += [f"<h2>Turned whole, tilted up to {tilted['tilt_deg']:g} degrees</h2>",
                "<p>The held-out samples turned as a whole scene, gravity with them: the poses a generation at "
                "other rotations asks about.</p><ul>"]
        out += [f"<li>{esc(v)}</li>" for v in tilted.get("verdicts", [])]
        out.append("</ul>")
    out += ["<h2>Learning curves</h2>",
            figure(figures["curves"], "learning curves",
                   "Each loss term per epoch on the training samples, the validation objects (kept out of "
                   "training; early stopping watches their loss) and the held-out objects (only evaluated); "
                   "the grey line marks the epoch whose weights are kept.", "curves"),
            "<h2>Force maps of held-out samples (the appendix's Fig. 7)</h2>",
            figure(figures["force_maps"], "force maps",
                   "Held-out samples with the most contact points: the force at each of the object's points, "
                   "labelled, predicted by the model (z = 0, given the true contact and part maps) and by the "
                   "average predictor (each part's mean training force); the sum over the points above each.",
                   "force-maps"),
            "</body></html>"]
    return "\n".join(out) + "\n"


def write_report(out_dir, result: dict, metrics: Sequence[dict], examples: Sequence[dict],
                 best_epoch: int | None, epochs_run: int) -> Path:
    """The page and its PNGs into ``out_dir`` (index.html, curves.png,
    force_maps.png), each written whole; returns the page's path."""
    from forcelabel.files import write_bytes_atomic
    from forcelabel.learning.train import loss_figure

    out_dir = Path(out_dir)
    figures = {"curves": png_bytes(loss_figure(list(metrics), best_epoch)),
               "force_maps": png_bytes(force_maps(examples))}
    for name, png in figures.items():
        write_bytes_atomic(out_dir / f"{name}.png", png)
    path = out_dir / "index.html"
    write_bytes_atomic(path, page(result, figures, best_epoch, epochs_run).encode())
    return path


def run_model_report(model_dir, points, out_dir, threads: int | None = None, device=None) -> Path:
    """Edge of the stage: the report of the model in ``model_dir`` (its metrics.json,
    config.json and eval.json) and of its held-out samples in ``points`` (Fig. 7,
    :func:`forcelabel.learning.evaluate.force_map_examples`) into ``out_dir``."""
    import json

    import torch

    from forcelabel.learning.evaluate import force_map_examples
    from forcelabel.learning.train import CONFIG_FILE, METRICS_FILE

    if threads:
        torch.set_num_threads(int(threads))
    model_dir = Path(model_dir)
    metrics = json.loads((model_dir / METRICS_FILE).read_text())
    config = json.loads((model_dir / CONFIG_FILE).read_text())
    result = json.loads((model_dir / "eval.json").read_text())
    return write_report(out_dir, result, metrics, force_map_examples(model_dir, points, device=device),
                        config.get("best_epoch"), int(config.get("epochs_run", len(metrics))))


__all__ = ["force_maps", "page", "run_model_report", "write_report"]

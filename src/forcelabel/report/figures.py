"""Stage 6, the label report: its figures, arrays in, matplotlib figures out (pure),
and their PNG bytes.

Drawn with matplotlib's Agg renderer (software, headless, no display, no GPU): figures
are built as ``matplotlib.figure.Figure`` objects on an Agg canvas, never through
pyplot (so importing this sets no backend and opens no window), under matplotlib's
default style (a user's matplotlibrc does not change them), at fixed sizes, and
saved without the "Software" stamp, so that the same shards give the same PNG bytes
with the same matplotlib.
"""

from __future__ import annotations

import contextlib
import io
import textwrap
from typing import Iterator, Sequence

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from forcelabel.hand.parts import PART_NAMES

#: Colour of each finger (and the palm), for arrows and violins.
FINGER_COLOURS: dict[str, str] = {
    "Palm": "#222222",
    "Thumb": "#d62728",
    "Index": "#ff7f0e",
    "Middle": "#2ca02c",
    "Ring": "#9467bd",
    "Pinky": "#8c564b",
}
GRAVITY_COLOUR = "#9a9a9a"
HAND_COLOUR = (0.85, 0.65, 0.55)  # the scene's own geom colours
OBJECT_COLOUR = (0.35, 0.55, 0.85)


def finger_of(part_id: int) -> str:
    """'Palm', 'Index', ..., 'Thumb' for a part 0..15."""
    return PART_NAMES[int(part_id)].rstrip("0123456789")


def part_colour(part_id: int) -> str:
    return FINGER_COLOURS[finger_of(part_id)]


_RC = {
    "font.size": 9,
    "axes.titlesize": 10,
    "axes.labelsize": 9,
    "path.simplify": True,
}


@contextlib.contextmanager
def style() -> Iterator[None]:
    """matplotlib's defaults plus the report's few settings, whatever the user's rc."""
    with matplotlib.rc_context():
        matplotlib.rcdefaults()
        matplotlib.rcParams.update(_RC)
        yield


def new_figure(width_in: float, height_in: float, **kwargs) -> Figure:
    fig = Figure(figsize=(width_in, height_in), **kwargs)
    FigureCanvasAgg(fig)
    return fig


def png_bytes(fig: Figure, dpi: int = 100) -> bytes:
    """The figure as PNG bytes: fixed size, no metadata that varies."""
    buf = io.BytesIO()
    with style():
        fig.savefig(buf, format="png", dpi=dpi, metadata={"Software": None})
    return buf.getvalue()


def message_figure(title: str, message: str, width_in: float = 6.4, height_in: float = 2.4) -> Figure:
    """A figure that only says something (no data to draw)."""
    with style():
        fig = new_figure(width_in, height_in)
        fig.text(0.5, 0.62, title, ha="center", va="center", fontsize=12, weight="bold")
        fig.text(0.5, 0.36, "\n".join(textwrap.wrap(message, 70)), ha="center", va="center", fontsize=9)
    return fig


def displacement_histogram(
    displacement_cm: np.ndarray,
    edges_cm: np.ndarray,
    counts: np.ndarray,
    first_bin_share: float,
    free_fall_cm: float,
    undamped_fall_cm: float,
) -> Figure:
    """Fig. 5: samples per displacement bin, the first bin's share and the free fall marked."""
    with style():
        fig = new_figure(6.4, 3.6, layout="constrained")
        ax = fig.add_subplot()
        width = edges_cm[1] - edges_cm[0]
        ax.bar(edges_cm[:-1], counts, width=width, align="edge", color="#4c72b0", edgecolor="white", linewidth=0.5)
        ax.set_xlim(edges_cm[0], edges_cm[-1])
        top = max(1, int(counts.max()))
        ax.set_ylim(0, top * 1.18)
        ax.annotate(
            f"first bin (< {width:g} cm): {100 * first_bin_share:.1f} %",
            xy=(width / 2, counts[0]),
            xytext=(max(width * 1.5, 0.06 * edges_cm[-1]), top * 1.08),
            arrowprops={"arrowstyle": "->", "color": "black", "lw": 0.8},
            fontsize=8.5,
            va="center",
        )
        if free_fall_cm <= edges_cm[-1]:
            ax.axvline(free_fall_cm, color="#c44e52", ls="--", lw=1.2)
            right = free_fall_cm > 0.3 * edges_cm[-1]
            ax.text(free_fall_cm, top * 0.93, f" free fall with damping \n {free_fall_cm / 100:.2f} m ",
                    color="#c44e52", ha="right" if right else "left", va="top", fontsize=8)
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_xlabel("final displacement |p_T - p_0| (cm)")
        ax.set_ylabel("samples")
        n = len(displacement_cm)
        beyond = int((np.asarray(displacement_cm) >= edges_cm[-1]).sum())
        extra = f"; {beyond} beyond {edges_cm[-1]:g} cm, counted in the last bin" if beyond else ""
        ax.set_title(
            f"Displacement of {n} labelled samples, {width:g} cm bins{extra}\n"
            f"(an undamped free fall would be {undamped_fall_cm / 100:.2f} m)",
            fontsize=9,
        )
    return fig


def _kde(values: np.ndarray, grid: np.ndarray) -> np.ndarray | None:
    """Gaussian KDE reflected at 0 (forces are >= 0); None where it is not defined."""
    from scipy.stats import gaussian_kde

    values = np.asarray(values, dtype=np.float64)
    if values.size < 2 or np.ptp(values) <= 0:
        return None
    # Silverman's robust bandwidth, 0.9 min(sd, IQR / 1.34) n^-1/5: the forces have
    # a long tail that would widen Scott's rule and blur the peak near 0
    sd = float(values.std(ddof=1))
    iqr = float(np.subtract(*np.quantile(values, [0.75, 0.25])))
    spread = min(sd, iqr / 1.34) if iqr > 0 else sd
    try:
        kde = gaussian_kde(values, bw_method=0.9 * spread / sd * values.size ** (-0.2))
    except (np.linalg.LinAlgError, ValueError):
        return None
    return kde(grid) + kde(-grid)


def force_density(normal_force: np.ndarray) -> Figure:
    """Fig. 3: the density of all labelled normal forces N_j (N)."""
    f = np.asarray(normal_force, dtype=np.float64)
    with style():
        fig = new_figure(6.4, 3.4, layout="constrained")
        ax = fig.add_subplot()
        hi = float(np.quantile(f, 0.995)) * 1.05 if f.size else 1.0
        hi = max(hi, 1e-3)
        bins = np.linspace(0.0, hi, 41)
        ax.hist(np.clip(f, 0, hi), bins=bins, density=True, color="#8da0cb", alpha=0.6, label="histogram")
        grid = np.linspace(0.0, hi, 400)
        dens = _kde(f, grid)
        if dens is not None:
            ax.plot(grid, dens, color="#1f3a93", lw=1.6, label="density (Gaussian KDE)")
        mean = float(f.mean())
        ax.axvline(mean, color="#c44e52", ls="--", lw=1.0, label=f"mean {mean:.3g} N")
        ax.axvline(float(np.median(f)), color="#555555", ls=":", lw=1.0, label=f"median {np.median(f):.3g} N")
        ax.set_xlim(0, hi)
        ax.set_xlabel("normal force N_j (N)")
        ax.set_ylabel("density (1/N)")
        shown = "" if f.max() <= hi else f" (x axis to the 99.5th percentile; max {f.max():.3g} N)"
        ax.set_title(f"All {f.size} labelled normal forces{shown}", fontsize=9)
        ax.legend(fontsize=8, frameon=False)
    return fig


def part_violins(part_id: np.ndarray, normal_force: np.ndarray) -> Figure:
    """Fig. 2: a violin of normal forces per hand part (MANO order), means as white dots,
    the 2nd and 3rd quartiles as a thick line."""
    part_id = np.asarray(part_id, dtype=np.int64)
    f = np.asarray(normal_force, dtype=np.float64)
    with style():
        fig = new_figure(9.0, 4.0, layout="constrained")
        ax = fig.add_subplot()
        means = {}
        for p in range(len(PART_NAMES)):
            v = f[part_id == p]
            x = p + 1
            colour = part_colour(p)
            if v.size == 0:
                continue
            means[p] = float(v.mean())
            if v.size >= 2 and np.ptp(v) > 0:
                body = ax.violinplot([v], positions=[x], widths=0.8, showextrema=False)["bodies"][0]
                body.set_facecolor(colour)
                body.set_edgecolor(colour)
                body.set_alpha(0.45)
                q1, q3 = np.quantile(v, [0.25, 0.75])
                ax.vlines(x, q1, q3, color="black", lw=4)
                ax.vlines(x, v.min(), v.max(), color="black", lw=0.8)
            else:
                ax.scatter([x] * v.size, v, color=colour, s=10, zorder=3)
            ax.scatter([x], [means[p]], color="white", edgecolor="black", s=22, zorder=4, linewidths=0.8)
        top = max(means, key=means.get) if means else None
        # the y axis to the 99th percentile of all forces (the long tail would squash
        # the violins); what lies above is counted at the top of its part
        ymax = max(float(np.quantile(f, 0.99)) * 1.15, 1e-3) if f.size else 1.0
        if f.size and f.max() > ymax:
            for p in range(len(PART_NAMES)):
                above = f[(part_id == p) & (f > ymax)]
                if above.size:
                    ax.annotate(f"{above.size} to {above.max():.3g}", (p + 1, ymax), xytext=(0, -2),
                                textcoords="offset points", ha="center", va="top", fontsize=6.5,
                                arrowprops=None)
                    ax.scatter([p + 1], [ymax], marker="^", color=part_colour(p), s=18, clip_on=False, zorder=5)
        ax.set_ylim(0, ymax)
        labels = []
        for p, name in enumerate(PART_NAMES):
            labels.append(f"{name}\nn={int((part_id == p).sum())}")
        ax.set_xticks(np.arange(1, len(PART_NAMES) + 1), labels, fontsize=7.5)
        for p, tick in enumerate(ax.get_xticklabels()):
            tick.set_color(part_colour(p))
            if p == top:
                tick.set_fontweight("bold")
        ax.set_xlim(0.3, len(PART_NAMES) + 0.7)
        ax.set_ylabel("normal force N_j (N)")
        title = "Normal force per hand part (white dot: mean; thick line: 2nd and 3rd quartiles)"
        if f.size and f.max() > ymax:
            title += f"; y to the 99th percentile, {int((f > ymax).sum())} above"
        if top is not None:
            title += f"\nlargest mean: {PART_NAMES[top]}, {means[top]:.3g} N"
        ax.set_title(title, fontsize=9)
    return fig


def sweep_panels(sweeps: Sequence[dict], d_th_cm: float, free_fall_cm: float) -> Figure:
    """Displacement against dampratio for a few samples: coarse and fine candidates,
    the chosen one marked. Each sweep: ``sample_id``, ``coarse_r``, ``coarse_d`` (m),
    ``fine_r``, ``fine_d`` (m), ``chosen_r``, ``chosen_d`` (m); inf = unstable."""
    n = len(sweeps)
    cols = min(2, n)
    rows = -(-n // cols)
    floor_cm = 1e-3
    with style():
        fig = new_figure(4.2 * cols, 3.0 * rows + 0.3, layout="constrained")
        axes = fig.subplots(rows, cols, squeeze=False)
        for ax in axes.ravel()[n:]:
            ax.set_axis_off()
        for ax, sw in zip(axes.ravel(), sweeps):
            finite = [100.0 * d[np.isfinite(d)] for d in (sw["coarse_d"], sw["fine_d"])]
            allv = (np.concatenate([*finite, [100.0 * sw["chosen_d"]]]) if np.isfinite(sw["chosen_d"])
                    else np.concatenate(finite))
            ymax = max(float(allv.max()) if allv.size else 1.0, free_fall_cm) * 3
            ymin = max(floor_cm, min(float(allv.min()) if allv.size else 1.0, d_th_cm) / 3)
            for key, style_kw in (
                ("coarse", {"color": "#4c72b0", "marker": "o", "ms": 4, "lw": 1.0, "label": "coarse (log-spaced)"}),
                ("fine", {"color": "#dd8452", "marker": ".", "ms": 5, "lw": 0.8, "label": "fine (linear)"}),
            ):
                r, d = np.asarray(sw[f"{key}_r"]), 100.0 * np.asarray(sw[f"{key}_d"])
                if r.size == 0:
                    continue
                ok = np.isfinite(d)
                ax.plot(r[ok], np.maximum(d[ok], floor_cm), **style_kw)
                if (~ok).any():
                    ax.scatter(r[~ok], np.full((~ok).sum(), ymax / 1.6), marker="x", color=style_kw["color"], s=18,
                               label=f"{key}: unstable", zorder=3)
            if np.isfinite(sw["chosen_r"]) and np.isfinite(sw["chosen_d"]):
                ax.scatter([sw["chosen_r"]], [max(100.0 * sw["chosen_d"], floor_cm)], marker="*", s=140,
                           color="#c44e52", edgecolor="black", linewidths=0.5, zorder=5,
                           label=f"chosen r = {sw['chosen_r']:.3g}")
            ax.axhline(d_th_cm, color="#555555", ls=":", lw=0.9)
            ax.text(0.99, d_th_cm, f"d_th {d_th_cm:g} cm", transform=ax.get_yaxis_transform(),
                    ha="right", va="bottom", fontsize=7, color="#555555")
            ax.axhline(free_fall_cm, color="#c44e52", ls="--", lw=0.8)
            ax.text(0.99, free_fall_cm * 1.15, f"free fall {free_fall_cm / 100:.2f} m",
                    transform=ax.get_yaxis_transform(), ha="right", va="bottom", fontsize=7, color="#c44e52")
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.set_ylim(ymin, ymax)
            ax.set_xlabel("damping ratio r")
            ax.set_ylabel("displacement (cm)")
            d = sw["chosen_d"]
            ax.set_title(f"{sw['sample_id']}\nfinal displacement {100 * d:.3g} cm", fontsize=8.5)
            ax.legend(fontsize=6.5, framealpha=0.85, loc="best")
    return fig


def failures_chart(failures: Sequence[dict]) -> Figure:
    """Failed samples counted by stage and reason (horizontal bars)."""
    n = len(failures)
    with style():
        fig = new_figure(8.0, 1.2 + 0.42 * n, layout="constrained")
        ax = fig.add_subplot()
        labels = [
            "\n".join(textwrap.wrap(f"{f['stage']}: {f['reason']}", 70, max_lines=2, placeholder=" ..."))
            for f in failures
        ]
        counts = [f["count"] for f in failures]
        y = np.arange(n)[::-1]
        ax.barh(y, counts, color="#c44e52", height=0.6)
        ax.set_yticks(y, labels, fontsize=7.5)
        for yy, c in zip(y, counts):
            ax.text(c, yy, f" {c}", va="center", fontsize=8)
        ax.set_xlim(0, max(counts) * 1.15)
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.set_xlabel("failed samples")
        ax.set_title(f"{sum(counts)} failed samples by stage and reason", fontsize=9)
    return fig


def penetration_sweep(sets: dict[str, Sequence[tuple[float, dict]]]) -> Figure:
    """SD against PD and against IV (two panels) of each method (name -> (penetration
    weight, its grasp-metrics summary) pairs) over its penetration weights: one line a
    method, a point a weight, labelled by it; the means, with the std as error bars."""
    with style():
        fig = new_figure(9.0, 3.6)
        axes = fig.subplots(1, 2)
        for ax, key, label in ((axes[0], "pd_cm", "PD, penetration depth (cm)"),
                               (axes[1], "iv_cm3", "IV, intersection volume, exact (cm$^3$)")):
            for name, points in sets.items():
                rows = sorted((w, s) for w, s in points if s.get("sd_cm", {}).get("mean") is not None)
                if not rows:
                    continue
                x = [s[key]["mean"] for _, s in rows]
                y = [s["sd_cm"]["mean"] for _, s in rows]
                line = ax.errorbar(x, y, xerr=[s[key]["std"] for _, s in rows],
                                   yerr=[s["sd_cm"]["std"] for _, s in rows], marker="o", capsize=2,
                                   elinewidth=0.6, label=name)
                for (w, _), xi, yi in zip(rows, x, y):
                    ax.annotate(f"{w:g}", (xi, yi), textcoords="offset points", xytext=(4, 4), fontsize=7,
                                color=line[0].get_color())
            ax.set_xlabel(label)
            ax.set_ylabel("SD, simulation displacement (cm)")
            ax.set_xlim(left=0)
            ax.set_ylim(bottom=0)
        axes[0].legend(fontsize=8)
        fig.tight_layout()
    return fig

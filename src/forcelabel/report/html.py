"""Stage 6, the label report: its HTML page, one self-contained file (PNGs embedded
as base64, inline CSS, no script, no network), opened from disk by any browser; its
gallery links each sample's 3-D page (``gallery/<sample>.html``,
:mod:`forcelabel.report.interactive`).

Every number the page prints sits in an element with an ``id`` and the exact value
in ``data-value`` (JSON: a number, a string or null), e.g.
``<span id="stable-share" data-value="0.5833333333333334">58.3 %</span>``, so that
tests and scripts read back what the page says.
"""

from __future__ import annotations

import base64
import html
import json
import math
from typing import Sequence

CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", sans-serif; margin: 2em auto; max-width: 1500px;
       padding: 0 1em; color: #222; line-height: 1.4; }
h1 { font-size: 1.6em; margin-bottom: 0.2em; } h2 { margin-top: 1.8em; border-bottom: 1px solid #ddd; }
table { border-collapse: collapse; margin: 0.6em 0; } td, th { padding: 0.2em 0.8em; border-bottom: 1px solid #eee;
       text-align: left; vertical-align: top; } th { background: #f5f5f5; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
figure { margin: 0.8em 0; } figure img { max-width: 100%; border: 1px solid #eee; }
figcaption { font-size: 0.9em; color: #444; max-width: 60em; }
.grid { display: flex; flex-wrap: wrap; gap: 0.8em; }
.grid figure { width: 440px; margin: 0; } .grid figcaption { font-size: 0.85em; }
code { background: #f4f4f4; padding: 0.05em 0.3em; word-break: break-all; font-size: 0.92em; }
code.command { word-break: normal; white-space: nowrap; }
.warn { background: #fff3cd; border: 1px solid #e0c36a; padding: 0.8em 1em; }
.muted { color: #777; }
"""


def esc(text) -> str:
    """``text`` escaped for HTML (quotes too)."""
    return html.escape(str(text), quote=True)


def value(id_: str, data, shown: str) -> str:
    """An element that shows ``shown`` and holds the exact value in data-value."""
    return f'<span id="{esc(id_)}" data-value="{esc(json.dumps(data))}">{esc(shown)}</span>'


def percent(x: float | None) -> str:
    """A share as a percentage with one decimal ("n/a" for None)."""
    return "n/a" if x is None else f"{100.0 * x:.1f} %"


def img(png: bytes, alt: str) -> str:
    """An image element holding the PNG (base64)."""
    data = base64.b64encode(png).decode("ascii")
    return f'<img src="data:image/png;base64,{data}" alt="{esc(alt)}">'


def figure(png: bytes, alt: str, caption_html: str, id_: str) -> str:
    """A figure element: the PNG and its caption."""
    return f'<figure id="{esc(id_)}">{img(png, alt)}<figcaption>{caption_html}</figcaption></figure>'


def _pm(stats: dict | None, digits: int = 3) -> str:
    """A metric's "mean &plusmn; std" ("n/a" where it has none)."""
    if not stats or stats.get("mean") is None:
        return "n/a"
    return f"{stats['mean']:.{digits}g} &plusmn; {stats['std']:.{digits}g}"


def _share(x) -> str:
    """A share as a percentage ("n/a" for None)."""
    return "n/a" if x is None else f"{100 * x:.1f} %"


def metrics_section(sets: dict[str, dict]) -> list[str]:
    """The grasp metrics of each set (name -> a :func:`forcelabel.scoring.grasp_metrics.summarise`
    summary), a column each, and the published SD beside."""
    names = list(sets)
    first = sets[names[0]]
    stable_cm = first.get("sd_stable_cm", 2.0)
    low_pd_cm = first.get("low_pd_cm", 0.5)
    rows = [
        ("grasps scored (of all)", lambda m: f"{m['n_scored']} ({m['n_grasps']})"),
        ("SD, the field's protocol (PyBullet), cm", lambda m: _pm(m["sd_cm"])),
        (f"SD under {stable_cm:g} cm", lambda m: _share(m["sd_share_stable"])),
        (f"SD of the grasps under {low_pd_cm:g} cm PD (their share), cm",
         lambda m: "n/a" if "sd_cm_low_pd" not in m else
         f"{_pm(m['sd_cm_low_pd'])} ({_share(m['low_pd_share'])})"),
        ("displacement in our labelling physics (MuJoCo, 1 s), cm", lambda m: _pm(m["label_displacement_cm"])),
        ("stable in our labelling physics", lambda m: _share(m["label_stable_share"])),
        ("PD, penetration depth, cm", lambda m: _pm(m["pd_cm"])),
        ("IV, exact, cm^3", lambda m: _pm(m["iv_cm3"])),
        ("IV, the field's voxel protocol, cm^3", lambda m: _pm(m["iv_voxel_cm3"])),
        ("CR, contact ratio", lambda m: _share(m["contact_ratio"])),
        ("diversity: entropy (of ln k), cluster size",
         lambda m: "n/a" if m["diversity_k"] == 0 else
         f"{m['diversity_entropy']:.3f} (of {math.log(m['diversity_k']):.3f}), {m['diversity_cluster_size']:.3g}"),
    ]
    out = ['<h2 id="grasp-metrics">Grasp metrics</h2>',
           "<p>The field's metrics of each set of grasps (SD: PyBullet, the hand static, the object its CoACD "
           "hulls, 35 steps of 1/240 s; IV's voxel protocol counts the object's surface voxels inside the hand, "
           "a biased measure printed beside the exact volume).</p>",
           '<table id="grasp-metrics-table"><tr><th></th>' + "".join(f"<th>{esc(n)}</th>" for n in names) + "</tr>"]
    for label, cell in rows:
        out.append(f"<tr><th>{esc(label)}</th>"
                   + "".join(f'<td class="num">{cell(sets[n])}</td>' for n in names) + "</tr>")
    out.append("</table>")
    out.append('<script type="application/json" id="grasp-metrics-data">'
               + esc(json.dumps(sets, sort_keys=True, default=str)) + "</script>")
    published = first.get("published_sd_cm") or {}
    if published:
        out.append("<p>Published SD (cm, mean &plusmn; std): "
                   + "; ".join(f"{esc(k)} {v[0]:g} &plusmn; {v[1]:g}" for k, v in published.items()) + ".</p>")
    return out


def penetration_sweep_section(sets: dict[str, list[tuple[float, dict]]], png: bytes) -> list[str]:
    """The penetration-weight sweep (``optimise.w_pene_sweep``): SD beside PD and IV of
    each method at each weight (name -> (weight, summary) pairs), its figure and table."""
    low = next((s.get("low_pd_cm") for points in sets.values() for _, s in points if "low_pd_cm" in s), 0.5)
    out = ['<h2 id="penetration-sweep">SD at equal penetration: the penetration weight swept</h2>',
           "<p>Each method optimised again at each penetration weight w_pene: a grasp can hold by sinking "
           "into the object, so methods compare where their penetration (PD, IV) is the same, along these "
           "curves, not at one weight.</p>",
           figure(png, "SD against PD and IV", "SD against PD (left) and IV (right), mean &plusmn; std, each "
                  "point one penetration weight (labelled).", "penetration-sweep-figure"),
           '<table id="penetration-sweep-table"><tr><th>method</th><th>w_pene</th><th>SD, cm</th>'
           f"<th>SD under {low:g} cm PD (share), cm</th><th>PD, cm</th><th>IV, cm^3</th></tr>"]
    for name, points in sets.items():
        for w, m in sorted(points, key=lambda p: p[0]):
            low_sd = "n/a" if "sd_cm_low_pd" not in m else f"{_pm(m['sd_cm_low_pd'])} ({_share(m['low_pd_share'])})"
            out.append(f"<tr><th>{esc(name)}</th><td class=\"num\">{w:g}</td><td class=\"num\">{_pm(m['sd_cm'])}</td>"
                       f"<td class=\"num\">{low_sd}</td><td class=\"num\">{_pm(m['pd_cm'])}</td>"
                       f"<td class=\"num\">{_pm(m['iv_cm3'])}</td></tr>")
    out.append("</table>")
    return out


def _head(title: str | None, labels_dir: str, scenes_dir: str, version: str) -> list[str]:
    """The page's head (title, style) and its heading, with the folders it was made from."""
    return [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{esc(title or 'forcelabel label report')}: {esc(labels_dir)}</title>",
        f"<style>{CSS}</style></head><body>",
        f"<h1>{esc(title or 'forcelabel label report')}</h1>",
        f'<p class="muted">labels <code>{esc(labels_dir)}</code>, scenes <code>{esc(scenes_dir)}</code>; '
        f"forcelabel {esc(version)}. The figures follow the technical appendix of <i>Force-Aware 3D Contact "
        "Modeling for Stable Grasp Generation</i> (docs/method.md 6).</p>",
    ]


def _no_labels(s: dict) -> list[str]:
    """The warning of a shard folder with no labelled sample (none where there is one)."""
    if s["n_labelled"]:
        return []
    why = "the shard folder holds no samples" if s["n_samples"] == 0 else f"all {s['n_samples']} samples failed"
    return [
        f'<p class="warn" id="no-labels" data-value="true"><b>No labelled samples</b>: {esc(why)}. '
        "There are no displacements or forces to draw; the failures are listed below.</p>"
    ]


def _summary_rows(s: dict) -> list[tuple[str, str]]:
    """The summary table's rows, (heading, cell HTML): counts, shares, displacements,
    the free fall, contacts, damping ratios at the range's edge, flagged labels and the
    part with the largest mean force."""
    return [
        ("samples", value("n-samples", s["n_samples"], str(s["n_samples"]))),
        ("labelled", value("n-labelled", s["n_labelled"], str(s["n_labelled"]))),
        ("failed", value("n-failed", s["n_failed"], str(s["n_failed"]))),
        (
            f"stable (displacement &lt; {s['d_th_cm']:g} cm), of labelled",
            value("n-stable", s["n_stable"], str(s["n_stable"])) + " ("
            + value("stable-share", s["stable_share"], percent(s["stable_share"])) + ")",
        ),
        (
            f"first displacement bin (&lt; {s['bin_width_cm']:g} cm), of labelled",
            value("n-first-bin", s["n_first_bin"], str(s["n_first_bin"])) + " ("
            + value("first-bin-share", s["first_bin_share"], percent(s["first_bin_share"])) + ")"
            + f' <span class="muted">bins of {value("bin-width-cm", s["bin_width_cm"], format(s["bin_width_cm"], "g"))}'
            f' cm up to {s["max_displacement_cm"]:g} cm</span>',
        ),
        (
            "median final displacement",
            value("median-displacement-cm", s["median_displacement_cm"],
                  "n/a" if s["median_displacement_cm"] is None else f"{s['median_displacement_cm']:.2f}") + " cm",
        ),
        (
            "second peak (fullest bin after the first)",
            value("second-peak-cm", s["second_peak_bin_cm"],
                  "none" if s["second_peak_bin_cm"] is None
                  else f"{s['second_peak_bin_cm'][0]:g}-{s['second_peak_bin_cm'][1]:g} cm "
                       f"({s['second_peak_count']} samples)")
            + (
                "" if s["median_beyond_first_bin_cm"] is None
                else "; median beyond the first bin "
                + value("median-beyond-first-bin-cm", s["median_beyond_first_bin_cm"],
                        f"{s['median_beyond_first_bin_cm']:.1f}") + " cm"
            ),
        ),
        (
            "free fall in the simulated time (object not held)",
            value("free-fall-cm", s["free_fall_cm"], f"{s['free_fall_cm']:.1f}") + " cm"
            + f' <span class="muted">(undamped: {s["undamped_fall_cm"]:.1f} cm)</span>',
        ),
        ("contact labels", value("n-contacts", s["n_contacts"], str(s["n_contacts"]))),
        (
            "damping ratio at the edge of the searched range (the optimum may lie beyond it)",
            value("n-dampratio-at-edge", s["n_dampratio_at_edge"], str(s["n_dampratio_at_edge"]))
            + f' <span class="muted">({s["n_dampratio_at_top"]} at the top, '
            f'{s["n_dampratio_at_edge"] - s["n_dampratio_at_top"]} at the bottom)</span>',
        ),
        (
            "labels the sanity checks flag (training leaves them out: train.drop_flagged)",
            value("n-flagged", s["n_flagged"], str(s["n_flagged"]))
            + (
                ' <span class="muted">(' + ", ".join(f"{esc(k)} {v}" for k, v in s["flags"].items()) + "; "
                + value("flagged-samples", [f["sample_id"] for f in s["flagged_samples"]],
                        ", ".join(f["sample_id"] for f in s["flagged_samples"]))
                + ")</span>"
                if s["n_flagged"] else ""
            ),
        ),
        (
            "part with the largest mean normal force",
            value("largest-mean-part", s["largest_mean_part"], s["largest_mean_part"] or "n/a")
            + (
                "" if s["largest_mean_force_n"] is None
                else ", " + value("largest-mean-force-n", s["largest_mean_force_n"],
                                  f"{s['largest_mean_force_n']:.3g}") + " N"
            ),
        ),
    ]


def _summary(s: dict) -> list[str]:
    """The summary section: a table of :func:`_summary_rows`, then the grasp kinds'
    (:func:`_kind_table`)."""
    return ["<h2>Summary</h2><table>", *(f"<tr><th>{k}</th><td>{v}</td></tr>" for k, v in _summary_rows(s)), "</table>",
            *_kind_table(s["kinds"])]


def _kind_table(kinds: Sequence[dict]) -> list[str]:
    """Labelled, stable and flagged samples per grasp kind (the planned datasets'); none
    where the sample ids name no kind."""
    if not kinds:
        return []
    out = ["<h3>By grasp kind</h3>", '<table id="kind-table"><tr><th>kind</th><th>labelled</th><th>stable</th>'
           "<th>flagged</th></tr>"]
    for k in kinds:
        out.append(f'<tr data-kind="{esc(k["kind"])}"><td>{esc(k["kind"])}</td><td class="num">{k["n"]}</td>'
                   f'<td class="num">{k["n_stable"]} ({percent(k["stable_share"])})</td>'
                   f'<td class="num">{k["n_flagged"]}</td></tr>')
    out.append("</table>")
    return out


def _part_table(parts: Sequence[dict]) -> list[str]:
    """The table of contacts and normal forces (N) per hand part."""
    def num(x):
        return "" if x is None else f"{x:.3g}"

    out = ['<table id="part-table"><tr><th>part</th><th>contacts</th><th>mean (N)</th>'
           "<th>median (N)</th><th>max (N)</th></tr>"]
    for p in parts:
        out.append(
            f'<tr data-part="{esc(p["part_name"])}"><td>{esc(p["part_name"])}</td><td class="num">{p["n"]}</td>'
            f'<td class="num">{num(p["mean_n"])}</td><td class="num">{num(p["median_n"])}</td>'
            f'<td class="num">{num(p["max_n"])}</td></tr>'
        )
    out.append("</table>")
    return out


def _statistics_figures(s: dict, figures: dict[str, bytes], captions: dict[str, str]) -> list[str]:
    """The sections of the final displacements (Fig. 5), the normal forces (Fig. 3) and
    the normal force per hand part (Fig. 2, with its table)."""
    return [
        "<h2>Final displacements (Fig. 5)</h2>",
        figure(figures["displacement_histogram"], "histogram of final displacements",
               captions["displacement_histogram"], "fig-displacement"),
        "<h2>Normal forces (Fig. 3)</h2>",
        figure(figures["normal_force_density"], "density of normal forces",
               captions["normal_force_density"], "fig-force-density"),
        "<h2>Normal force per hand part (Fig. 2)</h2>",
        figure(figures["part_forces"], "violins of normal force per hand part",
               captions["part_forces"], "fig-part-forces"),
        *_part_table(s["parts"]),
    ]


def _gallery_sample(g: dict) -> str:
    """One gallery sample: its panel, linked to the full-size one, and its caption (its
    numbers, the arrows' scale, its 3-D page and the viewer's command)."""
    cap = (
        f"<b>{esc(g['sample_id'])}</b>: displacement {g['displacement_cm']:.3g} cm, "
        f"{g['n_contacts']} contacts, r = {g['dampratio']:.3g}"
        + ("" if g["scene_found"] else " <i>(scene not found: meshes not drawn)</i>")
        + f". {esc(g['scale'])}"
        + f'<br><a href="{esc(g["page"])}">interactive 3-D view</a>; in MuJoCo\'s viewer: '
        + f'<code class="command">{esc(g["command"])}</code>'
    )
    return (
        f'<figure class="sample" data-sample="{esc(g["sample_id"])}">'
        f'<a href="{esc(g["png_path"])}">{img(g["png"], g["sample_id"])}</a>'
        f"<figcaption>{cap}</figcaption></figure>"
    )


def _gallery(gallery: Sequence[dict], caption: str) -> list[str]:
    """The gallery section (Fig. 6): its caption, then the stable and the unstable
    samples, each kind in a grid of its own."""
    out = ["<h2>Labelled samples (Fig. 6)</h2>", f"<p>{caption}</p>"]
    for kind, stable in (("Stable", True), ("Unstable", False)):
        group = [g for g in gallery if g["stable"] == stable]
        out.append(f"<h3>{kind} ({len(group)} shown)</h3>")
        if not group:
            out.append('<p class="muted">none</p>')
            continue
        out.append(f'<div class="grid" id="gallery-{kind.lower()}">')
        out += [_gallery_sample(g) for g in group]
        out.append("</div>")
    return out


def _sweeps(figures: dict[str, bytes], captions: dict[str, str]) -> list[str]:
    """The damping-ratio sweep's section."""
    return [
        "<h2>The damping-ratio sweep</h2>",
        figure(figures["sweeps"], "displacement against damping ratio", captions["sweeps"], "fig-sweeps"),
    ]


def _failures(s: dict, figures: dict[str, bytes], captions: dict[str, str]) -> list[str]:
    """The failures' section: the chart, the failures by stage and reason, the failed
    samples and the command that retries them (or that none failed)."""
    out = [
        "<h2>Failures</h2>",
        figure(figures["failures"], "failures by stage and reason", captions["failures"], "fig-failures"),
    ]
    if not s["failures"]:
        out.append('<p id="failed-samples" data-value="[]">No failed samples.</p>')
        return out
    out.append('<table id="failure-table"><tr><th>stage</th><th>reason</th><th>samples</th></tr>')
    for f in s["failures"]:
        out.append(f'<tr><td>{esc(f["stage"])}</td><td>{esc(f["reason"])}</td><td class="num">{f["count"]}</td></tr>')
    out.append("</table>")
    out.append('<p>Failed samples: <span id="failed-samples" data-value="'
               + esc(json.dumps([f["sample_id"] for f in s["failed_samples"]])) + '">'
               + ", ".join(f"<code>{esc(f['sample_id'])}</code>" for f in s["failed_samples"]) + "</span></p>")
    out.append("<p>After fixing a cause: <code>forcelabel retry --results RESULTS &amp;&amp; snakemake -j2</code> "
               "retries them alone.</p>")
    return out


def page(
    stats: dict,
    labels_dir: str,
    scenes_dir: str,
    figures: dict[str, bytes],
    captions: dict[str, str],
    gallery: Sequence[dict],
    version: str,
    grasp_metrics: dict[str, dict] | None = None,
    title: str | None = None,
    penetration_sweep: dict[str, list[tuple[float, dict]]] | None = None,
) -> str:
    """The page: its head, the summary, the grasp metrics (where given), the
    penetration-weight sweep (where given: :func:`penetration_sweep_section`, its figure
    ``figures["penetration_sweep"]``), the figures' sections, the gallery, the sweeps and
    the failures. ``stats``:
    :func:`forcelabel.report.data.statistics`; ``figures``: name -> PNG bytes;
    ``captions``: name -> caption HTML; ``gallery``: per sample, ``sample_id``,
    ``stable``, ``png``, ``displacement_cm``, ``n_contacts``, ``dampratio``, ``command``,
    ``scene_found``, ``scale`` (the arrows' scale in words), ``page`` and ``png_path`` (the
    3-D page and the full-size panel, relative to the page)."""
    out = [*_head(title, labels_dir, scenes_dir, version), *_no_labels(stats), *_summary(stats)]
    if grasp_metrics:
        out += metrics_section(grasp_metrics)
    if penetration_sweep:
        out += penetration_sweep_section(penetration_sweep, figures["penetration_sweep"])
    out += _statistics_figures(stats, figures, captions)
    out += _gallery(gallery, captions["gallery"])
    out += _sweeps(figures, captions)
    out += _failures(stats, figures, captions)
    out.append("</body></html>")
    return "\n".join(out) + "\n"

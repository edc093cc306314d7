"""Stage 6, the label report (rule ``report``, ``forcelabel report``): every file of the
report built from the shards (:func:`build_report`) and written (:func:`run_report`).

:func:`build_report` draws, in page order, the statistics' figures (Figs. 5, 3, 2 of
the appendix, docs/method.md 6), the gallery (Fig. 6: a panel and a 3-D page per
sample, and the panels tiled), the damping-ratio sweeps and the failures; then the
failures table, ``statistics.json`` and the page (:mod:`forcelabel.report.html`).
Each figure says so where there is nothing to draw (no samples, all failed, no
contacts). The same shards and scenes give the same bytes.
"""

from __future__ import annotations

import csv
import io
import json
import logging
from pathlib import Path

import numpy as np

from forcelabel.config import ReportSettings, Settings
from forcelabel.report.data import (
    Labels,
    bin_edges_cm,
    choose_samples,
    physics,
    read_labels,
    statistics,
)

log = logging.getLogger(__name__)

#: The figures of a report, by file stem, in page order.
FIGURES = (
    "displacement_histogram",
    "normal_force_density",
    "part_forces",
    "gallery",
    "sweeps",
    "failures",
)
PAGE = "index.html"
STATISTICS = "statistics.json"
FAILURES_TSV = "failures.tsv"
GALLERY_DIR = "gallery"


def _captions(stats: dict, report: ReportSettings, phys: dict) -> dict[str, str]:
    """The figures' captions (HTML), by figure stem."""
    w = stats["bin_width_cm"]
    return {
        "displacement_histogram": (
            f"Final displacement |p<sub>T</sub> - p<sub>0</sub>| of the object's centre of mass after "
            f"{phys['duration_s']:g} s at the chosen damping ratio, every labelled sample, {w:g} cm bins up to "
            f"{stats['max_displacement_cm']:g} cm (larger values in the last bin). The appendix finds 60-70 % in the "
            f"first bin and a second peak at about 350 cm: objects not held, falling freely; the dashed line is that "
            f"fall, {stats['free_fall_cm'] / 100:.2f} m with the free joint's damping (an undamped fall would be "
            f"{stats['undamped_fall_cm'] / 100:.2f} m)."
        ),
        "normal_force_density": (
            "Density of the normal force N<sub>j</sub> of every contact label (histogram and a Gaussian kernel "
            "density reflected at 0 N), mean and median marked."
        ),
        "part_forces": (
            "Normal force per hand part, in MANO's order (Palm, Index1-3, Middle1-3, Pinky1-3, Ring1-3, Thumb1-3; "
            "Thumb3 the thumb tip). Violins are the density, the thick line the 2nd and 3rd quartiles, the thin "
            "line the range, the white dot the mean; n under each part. On human grasps the appendix finds the "
            "thumb tip with the largest mean force and the five finger tips the top five."
        ),
        "gallery": (
            f"Samples drawn from their scenes at the label frame: hand (skin) and object (blue) hulls on a ground "
            f"grid, every contact force of the hand on the object as an arrow from its contact point coloured by "
            f"finger, gravity m g as the grey arrow at the object's centre of mass. Arrows are scaled per sample: "
            f"the largest contact force is {100 * report.arrow_size_fraction:g} % of the object's size, gravity "
            f"at the same scale but at most {100 * report.gravity_max_fraction:g} % of it (each caption gives "
            f"the scale in cm per N). Stable samples (displacement &lt; {stats['d_th_cm']:g} cm) first, unstable "
            "apart, each picked evenly over its kind's displacements. Each caption links the sample's interactive "
            "3-D view and gives the command that opens it in MuJoCo's viewer at its label frame."
        ),
        "sweeps": (
            "Final displacement against the hand's damping ratio r for a few samples: the coarse candidates "
            "(log-spaced), the fine ones (linear, around the best coarse value), the chosen r (star); x: a "
            "candidate whose simulation went unstable. Dotted: d<sub>th</sub>; dashed: the free fall."
        ),
        "failures": "Failed samples counted by stage and reason (the failed ids are listed below).",
    }


def _png_to_rgba(png: bytes) -> np.ndarray:
    """A PNG's pixels, (h, w, 4) uint8."""
    from matplotlib.image import imread

    arr = imread(io.BytesIO(png), format="png")
    if arr.dtype != np.uint8:
        arr = np.round(arr * 255).astype(np.uint8)
    return arr


def _sweep_record(labels: Labels, k: int) -> dict:
    """Sample ``k``'s sweep as :func:`forcelabel.report.figures.sweep_panels` draws it."""
    return {
        "sample_id": labels.sample_id[k],
        "coarse_r": labels.coarse_dampratios[k],
        "coarse_d": labels.coarse_displacements[k],
        "fine_r": labels.fine_dampratios[k],
        "fine_d": labels.fine_displacements[k],
        "chosen_r": float(labels.dampratio[k]),
        "chosen_d": float(labels.displacement_norm[k]),
    }


def _nothing_labelled(stats: dict) -> str:
    """Why there is nothing labelled to draw: no samples, or all of them failed."""
    return (
        "the shard folder holds no samples" if stats["n_samples"] == 0 else f"all {stats['n_samples']} samples failed"
    )


def _statistics_figures(labels: Labels, stats: dict, report: ReportSettings) -> dict[str, bytes]:
    """The PNGs of the displacement histogram (Fig. 5), the normal-force density (Fig. 3)
    and the forces per hand part (Fig. 2), by figure stem; each a message where there
    are no displacements or no contacts."""
    from forcelabel.report import figures as F

    dpi = int(report.dpi)
    none_msg = _nothing_labelled(stats)
    pngs: dict[str, bytes] = {}
    if stats["n_labelled"]:
        disp_cm = 100.0 * labels.displacement_norm[labels.labelled]
        edges = bin_edges_cm(report)
        pngs["displacement_histogram"] = F.png_bytes(F.displacement_histogram(
            disp_cm, edges, np.asarray(stats["bin_counts"]), stats["first_bin_share"],
            stats["free_fall_cm"], stats["undamped_fall_cm"]), dpi)
    else:
        pngs["displacement_histogram"] = F.png_bytes(
            F.message_figure("No labelled samples", f"No displacements to draw: {none_msg}."), dpi)
    if stats["n_contacts"]:
        pngs["normal_force_density"] = F.png_bytes(F.force_density(labels.normal_force), dpi)
        pngs["part_forces"] = F.png_bytes(F.part_violins(labels.part_id, labels.normal_force), dpi)
    else:
        why = f"No contact labels: {none_msg}." if not stats["n_labelled"] else (
            f"No contact labels: none of the {stats['n_labelled']} labelled samples "
            "touches its object at the label frame.")
        pngs["normal_force_density"] = F.png_bytes(F.message_figure("No contact labels", why), dpi)
        pngs["part_forces"] = F.png_bytes(F.message_figure("No contact labels", why), dpi)
    return pngs


def _gallery_sample(labels: Labels, k: int, scenes_dir: str | Path, phys: dict, report: ReportSettings) -> dict:
    """Sample ``k`` of the gallery: its panel (PNG) and 3-D page (HTML), drawn at one
    arrow scale from its scene folder (without meshes where MuJoCo cannot read it), and
    what the page's caption says of it."""
    from forcelabel.meshes import quat_to_matrix
    from forcelabel.report import figures as F
    from forcelabel.report import interactive
    from forcelabel.report.gallery import load_geometry, mirrored, panel_scene, sample_panel, viewer_command

    weight = float(np.linalg.norm(phys["weight_n"]))
    sid = labels.sample_id[k]
    try:
        geometry = load_geometry(Path(scenes_dir) / sid)
    except Exception as err:  # a scene MuJoCo cannot read: draw without it
        log.warning("sample %s: scene not drawn: %s", sid, err)
        geometry = None
    if geometry is not None and labels.mirrored[k]:
        geometry = mirrored(geometry)
    rot = quat_to_matrix(labels.object_quaternion[k])
    pose = (rot, rot @ labels.com_object[k] + labels.object_position[k])
    c = labels.contacts_of(sid)
    stable = bool(labels.stable[k])
    disp_cm = 100.0 * float(labels.displacement_norm[k])
    scene = panel_scene(geometry, pose, labels.point_world[c], labels.force_world[c], labels.part_id[c],
                        phys["weight_n"], report)
    heading = (f"{'stable' if stable else 'unstable'}: displacement {disp_cm:.3g} cm, {len(c)} contacts, "
               f"r = {labels.dampratio[k]:.3g}")
    command = viewer_command(scenes_dir, sid)
    png = F.png_bytes(sample_panel(scene, weight, sid, heading), int(report.dpi))
    page_3d = interactive.page(
        sid, heading + (f" ({scene.note})" if scene.note else ""),
        interactive.scene_data(scene.hand_tris, scene.object_tris, scene.point_world,
                               scene.force_world * scene.scale.m_per_n, scene.part_id,
                               np.linalg.norm(scene.force_world, axis=1), scene.com, scene.scale.gravity_m,
                               scene.ground_z, scene.grid_m),
        scene.scale.text(weight), command, int(report.view_px))
    return {
        "sample_id": sid, "stable": stable, "png": png, "displacement_cm": disp_cm,
        "n_contacts": int(len(c)), "dampratio": float(labels.dampratio[k]),
        "command": command, "scene_found": geometry is not None,
        "scale": scene.scale.text(weight), "page": f"{GALLERY_DIR}/{sid}.html", "page_html": page_3d,
        "png_path": f"{GALLERY_DIR}/{sid}.png",
    }


def _gallery(labels: Labels, scenes_dir: str | Path, stats: dict, phys: dict,
             report: ReportSettings) -> tuple[list[dict], bytes]:
    """The gallery (Fig. 6): up to ``report.gallery_size`` samples, stable first
    (:func:`forcelabel.report.data.choose_samples`), each as :func:`_gallery_sample`,
    and the PNG of their panels tiled (thumbnails ``report.gallery_thumbnail_px``
    wide), the stable above the unstable; a message where there is none."""
    from forcelabel.report import figures as F
    from forcelabel.report.gallery import thumbnail, tile

    dpi = int(report.dpi)
    stable_idx, unstable_idx = choose_samples(labels, int(report.gallery_size))
    items, panels = [], {True: [], False: []}
    for k in [*stable_idx, *unstable_idx]:
        item = _gallery_sample(labels, k, scenes_dir, phys, report)
        panels[item["stable"]].append(thumbnail(_png_to_rgba(item["png"]), int(report.gallery_thumbnail_px)))
        items.append(item)
    if items:
        n_st, n_un = stats["n_stable"], stats["n_unstable"]
        fig = tile(
            panels[True], panels[False],
            f"Stable (displacement < {stats['d_th_cm']:g} cm): {len(panels[True])} of {n_st}",
            f"Unstable: {len(panels[False])} of {n_un}", dpi=dpi)
    else:
        fig = F.message_figure("No samples to show", f"The gallery is empty: {_nothing_labelled(stats)}."
                               if not stats["n_labelled"] else "report.gallery_size is 0.")
    return items, F.png_bytes(fig, dpi)


def _sweeps(labels: Labels, stats: dict, report: ReportSettings) -> tuple[list[dict], bytes]:
    """The damping-ratio sweeps of ``report.sweep_samples`` samples (chosen as the
    gallery's) and their PNG; a message where there is none."""
    from forcelabel.report import figures as F

    sweep_st, sweep_un = choose_samples(labels, int(report.sweep_samples))
    sweeps = [_sweep_record(labels, k) for k in [*sweep_st, *sweep_un]]
    if sweeps:
        fig = F.sweep_panels(sweeps, stats["d_th_cm"], stats["free_fall_cm"])
    else:
        fig = F.message_figure("No sweeps to show", f"No sweep to draw: {_nothing_labelled(stats)}."
                               if not stats["n_labelled"] else "report.sweep_samples is 0.")
    return sweeps, F.png_bytes(fig, int(report.dpi))


def _failures_figure(stats: dict, report: ReportSettings) -> bytes:
    """The PNG of the failures counted by stage and reason; a message where none failed."""
    from forcelabel.report import figures as F

    if stats["failures"]:
        fig = F.failures_chart(stats["failures"])
    else:
        fig = F.message_figure(
            "No failed samples",
            f"All {stats['n_samples']} samples were labelled." if stats["n_samples"]
            else "The shard folder holds no samples.")
    return F.png_bytes(fig, int(report.dpi))


def _failures_tsv(stats: dict) -> bytes:
    """``failures.tsv``: each failed sample's id, stage and reason, a row each."""
    buf = io.StringIO()
    writer = csv.writer(buf, delimiter="\t", lineterminator="\n")
    writer.writerow(["sample_id", "failed_stage", "failed_reason"])
    for f in stats["failed_samples"]:
        writer.writerow([f["sample_id"], f["stage"] or "", f["reason"] or ""])
    return buf.getvalue().encode()


def _statistics_json(stats: dict, gallery: list[dict], sweeps: list[dict], report: ReportSettings,
                     grasp_metrics: dict[str, dict] | None) -> bytes:
    """``statistics.json``: the statistics, the samples shown, the ``report`` settings
    (plain data) and the grasp-metrics summaries, as sorted JSON."""
    public = {**stats, "gallery_samples": [g["sample_id"] for g in gallery],
              "sweep_samples": [s["sample_id"] for s in sweeps], "settings": report.as_dict()}
    if grasp_metrics:
        public["grasp_metrics"] = grasp_metrics
    return (json.dumps(public, indent=1, sort_keys=True) + "\n").encode()


def build_report(
    labels: Labels, scenes_dir: str | Path, settings: Settings, labels_name: str = "",
    grasp_metrics: dict[str, dict] | None = None,
    title: str | None = None,
    penetration_sweep: dict[str, list[tuple[float, dict]]] | None = None,
) -> dict:
    """Every file of the report as bytes, by name relative to the report folder (pure
    but for reading the scene folders of the gallery's samples); ``penetration_sweep``:
    method name -> (penetration weight, grasp-metrics summary) pairs, drawn as SD
    against PD and IV (``penetration_sweep.png``). Reads ``report``, and
    ``world``, ``scene``, ``label`` and ``decompose.object_mass_kg`` where the shards
    do not record them (:func:`forcelabel.report.data.physics`)."""
    from forcelabel.report import html
    from forcelabel.version import __version__

    report = settings.report
    phys = physics(settings.world, settings.scene, settings.label, settings.decompose.object_mass_kg, labels)
    stats = statistics(labels, report, phys)
    pngs = _statistics_figures(labels, stats, report)
    gallery, pngs["gallery"] = _gallery(labels, scenes_dir, stats, phys, report)
    sweeps, pngs["sweeps"] = _sweeps(labels, stats, report)
    pngs["failures"] = _failures_figure(stats, report)

    files: dict[str, bytes] = {f"{name}.png": pngs[name] for name in FIGURES}
    for item in gallery:
        files[item["png_path"]] = item["png"]
        files[item["page"]] = item["page_html"].encode()
    files[FAILURES_TSV] = _failures_tsv(stats)
    files[STATISTICS] = _statistics_json(stats, gallery, sweeps, report, grasp_metrics)
    if penetration_sweep:
        from forcelabel.report import figures as F

        pngs["penetration_sweep"] = F.png_bytes(F.penetration_sweep(penetration_sweep), int(report.dpi))
        files["penetration_sweep.png"] = pngs["penetration_sweep"]
    files[PAGE] = html.page(
        stats, labels_name, str(scenes_dir), pngs, _captions(stats, report, phys), gallery, __version__,
        grasp_metrics, title, penetration_sweep,
    ).encode()
    return files


def run_report(
    labels_dir: str | Path,
    out_dir: str | Path,
    scenes_dir: str | Path | None = None,
    settings: Settings | None = None,
    metrics: dict[str, str | Path] | None = None,
    title: str | None = None,
    penetration_sweep: dict[str, dict[float, str | Path]] | None = None,
) -> Path:
    """Write the report of ``labels_dir``'s shards into ``out_dir``; return its page.

    ``scenes_dir`` holds the samples' scene folders (default: ``scenes/`` beside
    ``labels_dir``, as in a run's results); ``settings`` the validated configuration
    (None: the method's values, :func:`forcelabel.config.default_settings`). Raises
    :class:`~forcelabel.report.data.ReportError` where ``labels_dir`` holds no
    ``samples/`` folder. ``metrics``: set name -> the grasp-metrics summary (JSON) of
    that set, shown side by side. ``penetration_sweep``: method name -> penetration
    weight -> the summary (JSON) of its grasps at that weight, drawn as curves. Stale
    gallery images in ``out_dir`` are removed.
    """
    from forcelabel.config import default_settings
    from forcelabel.files import write_bytes_atomic

    labels_dir, out_dir = Path(labels_dir), Path(out_dir)
    scenes_dir = Path(scenes_dir) if scenes_dir is not None else labels_dir.parent / "scenes"
    settings = settings if settings is not None else default_settings()
    labels = read_labels(labels_dir)
    log.info("report of %d samples from %s", len(labels.sample_id), labels_dir)
    grasp_metrics = {name: json.loads(Path(path).read_text()) for name, path in (metrics or {}).items()}
    sweep = {name: [(float(w), json.loads(Path(path).read_text())) for w, path in sorted(points.items())]
             for name, points in (penetration_sweep or {}).items()}
    files = build_report(labels, scenes_dir, settings, str(labels_dir), grasp_metrics or None, title, sweep or None)
    (out_dir / GALLERY_DIR).mkdir(parents=True, exist_ok=True)
    for stale in sorted([*(out_dir / GALLERY_DIR).glob("*.png"), *(out_dir / GALLERY_DIR).glob("*.html")]):
        if f"{GALLERY_DIR}/{stale.name}" not in files:
            stale.unlink()
    for name, data in files.items():
        write_bytes_atomic(out_dir / name, data)
    return out_dir / PAGE

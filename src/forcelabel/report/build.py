"""The label report: the appendix's figures (docs/method.md 6) drawn from the shards.

:func:`run_report` reads a shard folder (``labels/samples/``, ``labels/contacts/``)
and writes into ``out_dir``:

- ``displacement_histogram.png``  Fig. 5: final displacements, the first bin's share
  and the free-fall distance marked;
- ``normal_force_density.png``    Fig. 3: the density of all labelled normal forces;
- ``part_forces.png``             Fig. 2: a violin of normal forces per hand part;
- ``gallery.png`` and ``gallery/<sample>.png``  Fig. 6: samples drawn with their
  contact forces and gravity, stable and unstable apart; ``gallery/<sample>.html``
  an interactive 3-D view of each (:mod:`forcelabel.report.interactive`);
- ``sweeps.png``                  the damping-ratio sweep of a few samples;
- ``failures.png``, ``failures.tsv``  failures by stage and reason, the failed ids;
- ``statistics.json``             every number the page prints;
- ``index.html``                  one self-contained page with all of it.

``forcelabel view SAMPLE`` (:mod:`forcelabel.report.view`) opens a sample's scene in
MuJoCo's viewer at its label frame; the gallery's captions print that command.

Drawing is matplotlib's Agg backend (software: no display, no GPU, no system
library beyond what pip installs), see :mod:`forcelabel.report.figures`; the
gallery's meshes come from each sample's scene folder, see
:mod:`forcelabel.report.gallery`. A shard folder with no labelled samples gives a
report that says so. The same shards and scenes give the same bytes.
"""

from __future__ import annotations

import csv
import io
import json
import logging
from pathlib import Path

import numpy as np

from forcelabel.report.data import (
    Labels,
    ReportError,
    bin_edges_cm,
    choose_samples,
    labels_from_tables,
    physics,
    read_labels,
    report_settings,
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


def _captions(stats: dict, settings: dict, phys: dict) -> dict[str, str]:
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
            f"the largest contact force is {100 * settings['arrow_size_fraction']:g} % of the object's size, gravity "
            f"at the same scale but at most {100 * settings['gravity_max_fraction']:g} % of it (each caption gives "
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
    from matplotlib.image import imread

    arr = imread(io.BytesIO(png), format="png")
    if arr.dtype != np.uint8:
        arr = np.round(arr * 255).astype(np.uint8)
    return arr


def _sweep_record(labels: Labels, k: int) -> dict:
    return {
        "sample_id": labels.sample_id[k],
        "coarse_r": labels.coarse_dampratios[k],
        "coarse_d": labels.coarse_displacements[k],
        "fine_r": labels.fine_dampratios[k],
        "fine_d": labels.fine_displacements[k],
        "chosen_r": float(labels.dampratio[k]),
        "chosen_d": float(labels.displacement_norm[k]),
    }


def build_report(
    labels: Labels, scenes_dir: str | Path, config: dict, labels_name: str = "",
    grasp_metrics: dict[str, dict] | None = None,
    title: str | None = None,
) -> dict:
    """Every file of the report as bytes, by name relative to the report folder (pure
    but for reading the scene folders of the gallery's samples)."""
    from forcelabel.version import __version__
    from forcelabel.meshes import quat_to_matrix
    from forcelabel.report import figures as F
    from forcelabel.report import html, interactive
    from forcelabel.report.gallery import (
        load_geometry,
        mirrored,
        panel_scene,
        sample_panel,
        thumbnail,
        tile,
        viewer_command,
    )

    settings = report_settings(config)
    dpi = int(settings["dpi"])
    phys = physics(config, labels)
    stats = statistics(labels, settings, phys)
    captions = _captions(stats, settings, phys)
    labelled = labels.labelled
    none_msg = (
        "the shard folder holds no samples" if stats["n_samples"] == 0 else f"all {stats['n_samples']} samples failed"
    )
    pngs: dict[str, bytes] = {}

    def put(name: str, fig) -> None:
        pngs[name] = F.png_bytes(fig, dpi)

    if stats["n_labelled"]:
        disp_cm = 100.0 * labels.displacement_norm[labelled]
        edges = bin_edges_cm(settings)
        put("displacement_histogram", F.displacement_histogram(
            disp_cm, edges, np.asarray(stats["bin_counts"]), stats["first_bin_share"],
            stats["free_fall_cm"], stats["undamped_fall_cm"]))
    else:
        put("displacement_histogram", F.message_figure("No labelled samples", f"No displacements to draw: {none_msg}."))
    if stats["n_contacts"]:
        put("normal_force_density", F.force_density(labels.normal_force))
        put("part_forces", F.part_violins(labels.part_id, labels.normal_force))
    else:
        why = f"No contact labels: {none_msg}." if not stats["n_labelled"] else (
            f"No contact labels: none of the {stats['n_labelled']} labelled samples touches its object at the label frame.")
        put("normal_force_density", F.message_figure("No contact labels", why))
        put("part_forces", F.message_figure("No contact labels", why))

    # the gallery: a static panel and a 3-D page per sample, one arrow scale for both
    stable_idx, unstable_idx = choose_samples(labels, int(settings["gallery_size"]))
    gallery_items, panels = [], {True: [], False: []}
    weight = float(np.linalg.norm(phys["weight_n"]))
    for k in [*stable_idx, *unstable_idx]:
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
                            phys["weight_n"], settings)
        heading = (f"{'stable' if stable else 'unstable'}: displacement {disp_cm:.3g} cm, {len(c)} contacts, "
                   f"r = {labels.dampratio[k]:.3g}")
        command = viewer_command(scenes_dir, sid)
        png = F.png_bytes(sample_panel(scene, weight, sid, heading), dpi)
        pngs[f"{GALLERY_DIR}/{sid}"] = png
        panels[stable].append(thumbnail(_png_to_rgba(png), int(settings["gallery_thumbnail_px"])))
        page_3d = interactive.page(
            sid, heading + (f" ({scene.note})" if scene.note else ""),
            interactive.scene_data(scene.hand_tris, scene.object_tris, scene.point_world,
                                   scene.force_world * scene.scale.m_per_n, scene.part_id,
                                   np.linalg.norm(scene.force_world, axis=1), scene.com, scene.scale.gravity_m,
                                   scene.ground_z, scene.grid_m),
            scene.scale.text(weight), command, int(settings["view_px"]))
        gallery_items.append({
            "sample_id": sid, "stable": stable, "png": png, "displacement_cm": disp_cm,
            "n_contacts": int(len(c)), "dampratio": float(labels.dampratio[k]),
            "command": command, "scene_found": geometry is not None,
            "scale": scene.scale.text(weight), "page": f"{GALLERY_DIR}/{sid}.html", "page_html": page_3d,
            "png_path": f"{GALLERY_DIR}/{sid}.png",
        })
    if gallery_items:
        n_st, n_un = stats["n_stable"], stats["n_unstable"]
        put("gallery", tile(
            panels[True], panels[False],
            f"Stable (displacement < {stats['d_th_cm']:g} cm): {len(panels[True])} of {n_st}",
            f"Unstable: {len(panels[False])} of {n_un}", dpi=dpi))
    else:
        put("gallery", F.message_figure("No samples to show", f"The gallery is empty: {none_msg}."
                                        if not stats["n_labelled"] else "report.gallery_size is 0."))

    sweep_st, sweep_un = choose_samples(labels, int(settings["sweep_samples"]))
    sweeps = [_sweep_record(labels, k) for k in [*sweep_st, *sweep_un]]
    if sweeps:
        put("sweeps", F.sweep_panels(sweeps, stats["d_th_cm"], stats["free_fall_cm"]))
    else:
        put("sweeps", F.message_figure("No sweeps to show", f"No sweep to draw: {none_msg}."
                                       if not stats["n_labelled"] else "report.sweep_samples is 0."))

    if stats["failures"]:
        put("failures", F.failures_chart(stats["failures"]))
    else:
        put("failures", F.message_figure(
            "No failed samples",
            f"All {stats['n_samples']} samples were labelled." if stats["n_samples"] else "The shard folder holds no samples."))

    files: dict[str, bytes] = {f"{name}.png": pngs[name] for name in FIGURES}
    for item in gallery_items:
        files[f"{GALLERY_DIR}/{item['sample_id']}.png"] = item["png"]
        files[item["page"]] = item["page_html"].encode()
    buf = io.StringIO()
    writer = csv.writer(buf, delimiter="\t", lineterminator="\n")
    writer.writerow(["sample_id", "failed_stage", "failed_reason"])
    for f in stats["failed_samples"]:
        writer.writerow([f["sample_id"], f["stage"] or "", f["reason"] or ""])
    files[FAILURES_TSV] = buf.getvalue().encode()
    public = {**stats, "gallery_samples": [g["sample_id"] for g in gallery_items],
              "sweep_samples": [s["sample_id"] for s in sweeps], "settings": settings}
    if grasp_metrics:
        public["grasp_metrics"] = grasp_metrics
    files[STATISTICS] = (json.dumps(public, indent=1, sort_keys=True) + "\n").encode()
    files[PAGE] = html.page(
        stats, labels_name, str(scenes_dir), pngs, captions, gallery_items, __version__, settings, grasp_metrics,
        title,
    ).encode()
    return files


def run_report(
    labels_dir: str | Path,
    out_dir: str | Path,
    scenes_dir: str | Path | None = None,
    config: dict | None = None,
    metrics: dict[str, str | Path] | None = None,
    title: str | None = None,
) -> Path:
    """Write the report of ``labels_dir``'s shards into ``out_dir``; return its page.

    ``scenes_dir`` holds the samples' scene folders (default: ``scenes/`` beside
    ``labels_dir``, as in a run's results); ``config`` the validated configuration
    (default: the method's values). Raises :class:`ReportError` where ``labels_dir``
    holds no ``samples/`` folder. ``metrics``: set name -> the grasp-metrics summary
    (JSON) of that set, shown side by side. Stale gallery images in ``out_dir`` are
    removed.
    """
    from forcelabel.config import default_config
    from forcelabel.files import write_bytes_atomic

    labels_dir, out_dir = Path(labels_dir), Path(out_dir)
    scenes_dir = Path(scenes_dir) if scenes_dir is not None else labels_dir.parent / "scenes"
    config = config if config is not None else default_config()
    labels = read_labels(labels_dir)
    log.info("report of %d samples from %s", len(labels.sample_id), labels_dir)
    grasp_metrics = {name: json.loads(Path(path).read_text()) for name, path in (metrics or {}).items()}
    files = build_report(labels, scenes_dir, config, str(labels_dir), grasp_metrics or None, title)
    (out_dir / GALLERY_DIR).mkdir(parents=True, exist_ok=True)
    for stale in sorted([*(out_dir / GALLERY_DIR).glob("*.png"), *(out_dir / GALLERY_DIR).glob("*.html")]):
        if f"{GALLERY_DIR}/{stale.name}" not in files:
            stale.unlink()
    for name, data in files.items():
        write_bytes_atomic(out_dir / name, data)
    return out_dir / PAGE


__all__ = [
    "FIGURES",
    "ReportError",
    "build_report",
    "labels_from_tables",
    "read_labels",
    "run_report",
]

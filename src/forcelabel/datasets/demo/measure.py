"""What the demo's grasps do, per grasp kind: the table of docs/datasets.md ("The demo's
grasps, by kind").

``python -m forcelabel.datasets.demo.measure RESULTS`` prints it for a labelled demo
(``snakemake -j2`` writes ``RESULTS/demo/``, ``RESULTS/labels/``). The numbers are
defined once, in :func:`demo_table` (pure: columns in, numbers out):

- *fingers in contact*: the mean number of the five fingers (thumb, index, middle,
  ring, pinky; the palm is no finger) with at least one contact of positive normal
  force at the label frame;
- *thumb-index tip distance*: the distance (mm) between the thumb's and the index
  finger's tip points in the planned hand (:func:`tip_distance_m`), mean and median;
- *stable share*: stable labelled samples over labelled samples (``stable``);
- *first-bin share* (whole demo): labelled samples whose displacement is under one
  histogram bin (``report.bin_width_cm``) over labelled samples;
- *part with the largest mean force*: the hand part whose contacts have the largest
  mean normal force (N), over every contact of the labelled samples, and again over
  those the label-sanity checks do not flag (``flagged``: one hand jammed into an
  object's hulls can give kilonewtons and outweigh all the others).

A sample's kind is the last ``_``-field of its id (``demo_007_bottle_power``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from forcelabel.config import Settings
from forcelabel.datasets.demo import KINDS, grasp_kind
from forcelabel.hand.parts import FINGERS, PARENTS, PART_NAMES

_FINGER_OF_PART = {part: name for name, chain in FINGERS.items() for part in chain}


def tip_point(vertices: np.ndarray, part_labels: np.ndarray, distal: int) -> np.ndarray:
    """The tip point (3,) m of a finger: the vertex of its distal part ``distal`` that
    lies farthest from the centroid of the part before it (its middle phalanx).

    Args:
        vertices: (V, 3) m, the posed hand; part_labels: (V,) int, MANO order.
    """
    parent = vertices[part_labels == PARENTS[distal]].mean(axis=0)
    distal_verts = vertices[part_labels == distal]
    return distal_verts[np.argmax(np.linalg.norm(distal_verts - parent, axis=1))]


def tip_distance_m(vertices: np.ndarray, part_labels: np.ndarray) -> float:
    """Distance (m) between the thumb's tip point (part 15) and the index's (part 3).

    Args:
        vertices: (V, 3) m, the posed hand; part_labels: (V,) int, MANO order.
    """
    return float(np.linalg.norm(tip_point(vertices, part_labels, 15) - tip_point(vertices, part_labels, 3)))


def demo_table(samples: dict[str, list], contacts: dict[str, list], tip_m: dict[str, float],
               bin_width_m: float) -> dict:
    """The per-kind and whole-demo figures (see the module docstring).

    Args:
        samples: the samples table as columns (``sample_id``, ``status``, ``stable``,
            ``displacement_norm`` m, optionally ``flagged``).
        contacts: the contacts table as columns (``sample_id``, ``part_id``,
            ``normal_force`` N).
        tip_m: thumb-index tip distance (m) by sample id (:func:`tip_distance_m`).
        bin_width_m: the displacement histogram's bin width, m.

    Returns:
        ``{"kinds": {kind: {"n", "fingers_in_contact", "tip_mm_mean", "tip_mm_median",
        "stable_share"}}, "all": {"n", "stable_share", "first_bin_share",
        "largest_mean_part", "largest_mean_force_n", "n_flagged",
        "largest_mean_part_unflagged", "largest_mean_force_n_unflagged"}}``; shares in
        [0, 1], None where there is nothing to average.
    """
    labelled = [k for k, s in enumerate(samples["status"]) if s == "labelled"]
    ids = [samples["sample_id"][k] for k in labelled]
    fingers: dict[str, set[str]] = {sid: set() for sid in ids}
    force_by_part: dict[int, list[float]] = {}
    unflagged_by_part: dict[int, list[float]] = {}
    flagged = {samples["sample_id"][k] for k in labelled if samples.get("flagged", [False] * len(samples["status"]))[k]}
    wanted = set(ids)
    for sid, part, force in zip(contacts["sample_id"], contacts["part_id"], contacts["normal_force"]):
        if sid not in wanted:
            continue
        force_by_part.setdefault(int(part), []).append(float(force))
        if sid not in flagged:
            unflagged_by_part.setdefault(int(part), []).append(float(force))
        if force > 0 and int(part) in _FINGER_OF_PART:
            fingers[sid].add(_FINGER_OF_PART[int(part)])
    stable = {samples["sample_id"][k]: bool(samples["stable"][k]) for k in labelled}
    disp = np.array([samples["displacement_norm"][k] for k in labelled], dtype=np.float64)

    def share(values) -> float | None:
        values = list(values)
        return float(np.mean(values)) if values else None

    kinds = {}
    for kind in KINDS:
        mine = [sid for sid in ids if grasp_kind(sid) == kind]
        tips = np.array([1000.0 * tip_m[sid] for sid in mine if sid in tip_m])
        kinds[kind] = {
            "n": len(mine),
            "fingers_in_contact": share(len(fingers[sid]) for sid in mine),
            "tip_mm_mean": float(tips.mean()) if tips.size else None,
            "tip_mm_median": float(np.median(tips)) if tips.size else None,
            "stable_share": share(stable[sid] for sid in mine),
        }
    whole = {
        "n": len(ids),
        "stable_share": share(stable.values()),
        "first_bin_share": float((disp < bin_width_m).mean()) if disp.size else None,
        "n_flagged": len(flagged),
    }
    for suffix, by_part in (("", force_by_part), ("_unflagged", unflagged_by_part)):
        means = {part: float(np.mean(f)) for part, f in by_part.items()}
        top = max(means, key=lambda p: (means[p], -p)) if means else None
        whole["largest_mean_part" + suffix] = PART_NAMES[top] if top is not None else None
        whole["largest_mean_force_n" + suffix] = means[top] if top is not None else None
    return {"kinds": kinds, "all": whole}


def format_table(table: dict) -> str:
    """The figures of :func:`demo_table` as a Markdown table (one row per kind)."""

    def num(x, fmt):
        return "n/a" if x is None else format(x, fmt)

    lines = ["| kind | grasps | fingers in contact (of 5) | thumb-index tip distance, mean / median (mm) | stable |",
             "|---|---|---|---|---|"]
    for kind, row in table["kinds"].items():
        lines.append(
            f"| {kind} | {row['n']} | {num(row['fingers_in_contact'], '.2f')} | "
            f"{num(row['tip_mm_mean'], '.1f')} / {num(row['tip_mm_median'], '.1f')} | "
            f"{num(None if row['stable_share'] is None else 100 * row['stable_share'], '.1f')} % |"
        )
    a = table["all"]
    lines.append(
        f"| all | {a['n']} | | | {num(None if a['stable_share'] is None else 100 * a['stable_share'], '.1f')} % "
        f"(first bin {num(None if a['first_bin_share'] is None else 100 * a['first_bin_share'], '.1f')} %); "
        f"largest mean force: {a['largest_mean_part']}, {num(a['largest_mean_force_n'], '.3g')} N; "
        f"without the {a['n_flagged']} flagged: {a['largest_mean_part_unflagged']}, "
        f"{num(a['largest_mean_force_n_unflagged'], '.3g')} N |"
    )
    return "\n".join(lines) + "\n"


def measure_results(results: str | Path, settings: Settings) -> dict:
    """:func:`demo_table` of a labelled demo in ``results`` (its ``demo/hands/`` and
    ``labels/``), with the histogram bin ``report.bin_width_cm``."""
    import pyarrow.dataset as ds

    from forcelabel.meshes import read_labels, read_mesh

    results = Path(results)
    samples = ds.dataset(results / "labels" / "samples").to_table(
        columns=["sample_id", "status", "stable", "displacement_norm", "flagged"]).to_pydict()
    contacts = ds.dataset(results / "labels" / "contacts").to_table(
        columns=["sample_id", "part_id", "normal_force"]).to_pydict()
    hands = results / "demo" / "hands"
    tip_m = {}
    for sid in samples["sample_id"]:
        mesh = hands / f"{sid}.ply"
        if mesh.exists():
            vertices, _ = read_mesh(mesh)
            tip_m[sid] = tip_distance_m(vertices, read_labels(hands / f"{sid}.labels.npy"))
    return demo_table(samples, contacts, tip_m, float(settings.report.bin_width_cm) / 100.0)


def main(argv: list[str] | None = None) -> int:
    """Print the demo's table for a results folder."""
    from forcelabel.config import load_settings

    parser = argparse.ArgumentParser(
        prog="python -m forcelabel.datasets.demo.measure",
        description="Per grasp kind: fingers in contact, thumb-index tip distance, stable share "
                    "(example: python -m forcelabel.datasets.demo.measure results)")
    parser.add_argument("results", help="the results folder of a labelled demo (default layout: results)")
    parser.add_argument("--configfile", default=None, help="the run's config.yaml (default: the defaults)")
    args = parser.parse_args(argv)
    if not (Path(args.results) / "labels" / "samples").is_dir():
        print(f"error: {args.results}: no labels/samples/ here (label the demo first: snakemake -j2)", file=sys.stderr)
        return 2
    sys.stdout.write(format_table(measure_results(args.results, load_settings(args.configfile))))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

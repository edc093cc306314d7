"""Stage 6, the label report: the label shards read into arrays, and the numbers the
page prints.

Everything here is pure but :func:`read_labels` (which reads a shard folder). The
numbers are defined once, in :func:`statistics`, and both the HTML page and the
tests take them from there:

- *samples*: rows of the samples table; *labelled* / *failed* by ``status``;
- *stable share*: stable labelled samples over labelled samples (``stable`` column,
  displacement_norm < label.d_th_m);
- *displacement bins*: ``report.bin_width_cm`` wide from 0 to
  ``report.max_displacement_cm`` (10 cm up to 400 cm, as the appendix's Fig. 5);
  a displacement beyond the last edge is counted in the last bin (and reported);
  the *first-bin share* is the labelled samples with displacement under one bin
  width over all labelled samples (failed samples have no displacement);
- *second peak*: the fullest bin after the first (ties: the lower bin);
- *flagged*: labelled samples whose label the sanity checks flag (``flags``,
  :mod:`forcelabel.labelling.sanity`), counted by flag;
- *free fall*: the distance the object falls in the simulated time when nothing
  holds it, x(T) = g (m/b) (T - (m/b)(1 - e^{-bT/m})) with the free joint's
  damping b and the object's mass m (docs/method.md 6: 3.61 m for 1 kg, b = 1, T = 1 s).
"""

from __future__ import annotations

import json
import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq

from forcelabel.config import LabelSettings, ReportSettings, SceneSettings, WorldSettings
from forcelabel.hand.parts import PART_NAMES
from forcelabel.labelling.shard import CONTACTS_SCHEMA, SAMPLES_SCHEMA, STATUS_LABELLED, dampratio_at_top

#: The results folder a run writes by default (config.yaml ``results``).
DEFAULT_RESULTS = "results"


class ReportError(Exception):
    """The report cannot be made (no shard folder where one was named)."""


@dataclass
class Labels:
    """The two tables of a shard folder as columns (numpy arrays, lists of str).

    Samples (one entry per row): ``sample_id``, ``object_id``, ``status``,
    ``failed_stage``, ``failed_reason`` (None where labelled), ``displacement_norm`` (m,
    NaN where failed), ``stable`` (bool, False where failed), ``dampratio`` (NaN where
    failed), ``dampratio_at_edge`` and ``mirrored`` (bool), the object's pose at the
    label frame ``object_position`` (m, (n, 3)), ``object_quaternion`` ((n, 4)) and
    ``com_object`` (m, (n, 3); NaN where failed), ``flags`` (the label-sanity flags,
    [] where none or failed), ``n_contacts`` and the sweep lists
    (``coarse_dampratios`` ...: one array per sample, empty where absent). Contacts (one entry per contact):
    ``c_sample_id``, ``part_id``, ``normal_force`` (N), ``point_world``,
    ``point_object`` (m, (n, 3)), ``force_world`` (N, (n, 3)).
    ``shard_config``: the scene/sweep/label sections the shards were made with
    (their Parquet metadata), where present.
    """

    sample_id: list[str]
    object_id: list[str]
    status: list[str]
    failed_stage: list[str | None]
    failed_reason: list[str | None]
    displacement_norm: np.ndarray
    stable: np.ndarray
    dampratio: np.ndarray
    dampratio_at_edge: np.ndarray
    mirrored: np.ndarray
    object_position: np.ndarray
    object_quaternion: np.ndarray
    com_object: np.ndarray
    n_contacts: np.ndarray
    flags: list[list[str]]
    coarse_dampratios: list[np.ndarray]
    coarse_displacements: list[np.ndarray]
    fine_dampratios: list[np.ndarray]
    fine_displacements: list[np.ndarray]
    c_sample_id: np.ndarray
    part_id: np.ndarray
    normal_force: np.ndarray
    point_world: np.ndarray
    point_object: np.ndarray
    force_world: np.ndarray
    shard_config: dict = field(default_factory=dict)

    @property
    def labelled(self) -> np.ndarray:
        """Mask of the labelled samples."""
        return np.array([s == STATUS_LABELLED for s in self.status], dtype=bool)

    def index(self, sample_id: str) -> int:
        return self.sample_id.index(sample_id)

    def contacts_of(self, sample_id: str) -> np.ndarray:
        """Indices of the contacts of one sample."""
        return np.flatnonzero(self.c_sample_id == sample_id)


def _floats(values) -> np.ndarray:
    return np.array([np.nan if v is None else float(v) for v in values], dtype=np.float64)


def _vectors(column: pa.ChunkedArray, n: int) -> np.ndarray:
    if len(column) == 0:
        return np.zeros((0, n))
    flat = column.combine_chunks().flatten()
    return np.asarray(flat.to_numpy(zero_copy_only=False), dtype=np.float64).reshape(-1, n)


def _rows(values, n: int) -> np.ndarray:
    return np.array([[np.nan] * n if v is None else v for v in values], dtype=np.float64).reshape(-1, n)


def labels_from_tables(samples: pa.Table, contacts: pa.Table, shard_config: dict | None = None) -> Labels:
    """:class:`Labels` of a samples and a contacts table (pure)."""
    s = samples.to_pydict()

    def lists(name: str) -> list[np.ndarray]:
        return [np.asarray(v if v is not None else [], dtype=np.float64) for v in s[name]]

    return Labels(
        sample_id=list(s["sample_id"]),
        object_id=list(s["object_id"]),
        status=list(s["status"]),
        failed_stage=list(s["failed_stage"]),
        failed_reason=list(s["failed_reason"]),
        displacement_norm=_floats(s["displacement_norm"]),
        stable=np.array([bool(v) for v in s["stable"]], dtype=bool),
        dampratio=_floats(s["dampratio"]),
        dampratio_at_edge=np.array([bool(v) for v in s["dampratio_at_edge"]], dtype=bool),
        mirrored=np.array([bool(v) for v in s["mirrored"]], dtype=bool),
        object_position=_rows(s["object_position"], 3),
        object_quaternion=_rows(s["object_quaternion"], 4),
        com_object=_rows(s["com_object"], 3),
        n_contacts=np.array([int(v or 0) for v in s["n_contacts"]], dtype=np.int64),
        flags=[list(v or []) for v in s.get("flags", [None] * len(s["sample_id"]))],
        coarse_dampratios=lists("coarse_dampratios"),
        coarse_displacements=lists("coarse_displacements"),
        fine_dampratios=lists("fine_dampratios"),
        fine_displacements=lists("fine_displacements"),
        c_sample_id=np.array(contacts.column("sample_id").to_pylist(), dtype=object),
        part_id=np.asarray(contacts.column("part_id").to_numpy(), dtype=np.int64),
        normal_force=np.asarray(contacts.column("normal_force").to_numpy(), dtype=np.float64),
        point_world=_vectors(contacts.column("point_world"), 3),
        point_object=_vectors(contacts.column("point_object"), 3),
        force_world=_vectors(contacts.column("force_world"), 3),
        shard_config=dict(shard_config or {}),
    )


def _shard_config(folder: Path) -> dict:
    """The config sections in the first shard's metadata (``forcelabel.<section>``)."""
    files = sorted(folder.glob("*.parquet"))
    if not files:
        return {}
    meta = pq.read_schema(files[0]).metadata or {}
    out = {}
    for key, value in meta.items():
        key = key.decode()
        if key.startswith("forcelabel.") and key not in ("forcelabel.table", "forcelabel.version"):
            try:
                out[key.removeprefix("forcelabel.")] = json.loads(value)
            except ValueError:
                pass
    return out


def read_labels(labels_dir: str | Path) -> Labels:
    """Read ``labels_dir/samples/`` and ``labels_dir/contacts/`` (Parquet datasets).

    An empty folder gives empty tables; a missing ``samples/`` folder is a
    :class:`ReportError`; a missing ``contacts/`` folder reads as no contacts.
    """
    labels_dir = Path(labels_dir)
    samples_dir, contacts_dir = labels_dir / "samples", labels_dir / "contacts"
    if not samples_dir.is_dir():
        raise ReportError(
            f"{labels_dir}: no samples/ folder of Parquet shards here "
            "(--labels names the folder that holds samples/ and contacts/)"
        )

    def read(folder: Path, schema: pa.Schema) -> pa.Table:
        if not folder.is_dir() or not any(folder.glob("*.parquet")):
            return schema.empty_table()
        return ds.dataset(folder, format="parquet", schema=schema).to_table()

    samples = read(samples_dir, SAMPLES_SCHEMA)
    contacts = read(contacts_dir, CONTACTS_SCHEMA)
    return labels_from_tables(samples, contacts, _shard_config(samples_dir))


def free_fall_m(gravity: float, mass: float, damping: float, duration: float) -> float:
    """How far a body of ``mass`` under linear ``damping`` falls from rest in ``duration``."""
    if damping <= 0:
        return 0.5 * gravity * duration**2
    tau = mass / damping
    return gravity * tau * (duration - tau * (1.0 - math.exp(-duration / tau)))


def physics(
    world: WorldSettings, scene: SceneSettings, label: LabelSettings, object_mass_kg: float,
    labels: Labels | None = None,
) -> dict:
    """The numbers the figures mark: d_th (m), free fall (m), the simulated time (s),
    g (3,) m/s^2, m g (3,) N.

    The scene and label values come from the shards' own metadata where they hold them
    (the values the labels were made with, ``labels.shard_config``), else from the
    ``scene`` and ``label`` sections; gravity from ``world``, the mass
    ``decompose.object_mass_kg`` (kg).
    """
    recorded = labels.shard_config if labels is not None else {}
    scene = {**scene.as_dict(), **recorded.get("scene", {})}
    label = {**label.as_dict(), **recorded.get("label", {})}
    g_vec = np.asarray(world.gravity_m_s2, dtype=np.float64)
    g = float(np.linalg.norm(g_vec))
    mass = float(object_mass_kg)
    return {
        "d_th_m": float(label["d_th_m"]),
        "free_fall_m": free_fall_m(g, mass, float(scene["free_joint_damping"]), float(scene["duration_s"])),
        "undamped_fall_m": 0.5 * g * float(scene["duration_s"]) ** 2,
        "duration_s": float(scene["duration_s"]),
        "gravity_m_s2": g_vec,
        "weight_n": mass * g_vec,
    }


def bin_edges_cm(report: ReportSettings) -> np.ndarray:
    """Edges of the displacement histogram, cm: 0, w, 2w, ... (w ``report.bin_width_cm``)
    up to ``report.max_displacement_cm``."""
    width = float(report.bin_width_cm)
    n = max(1, int(math.ceil(float(report.max_displacement_cm) / width - 1e-9)))
    return width * np.arange(n + 1, dtype=np.float64)


def histogram_counts(displacement_cm: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Counts per bin [e_k, e_k+1); values past the last edge count in the last bin."""
    idx = np.floor(np.asarray(displacement_cm, dtype=np.float64) / (edges[1] - edges[0])).astype(np.int64)
    idx = np.clip(idx, 0, len(edges) - 2)
    return np.bincount(idx, minlength=len(edges) - 1)


def part_stats(labels: Labels) -> list[dict]:
    """Per hand part (MANO order): name, contact count, mean / median / max normal force (N)."""
    out = []
    for part, name in enumerate(PART_NAMES):
        f = labels.normal_force[labels.part_id == part]
        out.append(
            {
                "part_id": part,
                "part_name": name,
                "n": int(f.size),
                "mean_n": float(f.mean()) if f.size else None,
                "median_n": float(np.median(f)) if f.size else None,
                "max_n": float(f.max()) if f.size else None,
            }
        )
    return out


def kind_stats(labels: Labels) -> list[dict]:
    """Labelled, stable and flagged samples of each grasp kind that ends the sample
    ids (the demo's and ``forcelabel plan``'s: power, precision, weak), in that
    order; empty where no id names a kind."""
    from forcelabel.datasets.demo import KINDS, grasp_kind

    rows = []
    for kind in KINDS:
        mine = [k for k in np.flatnonzero(labels.labelled) if grasp_kind(labels.sample_id[k]) == kind]
        if mine:
            n_stable = int(labels.stable[mine].sum())
            rows.append({"kind": kind, "n": len(mine), "n_stable": n_stable, "stable_share": n_stable / len(mine),
                         "n_flagged": sum(bool(labels.flags[k]) for k in mine)})
    return rows


def statistics(labels: Labels, report: ReportSettings, phys: dict) -> dict:
    """Every number the report prints (see the module docstring for definitions); the
    bins of ``report``, the marks of ``phys`` (:func:`physics`)."""
    labelled = labels.labelled
    n_labelled = int(labelled.sum())
    disp_cm = 100.0 * labels.displacement_norm[labelled]
    edges = bin_edges_cm(report)
    counts = histogram_counts(disp_cm, edges)
    width = float(edges[1] - edges[0])
    n_stable = int((labels.stable & labelled).sum())
    stats: dict = {
        "n_samples": len(labels.sample_id),
        "n_labelled": n_labelled,
        "n_failed": len(labels.sample_id) - n_labelled,
        "n_stable": n_stable,
        "n_unstable": n_labelled - n_stable,
        "stable_share": n_stable / n_labelled if n_labelled else None,
        "bin_width_cm": width,
        "max_displacement_cm": float(edges[-1]),
        "bin_counts": counts.tolist(),
        "n_first_bin": int((disp_cm < width).sum()),
        "first_bin_share": float((disp_cm < width).sum()) / n_labelled if n_labelled else None,
        "n_beyond_last_edge": int((disp_cm >= edges[-1]).sum()),
        "median_displacement_cm": float(np.median(disp_cm)) if n_labelled else None,
        "d_th_cm": 100.0 * phys["d_th_m"],
        "free_fall_cm": 100.0 * phys["free_fall_m"],
        "undamped_fall_cm": 100.0 * phys["undamped_fall_m"],
        "n_contacts": int(labels.normal_force.size),
        "n_dampratio_at_edge": int((labels.dampratio_at_edge & labelled).sum()),
        "n_dampratio_at_top": int(sum(
            dampratio_at_top(labels.dampratio_at_edge[k], labels.dampratio[k], labels.fine_dampratios[k])
            for k in np.flatnonzero(labelled)
        )),
    }
    flagged = [k for k in np.flatnonzero(labelled) if labels.flags[k]]
    stats["kinds"] = kind_stats(labels)
    stats["n_flagged"] = len(flagged)
    stats["flags"] = dict(sorted(Counter(f for k in flagged for f in labels.flags[k]).items()))
    stats["flagged_samples"] = [{"sample_id": labels.sample_id[k], "flags": labels.flags[k]} for k in flagged]
    rest = counts[1:]
    if rest.size and rest.max() > 0:
        k = int(np.argmax(rest)) + 1
        stats["second_peak_bin_cm"] = [float(edges[k]), float(edges[k + 1])]
        stats["second_peak_count"] = int(counts[k])
        unstable = disp_cm[disp_cm >= width]
        stats["median_beyond_first_bin_cm"] = float(np.median(unstable))
    else:
        stats["second_peak_bin_cm"] = None
        stats["second_peak_count"] = 0
        stats["median_beyond_first_bin_cm"] = None
    parts = part_stats(labels)
    stats["parts"] = parts
    with_contacts = [p for p in parts if p["n"]]
    if with_contacts:
        top = max(with_contacts, key=lambda p: p["mean_n"])  # first of equals: MANO order
        stats["largest_mean_part"] = top["part_name"]
        stats["largest_mean_force_n"] = top["mean_n"]
        ranked = sorted(with_contacts, key=lambda p: -p["mean_n"])
        stats["parts_by_mean"] = [p["part_name"] for p in ranked]
        stats["mean_normal_force_n"] = float(labels.normal_force.mean())
        stats["median_normal_force_n"] = float(np.median(labels.normal_force))
    else:
        stats["largest_mean_part"] = None
        stats["largest_mean_force_n"] = None
        stats["parts_by_mean"] = []
        stats["mean_normal_force_n"] = None
        stats["median_normal_force_n"] = None
    failed = [k for k in range(len(labels.sample_id)) if not labelled[k]]
    reasons = Counter(
        (labels.failed_stage[k] or "unknown", labels.failed_reason[k] or "no reason recorded") for k in failed
    )
    stats["failures"] = [
        {"stage": stage, "reason": reason, "count": count}
        for (stage, reason), count in sorted(reasons.items(), key=lambda kv: (-kv[1], kv[0]))
    ]
    stats["failed_samples"] = [
        {"sample_id": labels.sample_id[k], "stage": labels.failed_stage[k], "reason": labels.failed_reason[k]}
        for k in failed
    ]
    return stats


def pick_spread(order: list[int], k: int) -> list[int]:
    """``k`` entries of ``order`` spread evenly over it (its first and last included)."""
    if k <= 0 or not order:
        return []
    if k >= len(order):
        return list(order)
    idx = np.unique(np.round(np.linspace(0, len(order) - 1, k)).astype(int))
    return [order[i] for i in idx]


def choose_samples(labels: Labels, n: int) -> tuple[list[int], list[int]]:
    """Up to ``n`` labelled samples to show, as (stable, unstable) indices.

    Half of them (rounded down) unstable, as in Fig. 6, the rest stable; where one
    kind runs short the other fills in. Within a kind, samples are ordered by
    displacement (then id) and picked evenly over that order, so that the
    selection spans the range; deterministic.
    """
    labelled = labels.labelled

    def ordered(mask: np.ndarray) -> list[int]:
        idx = np.flatnonzero(mask)
        return sorted(idx.tolist(), key=lambda k: (labels.displacement_norm[k], labels.sample_id[k]))

    stable = ordered(labelled & labels.stable)
    unstable = ordered(labelled & ~labels.stable)
    n_unstable = min(len(unstable), n // 2)
    n_stable = min(len(stable), n - n_unstable)
    n_unstable = min(len(unstable), n - n_stable)
    return pick_spread(stable, n_stable), pick_spread(unstable, n_unstable)

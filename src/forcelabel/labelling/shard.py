"""Stage 5 (rule ``shard``, ``forcelabel shard``): Parquet label shards.

Two tables, each a folder of shards that reads as one dataset with
``pyarrow.dataset``, pandas, polars or duckdb:

- ``labels/samples/``: a row per manifest sample, labelled or failed;
- ``labels/contacts/``: a row per contact label of the labelled samples.

Units and meanings are embedded in the Parquet schema as field metadata (``unit``,
``description``); the table-level metadata names the table and forcelabel's version
and holds the ``scene``, ``sweep`` and ``label`` settings (sorted JSON). Shards hold
no timings and no paths of this machine, so the same input and config give the same
bytes. The run summary is :mod:`forcelabel.labelling.summary`'s.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import pyarrow as pa

from forcelabel.config import Settings
from forcelabel.failures import Failure
from forcelabel.hand.parts import PART_NAMES
from forcelabel.tables import schema_field, with_metadata, write_table

STATUS_LABELLED = "labelled"
STATUS_FAILED = "failed"


def dampratio_at_top(at_edge: bool, dampratio: float, fine_dampratios) -> bool:
    """Whether a samples-table row's damping ratio is at the top of the searched range:
    at its edge (``dampratio_at_edge``) and the greatest fine candidate (not the least)."""
    return bool(at_edge) and dampratio >= max(fine_dampratios)


def _vec(n: int) -> pa.DataType:
    return pa.list_(pa.float64(), n)


CONTACTS_SCHEMA = pa.schema(
    [
        schema_field("sample_id", pa.string(), "", "the sample (manifest sample_id)", False),
        schema_field("object_id", pa.string(), "", "the object (manifest object_id)", False),
        schema_field("side", pa.string(), "", "the hand's side in the manifest", False),
        schema_field("mirrored", pa.bool_(), "",
                     "simulated as its mirror image (a left hand); every value here is mirrored back into the "
                     "frames of the manifest", False),
        schema_field("contact_index", pa.int32(), "", "index j of the contact within its sample", False),
        schema_field("part_id", pa.int8(), "", "hand part 0..15 in MANO's order (docs/method.md 1)", False),
        schema_field("part_name", pa.string(), "", "hand part name (Palm, Index1, ..., Thumb3)", False),
        schema_field("point_world", _vec(3), "m", "contact point c_j in the world frame", False),
        schema_field("point_object", _vec(3), "m", "contact point c_j in the object's own frame", False),
        schema_field("o_local", _vec(9), "",
                     "local contact frame O_local, row-major; first row the normal, pointing from the hand "
                     "into the object", False),
        schema_field("f_local", _vec(3), "N",
                     "force of the hand on the object in O_local: normal force N_j, then the two tangential "
                     "components", False),
        schema_field("normal_force", pa.float64(), "N", "N_j = f_local[0] >= 0", False),
        schema_field("force_world", _vec(3), "N", "the same force in the world frame, O_local^T f_local", False),
        schema_field("torque_local", _vec(3), "N m",
                     "contact torque of the hand on the object in O_local: torsional, then the two rolling "
                     "components (zero with scene.condim 3)", False),
        schema_field("torque_world", _vec(3), "N m",
                     "the same torque in the world frame, O_local^T torque_local", False),
        schema_field("distance", pa.float64(), "m", "MuJoCo's signed contact distance (negative: penetration)", False),
    ]
)

SAMPLES_SCHEMA = pa.schema(
    [
        schema_field("sample_id", pa.string(), "", "the sample (manifest sample_id)", False),
        schema_field("object_id", pa.string(), "", "the object (manifest object_id)", False),
        schema_field("side", pa.string(), "", "the hand's side in the manifest", False),
        schema_field("mirrored", pa.bool_(), "",
                     "simulated as its mirror image (a left hand, simulated as a right one); its labels are "
                     "mirrored back into the frames of the manifest", False),
        schema_field("status", pa.string(), "", "'labelled' or 'failed'", False),
        schema_field("failed_stage", pa.string(), "", "the stage that failed (null if labelled)"),
        schema_field("failed_reason", pa.string(), "", "why it failed (null if labelled)"),
        schema_field("dampratio", pa.float64(), "", "the chosen damping ratio r of the hand's solref"),
        schema_field("dampratio_at_edge", pa.bool_(), "",
                     "r is the least or greatest candidate searched: the optimum may lie outside the range"),
        schema_field("displacement", _vec(3), "m", "final displacement p_T - p_0 of the object's centre of mass"),
        schema_field("displacement_norm", pa.float64(), "m", "|p_T - p_0|"),
        schema_field("label_frame", pa.int32(), "",
                     "frame index k (1..T-1) of the label: least |p_k-1 + p_k+1 - 2 p_k| under d_th; "
                     "forces of state k"),
        schema_field("label_time", pa.float64(), "s", "simulated time of the label frame"),
        schema_field("object_position", _vec(3), "m",
                     "the object's pose at the label frame: position of its own frame's origin, world frame"),
        schema_field("object_quaternion", _vec(4), "", "... and its orientation (w, x, y, z): world = R u + position"),
        schema_field("com_object", _vec(3), "m",
                     "the object's centre of mass in its own frame (its hulls', uniform density: as simulated)"),
        schema_field("stable", pa.bool_(), "", "displacement_norm < label.d_th_m"),
        schema_field("weight", pa.float64(), "", "training weight min(1, weight_scale_m / displacement_norm)"),
        schema_field("n_contacts", pa.int32(), "", "number of contact labels"),
        schema_field("penetration", pa.float64(), "m",
                     "label sanity: the deepest hand vertex inside the object mesh at the start (inside its hulls "
                     "where the mesh is not closed)"),
        schema_field("hull_penetration", pa.float64(), "m",
                     "label sanity: the deepest overlap of a hand hull and an object hull at the first frame, "
                     "as simulated"),
        schema_field("normal_force_ratio", pa.float64(), "",
                     "label sanity: the sum of the label's normal forces over the object's weight m |g|"),
        schema_field("object_size", pa.float64(), "m", "label sanity: the object mesh's largest bounding-box extent"),
        schema_field("hand_size", pa.float64(), "m", "label sanity: the hand mesh's largest bounding-box extent"),
        schema_field("flags", pa.list_(pa.string()), "",
                     "label-sanity flags (config sanity): penetration, hull_penetration, normal_force, object_scale, "
                     "hand_scale; empty: none (null if failed)"),
        schema_field("flagged", pa.bool_(), "",
                     "the sanity checks flag the label (training drops it: train.drop_flagged)"),
        schema_field("coarse_dampratios", pa.list_(pa.float64()), "", "the coarse sweep's candidates, eq. (3)"),
        schema_field("coarse_displacements", pa.list_(pa.float64()), "m", "their scores |p_T - p_0| (inf: unstable)"),
        schema_field("fine_dampratios", pa.list_(pa.float64()), "", "the fine sweep's candidates, eqs. (4)-(6)"),
        schema_field("fine_displacements", pa.list_(pa.float64()), "m", "their scores |p_T - p_0| (inf: unstable)"),
    ]
)


@dataclass
class SampleRecord:
    """What the shard needs of one sample: its manifest identity and its label file."""

    sample_id: str
    object_id: str
    side: str

    @property
    def mirrored(self) -> bool:
        """Left hands are simulated as their mirror image (docs/method.md 1)."""
        return self.side == "left"


def empty_label_row() -> dict:
    return {
        "status": STATUS_FAILED,
        "failed_stage": None,
        "failed_reason": None,
        "dampratio": None,
        "dampratio_at_edge": None,
        "displacement": None,
        "displacement_norm": None,
        "label_frame": None,
        "label_time": None,
        "object_position": None,
        "object_quaternion": None,
        "com_object": None,
        "stable": None,
        "weight": None,
        "n_contacts": 0,
        "penetration": None,
        "hull_penetration": None,
        "normal_force_ratio": None,
        "object_size": None,
        "hand_size": None,
        "flags": None,
        "flagged": None,
        "coarse_dampratios": None,
        "coarse_displacements": None,
        "fine_dampratios": None,
        "fine_displacements": None,
    }


def tables(
    samples: Sequence[SampleRecord],
    labels: Sequence[dict[str, np.ndarray]],
    failures: Sequence[Failure | None],
    settings: Settings,
) -> tuple[pa.Table, pa.Table]:
    """The samples and contacts tables of one shard (pure: arrays in, tables out).

    ``labels[k]`` holds the arrays of :func:`forcelabel.labelling.label.label_arrays` for
    sample k (and its sanity measures, :mod:`forcelabel.labelling.sanity`, flagged here
    against ``settings.sanity``), or is ignored when ``failures[k]`` is set. The
    tables' metadata holds ``settings``' ``scene``, ``sweep`` and ``label`` sections
    as plain data.
    """
    from forcelabel.labelling.sanity import MEASURES, flags

    sanity = settings.sanity
    sample_rows: list[dict] = []
    contact_cols: dict[str, list] = {f.name: [] for f in CONTACTS_SCHEMA}
    for rec, lab, fail in zip(samples, labels, failures, strict=True):
        row = {"sample_id": rec.sample_id, "object_id": rec.object_id, "side": rec.side, "mirrored": rec.mirrored}
        row.update(empty_label_row())
        if fail is not None:
            row["failed_stage"] = fail.stage
            row["failed_reason"] = fail.reason
            for key in ("coarse_dampratios", "coarse_displacements", "fine_dampratios", "fine_displacements"):
                if key in lab:
                    row[key] = lab[key].tolist()
            sample_rows.append(row)
            continue
        n = int(lab["part"].shape[0])
        measures = {m: (float(lab[m]) if m in lab and np.isfinite(lab[m]) else None) for m in MEASURES}
        found = flags(measures, sanity)
        row.update(**measures, flags=found, flagged=bool(found))
        row.update(
            status=STATUS_LABELLED,
            dampratio=float(lab["dampratio"]),
            dampratio_at_edge=bool(lab["dampratio_at_edge"]),
            displacement=lab["displacement"].tolist(),
            displacement_norm=float(lab["displacement_norm"]),
            label_frame=int(lab["label_frame"]),
            label_time=float(lab["label_time"]),
            object_position=lab["object_position"].tolist(),
            object_quaternion=lab["object_quaternion"].tolist(),
            com_object=lab["com_object"].tolist(),
            stable=bool(lab["stable"]),
            weight=float(lab["weight"]),
            n_contacts=n,
            coarse_dampratios=lab["coarse_dampratios"].tolist(),
            coarse_displacements=lab["coarse_displacements"].tolist(),
            fine_dampratios=lab["fine_dampratios"].tolist(),
            fine_displacements=lab["fine_displacements"].tolist(),
        )
        sample_rows.append(row)
        contact_cols["sample_id"] += [rec.sample_id] * n
        contact_cols["object_id"] += [rec.object_id] * n
        contact_cols["side"] += [rec.side] * n
        contact_cols["mirrored"] += [rec.mirrored] * n
        contact_cols["contact_index"] += list(range(n))
        contact_cols["part_id"] += lab["part"].tolist()
        contact_cols["part_name"] += [PART_NAMES[p] for p in lab["part"]]
        contact_cols["point_world"] += lab["point_world"].tolist()
        contact_cols["point_object"] += lab["point_object"].tolist()
        contact_cols["o_local"] += lab["frame"].reshape(n, 9).tolist()
        contact_cols["f_local"] += lab["force_local"].tolist()
        contact_cols["normal_force"] += lab["force_local"][:, 0].tolist()
        contact_cols["force_world"] += lab["force_world"].tolist()
        contact_cols["torque_local"] += lab["torque_local"].tolist()
        contact_cols["torque_world"] += lab["torque_world"].tolist()
        contact_cols["distance"] += lab["dist"].tolist()
    label_cfg = settings.as_dict("scene", "sweep", "label")
    samples_table = pa.Table.from_pylist(sample_rows, schema=with_metadata(SAMPLES_SCHEMA, "samples", label_cfg))
    contacts_table = pa.Table.from_pydict(contact_cols, schema=with_metadata(CONTACTS_SCHEMA, "contacts", label_cfg))
    return samples_table, contacts_table


def run_shard(manifest, label_paths, samples_out, contacts_out, settings: Settings) -> None:
    """Edge of the stage: gather the label files of one shard's samples into Parquet.

    ``label_paths`` are the per-sample label files (``labels/<sample>.npz``), in the
    manifest order of the shard's samples.
    """
    from forcelabel.datasets.prepare import read_prepared
    from forcelabel.failures import read_failure
    from forcelabel.files import load_npz

    prepared = read_prepared(manifest)
    records, labels, failures = [], [], []
    for path in label_paths:
        sample_id = Path(path).name.removesuffix(".npz")
        sample = prepared.sample(sample_id)
        arrays = load_npz(path)
        records.append(SampleRecord(sample.sample_id, sample.object_id, sample.side))
        labels.append(arrays)
        failures.append(read_failure(arrays))
    samples_table, contacts_table = tables(records, labels, failures, settings)
    write_table(samples_out, samples_table)
    write_table(contacts_out, contacts_table)

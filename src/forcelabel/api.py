"""The Python API: label one grasp from a notebook or a script, as the pipeline does.

:func:`label_sample` runs the pipeline's own stage functions, in the pipeline's order
(object hulls through the CoACD cache, hand hulls, scene, sweep, label frame, the
shard's tables), on one sample, so its sample row and contacts table are those
``snakemake`` writes for the same input and config, bit for bit (tested)::

    import forcelabel

    label = forcelabel.label_sample(
        hand_mesh="hands/can_power.ply", hand_labels="hands/hand.labels.txt",
        object_mesh="objects/can.ply", object_position=(0, 0, 0), object_quaternion=(1, 0, 0, 0),
    )
    label.sample["stable"], label.sample["dampratio"]   # the samples-table row (a dict)
    label.contacts.to_pandas()                           # the contacts table (pyarrow)

or, for a row of a manifest, ``forcelabel.label_sample(manifest="data/manifest.tsv",
sample_id="can_power")``. A sample that cannot be labelled (a missing mesh, a scene
that does not compile, ...) gives its failed row (``status`` "failed",
``failed_stage``, ``failed_reason``) and an empty contacts table, as in the shards.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any, Mapping, NamedTuple, Sequence

import pyarrow as pa

from forcelabel.config import Settings, load_settings


class Label(NamedTuple):
    """One sample's label: its samples-table row and its contacts table.

    ``sample`` is a dict with the columns of the samples table (docs/outputs.md;
    lengths in metres, forces in newtons); ``contacts`` is a :class:`pyarrow.Table`
    with the contacts table's columns, one row per contact (empty for a failed
    sample); ``scene`` is the scene folder to open in MuJoCo's viewer
    (``forcelabel view SAMPLE --results RESULTS``), or None when the results were
    not kept.
    """

    sample: dict[str, Any]
    contacts: pa.Table
    scene: Path | None


def _one_row_manifest(folder: Path, sample_id: str, object_id: str, hand_mesh, hand_labels, object_mesh,
                      position: Sequence[float], quaternion: Sequence[float], side: str) -> Path:
    """A manifest (TSV) of one mesh hand, with absolute paths, in ``folder``."""
    from forcelabel.datasets.manifest import manifest_row, write_manifest_tsv

    row = manifest_row(sample_id, str(Path(hand_mesh).resolve()), str(Path(hand_labels).resolve()), side, object_id,
                       str(Path(object_mesh).resolve()), position, quaternion)
    return write_manifest_tsv(folder / "manifest.tsv", [row])


def label_sample(
    manifest: str | Path | None = None,
    sample_id: str | None = None,
    *,
    hand_mesh: str | Path | None = None,
    hand_labels: str | Path | None = None,
    object_mesh: str | Path | None = None,
    object_position: Sequence[float] = (0.0, 0.0, 0.0),
    object_quaternion: Sequence[float] = (1.0, 0.0, 0.0, 0.0),
    side: str = "right",
    object_id: str | None = None,
    config: str | Path | Mapping[str, Any] | Settings | None = None,
    results: str | Path | None = None,
    threads: int = 1,
) -> Label:
    """Label one sample as the pipeline does; return its :class:`Label`.

    Give either a manifest and one of its ``sample_id`` (any hand the manifest takes,
    mesh or MANO parameters), or a hand mesh (``hand_mesh``, vertices in metres, its
    per-vertex part labels ``hand_labels``) with an ``object_mesh`` (metres) placed at
    ``object_position`` (3,) m and ``object_quaternion`` (4,) (w, x, y, z), the
    object's frame in the hand's world frame, and the hand's ``side``; the sample is
    then named ``sample_id`` (default "sample") and its object ``object_id`` (default:
    the mesh file's stem).

    ``config`` is a config file, a (partial) config dict, :class:`~forcelabel.config.Settings`,
    or None for the method's values (the schema's defaults, docs/method.md), validated
    once into the settings every stage gets; object hulls go through the
    config's CoACD cache (``decompose.object.cache``) as in a run. ``results`` keeps
    the sample's files there, laid out as a run's (``scenes/<sample>/scene.xml`` for
    ``forcelabel view``); by default they go to a temporary folder, removed after.
    ``threads`` runs the sweep's simulations on that many threads (the label is the
    same for any number).
    """
    from forcelabel.datasets.prepare import prepare
    from forcelabel.failures import read_failure
    from forcelabel.files import load_npz
    from forcelabel.labelling.decompose_object import run_decompose_object
    from forcelabel.labelling.label_shard import label_samples
    from forcelabel.labelling.paths import sample_paths
    from forcelabel.labelling.shard import SampleRecord, tables

    settings = load_settings(config)
    with tempfile.TemporaryDirectory(prefix="forcelabel-") as tmp:
        if manifest is None:
            if hand_mesh is None or hand_labels is None or object_mesh is None:
                raise ValueError("label_sample: give manifest= and sample_id=, "
                                 "or hand_mesh=, hand_labels= and object_mesh=")
            sample_id = sample_id or "sample"
            manifest = _one_row_manifest(Path(tmp), sample_id, object_id or Path(object_mesh).stem, hand_mesh,
                                         hand_labels, object_mesh, object_position, object_quaternion, side)
        elif sample_id is None:
            raise ValueError("label_sample: a manifest needs the sample_id of the row to label")
        prepared = prepare(manifest)
        if sample_id not in prepared:
            raise ValueError(f"label_sample: no sample {sample_id!r} in {manifest}")
        sample = prepared.sample(sample_id)
        out = Path(results) if results is not None else Path(tmp) / "results"
        paths = sample_paths(out, sample_id, prepared.key(sample_id))
        run_decompose_object(prepared.mesh_of_key()[prepared.key(sample_id)], paths["object_hulls"], settings)
        (label_path,) = label_samples(prepared, [sample_id], out, settings, nthread=threads,
                                      keep_intermediate=results is not None and settings.shard.keep_intermediate,
                                      keep_scenes=results is not None)
        arrays = load_npz(label_path)
        samples_table, contacts = tables([SampleRecord(sample.sample_id, sample.object_id, sample.side)],
                                         [arrays], [read_failure(arrays)], settings)
        scene = paths["scene"] if results is not None and paths["scene"].is_dir() else None
        return Label(samples_table.to_pylist()[0], contacts, scene)


__all__ = ["Label", "label_sample"]

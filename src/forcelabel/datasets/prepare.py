"""Stage 0: the prepared manifest, from which the workflow builds its jobs.

The user's manifest (or the demo's) is read and schema-checked, its paths made
absolute, and every object mesh keyed by its content (:func:`forcelabel.meshes.
object_key`), so that each distinct object is decomposed once whatever its file
name or number of samples. The result is ``results/manifest.parquet``.

A table problem (a missing column, a duplicate sample id, a bad quaternion) stops
the run here with every problem listed, before any job starts; a problem with a
file (a missing or corrupt mesh) is left to the stage that reads it, which records
the sample as failed and lets the others go on.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from forcelabel.datasets.manifest import (
    COLUMNS,
    MANO_COLUMNS,
    MANO_LIST_COLUMNS,
    PATH_COLUMNS,
    Sample,
    read_manifest,
    sample_of,
)
from forcelabel.io import write_bytes_atomic
from forcelabel.meshes import object_key

KEY_COLUMN = "object_key"


def content_key(path: Path) -> str:
    """The object key of a mesh file; a missing file gets a key of its path."""
    try:
        return object_key(path)
    except OSError:
        return "missing-" + hashlib.sha256(str(path).encode()).hexdigest()[:16]


def prepare(manifest: str | Path) -> "Prepared":
    """Read ``manifest`` and key each object mesh by its content (each file once)."""
    samples = read_manifest(manifest)
    keys: dict[Path, str] = {}
    for sample in samples:
        if sample.object_mesh not in keys:
            keys[sample.object_mesh] = content_key(sample.object_mesh)
    return Prepared(samples, [keys[s.object_mesh] for s in samples])


def prepare_manifest(manifest: str | Path, out: str | Path) -> None:
    """Write the prepared manifest (Parquet) of ``manifest`` to ``out``."""
    import io

    prep = prepare(manifest)
    columns: dict[str, list] = {name: [] for name in COLUMNS + MANO_COLUMNS}
    for sample in prep.samples:
        for name in COLUMNS:
            value = getattr(sample, name)
            columns[name].append(str(value) if name in PATH_COLUMNS and value is not None else value)
        for name in MANO_COLUMNS:
            value = None if sample.mano is None else getattr(sample.mano, name[len("mano_"):])
            columns[name].append(str(value) if isinstance(value, Path) else value)
    columns[KEY_COLUMN] = prep.keys
    types = {name: pa.list_(pa.float64()) for name in MANO_LIST_COLUMNS}
    types.update({name: pa.string() for name in COLUMNS + MANO_COLUMNS if name not in types})
    types.update({name: pa.float64() for name in COLUMNS if name.startswith("obj_")})
    table = pa.table({name: pa.array(values, types.get(name)) for name, values in columns.items()})
    buf = io.BytesIO()
    pq.write_table(table, buf)
    write_bytes_atomic(out, buf.getvalue())


@dataclass
class Prepared:
    """The prepared manifest: samples in manifest order and their object keys."""

    samples: list[Sample]
    keys: list[str]

    def __post_init__(self) -> None:
        self._index = {s.sample_id: k for k, s in enumerate(self.samples)}
        self._shards: dict[int, list[list[str]]] = {}
        self._mesh_of_key: dict[str, Path] | None = None

    def sample(self, sample_id: str) -> Sample:
        """The sample of id ``sample_id``."""
        return self.samples[self._index[sample_id]]

    def key(self, sample_id: str) -> str:
        """The object key of sample ``sample_id``."""
        return self.keys[self._index[sample_id]]

    def mesh_of_key(self) -> dict[str, Path]:
        """Object key -> the first mesh file of that content."""
        if self._mesh_of_key is None:
            out: dict[str, Path] = {}
            for sample, key in zip(self.samples, self.keys):
                out.setdefault(key, sample.object_mesh)
            self._mesh_of_key = out
        return self._mesh_of_key

    def shards(self, samples_per_shard: int) -> list[list[str]]:
        """The sample ids of each shard: consecutive runs of the manifest order."""
        if samples_per_shard not in self._shards:
            ids = [s.sample_id for s in self.samples]
            self._shards[samples_per_shard] = [
                ids[k : k + samples_per_shard] for k in range(0, len(ids), samples_per_shard)
            ]
        return self._shards[samples_per_shard]


def read_prepared(path: str | Path) -> Prepared:
    """Read a prepared manifest written by :func:`prepare_manifest`."""
    table = pq.read_table(path).to_pydict()
    n = len(table[KEY_COLUMN])
    names = [name for name in table if name != KEY_COLUMN]
    samples = [sample_of({name: table[name][k] for name in names}, Path("/")) for k in range(n)]
    return Prepared(samples, list(table[KEY_COLUMN]))


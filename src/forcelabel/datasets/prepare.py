"""Stage 0 (rule ``prepare_manifest``, ``forcelabel prepare``): the prepared manifest, from
which the workflow builds its jobs.

The user's manifest (or the demo's) is read and schema-checked, its paths resolved,
and every object mesh keyed by its content (:func:`forcelabel.meshes.
object_key`), so that each distinct object is decomposed once whatever its file
name or number of samples. The result is ``results/manifest.parquet``; a hand given
by MANO parameters keeps them in its row (the MANO columns, :func:`mano_columns`).
A file inside the working directory is stored by its path relative to the prepared
manifest's folder (:func:`stored_path`), so that two clones write the same bytes;
:func:`read_prepared` resolves it against that folder again.

A table that cannot be read as a whole (a missing column, no data rows, a missing,
duplicate or unsafe sample id) stops the run here with every problem listed, before
any job starts. A problem of one row (a bad quaternion or side, a MANO list of the
wrong length, an object id that names a second mesh, as ``forcelabel validate``
reports it) is kept as that sample's
``problem``: its first stage records it as the sample's failure (stage
``manifest``) and the other samples go on. A problem with a file (a missing or
corrupt mesh, a MANO model that does not load) is left to the stage that reads it,
which does the same.

Each sample also has a *row key* (:meth:`Prepared.row_key`), a hash of its prepared
row: the per-sample rules take it as a param, so that a changed row reruns its
sample alone, while the prepared manifest itself, rewritten whenever the manifest
or an object mesh changes, is an ``ancient`` input that reruns nothing by itself.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from forcelabel.datasets.manifest import (
    COLUMNS,
    MANO_COLUMNS,
    MANO_LIST_COLUMNS,
    MANO_PATH_COLUMNS,
    PATH_COLUMNS,
    Sample,
    object_id_conflict,
    read_rows,
    sample_of,
)
from forcelabel.meshes import object_key
from forcelabel.tables import write_table

KEY_COLUMN = "object_key"
PROBLEM_COLUMN = "problem"
MISSING_PREFIX = "missing-"


def content_key(path: Path) -> str:
    """The object key of a mesh file; a missing or unreadable file gets a key of its path."""
    try:
        return object_key(path)
    except OSError:
        return MISSING_PREFIX + hashlib.sha256(str(path).encode()).hexdigest()[:16]


def prepare(manifest: str | Path) -> "Prepared":
    """Read ``manifest`` (:func:`forcelabel.datasets.manifest.read_rows`) and key each
    object mesh by its content (each file once); a row whose object id names another
    mesh than the id's first row gets that as its problem, as ``validate`` says it."""
    samples, problems = read_rows(manifest)
    keys: dict[Path, str] = {}
    for sample in samples:
        if sample.object_mesh not in keys:
            keys[sample.object_mesh] = content_key(sample.object_mesh)
    first: dict[str, tuple[int, Sample, str]] = {}
    for row, sample in enumerate(samples, start=1):
        key = keys[sample.object_mesh]
        if not sample.object_id or key.startswith(MISSING_PREFIX):
            continue
        if sample.object_id not in first:
            first[sample.object_id] = (row, sample, key)
        elif first[sample.object_id][2] != key:
            r0, s0, k0 = first[sample.object_id]
            cause = object_id_conflict(sample.object_id, r0, s0.object_mesh, k0, key, sample.object_mesh)
            reason = f"manifest row {row}, object_mesh: {cause}"
            old = problems.get(sample.sample_id)
            problems[sample.sample_id] = f"{old}; {reason}" if old else reason
    return Prepared(samples, [keys[s.object_mesh] for s in samples], problems)


def mano_columns(sample: Sample) -> dict[str, list[float] | str | None]:
    """The MANO columns of a sample's prepared row (lists of numbers, paths as
    strings); {} for a hand given by a mesh."""
    if sample.mano is None:
        return {}
    out = {}
    for name in MANO_COLUMNS:
        value = getattr(sample.mano, name[len("mano_"):])
        out[name] = str(value) if isinstance(value, Path) else (None if value is None else list(value))
    return out


def stored_path(path: str | Path, folder: str | Path, workdir: str | Path | None = None) -> str:
    """How the prepared manifest in ``folder`` stores an absolute ``path``: relative to
    ``folder`` if it lies inside ``workdir`` (default: the working directory), so that
    the bytes do not depend on where the project is cloned; else as it is (a dataset
    elsewhere on the machine, the same in every clone)."""
    workdir = os.path.abspath(workdir if workdir is not None else os.getcwd())
    path = os.path.abspath(str(path))
    if os.path.commonpath([path, workdir]) != workdir:
        return path
    return Path(os.path.relpath(path, os.path.abspath(str(folder)))).as_posix()


def prepare_manifest(manifest: str | Path, out: str | Path) -> None:
    """Write the prepared manifest (Parquet) of ``manifest`` to ``out``; its paths as
    :func:`stored_path` stores them."""

    prep = prepare(manifest)
    folder = Path(out).parent
    columns: dict[str, list] = {name: [] for name in COLUMNS + MANO_COLUMNS}
    for sample in prep.samples:
        for name in COLUMNS:
            value = getattr(sample, name)
            columns[name].append(stored_path(value, folder) if name in PATH_COLUMNS and value is not None else value)
        mano = mano_columns(sample)
        for name in MANO_COLUMNS:
            value = mano.get(name)
            columns[name].append(stored_path(value, folder) if name in MANO_PATH_COLUMNS and value else value)
    columns[KEY_COLUMN] = prep.keys
    columns[PROBLEM_COLUMN] = [prep.problem(s.sample_id) for s in prep.samples]
    types = {name: pa.list_(pa.float64()) for name in MANO_LIST_COLUMNS}
    types.update({name: pa.string() for name in COLUMNS + MANO_COLUMNS + (PROBLEM_COLUMN,) if name not in types})
    types.update({name: pa.float64() for name in COLUMNS if name.startswith("obj_")})
    table = pa.table({name: pa.array(values, types.get(name)) for name, values in columns.items()})
    write_table(out, table, compression="snappy")


@dataclass
class Prepared:
    """The prepared manifest: samples in manifest order, their object keys, and the
    problems of the rows that cannot be labelled (sample id -> reason)."""

    samples: list[Sample]
    keys: list[str]
    problems: dict[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._index = {s.sample_id: k for k, s in enumerate(self.samples)}
        self._shards: dict[int, list[list[str]]] = {}
        self._mesh_of_key: dict[str, Path] | None = None
        self._row_keys: dict[str, str] = {}

    def problem(self, sample_id: str) -> str | None:
        """Why the row of ``sample_id`` cannot be labelled (None: it can)."""
        return self.problems.get(sample_id)

    def row_key(self, sample_id: str) -> str:
        """A hash (16 hex digits) of the sample's prepared row: every manifest field
        (a MANO hand's parameters too), its object key and its problem. A per-sample rule's param: a changed row
        reruns its sample's jobs, and no other's."""
        if sample_id not in self._row_keys:
            sample = self.sample(sample_id)
            row = {name: str(getattr(sample, name)) if name in PATH_COLUMNS else getattr(sample, name)
                   for name in COLUMNS}
            row.update(mano_columns(sample))  # a mesh hand's key as before MANO hands
            row.update({KEY_COLUMN: self.key(sample_id), PROBLEM_COLUMN: self.problem(sample_id)})
            blob = json.dumps(row, sort_keys=True, default=repr)
            self._row_keys[sample_id] = hashlib.sha256(blob.encode()).hexdigest()[:16]
        return self._row_keys[sample_id]

    def rows_key(self, sample_ids) -> str:
        """A hash of the row keys of ``sample_ids`` (a shard's), in order."""
        blob = ",".join(self.row_key(s) for s in sample_ids)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def keys_digest(self) -> str:
        """A hash of every object key: the prepare rule's param, so that the prepared
        manifest is rewritten when an object mesh changes (its key does), even in place."""
        return hashlib.sha256(",".join(self.keys).encode()).hexdigest()[:16]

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
    """Read a prepared manifest written by :func:`prepare_manifest`: its relative
    paths resolved against its own folder (absolute again, as :func:`prepare` gives them)."""
    table = pq.ParquetFile(path).read().to_pydict()  # one file: no pyarrow.dataset to import
    n = len(table[KEY_COLUMN])
    names = [name for name in table if name != KEY_COLUMN]
    base = Path(path).resolve().parent
    samples = [sample_of({name: table[name][k] for name in names}, base, strict=False) for k in range(n)]
    found = table.get(PROBLEM_COLUMN, [None] * n)
    problems = {s.sample_id: p for s, p in zip(samples, found) if p}
    return Prepared(samples, list(table[KEY_COLUMN]), problems)

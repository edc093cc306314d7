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

import functools
import hashlib
import json
import os
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from forcelabel.datasets.manifest import (
    COLUMNS,
    MANO_COLUMNS,
    MANO_LIST_COLUMNS,
    MANO_PATH_COLUMNS,
    MESH_HAND,
    NUMERIC_COLUMNS,
    PATH_COLUMNS,
    RowColumns,
    Sample,
    object_id_conflict,
    read_row_columns,
    read_rows,
    sample_of,
)
from forcelabel.hand.params import model_files, model_folder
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
    """Read ``manifest`` (a table with no problem as columns,
    :func:`~forcelabel.datasets.manifest.read_row_columns`; else row by row,
    :func:`~forcelabel.datasets.manifest.read_rows`) and key each object mesh by its
    content (each file once); a row whose object id names another mesh than the id's
    first row gets that as its problem, as ``validate`` says it."""
    rows = read_row_columns(manifest)
    if rows is not None:
        problems: dict[str, str] = {}
        ids, object_ids, meshes = rows.text["sample_id"], rows.text["object_id"], rows.text["object_mesh"]
    else:
        samples, problems = read_rows(manifest)
        ids = [s.sample_id for s in samples]
        object_ids = [s.object_id for s in samples]
        meshes = [str(s.object_mesh) for s in samples]
    keys_of = {m: content_key(Path(m)) for m in dict.fromkeys(meshes)}
    keys = [keys_of[m] for m in meshes]
    first: dict[str, tuple[int, str, str]] = {}
    for row, (sid, oid, mesh, key) in enumerate(zip(ids, object_ids, meshes, keys), start=1):
        if not oid or key.startswith(MISSING_PREFIX):
            continue
        if oid not in first:
            first[oid] = (row, mesh, key)
        elif first[oid][2] != key:
            r0, m0, k0 = first[oid]
            cause = object_id_conflict(oid, r0, Path(m0), k0, key, Path(mesh))
            reason = f"manifest row {row}, object_mesh: {cause}"
            old = problems.get(sid)
            problems[sid] = f"{old}; {reason}" if old else reason
    return Prepared(rows if rows is not None else samples, keys, problems)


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
    types = {name: pa.list_(pa.float64()) for name in MANO_LIST_COLUMNS}
    types.update({name: pa.string() for name in COLUMNS + MANO_COLUMNS + (PROBLEM_COLUMN,) if name not in types})
    types.update({name: pa.float64() for name in COLUMNS if name.startswith("obj_")})
    columns: dict[str, Any] = {name: [] for name in COLUMNS + MANO_COLUMNS}
    if prep.rows is not None:  # columns as they are: no Sample per row
        stored: dict[str, str] = {}

        def store(values):
            return [None if v is None else stored.get(v) or stored.setdefault(v, stored_path(v, folder))
                    for v in values]

        rows = prep.rows
        for name in COLUMNS:
            values = rows.numbers[name] if name in NUMERIC_COLUMNS else rows.text[name]
            columns[name] = store(values) if name in PATH_COLUMNS else values
        for name in MANO_COLUMNS:
            if rows.mano is None:
                columns[name] = [None] * len(prep)
            elif name in MANO_LIST_COLUMNS:
                columns[name] = rows.mano[name].combine_chunks()
            else:
                columns[name] = store(rows.mano_paths[name])
    else:
        for sample in prep.samples:
            for name in COLUMNS:
                value = getattr(sample, name)
                columns[name].append(stored_path(value, folder) if name in PATH_COLUMNS and value is not None
                                     else value)
            mano = mano_columns(sample)
            for name in MANO_COLUMNS:
                value = mano.get(name)
                columns[name].append(stored_path(value, folder) if name in MANO_PATH_COLUMNS and value else value)
    columns[KEY_COLUMN] = prep.keys
    columns[PROBLEM_COLUMN] = [prep.problem(sid) for sid in prep.ids]
    table = pa.table({name: values if isinstance(values, pa.Array) else pa.array(values, types.get(name))
                      for name, values in columns.items()})
    write_table(out, table, compression="snappy")


_TEXT_COLUMNS = tuple(name for name in COLUMNS if name not in NUMERIC_COLUMNS)


def _joined(values: list[str | None]) -> bytes:
    """A column's values as one unambiguous run of bytes (None: '\\x01')."""
    return "\0".join("\x01" if v is None else v for v in values).encode() + b"\n"


def _list_bytes(column: pa.ChunkedArray) -> bytes:
    """A column of number lists as bytes: each row's length (-1: null), then the numbers."""
    lengths = pc.fill_null(pc.list_value_length(column), -1).to_numpy().astype("<i8")
    values = pc.list_flatten(column).to_numpy(zero_copy_only=False).astype("<f8")
    return lengths.tobytes() + values.tobytes()


@functools.lru_cache(maxsize=64)
def _mano_files(model: str | None, default_model: str | Path | None, side: str) -> list[str]:
    """A MANO hand's model files (:meth:`Sample.hand_inputs`), once per (model, side)."""
    try:
        return [str(p) for p in model_files(model_folder(model, default_model), side)]
    except ValueError:  # no model named, or a bad side: the hand stage records it
        return []


class Prepared:
    """The prepared manifest: samples in manifest order, their object keys, and the
    problems of the rows that cannot be labelled (sample id -> reason).

    ``samples`` is a list of :class:`Sample`, or the columns of a table of mesh hands
    (:class:`~forcelabel.datasets.manifest.RowColumns`, ``rows``), whose Samples are
    made when asked for: a DAG of 10^6 samples needs their ids, keys and files, not
    10^6 objects."""

    def __init__(self, samples: list[Sample] | RowColumns, keys: list[str], problems: dict[str, str] | None = None):
        if isinstance(samples, RowColumns):
            self.rows: RowColumns | None = samples
            self._samples: list[Sample] | None = None
            self.ids: list[str] = samples.text["sample_id"]
        else:
            self.rows = None
            self._samples = list(samples)
            self.ids = [s.sample_id for s in self._samples]
        self.keys = keys
        self.problems = problems or {}
        self._index = {sid: k for k, sid in enumerate(self.ids)}
        self._shards: dict[int, list[list[str]]] = {}
        self._mesh_of_key: dict[str, Path] | None = None
        self._row_keys: dict[str, str] = {}

    def __len__(self) -> int:
        return len(self.ids)

    def __contains__(self, sample_id: str) -> bool:
        return sample_id in self._index

    def objects(self) -> dict[str, tuple[str, str]]:
        """Object id -> (its first row's mesh file, that mesh's object key)."""
        if self.rows is not None:
            meshes, ids = self.rows.text["object_mesh"], self.rows.text["object_id"]
        else:
            meshes, ids = [str(s.object_mesh) for s in self._samples], [s.object_id for s in self._samples]
        out: dict[str, tuple[str, str]] = {}
        for oid, mesh, key in zip(ids, meshes, self.keys):
            if oid not in out:
                out[oid] = (mesh, key)
        return out

    @property
    def samples(self) -> list[Sample]:
        """Every sample, in manifest order."""
        if self._samples is None:
            self._samples = [self.rows.sample(k) for k in range(len(self.ids))]
        return self._samples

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
        """A hash of the rows of ``sample_ids`` (a shard's), in order: of their row keys
        (:meth:`row_key`), or, for a run of consecutive rows of mesh hands, of their
        columns' bytes (a shard's param at 10^6 samples: no key per row)."""
        sample_ids = list(sample_ids)
        first = self._index.get(sample_ids[0]) if sample_ids else None
        end = None if first is None else first + len(sample_ids)
        if self.rows is not None and first is not None and self.ids[first:end] == sample_ids:
            digest = hashlib.sha256(b"mesh rows\n")
            for column in (self.rows.text[name][first:end] for name in _TEXT_COLUMNS):
                digest.update(_joined(column))
            for name in NUMERIC_COLUMNS:
                digest.update(self.rows.numbers[name][first:end].astype("<f8").tobytes())
            if self.rows.mano is not None:
                for name in MANO_LIST_COLUMNS:
                    digest.update(_list_bytes(self.rows.mano[name].slice(first, end - first)))
                for name in MANO_PATH_COLUMNS:
                    digest.update(_joined(self.rows.mano_paths[name][first:end]))
            digest.update("\0".join(self.keys[first:end]).encode() + b"\n")
            digest.update(json.dumps([self.problem(sid) for sid in sample_ids]).encode())
            return digest.hexdigest()[:16]
        blob = ",".join(self.row_key(s) for s in sample_ids)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def keys_digest(self) -> str:
        """A hash of every object key: the prepare rule's param, so that the prepared
        manifest is rewritten when an object mesh changes (its key does), even in place."""
        return hashlib.sha256(",".join(self.keys).encode()).hexdigest()[:16]

    def sample(self, sample_id: str) -> Sample:
        """The sample of id ``sample_id``."""
        k = self._index[sample_id]
        return self._samples[k] if self._samples is not None else self.rows.sample(k)

    def hand_files(self, sample_id: str, default_model: str | Path | None = None) -> list[str]:
        """The files the sample's hand depends on (:meth:`Sample.hand_inputs`), as str."""
        if self.rows is not None:
            k = self._index[sample_id]
            if not self.rows.is_mano(k):
                return [self.rows.text["hand_mesh"][k], self.rows.text["hand_labels"][k]]
            template = self.rows.mano_paths["mano_v_template"][k]
            model = _mano_files(self.rows.mano_paths["mano_model"][k], default_model, self.rows.text["side"][k])
            return ([template] if template is not None else []) + model
        return [str(p) for p in self._samples[self._index[sample_id]].hand_inputs(default_model)]

    def key(self, sample_id: str) -> str:
        """The object key of sample ``sample_id``."""
        return self.keys[self._index[sample_id]]

    def mesh_of_key(self) -> dict[str, Path]:
        """Object key -> the first mesh file of that content."""
        if self._mesh_of_key is None:
            meshes = (self.rows.text["object_mesh"] if self.rows is not None
                      else [s.object_mesh for s in self._samples])
            out: dict[str, Path] = {}
            for mesh, key in zip(meshes, self.keys):
                if key not in out:
                    out[key] = Path(mesh)
            self._mesh_of_key = out
        return self._mesh_of_key

    def shards(self, samples_per_shard: int, max_shards: int | None = None) -> list[list[str]]:
        """The sample ids of each shard: consecutive runs of the manifest order, of
        :func:`shard_size` samples."""
        size = shard_size(len(self.ids), samples_per_shard, max_shards)
        if size not in self._shards:
            ids = self.ids
            self._shards[size] = [ids[k : k + size] for k in range(0, len(ids), size)]
        return self._shards[size]


def shard_size(n_samples: int, samples_per_shard: int, max_shards: int | None = None) -> int:
    """Samples a shard of a dataset of ``n_samples``: ``samples_per_shard``, or more
    where that would make more than ``max_shards`` shards (``shard.max_shards``), so
    that the number of jobs stops growing with the dataset."""
    if not max_shards:
        return samples_per_shard
    return max(samples_per_shard, -(-n_samples // max_shards))


def shard_rows(n_samples: int, shard: int, samples_per_shard: int, max_shards: int | None = None) -> range:
    """The manifest rows (0-based) of shard ``shard`` of a dataset of ``n_samples``."""
    size = shard_size(n_samples, samples_per_shard, max_shards)
    if not 0 <= shard * size < n_samples:
        raise IndexError(f"shard {shard}: the dataset of {n_samples} samples has {-(-n_samples // size)} shards")
    return range(shard * size, min(n_samples, (shard + 1) * size))


def read_prepared(path: str | Path, rows: range | None = None) -> Prepared:
    """Read a prepared manifest written by :func:`prepare_manifest` (``rows``: only
    those rows, e.g. a shard's, :func:`shard_rows`): its relative paths resolved
    against its own folder (absolute again, as :func:`prepare` gives them)."""
    table = pq.ParquetFile(path).read()  # one file: no pyarrow.dataset to import
    if rows is not None:
        table = table.slice(rows.start, len(rows))
    base = Path(path).resolve().parent
    columns = _row_columns(table, base)
    if columns is not None:
        found = table.column(PROBLEM_COLUMN).to_pylist()
        problems = {sid: p for sid, p in zip(columns.text["sample_id"], found) if p}
        return Prepared(columns, table.column(KEY_COLUMN).to_pylist(), problems)
    table = table.to_pydict()
    n = len(table[KEY_COLUMN])
    names = [name for name in table if name != KEY_COLUMN]
    samples = [sample_of({name: table[name][k] for name in names}, base, strict=False) for k in range(n)]
    found = table.get(PROBLEM_COLUMN, [None] * n)
    problems = {s.sample_id: p for s, p in zip(samples, found) if p}
    return Prepared(samples, list(table[KEY_COLUMN]), problems)


def _row_columns(table: pa.Table, base: Path) -> RowColumns | None:
    """A prepared table's rows as columns (None where a cell is not as
    :func:`prepare_manifest` writes it: :func:`read_prepared` then makes a Sample per
    row): every text cell given, but a MANO hand's mesh paths; no path empty."""
    if not all(name in table.column_names for name in COLUMNS + MANO_COLUMNS + (PROBLEM_COLUMN,)):
        return None  # written before a column was added: read row by row
    mano_rows = table.column("mano_global_orient").is_valid().to_numpy(zero_copy_only=False)
    for name in COLUMNS:
        if name in NUMERIC_COLUMNS:
            continue
        column = table.column(name)
        valid = column.is_valid().to_numpy(zero_copy_only=False)
        if (valid == mano_rows).any() if name in MESH_HAND else not valid.all():
            return None  # a row with both hands or none, or a text cell missing
    if any(pc.any(pc.equal(table.column(name), "")).as_py() for name in PATH_COLUMNS + MANO_PATH_COLUMNS):
        return None
    return RowColumns.of_table(table, base)


def read_shard(path: str | Path, shard: int, samples_per_shard: int, max_shards: int | None = None) -> Prepared:
    """A shard of a prepared manifest: its rows alone, in order (so that a job of a
    dataset of 10^6 samples reads its own)."""
    n = pq.ParquetFile(path).metadata.num_rows
    return read_prepared(path, shard_rows(n, shard, samples_per_shard, max_shards))

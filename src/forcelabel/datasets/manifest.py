"""The sample manifest: which hand meets which object, where (docs/input.md).

A manifest is a TSV file (tab-separated, with a header row) or a Parquet file, one
row per sample, with the columns of ``schemas/manifest.schema.yaml``:

    sample_id  hand_mesh  hand_labels  side  object_id  object_mesh
    obj_x  obj_y  obj_z  obj_qw  obj_qx  obj_qy  obj_qz

The hand is a mesh (``hand_mesh``, ``hand_labels``) or MANO parameters
(``mano_global_orient``, ``mano_hand_pose``, ``mano_transl``, optional ``mano_betas``,
``mano_v_template``, ``mano_model``: :data:`MANO_COLUMNS`), posed with the user's MANO
when a stage needs the hand (:mod:`forcelabel.hand.params`). In a TSV file a list
cell holds its numbers separated by spaces or commas.

Relative paths are relative to the manifest's folder. :func:`read_manifest` reads it
into :class:`Sample` rows (checking the table, not the files); :func:`validate_manifest`
checks the table and every file it names and lists every problem it finds.

What a run does with a problem (docs/failures.md): a table that
cannot be read as a whole (a missing column, no data rows, a sample id that is
missing, duplicated or unsafe as a file name or argument) stops the run before any
job, every problem listed (:func:`read_rows`); any other problem of a row (a bad
quaternion, side or number, a MANO list of the wrong length or not finite, a row
with no hand or two, an object id naming a second mesh) is its sample's failed row,
stage ``manifest``, and the other samples go on. A problem with a file (a missing or
corrupt mesh, a MANO model that does not load or that the row's template or betas
do not fit) is the failed row of the stage that reads it (``decompose_hand`` poses
a MANO hand first), in the words :func:`validate_manifest` uses.
"""

from __future__ import annotations

import csv
import functools
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from forcelabel.config import MANIFEST_SCHEMA, Settings, ValidateSettings, read_yaml
from forcelabel.hand.params import ManoParams, model_files, model_folder
from forcelabel.hand.parts import part_name
from forcelabel.meshes import (
    MeshError,
    label_problems,
    largest_extent,
    mesh_problems,
    object_key,
    read_labels,
    read_mesh,
)

__all__ = [
    "COLUMNS",
    "MANO_COLUMNS",
    "ManifestError",
    "Problem",
    "Sample",
    "format_problems",
    "object_key",
    "read_manifest",
    "read_row_columns",
    "read_rows",
    "sample_of",
    "validate_manifest",
]

POSITION_COLUMNS = ("obj_x", "obj_y", "obj_z")
QUATERNION_COLUMNS = ("obj_qw", "obj_qx", "obj_qy", "obj_qz")
NUMERIC_COLUMNS = POSITION_COLUMNS + QUATERNION_COLUMNS
PATH_COLUMNS = ("hand_mesh", "hand_labels", "object_mesh")
COLUMNS = (
    "sample_id",
    "hand_mesh",
    "hand_labels",
    "side",
    "object_id",
    "object_mesh",
) + NUMERIC_COLUMNS
#: The two ways of giving a hand: a mesh with part labels, or MANO parameters.
MESH_HAND = ("hand_mesh", "hand_labels")
MANO_HAND = ("mano_global_orient", "mano_hand_pose", "mano_transl")
#: The MANO parameter columns (docs/input.md): lists of numbers, and paths.
MANO_LIST_COLUMNS = MANO_HAND + ("mano_betas",)
MANO_PATH_COLUMNS = ("mano_v_template", "mano_model")
MANO_COLUMNS = MANO_LIST_COLUMNS + MANO_PATH_COLUMNS

# How far from 1 a quaternion's norm may be: a numerical tolerance (float32 sources
# give ~1e-7), not a parameter of the method.
QUATERNION_NORM_TOLERANCE = 1e-3


def manifest_row(sample_id: str, hand_mesh: str, hand_labels: str, side: str, object_id: str, object_mesh: str,
                 position, quaternion) -> dict[str, Any]:
    """One manifest row of a hand given by its mesh: :data:`COLUMNS` by name, the
    object's position (3,) m and quaternion (4,) w first as floats."""
    numbers = [float(v) for v in position] + [float(v) for v in quaternion]
    return {"sample_id": sample_id, "hand_mesh": hand_mesh, "hand_labels": hand_labels, "side": side,
            "object_id": object_id, "object_mesh": object_mesh, **dict(zip(NUMERIC_COLUMNS, numbers))}


def write_manifest_tsv(path: str | Path, rows: Iterable[dict[str, Any]]) -> Path:
    """Write a manifest TSV (header :data:`COLUMNS`) of rows of :func:`manifest_row`,
    atomically; numbers exactly (``repr``), so that reading it back gives the same pose."""
    from forcelabel.files import write_text_atomic

    lines = ["\t".join(COLUMNS)]
    for row in rows:
        lines.append("\t".join(repr(row[c]) if c in NUMERIC_COLUMNS else str(row[c]) for c in COLUMNS))
    write_text_atomic(path, "\n".join(lines) + "\n")
    return Path(path)


class ManifestError(ValueError):
    """A manifest that cannot be read, or whose table has problems."""


@dataclass(frozen=True)
class Problem:
    """One problem of a manifest: data row (1-based; 0 = the header), sample, column, cause."""

    row: int
    sample_id: str | None
    column: str | None
    cause: str


@dataclass(frozen=True)
class Sample:
    """One manifest row, paths absolute. The pose places the object in the world frame.

    The hand is ``hand_mesh`` with ``hand_labels``, or ``mano`` (its MANO parameters;
    the two paths are then None)."""

    sample_id: str
    hand_mesh: Path | None
    hand_labels: Path | None
    side: str
    object_id: str
    object_mesh: Path
    obj_x: float
    obj_y: float
    obj_z: float
    obj_qw: float
    obj_qx: float
    obj_qy: float
    obj_qz: float
    mano: ManoParams | None = None

    def hand_inputs(self, default_model: str | Path | None = None) -> list[Path]:
        """The files the hand depends on: its mesh and labels, or its template and
        MANO model files (``default_model``: ``hand.mano_path``, for a row naming none)."""
        if self.mano is None:
            return [p for p in (self.hand_mesh, self.hand_labels) if p is not None]
        files = [self.mano.v_template] if self.mano.v_template is not None else []
        try:
            files += model_files(model_folder(self.mano.model, default_model), self.mano.side)
        except ValueError:  # no model named: the hand stage records it
            pass
        return files

    @property
    def position(self) -> np.ndarray:
        """The object's position in the world frame (m), (3,)."""
        return np.array([self.obj_x, self.obj_y, self.obj_z])

    @property
    def quaternion(self) -> np.ndarray:
        """The object's orientation in the world frame, (w, x, y, z)."""
        return np.array([self.obj_qw, self.obj_qx, self.obj_qy, self.obj_qz])


# ---------------------------------------------------------------------------- reading


def _read_tsv(path: Path) -> tuple[list[str], list[dict[str, Any]], list[Problem]]:
    problems: list[Problem] = []
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            lines = list(csv.reader(fh, delimiter="\t"))
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise ManifestError(f"{path}: cannot read the manifest as TSV: {err}") from None
    lines = [line for line in lines if any(cell.strip() for cell in line)]
    if not lines:
        raise ManifestError(f"{path}: empty manifest (no header row)")
    header = [cell.strip() for cell in lines[0]]
    if len(header) < 2:
        raise ManifestError(
            f"{path}: the header has {len(header)} column; is the file tab-separated?"
        )
    rows = []
    for i, line in enumerate(lines[1:], start=1):
        record: dict[str, Any] = {}
        for name, cell in zip(header, line):
            cell = cell.strip()
            if cell == "":
                continue  # a missing value: the schema reports it
            if name in NUMERIC_COLUMNS:
                try:
                    record[name] = float(cell)
                except ValueError:
                    record[name] = cell  # not a number: the schema reports it
            elif name in MANO_LIST_COLUMNS:
                record[name] = _number_list(cell)
            else:
                record[name] = cell
        if len(line) > len(header):
            sid = record.get("sample_id")
            problems.append(
                Problem(i, sid, None, f"{len(line)} fields, the header has {len(header)}")
            )
        rows.append(record)
    return header, rows, problems


def _number_list(cell: str) -> list[float] | str:
    """A TSV list cell, numbers separated by spaces or commas (brackets allowed), as
    floats; the cell itself if it is not one (the schema reports it)."""
    text = cell.strip().strip("[]").replace(",", " ")
    try:
        return [float(v) for v in text.split()]
    except ValueError:
        return cell


def _read_parquet(path: Path) -> tuple[list[str], list[dict[str, Any]], list[Problem]]:
    import pyarrow.parquet as pq

    try:
        table = pq.read_table(path)
    except Exception as err:
        raise ManifestError(f"{path}: cannot read the manifest as Parquet: {err}") from None
    rows = [{k: v for k, v in rec.items() if v is not None} for rec in table.to_pylist()]
    return list(table.column_names), rows, []


def _read_table(path: str | Path) -> tuple[list[str], list[dict[str, Any]], list[Problem]]:
    path = Path(path)
    if not path.is_file():
        raise ManifestError(f"{path}: manifest not found")
    with open(path, "rb") as fh:
        magic = fh.read(4)
    if path.suffix.lower() in (".parquet", ".pq") or magic == b"PAR1":
        return _read_parquet(path)
    return _read_tsv(path)


def _resolve(base: Path, value: str) -> Path:
    # os.path, not pathlib: a manifest of 10^5 rows resolves 3 x 10^5 paths
    return Path(os.path.abspath(os.path.join(base, os.path.expanduser(value))))


# ---------------------------------------------------------------------------- checks


@functools.lru_cache(maxsize=1)
def _schema_validator():
    """The row validator of ``manifest.schema.yaml``, compiled once.

    This is the validator ``snakemake.utils.validate`` builds (jsonschema, draft
    2020-12), made once: that function re-reads and re-parses the YAML schema on
    every call, which a manifest of 10^5 rows would pay for every row.
    """
    import jsonschema

    with open(MANIFEST_SCHEMA) as fh:
        schema = read_yaml(fh.read())
    return jsonschema.Draft202012Validator(schema)


def _schema_cause(err) -> tuple[str | None, str]:
    """(column, cause) of one jsonschema error of a row."""
    if err.validator == "required":
        column = err.message.split("'")[1] if "'" in err.message else None
        return column, "missing value"
    column = str(err.path[0]) if err.path else None
    value = err.instance
    if err.validator == "enum":
        allowed = "|".join(str(v) for v in err.validator_value)
        return column, f"bad value {value!r}: must be {allowed}"
    if err.validator == "pattern":
        return column, (
            f"bad value {value!r}: must be letters, digits, '_', '.', '-', not starting with '-' "
            "and not '.' or '..' (it names files and is a command-line argument)"
        )
    if err.validator == "type":
        return column, f"bad value {value!r}: must be a {err.validator_value}"
    if err.validator == "minLength":
        return column, "missing value"
    if err.validator == "anyOf" and not err.path:  # neither way of giving a hand
        present = err.instance if isinstance(err.instance, dict) else {}
        missing = min(([c for c in cols if c not in present] for cols in (MESH_HAND, MANO_HAND)), key=len)
        return missing[0], (
            "no hand: give hand_mesh and hand_labels, or mano_global_orient, mano_hand_pose and "
            f"mano_transl (missing: {', '.join(missing)})"
        )
    if err.validator in ("minItems", "maxItems"):
        return column, f"{len(value)} numbers: {err.message.split(' is ', 1)[-1]}"
    return column, err.message


@functools.lru_cache(maxsize=1)
def _fast_check():
    """The same schema compiled to Python by fastjsonschema (snakemake's own
    dependency): 5 us a row, so that 10^5 rows cost half a second. It only says
    whether a row is valid; jsonschema then words the problems of an invalid one."""
    import fastjsonschema

    with open(MANIFEST_SCHEMA) as fh:
        schema = read_yaml(fh.read())
    # the schema uses nothing beyond draft 7, the newest draft fastjsonschema knows
    schema["$schema"] = "http://json-schema.org/draft-07/schema#"
    return fastjsonschema.compile(schema)


def _row_schema_problems(row: int, record: dict[str, Any]) -> list[Problem]:
    """Every schema error of one row (a plain dict: no pandas involved)."""
    import fastjsonschema

    try:
        _fast_check()(record)
        return []
    except fastjsonschema.JsonSchemaException:
        pass
    validator = _schema_validator()
    if validator.is_valid(record):
        return []
    sid = record.get("sample_id") if isinstance(record.get("sample_id"), str) else None
    problems = []
    for err in validator.iter_errors(record):
        column, cause = _schema_cause(err)
        problems.append(Problem(row, sid, column, cause))
    return problems


def _row_value_problems(row: int, record: dict[str, Any]) -> list[Problem]:
    """Checks the schema cannot express: finite pose, unit quaternion."""
    sid = record.get("sample_id") if isinstance(record.get("sample_id"), str) else None
    problems = []
    numbers = {}
    for name in NUMERIC_COLUMNS:
        value = record.get(name)
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            if math.isfinite(value):
                numbers[name] = float(value)
            else:
                problems.append(Problem(row, sid, name, f"non-finite value {value!r}"))
    for name in MANO_LIST_COLUMNS:
        value = record.get(name)
        if isinstance(value, (list, tuple)) and all(isinstance(v, (int, float)) for v in value):
            if not all(math.isfinite(v) for v in value):
                problems.append(Problem(row, sid, name, "non-finite value (NaN or inf) in the list"))
    if any(name in record for name in MESH_HAND) and any(name in record for name in MANO_COLUMNS):
        problems.append(
            Problem(row, sid, "hand_mesh", "both a hand mesh and MANO parameters: give one of the two")
        )
    if all(name in numbers for name in QUATERNION_COLUMNS):
        norm = math.sqrt(sum(numbers[name] ** 2 for name in QUATERNION_COLUMNS))
        if abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE:
            problems.append(
                Problem(
                    row,
                    sid,
                    "obj_qw",
                    f"quaternion (obj_qw, obj_qx, obj_qy, obj_qz) is not a unit "
                    f"quaternion: norm {norm:.6g}",
                )
            )
    return problems


def _table_problems(header: list[str], rows: list[dict[str, Any]]) -> list[Problem]:
    """Every problem of the table itself (not of the files it names)."""
    hand_columns = MESH_HAND if all(c in header for c in MESH_HAND) or not any(
        c in header for c in MANO_HAND) else MANO_HAND
    required = [c for c in COLUMNS if c not in MESH_HAND] + list(hand_columns)
    problems = [Problem(0, None, c, "missing column") for c in required if c not in header]
    missing = {p.column for p in problems}
    first_row: dict[str, int] = {}
    for i, record in enumerate(rows, start=1):
        problems += [p for p in _row_schema_problems(i, record) if p.column not in missing]
        problems += _row_value_problems(i, record)
        sid = record.get("sample_id")
        if isinstance(sid, str):
            if sid in first_row:
                problems.append(
                    Problem(
                        i, sid, "sample_id", f"duplicate sample id (first on row {first_row[sid]})"
                    )
                )
            else:
                first_row[sid] = i
    return problems


def _sort(problems: list[Problem]) -> list[Problem]:
    order = {c: k for k, c in enumerate(COLUMNS + MANO_COLUMNS)}
    return sorted(problems, key=lambda p: (p.row, order.get(p.column or "", -1)))


def _no_rows(path: Path) -> Problem:
    return Problem(0, None, None, "no samples: the manifest has a header row and no data rows")


def read_manifest(path: str | Path) -> list[Sample]:
    """Read a manifest (TSV or Parquet) into samples, paths made absolute.

    Every row is schema-checked against ``manifest.schema.yaml`` (with the jsonschema
    validator ``snakemake.utils.validate`` uses, compiled once) and checked for a
    finite pose, a unit quaternion and a unique sample id; the files are not opened
    (see :func:`validate_manifest`).
    Raises :class:`ManifestError` listing every problem, or if the file cannot be
    parsed at all or has no data rows. (A run reads it with :func:`read_rows`, which
    lets a row's own problems fail that sample alone.)
    """
    path = Path(path)
    header, rows, problems = _read_table(path)
    problems = _sort(problems + _table_problems(header, rows))
    if not rows:
        problems = [_no_rows(path)] + problems
    if problems:
        raise ManifestError(format_problems(problems, path))
    base = path.resolve().parent
    return [sample_of(record, base) for record in rows]


def stops_the_run(problem: Problem) -> bool:
    """Whether a table problem leaves no sample row to fail (the header, the file, a
    sample id), so that a run must stop before any job."""
    return problem.row == 0 or problem.column == "sample_id" or problem.sample_id is None


def problem_reason(problems: list[Problem]) -> str:
    """A sample's failure reason from its row's problems: each as ``manifest row N,
    column: cause``, joined by '; '."""
    return "; ".join(
        f"manifest row {p.row}" + (f", {p.column}" if p.column else "") + f": {p.cause}" for p in problems
    )


def read_rows(path: str | Path) -> tuple[list[Sample], dict[str, str]]:
    """Read a manifest as a run does: (every row as a Sample, sample id -> the reason
    its row cannot be labelled).

    A problem that leaves no sample to fail (:func:`stops_the_run`: the file, the
    header, no data rows, a missing, duplicate or unsafe sample id) raises
    :class:`ManifestError` listing every problem of the table. Any other problem of
    a row is returned as its sample's reason; its Sample holds what the row gives
    (NaN for a number it lacks, '' for a string).
    """
    path = Path(path)
    header, rows, problems = _read_table(path)
    problems = _sort(problems + _table_problems(header, rows))
    if not rows:
        problems = [_no_rows(path)] + problems
    if any(stops_the_run(p) for p in problems):
        raise ManifestError(format_problems(problems, path))
    base = path.resolve().parent
    by_sample: dict[str, list[Problem]] = {}
    for p in problems:
        by_sample.setdefault(p.sample_id, []).append(p)
    reasons = {sid: problem_reason(ps) for sid, ps in by_sample.items()}
    return [sample_of(record, base, strict=False) for record in rows], reasons


@dataclass
class RowColumns:
    """A manifest's rows held as columns, for a dataset of 10^6 rows:

    ``text``: column -> (n,) list of str (the three paths absolute; a MANO hand's two
    mesh paths None); ``numbers``: column -> (n,) float64 array (m; quaternion w
    first); where any hand is given by MANO parameters, ``mano``: list column -> Arrow
    array of lists (null for a mesh hand's row) and ``mano_paths``: path column ->
    (n,) list of absolute str or None. A row's :class:`Sample` is made when asked for.
    """

    text: dict[str, list]
    numbers: dict[str, np.ndarray]
    mano: dict[str, Any] | None = None
    mano_paths: dict[str, list] | None = None

    @classmethod
    def of_table(cls, table, base: Path) -> "RowColumns":
        """The rows of an Arrow ``table`` of :data:`COLUMNS` and :data:`MANO_COLUMNS`
        as a manifest's clean rows are typed (a cell not given: null; a MANO hand's
        rows: no hand_mesh), paths resolved against ``base``."""
        import pyarrow as pa

        n, header = table.num_rows, table.column_names

        def text(name):
            values = table.column(name).to_pylist() if name in header else [None] * n
            return resolve_paths(base, values) if name in PATH_COLUMNS + MANO_PATH_COLUMNS else interned_strings(values)

        columns = {name: text(name) for name in COLUMNS if name not in NUMERIC_COLUMNS}
        numbers = {name: table.column(name).to_numpy() for name in NUMERIC_COLUMNS}
        if None not in columns["hand_mesh"]:
            return cls(columns, numbers)
        lists = {name: table.column(name) if name in header else pa.chunked_array([pa.nulls(n, pa.list_(pa.float64()))])
                 for name in MANO_LIST_COLUMNS}
        return cls(columns, numbers, lists, {name: text(name) for name in MANO_PATH_COLUMNS})

    def __len__(self) -> int:
        return len(self.text["sample_id"])

    def is_mano(self, k: int) -> bool:
        """Whether row ``k`` (0-based) gives its hand by MANO parameters."""
        return self.text["hand_mesh"][k] is None

    def sample(self, k: int) -> Sample:
        """Row ``k`` (0-based) as a :class:`Sample`."""
        t = self.text
        mano = None
        if self.is_mano(k):
            def numbers(name):
                value = self.mano[name][k].as_py()
                return None if value is None else tuple(float(v) for v in value)

            def path(name):
                value = self.mano_paths[name][k]
                return None if value is None else Path(value)

            mano = ManoParams(side=t["side"][k], global_orient=numbers("mano_global_orient"),
                              hand_pose=numbers("mano_hand_pose"), transl=numbers("mano_transl"),
                              betas=numbers("mano_betas"), v_template=path("mano_v_template"),
                              model=path("mano_model"))
        hand = t["hand_mesh"][k]
        labels = t["hand_labels"][k]
        return Sample(t["sample_id"][k], None if hand is None else Path(hand),
                      None if labels is None else Path(labels), t["side"][k],
                      t["object_id"][k], Path(t["object_mesh"][k]),
                      *(float(self.numbers[name][k]) for name in NUMERIC_COLUMNS), mano=mano)


def read_row_columns(path: str | Path) -> RowColumns | None:
    """The rows of a manifest read as columns, in C (pyarrow), if it is a table
    :func:`read_rows` would read without a problem; else None, and the caller reads
    it with :func:`read_rows`, which words each problem.

    It accepts only what the row-by-row checks accept: every required column, no
    empty cell where one is needed, sample ids of the schema's pattern and unique,
    side right or left, numbers that parse, finite, unit quaternions, and each row's
    hand given one way, whole (a mesh and its labels, or MANO's three lists of the
    right lengths, finite); any doubt, None. A manifest of 10^6 rows is read in
    seconds, not minutes, a TSV file a block at a time.
    """
    import pyarrow as pa
    import pyarrow.compute as pc

    path = Path(path)
    table = _typed_table(path)
    if table is None or table.num_rows == 0:
        return None
    header = table.column_names
    schema = _schema_validator().schema
    required = schema["required"]
    if not all(name in header for name in required):
        return None
    n = table.num_rows
    # (n,) whether each row gives each column
    given = {name: pc.is_valid(table.column(name)).to_numpy(zero_copy_only=False) if name in header
             else np.zeros(n, bool) for name in COLUMNS + MANO_COLUMNS}
    if not all(given[name].all() for name in required):
        return None
    sid = table.column("sample_id")  # the schema's pattern, its lookaheads (which RE2 lacks) written out
    if not pc.all(pc.match_substring_regex(sid, r"^[A-Za-z0-9_.-]+$")).as_py():
        return None
    if pc.any(pc.starts_with(sid, "-")).as_py() or pc.any(pc.is_in(sid, pa.array([".", ".."]))).as_py():
        return None
    if pc.count_distinct(sid).as_py() != n:
        return None
    if not pc.all(pc.is_in(table.column("side"), pa.array(schema["properties"]["side"]["enum"]))).as_py():
        return None
    numbers = {name: table.column(name).to_numpy() for name in NUMERIC_COLUMNS}
    if not all(np.isfinite(v).all() for v in numbers.values()):
        return None
    norm = np.sqrt(sum(numbers[name] ** 2 for name in QUATERNION_COLUMNS))
    if (np.abs(norm - 1.0) > QUATERNION_NORM_TOLERANCE).any():
        return None

    mesh = given["hand_mesh"] & given["hand_labels"]
    mesh_part = given["hand_mesh"] | given["hand_labels"]
    mano = np.logical_and.reduce([given[name] for name in MANO_HAND])
    mano_part = np.logical_or.reduce([given[name] for name in MANO_COLUMNS])
    if not ((mesh & ~mano_part) | (mano & ~mesh_part)).all():
        return None  # a row with no hand, part of one, or both: its problem is worded row by row
    for name in MANO_LIST_COLUMNS:
        if name not in header:
            continue
        column = table.column(name)
        length = pc.list_value_length(column).to_numpy(zero_copy_only=False)[given[name]]
        items = schema["properties"][name]  # the schema's list lengths (MANO's 3, 45, 3; 1-10 betas)
        if ((length < items["minItems"]) | (length > items["maxItems"])).any():
            return None
        if not np.isfinite(pc.list_flatten(column).to_numpy(zero_copy_only=False)).all():
            return None

    return RowColumns.of_table(table, path.resolve().parent)


def _typed_table(path: Path):
    """The manifest's columns (:data:`COLUMNS`, :data:`MANO_COLUMNS`) as an Arrow
    table of the types a clean manifest has, a cell that is not given null: text
    (a TSV cell stripped, empty: not given), float64 numbers, MANO lists as lists of
    float64 (a TSV cell as :func:`_number_list` reads it). None where a cell is not of
    its type, a Parquet string is empty, or pyarrow reads the file otherwise than
    :func:`_read_table` would (ragged rows, bad bytes, a padded, quoted or repeated
    header): the rows' own reader then words it."""
    import pyarrow as pa
    import pyarrow.csv as pcsv

    if not path.is_file():
        return None
    with open(path, "rb") as fh:
        magic = fh.read(4)
    wanted = COLUMNS + MANO_COLUMNS
    try:
        if path.suffix.lower() in (".parquet", ".pq") or magic == b"PAR1":
            import pyarrow.parquet as pq

            names = pq.ParquetFile(path).schema_arrow.names
            if len(set(names)) != len(names):
                return None
            table = pq.read_table(path, columns=[c for c in names if c in wanted])
            return _typed(table, tsv=False)
        with open(path, encoding="utf-8-sig") as fh:
            first = next((line for line in fh if line.strip()), "")
        header = first.rstrip("\r\n").split("\t")
        if (len(header) < 2 or len(set(header)) != len(header) or '"' in first
                or any(cell != cell.strip() or not cell for cell in header)):
            return None
        reader = pcsv.open_csv(
            path,
            parse_options=pcsv.ParseOptions(delimiter="\t"),
            convert_options=pcsv.ConvertOptions(column_types={h: pa.string() for h in header},
                                                include_columns=[h for h in header if h in wanted],
                                                strings_can_be_null=False, quoted_strings_can_be_null=False),
        )
        parts = []
        for batch in reader:  # a block at a time: a 10^6-row manifest's text is never all held
            part = _typed(pa.Table.from_batches([batch]), tsv=True)
            if part is None:
                return None
            parts.append(part)
        if not parts:
            return None
        return pa.concat_tables(parts).combine_chunks()
    except (pa.ArrowInvalid, pa.ArrowNotImplementedError, OSError, UnicodeDecodeError, ValueError):
        return None


def _typed(table, tsv: bool):
    """:func:`_typed_table` of one table (a TSV block, or a Parquet file's columns)."""
    import pyarrow as pa
    import pyarrow.compute as pc

    out = {}
    for name in table.column_names:
        column = table.column(name)
        if name in NUMERIC_COLUMNS:
            if tsv and pa.types.is_string(column.type):
                column = pc.cast(pc.utf8_trim_whitespace(column), pa.float64())
            elif not tsv and (pa.types.is_floating(column.type) or pa.types.is_integer(column.type)):
                column = pc.cast(column, pa.float64())
            else:
                return None
        elif name in MANO_LIST_COLUMNS:
            if tsv and pa.types.is_string(column.type):
                cells = pc.utf8_trim_whitespace(column)
                cells = pc.if_else(pc.greater(pc.utf8_length(cells), 0), cells, pa.scalar(None, pa.string()))
                cells = pc.replace_substring(pc.utf8_trim(cells, "[]"), ",", " ")
                column = pc.cast(pc.utf8_split_whitespace(cells), pa.list_(pa.float64()))
            elif not tsv and pa.types.is_list(column.type) and (
                    pa.types.is_floating(column.type.value_type) or pa.types.is_integer(column.type.value_type)):
                column = pc.cast(column, pa.list_(pa.float64()))
            else:
                return None
        elif pa.types.is_string(column.type):
            if tsv:  # as _read_tsv strips its cells and takes an empty one as not given
                column = pc.utf8_trim_whitespace(column)
                column = pc.if_else(pc.greater(pc.utf8_length(column), 0), column, pa.scalar(None, pa.string()))
            elif pc.any(pc.equal(pc.utf8_length(column), 0)).as_py():
                return None  # an empty Parquet string: the schema's problem
        else:
            return None
        out[name] = column
    return pa.table(out)


def interned_strings(values: list) -> list:
    """``values`` with equal strings one object (a column of 10^6 rows with 50 objects)."""
    seen: dict = {}
    return [seen.setdefault(v, v) for v in values]


def resolve_paths(base: Path, values: list[str | None]) -> list[str | None]:
    """:func:`_resolve` of each value, as str (None stays None): a plain relative path
    (no '~', '.', '..' or empty part) joined to ``base`` in C, any other resolved once
    per value."""
    import pyarrow as pa
    import pyarrow.compute as pc

    array = pa.array(values, pa.string())
    plain = pc.fill_null(pc.match_substring_regex(array, _PLAIN_RELATIVE), False).to_numpy(zero_copy_only=False)
    joined = pc.binary_join_element_wise(os.path.abspath(base), array, "/").to_pylist()
    done: dict[str, str] = {}
    out = []
    for v, simple, j in zip(values, plain, joined):
        if not simple and v is not None:
            j = done.get(v)
            if j is None:
                j = done[v] = os.path.abspath(os.path.join(base, os.path.expanduser(v)))
        out.append(j)
    return interned_strings(out)


#: A relative path whose parts are all names (none empty, '.', '..' or starting with '~').
_PLAIN_RELATIVE = r"^(?:[^/~.]|\.[^/.]|\.\.[^/])[^/]*(?:/(?:[^/.]|\.[^/.]|\.\.[^/])[^/]*)*$"


def sample_of(record: dict[str, Any], base: Path, strict: bool = True) -> Sample:
    """The :class:`Sample` of a table row (a dict of its columns; absent or None for
    an empty cell), relative paths resolved against ``base``; its hand a mesh or
    MANO parameters (``mano``, the mesh paths then None).

    ``strict=False``: of a row with problems (:func:`read_rows`): a missing or
    non-numeric number is NaN, a missing string '' (the object mesh: the manifest's
    folder, which no stage reads as a mesh), a MANO list that is not numbers None.
    """
    values: dict[str, Any] = {}
    for name in COLUMNS:
        value = record.get(name)
        if name in NUMERIC_COLUMNS:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
            values[name] = float(value) if ok or strict else math.nan
        elif name in MESH_HAND:  # optional: a MANO hand has none
            values[name] = _resolve(base, str(value)) if value not in (None, "") else None
        elif name in PATH_COLUMNS:
            values[name] = _resolve(base, value if strict else str(value if value is not None else ""))
        else:
            values[name] = value if strict else str(value if value is not None else "")
    return Sample(**values, mano=_mano_of(record, base, strict))


def _mano_of(record: dict[str, Any], base: Path, strict: bool = True) -> ManoParams | None:
    """The MANO parameters of a row that gives any of :data:`MANO_HAND` (else None)."""
    if all(record.get(name) is None for name in MANO_HAND):
        return None

    def numbers(name):
        value = record.get(name)
        if value is None:
            return None
        if not strict and not (
            isinstance(value, (list, tuple))
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
        ):
            return None  # the row's problem says what is wrong with it
        return tuple(float(v) for v in value)

    def path(name):
        value = record.get(name)
        return _resolve(base, str(value)) if value not in (None, "") else None

    side = record.get("side")
    return ManoParams(
        side=side if strict else str(side if side is not None else ""),
        global_orient=numbers("mano_global_orient"),
        hand_pose=numbers("mano_hand_pose"),
        transl=numbers("mano_transl"),
        betas=numbers("mano_betas"),
        v_template=path("mano_v_template"),
        model=path("mano_model"),
    )


def object_id_conflict(oid: str, first_row: int, first_path: Path, first_key: str, key: str, path: Path) -> str:
    """The cause of a row whose object id names another mesh (by content) than on its
    first row: what :func:`validate_manifest` reports and a run fails the row with."""
    return (
        f"object id {oid!r} names a different mesh than on row {first_row} "
        f"({first_path}, content key {first_key}; here {key}): {path}; give each object "
        "mesh its own object id"
    )


def validate_manifest(
    path: str | Path, settings: Settings, warnings: list[Problem] | None = None, unreadable: str = "problem"
) -> list[Problem]:
    """Check a manifest and every file it names; return every problem found (or []).

    Table: missing columns, schema (types, side, sample id characters, list lengths),
    finite position and parameters, unit quaternion, duplicate sample ids, a row with
    no hand or two. Files: missing, unreadable,
    empty (no vertices or no faces), non-finite vertices, an object mesh of zero volume
    (flat: :func:`forcelabel.meshes.flat_problem`); part labels that do not
    match the hand's vertex count or lie outside 0..hand.n_parts-1, parts with fewer
    than decompose.hand.min_part_vertices vertices; an object id naming two meshes of
    different content. Each distinct object mesh (by content) is read once, with its
    coinciding vertices merged as the decomposition reads it. A hand given by MANO
    parameters: its MANO model (the row's ``mano_model`` or ``hand.mano_path``) must
    load, its template have the model's vertex count, its betas be no more than the
    model's; each model and template is read once.

    ``warnings``, if given, gets what does not stop a sample but costs it: an object
    mesh that is not a closed surface (CoACD rebuilds it first: minutes, coarser
    hulls), one of more faces than decompose.object.max_faces (refused); an object or
    hand whose largest extent lies outside validate.object_size_m or validate.hand_size_m
    (:func:`scale_warnings`); a mesh hand that touches nothing (:func:`touch_warning`;
    a MANO hand is not posed here, so not checked).

    ``unreadable``: "problem" returns a file that cannot be read as a table as the
    header's problem; "raise" raises its :class:`ManifestError` (the command line's
    one-line error).
    """
    path = Path(path)
    try:
        header, rows, problems = _read_table(path)
    except ManifestError as err:
        if unreadable == "raise":
            raise
        return [Problem(0, None, None, str(err))]
    problems += _table_problems(header, rows)
    table_rows = {p.row for p in problems}  # rows whose pose may be unusable (a zero quaternion): no touch check
    if not rows:
        problems.append(_no_rows(path))
    files = _FileChecks(settings, path.resolve().parent, warnings)
    for i, record in enumerate(rows, start=1):
        problems += files.row(i, record, touch=i not in table_rows)
    return _sort(problems)


class _FileChecks:
    """The checks of the files a manifest's rows name (:func:`validate_manifest`), each
    distinct file read once: a hand mesh by path, an object mesh by content key."""

    def __init__(self, settings: Settings, base: Path, warnings: list[Problem] | None):
        self.settings, self.base, self.warnings = settings, base, warnings
        self.n_parts = int(settings.hand.n_parts)
        self.min_part_vertices = int(settings.decompose.hand.min_part_vertices)
        self.hands: dict[Path, tuple[int | None, list[str]]] = {}  # path -> (vertex count, causes)
        self.hand_vertices: dict[Path, np.ndarray] = {}
        self.hand_scale_warned: set[Path] = set()
        self.keys: dict[Path, str | MeshError] = {}  # object mesh path -> content key
        self.objects: dict[str, list[str]] = {}  # content key -> causes
        self.object_meshes: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self.object_notes: dict[str, list[str]] = {}
        self.object_first: dict[str, tuple[int, str, Path]] = {}  # object id -> (row, key, path)

    def row(self, i: int, record: dict[str, Any], touch: bool) -> list[Problem]:
        """The problems of row ``i``'s files (and, into the warnings, its notes); ``touch``:
        whether its pose is usable for the touch check."""
        sid = record.get("sample_id") if isinstance(record.get("sample_id"), str) else None
        paths = {
            name: _resolve(self.base, record[name])
            for name in PATH_COLUMNS
            if isinstance(record.get(name), str) and record[name]
        }
        problems: list[Problem] = []
        n_vertices = None
        if "hand_mesh" in paths:
            n_vertices, causes = self.hand_mesh(paths["hand_mesh"])
            problems += [Problem(i, sid, "hand_mesh", c) for c in causes]
        if "hand_labels" in paths:
            problems += self.hand_labels(i, sid, paths["hand_labels"], n_vertices)
        if record.get(MANO_HAND[0]) is not None and record.get("side") in ("right", "left"):
            problems += _mano_problems(i, sid, record, self.base, self.settings.hand.mano_path)
        if "object_mesh" in paths:
            problems += self.object_mesh(i, sid, record, paths, touch)
        return problems

    def hand_mesh(self, p: Path) -> tuple[int | None, list[str]]:
        """A hand mesh's vertex count (None if unusable) and its problems."""
        if p not in self.hands:
            try:
                vertices, faces = read_mesh(p)
            except MeshError as err:
                self.hands[p] = (None, [str(err)])
            else:
                causes = [f"{c}: {p}" for c in mesh_problems(vertices, faces)]
                self.hands[p] = (None if causes else len(vertices), causes)
                if not causes:
                    self.hand_vertices[p] = vertices
        return self.hands[p]

    def hand_labels(self, i: int, sid: str | None, lp: Path, n_vertices: int | None) -> list[Problem]:
        """The problems of a part-label file for a hand of ``n_vertices`` vertices
        (None: the mesh is unusable, only the file itself is checked)."""
        try:
            labels = read_labels(lp)
        except MeshError as err:
            return [Problem(i, sid, "hand_labels", str(err))]
        if n_vertices is None:
            return []
        causes = label_problems(labels, n_vertices, self.n_parts)
        if not causes:
            counts = np.bincount(labels, minlength=self.n_parts)
            causes = [
                f"part {part} ({part_name(part)}) has {int(n)} vertices, fewer than "
                f"decompose.hand.min_part_vertices = {self.min_part_vertices}"
                for part, n in enumerate(counts)
                if n < self.min_part_vertices
            ]
        return [Problem(i, sid, "hand_labels", f"{c}: {lp}") for c in causes]

    def object_key(self, op: Path) -> str | MeshError:
        """An object mesh's content key, or why it cannot be read."""
        if op not in self.keys:
            try:
                if not op.is_file():
                    raise MeshError(op, "file not found" if not op.exists() else "not a file")
                self.keys[op] = object_key(op)
            except OSError as err:
                self.keys[op] = MeshError(op, f"unreadable file ({err})")
            except MeshError as err:
                self.keys[op] = err
        return self.keys[op]

    def object_content(self, key: str, op: Path) -> None:
        """Read the object mesh of content ``key`` once (merged, as the decomposition
        reads it): its problems, and its notes for the warnings."""
        if key in self.objects:
            return
        obj = self.settings.decompose.object
        notes: list[str] = []
        try:
            vertices, faces = read_mesh(op, merge=True)
        except MeshError as err:
            self.objects[key] = [err.cause]
        else:
            self.objects[key] = mesh_problems(vertices, faces, obj.min_thickness_m)
            if not self.objects[key]:
                notes = _object_notes(faces, obj.max_faces) + scale_warnings(vertices, None, self.settings)
                self.object_meshes[key] = (vertices, faces)
        self.object_notes[key] = notes

    def object_mesh(self, i: int, sid: str | None, record: dict[str, Any], paths: dict[str, Path],
                    touch: bool) -> list[Problem]:
        """The problems of a row's object mesh (and its object id's), and its warnings."""
        op = paths["object_mesh"]
        key = self.object_key(op)
        if isinstance(key, MeshError):
            return [Problem(i, sid, "object_mesh", str(key))]
        self.object_content(key, op)
        problems = [Problem(i, sid, "object_mesh", f"{c}: {op}") for c in self.objects[key]]
        if self.warnings is not None:
            self.warn(i, sid, record, key, op, paths.get("hand_mesh"), touch)
        oid = record.get("object_id")
        if isinstance(oid, str):
            if oid not in self.object_first:
                self.object_first[oid] = (i, key, op)
            elif self.object_first[oid][1] != key:
                r0, k0, p0 = self.object_first[oid]
                problems.append(Problem(i, sid, "object_mesh", object_id_conflict(oid, r0, p0, k0, key, op)))
        return problems

    def warn(self, i: int, sid: str | None, record: dict[str, Any], key: str, op: Path, hp: Path | None,
             touch: bool) -> None:
        """A row's warnings: its object's notes, its hand's scale (once a hand), and
        whether the hand touches the object."""
        self.warnings += [Problem(i, sid, "object_mesh", f"{c}: {op}") for c in self.object_notes[key]]
        if hp in self.hand_vertices and hp not in self.hand_scale_warned:
            self.hand_scale_warned.add(hp)
            self.warnings += [Problem(i, sid, "hand_mesh", f"{c}: {hp}")
                              for c in scale_warnings(None, self.hand_vertices[hp], self.settings)]
        if hp in self.hand_vertices and key in self.object_meshes and touch:
            try:
                sample = sample_of(record, self.base)
            except Exception:  # a row with table problems: they are reported already
                return
            note = touch_warning(self.hand_vertices[hp], *self.object_meshes[key], sample, self.settings.validate,
                                 self.settings.scene.margin_m)
            if note is not None:
                self.warnings.append(Problem(i, sid, "hand_mesh", note))


def scale_warnings(object_vertices: np.ndarray | None, hand_vertices: np.ndarray | None,
                   settings: Settings) -> list[str]:
    """A warning for an object or hand (vertices (V, 3), m) whose largest extent lies
    outside validate.object_size_m or validate.hand_size_m: a mesh in millimetres
    (1000 times too big) or centimetres."""
    validate = settings.validate
    out = []
    for what, vertices, key, (lo, hi) in (("object", object_vertices, "object_size_m", validate.object_size_m),
                                          ("hand", hand_vertices, "hand_size_m", validate.hand_size_m)):
        if vertices is None or not len(vertices):  # no mesh: its own problem, not a scale
            continue
        extent = largest_extent(vertices)
        if not lo <= extent <= hi:
            out.append(
                f"implausible {what} scale: its largest extent is {100 * extent:.3g} cm, outside "
                f"validate.{key} = {100 * lo:g}-{100 * hi:g} cm (a mesh in millimetres is 1000 times too big)"
            )
    return out


def touch_warning(hand_vertices: np.ndarray, object_vertices: np.ndarray, object_faces: np.ndarray,
                  sample: "Sample", validate: ValidateSettings, margin_m: float) -> str | None:
    """A warning for a hand (vertices (V, 3), world frame, m) whose least distance to
    the object (its mesh (vertices in its own frame, m; faces), placed by the sample's
    pose) is more than validate.touch_margins times the contact margin ``margin_m``
    (scene.margin_m): it touches nothing and will fall. The distance is of
    validate.touch_points hand vertices (evenly strided) to the object's surface
    (trimesh proximity)."""
    import trimesh

    from forcelabel.meshes import quat_to_matrix

    limit = float(validate.touch_margins) * float(margin_m)
    hand = np.asarray(hand_vertices, dtype=np.float64)
    stride = max(1, int(math.ceil(len(hand) / int(validate.touch_points))))
    rotation = quat_to_matrix(sample.quaternion)
    local = (hand[::stride] - sample.position) @ rotation  # the hand in the object's frame
    mesh = trimesh.Trimesh(object_vertices, object_faces, process=False)
    _, distance, _ = trimesh.proximity.closest_point(mesh, local)
    least = float(np.min(distance))
    if least <= limit:
        return None
    return (
        f"the hand touches nothing: its least distance to the object is {100 * least:.3g} cm, more than "
        f"validate.touch_margins = {validate.touch_margins:g} contact margins ({100 * limit:.3g} cm); "
        "check the object's pose and the hand's frame"
    )


def _object_notes(faces: np.ndarray, max_faces: int) -> list[str]:
    """The warnings of a readable object mesh (faces (F, 3), vertices merged); CoACD
    refuses one of more than ``max_faces`` faces (decompose.object.max_faces)."""
    from forcelabel.meshes import open_edges

    notes = []
    n_open = open_edges(faces)
    if n_open:
        notes.append(
            f"not a closed surface ({n_open} open edges): CoACD rebuilds its surface first, "
            "which can take minutes and gives more, coarser hulls; close its holes"
        )
    if len(faces) > max_faces:
        notes.append(
            f"{len(faces)} faces, more than decompose.object.max_faces = {max_faces}: its samples "
            "will fail; simplify the mesh first"
        )
    return notes


def _mano_problems(row: int, sid: str | None, record: dict[str, Any], base: Path,
                   mano_path: str | None) -> list[Problem]:
    """The problems of a hand given by MANO parameters: its model (the row's, else
    ``mano_path``, hand.mano_path), template and betas."""
    from forcelabel.hand.params import mano_model

    template, model = (
        _resolve(base, record[c]) if isinstance(record.get(c), str) and record[c] else None
        for c in ("mano_v_template", "mano_model")
    )
    side = record["side"]
    try:
        folder = model_folder(model, mano_path)
        hand = mano_model(folder, side)
    except (OSError, ValueError) as err:
        return [Problem(row, sid, "mano_model", str(err))]
    except Exception as err:  # an unpicklable or foreign file
        return [Problem(row, sid, "mano_model", f"unreadable MANO model in {folder} ({type(err).__name__}: {err})")]
    problems = []
    if template is not None:
        try:
            mano_model(folder, side, template)
        except (MeshError, ValueError) as err:
            problems.append(Problem(row, sid, "mano_v_template", str(err)))
    betas = record.get("mano_betas")
    if isinstance(betas, (list, tuple)) and len(betas) > hand.n_betas:
        problems.append(Problem(row, sid, "mano_betas", f"{len(betas)} betas, the MANO model has {hand.n_betas}"))
    if isinstance(betas, (list, tuple)) and side == "left" and getattr(hand, "unchecked_left", False):
        problems.append(Problem(row, sid, "mano_betas", f"betas on a left hand need MANO_RIGHT.pkl beside "
                                f"MANO_LEFT.pkl in {folder} (the left shapedirs fix)"))
    return problems


def format_problems(problems: list[Problem], path: str | Path, label: str = "") -> str:
    """One line per problem, ``LINE 4 (sample s03) hand_mesh: cause`` (a Parquet
    manifest's: ``ROW 3``, its data rows from 1), then a count line;
    ``label`` (as ``WARNING``) leads each line and replaces 'problem' in the count."""
    lines = []
    by_line = Path(path).suffix.lower() != ".parquet"
    for p in problems:
        # a TSV's rows by the file's lines (the header is line 1, so data row 1 is line 2)
        where = "HEADER" if p.row == 0 else (f"LINE {p.row + 1}" if by_line else f"ROW {p.row}")
        who = (
            "" if p.row == 0 else (f" (sample {p.sample_id})" if p.sample_id else " (no sample id)")
        )
        col = f" {p.column}" if p.column else ""
        lines.append(f"{label + ' ' if label else ''}{where}{who}{col}: {p.cause}")
    rows = {p.row for p in problems if p.row > 0}
    n = len(problems)
    noun = label.lower() if label else "problem"
    lines.append(
        f"{path}: {n} {noun}{'s' if n != 1 else ''}"
        + (f" in {len(rows)} row{'s' if len(rows) != 1 else ''}" if rows else "")
    )
    return "\n".join(lines)

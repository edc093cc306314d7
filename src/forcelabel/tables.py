"""Parquet tables shared by the phases: columns with their units, reproducible files.

Every table forcelabel writes (label shards, points shards, grasp metrics, generated
grasps, maps, prepared and imported manifests) goes through :func:`write_table`:
the same table gives the same bytes, written atomically.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from forcelabel.files import write_bytes_atomic
from forcelabel.version import __version__


def schema_field(name: str, type_: pa.DataType, unit: str, description: str, nullable: bool = True) -> pa.Field:
    """A table column (pyarrow field) with its unit and description in the field metadata."""
    return pa.field(name, type_, nullable=nullable, metadata={"unit": unit, "description": description})


def with_metadata(schema: pa.Schema, table: str, extra: dict) -> pa.Schema:
    """``schema`` with table-level metadata: the table's name, forcelabel's version,
    and each of ``extra`` as sorted JSON under ``forcelabel.<key>``."""
    meta = {
        "forcelabel.table": table,
        "forcelabel.version": __version__,
        **{f"forcelabel.{k}": json.dumps(v, sort_keys=True) for k, v in extra.items()},
    }
    return schema.with_metadata(meta)


def parquet_bytes(table: pa.Table, compression: str = "zstd", row_group_size: int | None = None) -> bytes:
    """The table as Parquet bytes: reproducible (no timestamps, no paths)."""
    buf = io.BytesIO()
    pq.write_table(table, buf, compression=compression, row_group_size=row_group_size)
    return buf.getvalue()


def write_table(
    path: str | Path, table: pa.Table, compression: str = "zstd", row_group_size: int | None = None
) -> None:
    """Write ``table`` to ``path`` as Parquet (:func:`parquet_bytes`), atomically."""
    write_bytes_atomic(path, parquet_bytes(table, compression, row_group_size))

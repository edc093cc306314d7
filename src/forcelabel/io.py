"""File I/O shared by the stages: atomic writes and per-sample failure records.

Every per-sample stage writes exactly one output file. When a sample cannot be
labelled for a reason a rerun cannot fix (a bad mesh, CoACD failing, an unstable
simulation) the stage writes a *failure record* in place of its output, and the
stages after it pass the record on, so that the sample still gets its row in the
samples table. Nothing is ever half-written: files are written next to their
destination and renamed into place.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np


class StageFailure(Exception):
    """A sample cannot pass ``stage`` for ``reason``; rerunning will not help."""

    def __init__(self, stage: str, reason: str):
        super().__init__(f"{stage}: {reason}")
        self.stage = stage
        self.reason = reason


@dataclass(frozen=True)
class Failure:
    """The failure record of one sample: the stage that failed and why."""

    stage: str
    reason: str


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; rename it into place on success.

    The temporary name is fixed (``.<name>.tmp``): one job writes one output, so a
    write that a kill interrupted is overwritten by the rerun, never left behind.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp_path = path.with_name(f".{path.name}.tmp")
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    write_bytes_atomic(path, text.encode())


def save_npz(path: str | Path, **arrays: np.ndarray) -> None:
    """Write arrays to an uncompressed ``.npz`` atomically, byte-reproducibly.

    ``np.savez`` stamps zip entries with the current time; writing through a fixed
    timestamp keeps the same arrays giving the same bytes.
    """
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for name in sorted(arrays):
            arr = np.asarray(arrays[name])
            if arr.dtype == object:
                raise TypeError(f"save_npz: {name} is an object array")
            member = io.BytesIO()
            np.lib.format.write_array(member, arr, allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            zf.writestr(info, member.getvalue())
    write_bytes_atomic(path, buf.getvalue())


def load_npz(path: str | Path) -> dict[str, np.ndarray]:
    """Read an ``.npz`` written by :func:`save_npz` into a plain dict."""
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def write_failure(path: str | Path, failure: Failure) -> None:
    """Write ``failure`` as the stage output at ``path`` (an ``.npz``)."""
    save_npz(path, failed_stage=np.array(failure.stage), failed_reason=np.array(failure.reason))


def read_failure(arrays: dict[str, np.ndarray]) -> Failure | None:
    """The failure record held in a stage output's arrays, or None."""
    if "failed_stage" not in arrays:
        return None
    return Failure(str(arrays["failed_stage"]), str(arrays["failed_reason"]))


def write_json_atomic(path: str | Path, obj: object) -> None:
    """Write ``obj`` as sorted, indented JSON atomically."""
    write_text_atomic(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")

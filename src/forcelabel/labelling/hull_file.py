"""Stage 1's hull file (rules ``decompose_object``, ``decompose_hand``; read by stage
2, ``scene``): a list of convex hulls as one byte-reproducible ``.npz``.

Arrays (written through :func:`forcelabel.files.save_npz`)::

    vertices        (N, 3) float64   all hulls' vertices, concatenated
    faces           (M, 3) int64     indices local to each hull
    vertex_offsets  (H+1,) int64     hull h: vertices[vertex_offsets[h]:vertex_offsets[h+1]]
    face_offsets    (H+1,) int64     hull h: faces[face_offsets[h]:face_offsets[h+1]]
    part_ids        (H,)   int64     hands only: the part of each hull
    error_m         (3,)   float64   objects only: the hulls' error against the mesh,
                                     inside, outside, uncovered (m; labelling.hull_error)
    threshold       ()     float64   objects only: the CoACD threshold that made them
    sha256          ()     str       of the arrays above (:func:`hulls_digest`)

or a failure record (:func:`forcelabel.failures.write_failure`) in its place. Hulls
are in the frame of their mesh: the world frame for a (mirrored-to-right) hand, the
object's own frame for an object.
"""

from __future__ import annotations

import functools
import hashlib
import io
import logging
import os
from pathlib import Path

import numpy as np

from forcelabel.failures import Failure, read_failure
from forcelabel.files import load_npz, save_npz
from forcelabel.labelling.hull_error import HullError
from forcelabel.labelling.hulls import Hull

log = logging.getLogger(__name__)


#: The hull file array holding the sha256 of the others.
DIGEST = "sha256"


def hulls_digest(arrays: dict[str, np.ndarray]) -> str:
    """sha256 (hex) of a hull file's arrays (every one but the digest itself): names,
    dtypes, shapes and bytes, in name order."""
    digest = hashlib.sha256()
    for name in sorted(arrays):
        if name == DIGEST:
            continue
        arr = np.ascontiguousarray(arrays[name])
        digest.update(f"{name}:{arr.dtype.str}:{arr.shape}:".encode())
        digest.update(arr.tobytes())
    return digest.hexdigest()


#: The arrays of a hull file that say its hulls' shape (not their recorded error).
GEOMETRY = ("vertices", "faces", "vertex_offsets", "face_offsets", "part_ids")


def geometry_key(path: str | Path | None) -> str:
    """The digest (sha256, 16 hex digits) of a hull file's geometry (:data:`GEOMETRY`:
    the hulls, not the error recorded with them); ``failed`` for a failure record,
    ``missing`` for no file or one that cannot be read. Read once per process while the
    file's size and modification time stay."""
    if path is None:
        return "missing"
    try:
        st = os.stat(path)
    except OSError:
        return "missing"
    return _geometry_key(os.fspath(path), st.st_mtime_ns, st.st_size)


@functools.lru_cache(maxsize=256)
def _geometry_key(path: str, mtime_ns: int, size: int) -> str:
    try:
        arrays = load_npz(path)
    except Exception:
        return "missing"
    if read_failure(arrays) is not None:
        return "failed"
    return hulls_digest({k: v for k, v in arrays.items() if k in GEOMETRY})[:16]


def save_hulls(
    path: str | Path, hulls: list[Hull], part_ids: list[int] | np.ndarray | None = None,
    error: HullError | None = None, threshold: float | None = None,
) -> None:
    """Write hulls (list of (vertices (k,3), faces (m,3))) to ``path`` atomically, with
    the sha256 of their arrays inside (``sha256``), which :func:`load_hulls` checks; an
    object's hulls with their ``error`` and the CoACD ``threshold`` that made them."""
    vertices = [np.asarray(v, dtype=np.float64).reshape(-1, 3) for v, _ in hulls]
    faces = [np.asarray(f, dtype=np.int64).reshape(-1, 3) for _, f in hulls]
    arrays = {
        "vertices": np.concatenate(vertices) if vertices else np.zeros((0, 3)),
        "faces": np.concatenate(faces) if faces else np.zeros((0, 3), dtype=np.int64),
        "vertex_offsets": np.cumsum([0] + [len(v) for v in vertices]).astype(np.int64),
        "face_offsets": np.cumsum([0] + [len(f) for f in faces]).astype(np.int64),
    }
    if part_ids is not None:
        part_ids = np.asarray(part_ids, dtype=np.int64).reshape(-1)
        if len(part_ids) != len(hulls):
            raise ValueError(f"save_hulls: {len(part_ids)} part ids for {len(hulls)} hulls")
        arrays["part_ids"] = part_ids
    if error is not None:
        arrays["error_m"] = np.array([error.inside_m, error.outside_m, error.uncovered_m], dtype=np.float64)
    if threshold is not None:
        arrays["threshold"] = np.array(float(threshold))
    arrays[DIGEST] = np.array(hulls_digest(arrays))
    save_npz(path, **arrays)


def unpack_hulls(arrays: dict[str, np.ndarray]) -> tuple[list[Hull], np.ndarray | None]:
    if DIGEST in arrays and str(arrays[DIGEST]) != hulls_digest(arrays):
        raise ValueError("hull file: its content does not match the sha256 it holds (damaged)")
    v, f = arrays["vertices"], arrays["faces"]
    vo, fo = arrays["vertex_offsets"], arrays["face_offsets"]
    if len(vo) != len(fo) or vo[-1] != len(v) or fo[-1] != len(f):
        raise ValueError("hull file: offsets do not match the vertex and face arrays")
    hulls = [(v[vo[h] : vo[h + 1]], f[fo[h] : fo[h + 1]]) for h in range(len(vo) - 1)]
    return hulls, arrays.get("part_ids")


def load_hulls(path: str | Path) -> tuple[list[Hull], np.ndarray | None] | Failure:
    """Read a hull file: (hulls, part_ids or None), or the :class:`Failure` it records.
    Raises ValueError for a file whose arrays do not match the sha256 inside it."""
    arrays = load_npz(path)
    failure = read_failure(arrays)
    if failure is not None:
        return failure
    return unpack_hulls(arrays)


def read_hull_error(path: str | Path) -> tuple[HullError, float] | None:
    """An object hull file's recorded error and CoACD threshold; None for a failure
    record or a file without them (a hand's, or one written before they were kept)."""
    arrays = load_npz(path)
    if read_failure(arrays) is not None or "error_m" not in arrays:
        return None
    inside, outside, uncovered = (float(x) for x in arrays["error_m"])
    threshold = float(arrays["threshold"]) if "threshold" in arrays else float("nan")
    return HullError(inside, outside, uncovered), threshold


def read_cache_entry(path: Path) -> tuple[bytes, int] | None:
    """A cache entry's bytes and hull count, read once and checked (its sha256, at
    least one hull); None for a missing, damaged or torn entry."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return None
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
        if DIGEST not in arrays or read_failure(arrays) is not None:
            raise ValueError("not a hull file with its sha256")
        hulls, _ = unpack_hulls(arrays)
    except Exception as err:  # a damaged entry (zip, npy, digest): recompute it
        log.warning("ignoring damaged cache entry %s (%s)", path, err)
        return None
    return (data, len(hulls)) if hulls else None

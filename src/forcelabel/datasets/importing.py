"""Stage 0 (rule ``import_dataset``, ``forcelabel import``): what the dataset importers
share: reading a dataset's pickles safely, the manifest they write, the frames they
skip, and the turn that brings a dataset's gravity onto -z.

An importer (:mod:`forcelabel.datasets.grab`, :mod:`forcelabel.datasets.ho3d`) turns a
dataset's own files into rows of a manifest (docs/input.md) whose hands are MANO
parameters, and writes

- ``manifest.parquet`` (the ``--out`` path): one row per frame kept, with the
  dataset's ``split``, the ``source`` file and its ``frame`` as extra columns;
- ``<stem>.skipped.tsv`` beside it: every frame or file left out for bad input, with
  the cause (``source``, ``frame``, ``reason``; ``frame`` -1 for a whole file);
- ``<stem>.split.yaml`` beside it (GRAB): a config file holding ``train.test_objects``,
  the dataset's test objects that the manifest holds, for ``snakemake train
  --configfile``.

All are written beside their destination and renamed into place; the same files and
settings give the same bytes.
"""

from __future__ import annotations

import pickle
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from forcelabel.files import write_text_atomic
from forcelabel.hand.params import rotation_onto, turn_params

#: The manifest columns an importer writes, in order (docs/input.md).
IMPORT_COLUMNS = (
    "sample_id", "side", "object_id", "object_mesh", "obj_x", "obj_y", "obj_z",
    "obj_qw", "obj_qx", "obj_qy", "obj_qz", "mano_global_orient", "mano_hand_pose", "mano_transl",
    "mano_betas", "mano_v_template", "mano_model", "split", "source", "frame",
)  # fmt: skip

DOWN = np.array([0.0, 0.0, -1.0])


@dataclass(frozen=True)
class Skipped:
    """A frame (or, with frame -1, a whole file) left out, and why."""

    source: str
    frame: int
    reason: str


@dataclass
class Imported:
    """An importer's result: the manifest rows (dicts of :data:`IMPORT_COLUMNS`), what
    it left out for bad input, and counts of frames by what became of them."""

    rows: list[dict[str, Any]] = field(default_factory=list)
    skipped: list[Skipped] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    test_objects: tuple[str, ...] = ()

    def count(self, what: str, n: int = 1) -> None:
        self.counts[what] = self.counts.get(what, 0) + int(n)

    def summary(self) -> str:
        """One line per count, then the kept rows by side and split."""
        lines = [f"{what}: {n}" for what, n in self.counts.items()]
        by = {}
        for row in self.rows:
            key = f"{row['split']} {row['side']}"
            by[key] = by.get(key, 0) + 1
        lines += [f"rows {key}: {n}" for key, n in sorted(by.items())]
        lines.append(f"rows: {len(self.rows)}, skipped for bad input: {len(self.skipped)}")
        return "\n".join(lines)


class SafeUnpickler(pickle.Unpickler):
    """Unpickles a dataset's own pickles (HO-3D metas, the object arrays of GRAB's
    sequence files; Python 2 or 3): numpy arrays and plain builtins only, so that a
    file cannot run code when it is read."""

    _NUMPY = {"_reconstruct", "ndarray", "dtype", "scalar", "_frombuffer"}
    _BUILTINS = {"object", "dict", "list", "tuple", "int", "float", "complex", "bool", "str", "bytes",
                 "bytearray", "set", "frozenset", "slice"}  # fmt: skip

    def __init__(self, fh):
        super().__init__(fh, encoding="latin1")

    def find_class(self, module: str, name: str):
        if (module == "numpy" or module.startswith("numpy.")) and name in self._NUMPY:
            if module.startswith("numpy.core"):
                module = "numpy._core" + module[len("numpy.core"):]
            return super().find_class(module, name)
        if module in ("copy_reg", "copyreg") and name == "_reconstructor":
            return super().find_class(module, name)
        if module in ("__builtin__", "builtins") and name in self._BUILTINS:
            return super().find_class(module, name)
        if module == "_codecs" and name == "encode":
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"refusing to load {module}.{name}")


def _storage_from_bytes(data: bytes):
    """A pickled torch storage's bytes loaded with ``weights_only`` (tensors alone, no code)."""
    import io

    import torch

    return torch.load(io.BytesIO(data), weights_only=True)


class TorchSafeUnpickler(SafeUnpickler):
    """:class:`SafeUnpickler` that also reads the torch tensors a dataset pickled
    (OakInk-Image's annotations): a tensor's rebuild, its storage loaded with
    ``weights_only`` (torch's own unpickler would run the storage's pickle unchecked)."""

    #: what a pickled tensor needs beyond SafeUnpickler's: its rebuild and its dict
    TENSOR_CLASSES = frozenset({("torch._utils", "_rebuild_tensor_v2"), ("collections", "OrderedDict")})

    def find_class(self, module: str, name: str):
        if (module, name) in self.TENSOR_CLASSES:
            return pickle.Unpickler.find_class(self, module, name)
        if (module, name) == ("torch.storage", "_load_from_bytes"):
            return _storage_from_bytes
        return super().find_class(module, name)


def read_npz(path: Path) -> dict[str, Any]:
    """An ``.npz`` archive's arrays, object arrays unpickled by :class:`SafeUnpickler`
    (what ``np.load(path, allow_pickle=True)`` reads, without running a file's code)."""
    if not zipfile.is_zipfile(path):
        raise ValueError("not an .npz archive")
    out = {}
    with zipfile.ZipFile(path) as zf:
        for member in zf.namelist():
            if not member.endswith(".npy"):
                continue
            with zf.open(member) as fh:
                try:
                    out[member[: -len(".npy")]] = read_npy_stream(fh)
                except ValueError as err:
                    raise ValueError(f"{member}: {err}") from None
    return out


def read_npy_stream(fh) -> Any:
    """One ``.npy`` array from an open binary file, an object array's content
    unpickled by :class:`SafeUnpickler` (what ``np.load(..., allow_pickle=True)``
    reads, without running a file's code)."""
    version = np.lib.format.read_magic(fh)
    if version == (1, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
    elif version == (2, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
    else:
        raise ValueError(f".npy format version {version} not read")
    if dtype.hasobject:
        return SafeUnpickler(fh).load()
    return np.frombuffer(fh.read(), dtype=dtype).reshape(shape, order="F" if fortran else "C")


def gravity_turn(gravity: np.ndarray) -> np.ndarray:
    """The least rotation Q (3, 3) taking the dataset's gravity direction onto -z."""
    return rotation_onto(np.asarray(gravity, dtype=np.float64), DOWN)


def object_pose(rotation: np.ndarray, position: np.ndarray, turn: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The manifest pose of an object placed at world = R u + p in the dataset's frame,
    after the turn Q: position Q p (3,) m and the quaternion (4,) of Q R, w first, w >= 0."""
    from scipy.spatial.transform import Rotation

    r = np.asarray(turn, dtype=np.float64) @ np.asarray(rotation, dtype=np.float64)
    q = Rotation.from_matrix(r).as_quat(scalar_first=True)
    if q[0] < 0:
        q = -q
    return np.asarray(turn, dtype=np.float64) @ np.asarray(position, dtype=np.float64), q


def hand_params(global_orient, transl, root, turn) -> tuple[np.ndarray, np.ndarray]:
    """The hand's (global_orient (3,), transl (3,)) after the turn Q (about the world
    origin; ``root`` (3,) m is the shaped rest root joint); unchanged when Q is I."""
    global_orient = np.asarray(global_orient, dtype=np.float64)
    transl = np.asarray(transl, dtype=np.float64)
    if np.array_equal(turn, np.eye(3)):
        return global_orient, transl
    return turn_params(global_orient, transl, root, turn)


def row(
    sample_id: str, side: str, object_id: str, object_mesh: Path, position, quaternion, global_orient, hand_pose,
    transl, mano_model: Path, split: str, source: str, frame: int, betas=None, v_template: Path | None = None,
) -> dict[str, Any]:
    """One manifest row of an imported frame (floats as Python floats, paths as strings)."""

    def floats(a):
        return [float(v) for v in np.asarray(a, dtype=np.float64).reshape(-1)]

    position, quaternion = floats(position), floats(quaternion)
    return {
        "sample_id": sample_id, "side": side, "object_id": object_id, "object_mesh": str(object_mesh),
        "obj_x": position[0], "obj_y": position[1], "obj_z": position[2],
        "obj_qw": quaternion[0], "obj_qx": quaternion[1], "obj_qy": quaternion[2], "obj_qz": quaternion[3],
        "mano_global_orient": floats(global_orient), "mano_hand_pose": floats(hand_pose),
        "mano_transl": floats(transl), "mano_betas": None if betas is None else floats(betas),
        "mano_v_template": None if v_template is None else str(v_template), "mano_model": str(mano_model),
        "split": split, "source": source, "frame": int(frame),
    }  # fmt: skip


def manifest_table(rows: list[dict[str, Any]]):
    """The manifest of imported rows as a pyarrow Table (lists as list<double>)."""
    import pyarrow as pa

    types = {
        "frame": pa.int64(),
        **{c: pa.float64() for c in IMPORT_COLUMNS if c.startswith("obj_")},
        **{c: pa.list_(pa.float64()) for c in ("mano_global_orient", "mano_hand_pose", "mano_transl", "mano_betas")},
    }
    return pa.table(
        {c: pa.array([r[c] for r in rows], types.get(c, pa.string())) for c in IMPORT_COLUMNS}
    )


def sidecar(out: str | Path, kind: str) -> Path:
    """``<stem>.<kind>`` beside the manifest ``out``."""
    out = Path(out)
    return out.with_name(f"{out.stem}.{kind}")


def write_import(out: str | Path, imported: Imported) -> list[Path]:
    """Write the manifest (Parquet), its skipped list (TSV) and its split (YAML)."""
    import yaml

    from forcelabel.tables import write_table

    write_table(out, manifest_table(imported.rows), compression="snappy")
    lines = ["source\tframe\treason"] + [f"{s.source}\t{s.frame}\t{s.reason}" for s in imported.skipped]
    skipped = sidecar(out, "skipped.tsv")
    write_text_atomic(skipped, "\n".join(lines) + "\n")
    written = [Path(out), skipped]
    if imported.test_objects:
        split = sidecar(out, "split.yaml")
        present = sorted({r["object_id"] for r in imported.rows} & set(imported.test_objects))
        text = (
            "# The dataset's test objects in this manifest: snakemake train --configfile THIS_FILE\n"
            + yaml.safe_dump({"train": {"test_objects": present or None}}, sort_keys=True)
        )
        write_text_atomic(split, text)
        written.append(split)
    return written


__all__ = [
    "IMPORT_COLUMNS",
    "Imported",
    "SafeUnpickler",
    "Skipped",
    "TorchSafeUnpickler",
    "gravity_turn",
    "hand_params",
    "manifest_table",
    "object_pose",
    "read_npy_stream",
    "read_npz",
    "row",
    "sidecar",
    "write_import",
]

"""The points shards as a PyTorch ``Dataset``: streamed, rotated, split by object.

:class:`PointsDataset` indexes the shards by reading two small columns (sample and
object ids, and the weight); each item is then read alone, one Parquet row group (a
shard holds one sample per row group, :mod:`forcelabel.learning.points`), so no dataset is
ever loaded whole.

An item is in the *model frame*: the object as it stood in the world at its label
frame (so that gravity points where it pointed when the forces were measured),
centred on its centre of mass, then turned by the augmentation rotation, drawn from
(seed, epoch, item): the same epoch gives the same rotations, whatever the order or
the process. ``vertical``: about the vertical (the gravity axis) by an angle uniform
in [-rotation_deg, rotation_deg], so that gravity stays where it was (-z). ``tilt``
(the method's authors'): that turn, then a tilt by an angle uniform in
[0, tilt_deg] about a horizontal axis of uniform direction; the whole scene turns,
gravity with it, so the label's physics holds (the forces balance the same gravity,
now in another direction of the model frame). ``gravity`` (m/s^2, model frame) comes
with every item and the model takes its direction as an input: trained on tilted
items it reads the object's pose relative to gravity, not to the frame's z axis.

Split: :func:`split_objects` holds out whole objects (by ``object_id``), so test
objects are never seen in training. Samples whose labels the sanity checks flagged
(``flagged``, :mod:`forcelabel.labelling.sanity`) are left out of training and
evaluation with ``train.drop_flagged`` (the default), after the split, so that the
split does not depend on the flags. Every other labelled sample is used: a manifest row is
one single-hand frame, and "every 10th frame" of a sequence dataset (docs/method.md 8) is
applied when its manifest is written (the dataset importers' frame stride).

Force classes: an item's class of F_i is counted against the bin edges the dataset
is given (the model's: fitted to the training split's forces, :func:`force_values`).
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import torch

from forcelabel.hand.kinematics import axis_angle_to_matrix_np
from forcelabel.learning.points import force_class

ROTATION_NONE = "none"
ROTATION_VERTICAL = "vertical"
ROTATION_TILT = "tilt"
ROTATIONS = (ROTATION_NONE, ROTATION_VERTICAL, ROTATION_TILT)

_ITEM_COLUMNS = [
    "points", "normals", "contact", "part", "force",
    "rotation", "com", "gravity_object", "weight",
]


@dataclass(frozen=True)
class Entry:
    """Where one sample lives: shard file and row group, with its ids and weight."""

    path: str
    row_group: int
    sample_id: str
    object_id: str
    weight: float
    stable: bool
    flagged: bool = False


def shard_paths(points: str | Path | Sequence[str | Path]) -> list[str]:
    """The shard files of ``points``: a folder (its ``*.parquet``, sorted), a file, or
    a list of folders and files."""
    items = [points] if isinstance(points, (str, Path)) else list(points)
    out: list[str] = []
    for item in items:
        if Path(item).is_dir():
            out += sorted(str(p) for p in Path(item).glob("*.parquet"))
        else:
            out.append(str(item))
    return out


def scan(points) -> list[Entry]:
    """Every sample of the shards, reading only the id, weight, stable and flagged
    columns (a shard written before ``flagged`` existed reads as not flagged)."""
    entries = []
    for path in shard_paths(points):
        pf = pq.ParquetFile(path)
        columns = ["sample_id", "object_id", "weight", "stable"]
        has_flag = "flagged" in pf.schema_arrow.names
        table = pf.read(columns=columns + (["flagged"] if has_flag else [])).to_pydict()
        flagged = table["flagged"] if has_flag else [False] * len(table["sample_id"])
        # one sample per row group (points.run_points); count rows per group anyway
        rg_of_row = np.repeat(np.arange(pf.num_row_groups),
                              [pf.metadata.row_group(k).num_rows for k in range(pf.num_row_groups)])
        within = (np.concatenate([np.arange(pf.metadata.row_group(k).num_rows) for k in range(pf.num_row_groups)])
                  if pf.num_row_groups else np.zeros(0, int))
        for r, sid in enumerate(table["sample_id"]):
            if within[r] != 0:
                raise ValueError(f"{path}: row group {rg_of_row[r]} holds more than one sample")
            entries.append(Entry(path, int(rg_of_row[r]), sid, table["object_id"][r], float(table["weight"][r]),
                                 bool(table["stable"][r]), bool(flagged[r])))
    return entries


def split_objects(
    object_ids: Sequence[str],
    test_fraction: float = 0.2,
    seed: int = 0,
    test_objects: Sequence[str] | None = None,
) -> tuple[list[str], list[str]]:
    """(train, test) object ids: ``test_objects`` if given, else round(test_fraction *
    n) of the distinct ids (at least one on each side when there are two or more),
    drawn with ``seed``; both sorted."""
    ids = sorted(set(object_ids))
    if test_objects is not None:
        unknown = set(test_objects) - set(ids)
        if unknown:
            raise ValueError(f"test_objects not in the dataset: {sorted(unknown)}")
        test = sorted(set(test_objects))
    else:
        n_test = int(round(test_fraction * len(ids)))
        if len(ids) >= 2:
            n_test = min(max(n_test, 1), len(ids) - 1)
        else:
            n_test = 0
        order = np.random.default_rng(seed).permutation(len(ids))
        test = sorted(ids[k] for k in order[:n_test])
    train = [i for i in ids if i not in test]
    return train, test


def validation_split(train_objects: Sequence[str], fraction: float, seed: int = 0) -> tuple[list[str], list[str]]:
    """(train, validation) object ids of the training objects: round(fraction * n) kept
    out for validation (at least one when fraction > 0 and two or more are left to
    train on; none when fraction is 0), drawn with ``seed`` apart from the test draw;
    both sorted."""
    ids = sorted(set(train_objects))
    n_val = int(round(fraction * len(ids)))
    if fraction > 0 and len(ids) >= 3:
        n_val = min(max(n_val, 1), len(ids) - 2)
    elif len(ids) < 3:
        n_val = 0
    order = np.random.default_rng([seed, 1]).permutation(len(ids))
    val = sorted(ids[k] for k in order[:n_val])
    return [i for i in ids if i not in val], val


def force_values(entries: Sequence[Entry]) -> np.ndarray:
    """Every point force F_i (N) of the samples of ``entries``, concatenated: what the
    force classes are fitted to. Reads the ``force`` column alone."""
    by_path: dict[str, set[int]] = {}
    for e in entries:
        by_path.setdefault(e.path, set()).add(e.row_group)
    out = []
    for path in sorted(by_path):
        pf = pq.ParquetFile(path)
        for rg in sorted(by_path[path]):
            out.append(_flat(pf.read_row_group(rg, columns=["force"])["force"], np.float64))
    return np.concatenate(out) if out else np.zeros(0)


def epoch_order(n: int, seed: int, epoch: int) -> np.ndarray:
    """The item order of an epoch: a permutation from (seed, epoch) alone."""
    return np.random.default_rng([seed, epoch, 0x0DE]).permutation(n)


def vertical_rotation(gravity: np.ndarray, angle: float) -> np.ndarray:
    """The rotation by ``angle`` (rad) about the vertical axis -gravity (Rodrigues)."""
    k = -np.asarray(gravity, dtype=np.float64)
    k = k / np.linalg.norm(k)
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * kx + (1.0 - math.cos(angle)) * (kx @ kx)


def tilt_rotation(gravity: np.ndarray, azimuth: float, angle: float) -> np.ndarray:
    """The tilt (3, 3) by ``angle`` (rad) about the horizontal axis (perpendicular to
    ``gravity``) at ``azimuth`` (rad) from the horizontal axis nearest the frame's x."""
    g = np.asarray(gravity, dtype=np.float64)
    g = g / np.linalg.norm(g)
    ref = np.array([1.0, 0.0, 0.0]) if abs(g[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = ref - g * (g @ ref)
    e1 = e1 / np.linalg.norm(e1)
    e2 = np.cross(g, e1)
    return axis_angle_to_matrix_np(angle * (math.cos(azimuth) * e1 + math.sin(azimuth) * e2))


def _flat(column, dtype) -> np.ndarray:
    """The values of a (nested) list column, flattened, as numpy."""
    while pa.types.is_list(column.type) or pa.types.is_fixed_size_list(column.type):
        column = pc.list_flatten(column)
    return np.array(column.to_numpy(zero_copy_only=False), dtype=dtype)


class PointsDataset(torch.utils.data.Dataset):
    """The samples of the points shards, one item per sample, in the model frame.

    ``entries``: from :func:`scan` (filter them first, e.g. by object); ``rotation``:
    "vertical" or "tilt" (augment, the module docstring; ``tilt_deg`` the tilt's
    largest angle, degrees) or "none"; ``edges``: the force classes' bin edges (N);
    call :meth:`set_epoch` before each epoch. Items are dicts of tensors: xyz (N, 3)
    m, normals (N, 3), gravity (3,) m/s^2, contact (N,), part (N,), force (N,) N,
    force_class (N,) (with ``edges``), weight (), index ().
    """

    def __init__(
        self,
        entries: Sequence[Entry],
        rotation: str = ROTATION_NONE,
        rotation_deg: float = 180.0,
        seed: int = 0,
        open_files: int = 8,
        edges: np.ndarray | None = None,
        tilt_deg: float = 0.0,
    ):
        if rotation not in ROTATIONS:
            raise ValueError(f"rotation: {rotation!r} is not one of {', '.join(ROTATIONS)}")
        self.entries = list(entries)
        self.rotation = rotation
        self.rotation_deg = float(rotation_deg)
        self.tilt_deg = float(tilt_deg)
        self.seed = int(seed)
        self.epoch = 0
        self.edges = None if edges is None else np.asarray(edges, dtype=np.float64)
        self._files: OrderedDict[str, pq.ParquetFile] = OrderedDict()
        self._open_files = open_files

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.entries)

    def _file(self, path: str) -> pq.ParquetFile:
        pf = self._files.pop(path, None) or pq.ParquetFile(path)
        self._files[path] = pf
        while len(self._files) > self._open_files:
            self._files.popitem(last=False)
        return pf

    def read(self, k: int) -> dict[str, np.ndarray]:
        """Sample k as stored (object frame), as numpy arrays."""
        e = self.entries[k]
        t = self._file(e.path).read_row_group(e.row_group, columns=_ITEM_COLUMNS)
        return {
            "points": _flat(t["points"], np.float64).reshape(-1, 3),
            "normals": _flat(t["normals"], np.float64).reshape(-1, 3),
            "contact": _flat(t["contact"], np.float32),
            "part": _flat(t["part"], np.int64),
            "force": _flat(t["force"], np.float64),
            "rotation": _flat(t["rotation"], np.float64).reshape(3, 3),
            "com": _flat(t["com"], np.float64),
            "gravity_object": _flat(t["gravity_object"], np.float64),
            "weight": np.float32(t["weight"][0].as_py()),
        }

    def angle(self, k: int) -> float:
        """The augmentation angle (rad) of item k in the current epoch."""
        if self.rotation == ROTATION_NONE or self.rotation_deg == 0:
            return 0.0
        rng = np.random.default_rng([self.seed, self.epoch, k, 0xA06])
        return float(np.deg2rad(rng.uniform(-self.rotation_deg, self.rotation_deg)))

    def augmentation(self, k: int, gravity_world: np.ndarray) -> np.ndarray:
        """The augmentation rotation (3, 3) of item k in the current epoch, applied to
        the object as it stood in the world (gravity ``gravity_world``, m/s^2)."""
        turn = vertical_rotation(gravity_world, self.angle(k))
        if self.rotation != ROTATION_TILT or self.tilt_deg == 0:
            return turn
        rng = np.random.default_rng([self.seed, self.epoch, k, 0x711])
        azimuth = rng.uniform(0.0, 2.0 * math.pi)
        angle = np.deg2rad(rng.uniform(0.0, self.tilt_deg))
        return tilt_rotation(gravity_world, azimuth, angle) @ turn

    def __getitem__(self, k: int) -> dict[str, torch.Tensor]:
        s = self.read(k)
        gravity_world = s["rotation"] @ s["gravity_object"]
        rot = self.augmentation(k, gravity_world) @ s["rotation"]
        xyz = (s["points"] - s["com"]) @ rot.T
        normals = s["normals"] @ rot.T
        item = {
            "xyz": torch.from_numpy(xyz.astype(np.float32)),
            "normals": torch.from_numpy(normals.astype(np.float32)),
            "gravity": torch.from_numpy((rot @ s["gravity_object"]).astype(np.float32)),
            "contact": torch.from_numpy(s["contact"]),
            "part": torch.from_numpy(s["part"]),
            "force": torch.from_numpy(s["force"].astype(np.float32)),
            "weight": torch.tensor(s["weight"]),
            "index": torch.tensor(k),
        }
        if self.edges is not None:
            item["force_class"] = torch.from_numpy(force_class(s["force"], self.edges))
        return item


def batches(n: int, batch_size: int, seed: int, epoch: int, shuffle: bool = True) -> list[np.ndarray]:
    """The index batches of an epoch (the last may be short)."""
    order = epoch_order(n, seed, epoch) if shuffle else np.arange(n)
    return [order[k : k + batch_size] for k in range(0, n, batch_size)]


def collate(items: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    return {k: torch.stack([it[k] for it in items]) for k in items[0]}


def load_batch(dataset: PointsDataset, idx: Sequence[int], device=None) -> dict[str, torch.Tensor]:
    """Items ``idx`` of ``dataset`` stacked into a batch (on ``device``)."""
    batch = collate([dataset[int(k)] for k in idx])
    return {k: v.to(device) for k, v in batch.items()} if device is not None else batch

"""The time per frame of a dataset import (GRAB, HO-3D, DexYCB, OakInk-Shape, ARCTIC) and
of labelling its frames, hands from parameters against the same hands given as mesh
files.

On the fixtures of the tests (tests/dataset_fixtures.py: a fake MANO derived from the
procedural hand; GRAB: two 30-frame sequences of a box and a can, power grasps that
hold; HO-3D: three frames of a can, one without a hand pose; DexYCB: two 10-frame
sequences, a right and a left hand, each giving its grasp frame; OakInk-Shape: two
grasps of a can, one damaged; ARCTIC: a 25-frame sequence of an articulated box, its
single-hand frames) it times

- the importer's core (reading the files, filtering, writing the manifest), per kept
  frame;
- labelling the kept frames with the default settings (``label_samples``, the shard
  job's loop, 2 threads), the hands given by their MANO parameters (posed when the
  hand stage runs), and the same frames with the posed hands written as mesh files
  (the baseline: what a user had to make before);

and prints seconds per frame (wall and CPU) and the ratio parameters / meshes. CoACD
runs once per object before the timing (it is per object, not per frame).

    python bench/import_speed.py [--dataset grab|ho3d|dexycb|oakink|arctic] [--threads 2]
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

import dataset_fixtures as fixtures  # noqa: E402
from forcelabel.config import Settings, default_settings  # noqa: E402
from forcelabel.datasets.arctic import import_arctic  # noqa: E402
from forcelabel.datasets.dexycb import import_dexycb  # noqa: E402
from forcelabel.datasets.grab import import_grab  # noqa: E402
from forcelabel.datasets.ho3d import import_ho3d  # noqa: E402
from forcelabel.datasets.importing import write_import  # noqa: E402
from forcelabel.datasets.manifest import read_manifest  # noqa: E402
from forcelabel.datasets.oakink import import_oakink  # noqa: E402
from forcelabel.datasets.prepare import prepare_manifest, read_prepared  # noqa: E402
from forcelabel.hand.params import pose_params  # noqa: E402
from forcelabel.labelling.decompose_object import run_decompose_object  # noqa: E402
from forcelabel.labelling.label_shard import label_samples  # noqa: E402


def _clock() -> tuple[float, float]:
    t = os.times()
    return time.perf_counter(), t.user + t.system


def _mesh_twins(manifest: Path, folder: Path) -> Path:
    """A TSV manifest of the same frames with each posed hand as a mesh file."""
    header = ["sample_id", "hand_mesh", "hand_labels", "side", "object_id", "object_mesh",
              "obj_x", "obj_y", "obj_z", "obj_qw", "obj_qx", "obj_qy", "obj_qz"]  # fmt: skip
    lines = ["\t".join(header)]
    for s in read_manifest(manifest):
        posed = pose_params(s.mano)
        fixtures._ply(folder / f"{s.sample_id}.ply", posed.vertices, posed.faces)
        np.save(folder / "labels.npy", posed.part_labels)
        lines.append("\t".join([s.sample_id, f"{s.sample_id}.ply", "labels.npy", s.side, s.object_id,
                                str(s.object_mesh), *(repr(float(v)) for v in (*s.position, *s.quaternion))]))
    out = folder / "manifest.tsv"
    out.write_text("\n".join(lines) + "\n")
    return out


def _label(manifest: Path, results: Path, settings: Settings, threads: int) -> tuple[float, float, int]:
    prepared_path = results / "manifest.parquet"
    results.mkdir(parents=True, exist_ok=True)
    prepare_manifest(manifest, prepared_path)
    prepared = read_prepared(prepared_path)
    for key, mesh in prepared.mesh_of_key().items():
        run_decompose_object(mesh, results / "work" / "object_hulls" / f"{key}.npz", settings)
    ids = [s.sample_id for s in prepared.samples]
    wall, cpu = _clock()
    label_samples(prepared, ids, results, settings, nthread=threads, keep_scenes=False)
    wall2, cpu2 = _clock()
    return wall2 - wall, cpu2 - cpu, len(ids)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dataset", choices=("grab", "ho3d", "dexycb", "oakink", "arctic"), default="grab")
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="forcelabel-import-speed-") as tmp:
        tmp = Path(tmp)
        out = tmp / "import" / "manifest.parquet"
        if args.dataset == "dexycb":
            mano = fixtures.write_fake_mano(tmp / "mano", hands_components=fixtures.dexycb_basis(),
                                            root_shift=fixtures.ROOT_SHIFT)
        elif args.dataset == "oakink":
            mano = fixtures.write_fake_mano(tmp / "mano", root_shift=fixtures.ROOT_SHIFT)
        else:
            mano = fixtures.write_fake_mano(tmp / "mano")
        root = tmp / "root"
        write, read = {
            "grab": (lambda: fixtures.write_grab(root, mano), lambda s: import_grab(root, mano, s)),
            "ho3d": (lambda: fixtures.write_ho3d(root, tmp / "YCB", mano),
                     lambda s: import_ho3d(root, tmp / "YCB", mano, s)),
            "dexycb": (lambda: fixtures.write_dexycb(root, mano), lambda s: import_dexycb(root, mano, s)),
            "oakink": (lambda: fixtures.write_oakink(root, mano), lambda s: import_oakink(root, mano, s)),
            "arctic": (lambda: fixtures.write_arctic(root, mano), lambda s: import_arctic(root, mano, out, s)),
        }[args.dataset]
        write()
        settings = default_settings().updated({"decompose": {"object": {"cache": str(tmp / "cache")}}})
        wall, cpu = _clock()
        imported = read(settings)
        write_import(out, imported)
        wall_i, cpu_i = _clock()
        n = len(imported.rows)
        (tmp / "meshes").mkdir()
        twins = _mesh_twins(tmp / "import" / "manifest.parquet", tmp / "meshes")
        p_wall, p_cpu, _ = _label(tmp / "import" / "manifest.parquet", tmp / "params", settings, args.threads)
        m_wall, m_cpu, _ = _label(twins, tmp / "mesh", settings, args.threads)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, load {os.getloadavg()[0]:.1f}; "
          f"threads {args.threads}; {n} frames of the {args.dataset} fixture, default settings")
    print(f"import (read, filter, write), per kept frame: {(wall_i - wall) / n:.3f} s wall, "
          f"{(cpu_i - cpu) / n:.3f} s CPU")
    print(f"label, hands from MANO parameters: {p_wall / n:.2f} s wall, {p_cpu / n:.2f} s CPU per frame")
    print(f"label, the same hands as mesh files (baseline): {m_wall / n:.2f} s wall, {m_cpu / n:.2f} s CPU per frame")
    print(f"parameters / meshes: {p_wall / m_wall:.2f} (wall), {p_cpu / m_cpu:.2f} (CPU)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Stage 0 (rule ``demo``, ``forcelabel demo``): the built-in demo dataset, meshes plus
manifest (docs/datasets.md).

``write_demo(out, settings)`` writes

- ``objects/<object>.ply``: the objects in their own frames (m): the six canonical
  ones, and with ``demo.object_variants`` v > 1 the variants of each family
  (:func:`forcelabel.datasets.demo.objects.demo_objects`), the grasps spread evenly over them;
- ``hands/<sample>.ply`` and ``hands/<sample>.labels.npy``: each grasp's hand in the
  world frame and its part label per vertex;
- ``manifest.tsv``: one row per grasp (docs/input.md).

Everything follows from the ``demo`` settings (seed, number of grasps, object variants,
squeeze range, standoff) and ``hand.procedural``, so the same seed gives the same
bytes. One grasp in eight is stored as a left hand (the mirror image of a planned
right grasp), so that the pipeline's mirroring is exercised: the objects are
symmetric under y -> -y, so a left sample uses the same object file, turned by
half a turn about z.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from forcelabel.config import ConfigError, Settings
from forcelabel.datasets.demo.grasps import GraspPlanner, kinds, plan_grasp
from forcelabel.datasets.demo.objects import demo_object_ids, demo_objects
from forcelabel.datasets.manifest import manifest_row, write_manifest_tsv
from forcelabel.files import npy_bytes, write_bytes_atomic
from forcelabel.hand.procedural import ProceduralHand
from forcelabel.meshes import ply_bytes, turned_and_tilted

_LEFT_EVERY = 8


def _mirror_left_sample(verts: np.ndarray, faces: np.ndarray, pos: np.ndarray, quat: np.ndarray):
    """A right grasp as the left hand's mirror image: x -> -x of the whole scene.

    The object (symmetric under y -> -y) keeps its own mesh; its mirrored placement
    is the rotation M R M Rz(pi) at position M p, M = diag(-1, 1, 1).
    """
    from forcelabel.meshes import mirror_left, mirror_pose

    mverts, mfaces = mirror_left(verts, faces)
    mpos, mquat = mirror_pose(pos, quat)
    half_turn = np.array([0.0, 0.0, 0.0, 1.0])  # Rz(pi), w-first
    w1, x1, y1, z1 = mquat
    w2, x2, y2, z2 = half_turn
    q = np.array([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])
    return mverts, mfaces, mpos, q


def grasp_object(k: int, objects: list):
    """The object of the demo's grasp ``k``: the objects taken in turn."""
    return objects[k % len(objects)]


def _plan_sample(k: int, kind: str, demo, hand: ProceduralHand, objects: list) -> tuple[str, bytes, dict]:
    """Grasp ``k`` of the demo: its sample id, hand mesh (PLY bytes) and manifest row.
    Its placement and grasp are drawn from its own random stream (seed, k), so each
    grasp is the same whichever worker plans it, and in whatever order."""
    rng = np.random.default_rng([demo.seed, k])
    obj = grasp_object(k, objects)
    yaw = rng.uniform(0.0, 2.0 * math.pi)
    pos = np.round(rng.uniform(-0.05, 0.05, size=3) * np.array([1.0, 1.0, 0.0]), 6)
    quat = turned_and_tilted(yaw, math.radians(rng.uniform(0.0, demo.tilt_deg)), rng.uniform(0.0, 2.0 * math.pi))
    planner = GraspPlanner(hand, obj, pos, quat, hand.flexion_limits)
    grasp = plan_grasp(planner, rng, kind, tuple(demo.squeeze_m), demo.standoff_m, pos, quat)
    verts, faces = grasp.vertices, hand.faces
    side = "right"
    if k % _LEFT_EVERY == _LEFT_EVERY - 1:
        verts, faces, pos, quat = _mirror_left_sample(verts, faces, pos, quat)
        side = "left"
    sample_id = f"demo_{k:03d}_{obj.object_id}_{grasp.kind}"
    row = manifest_row(sample_id, f"hands/{sample_id}.ply", f"hands/{sample_id}.labels.npy", side,
                       obj.object_id, f"objects/{obj.object_id}.ply", pos, quat)
    return sample_id, ply_bytes(verts, faces), row


_WORKER: dict = {}


def _worker_init(settings: Settings) -> None:
    import torch

    torch.set_num_threads(1)
    demo = settings.demo
    _WORKER.update(demo=demo, hand=ProceduralHand(settings.hand.procedural),
                   objects=demo_objects(demo.object_variants, demo.seed, tuple(demo.variant_scale)))


def _worker_plan(job: tuple[int, str]) -> tuple[str, bytes, dict]:
    return _plan_sample(*job, _WORKER["demo"], _WORKER["hand"], _WORKER["objects"])


def demo_objects_chosen(settings: Settings) -> set[str]:
    """The ids of the objects whose grasps the demo plans: ``demo.objects``, or all of
    them where it is null. Raises :class:`ConfigError` naming an id that is not a demo
    object's (with the ids there are)."""
    ids = demo_object_ids(settings.demo.object_variants)
    wanted = settings.demo.objects
    if wanted is None:
        return set(ids)
    unknown = sorted(set(wanted) - set(ids))
    if unknown:
        raise ConfigError(f"demo.objects: {', '.join(unknown)} not among the demo's objects (with "
                          f"demo.object_variants {settings.demo.object_variants}: {', '.join(ids)})")
    return set(wanted)


def write_demo(out: str | Path, settings: Settings, workers: int = 1) -> Path:
    """Write the demo dataset into ``out``; return the manifest's path. The hand is the
    built-in procedural one, whatever ``hand.model`` says; ``workers`` processes plan
    the grasps (the same bytes for any number). With ``demo.objects`` only those
    objects' grasps (and meshes) are written, each grasp the same as in the whole set."""
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    from tqdm import tqdm

    out = Path(out)
    demo = settings.demo
    chosen = demo_objects_chosen(settings)
    hand = ProceduralHand(settings.hand.procedural)
    objects = demo_objects(demo.object_variants, demo.seed, tuple(demo.variant_scale))
    for obj in objects:
        if obj.object_id in chosen:
            write_bytes_atomic(out / "objects" / f"{obj.object_id}.ply", ply_bytes(obj.mesh.vertices, obj.mesh.faces))
    labels = npy_bytes(hand.part_labels.astype(np.int64))
    jobs = [(k, kind) for k, kind in enumerate(kinds(demo.n_grasps, np.random.default_rng(demo.seed)))
            if grasp_object(k, objects).object_id in chosen]
    if workers > 1:
        pool = ProcessPoolExecutor(workers, mp_context=get_context("spawn"), initializer=_worker_init,
                                   initargs=(settings,))
        planned = pool.map(_worker_plan, jobs, chunksize=4)
    else:
        pool = None
        planned = (_plan_sample(k, kind, demo, hand, objects) for k, kind in jobs)
    rows = []
    try:
        for sample_id, ply, row in tqdm(planned, total=len(jobs), desc="demo grasps", unit="grasp",
                                        mininterval=5.0):
            write_bytes_atomic(out / "hands" / f"{sample_id}.ply", ply)
            write_bytes_atomic(out / "hands" / f"{sample_id}.labels.npy", labels)
            rows.append(row)
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    return write_manifest_tsv(out / "manifest.tsv", rows)

"""``forcelabel plan``: grasps of the user's own object meshes, as a manifest ready to label
(a user command before the workflow: its manifest is stage 0's input; docs/datasets.md).

``write_plan(out, meshes, settings, ...)`` reads each mesh (metres, its own frame),
mends it (:func:`forcelabel.datasets.sdf.repair`), computes its signed distance grid
(:func:`forcelabel.datasets.sdf.grid_sdf`, ``plan.sdf``) and plans ``per_object``
grasps of it with the demo's planner and built-in procedural hand
(:mod:`forcelabel.datasets.demo.grasps`): the object stands on z = 0, turned about z
and moved up to 5 cm as the demo places its objects. It writes, as ``forcelabel
demo`` does,

- ``objects/<object>.ply``: each mended mesh in its own frame (m);
- ``hands/<sample>.ply``, ``hands/<sample>.labels.npy``: each hand in the world frame
  and its part label per vertex;
- ``manifest.tsv``: one row per grasp (docs/input.md).

Left hands (``side="left"``): the grasp is planned with the right hand on the
object's mirror image, placed where the pipeline will see it, and the hand is
mirrored back (x -> -x, faces re-wound), so that the pipeline's own mirroring of a
left sample (:mod:`forcelabel.meshes`) gives exactly the planned right grasp; the
object is the user's mesh, unmirrored, at the mirror of that pose. Each object's
random stream is seeded by (seed, its id), so the same seed gives the same bytes
and adding a mesh does not change the others' grasps.
"""

from __future__ import annotations

import math
import re
import sys
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable

import numpy as np

from forcelabel.config import Settings
from forcelabel.datasets.demo import KINDS
from forcelabel.datasets.manifest import manifest_row, write_manifest_tsv
from forcelabel.datasets.sdf import GridSDF, grid_sdf, repair
from forcelabel.files import npy_bytes, write_bytes_atomic
from forcelabel.meshes import MeshError, largest_extent, mirror_left, mirror_pose, ply_bytes, read_checked_mesh

MESH_SUFFIXES = (".ply", ".obj", ".stl", ".off")


class PlanError(ValueError):
    """A user error of ``forcelabel plan``: one line naming the file and the cause."""


@dataclass(frozen=True)
class PlanObject:
    """What the planner needs of an object: ``mesh`` (trimesh, its own frame, m) and
    ``sdf`` (points (n, 3) m -> (n,) m, negative inside); ``note`` says what was mended."""

    object_id: str
    mesh: object
    sdf: GridSDF
    note: str = ""


def mesh_files(items: Iterable[str | Path]) -> list[Path]:
    """The mesh files named by ``items``: a file as given, a folder's files with a mesh
    suffix (.ply .obj .stl .off), sorted. Raises :class:`PlanError` for a path that
    does not exist, a folder with no mesh, or two meshes of the same object id."""
    out: list[Path] = []
    for item in items:
        path = Path(item)
        if path.is_dir():
            found = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in MESH_SUFFIXES)
            if not found:
                raise PlanError(f"{path}: no mesh files (.ply, .obj, .stl, .off) in this folder")
            out += found
        elif path.is_file():
            out.append(path)
        else:
            raise PlanError(f"{path}: file not found")
    seen: dict[str, Path] = {}
    for path in out:
        oid = object_id(path)
        if oid in seen:
            raise PlanError(f"{path}: object id {oid!r} is also {seen[oid]}'s (rename one)")
        seen[oid] = path
    return out


def object_id(path: Path) -> str:
    """The object id of a mesh file: its stem, characters outside [A-Za-z0-9_.-] as '_'."""
    oid = re.sub(r"[^A-Za-z0-9_.-]", "_", Path(path).stem).lstrip("-.")
    return oid or "object"


def read_object(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """A mesh file's vertices (V, 3) m and faces (F, 3), coinciding vertices merged.
    Raises :class:`PlanError` (one line: the file and the cause) for a missing,
    unreadable or empty mesh."""
    try:
        return read_checked_mesh(path, merge=True)
    except MeshError as err:
        raise PlanError(f"{err.path}: {err.cause}") from None


def load_object(path: Path, settings: Settings, mirrored: bool = False,
                mesh: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[PlanObject, list[str]]:
    """Read (unless ``mesh`` gives its vertices and faces), mend and grid one mesh (m)
    on the ``plan.sdf`` grid; ``mirrored``: its mirror image x -> -x. Returns the
    object and warnings (a likely unit mistake: outside validate.object_size_m; what
    was mended). Raises :class:`PlanError` for a missing or unreadable mesh."""
    import trimesh

    vertices, faces = read_object(path) if mesh is None else mesh
    warnings = []
    extent = largest_extent(vertices)
    lo, hi = settings.validate.object_size_m  # the warning `forcelabel validate` gives
    if not lo <= extent <= hi:
        hint = " (millimetres? meshes are read in metres)" if extent > hi else ""
        warnings.append(f"{path}: largest extent {extent:.4g} m, outside {lo}-{hi} m{hint}")
    mended = repair(vertices, faces)
    if mended.note:
        warnings.append(f"{path}: {mended.note}")
    mesh = mended.mesh
    if mirrored:
        mv, mf = mirror_left(mesh.vertices, mesh.faces)
        mesh = trimesh.Trimesh(mv, mf, process=False)
    s = settings.plan.sdf
    sdf = grid_sdf(mesh, s.spacing_m, s.padding_m, s.band_m, s.max_nodes)
    return PlanObject(object_id(path), mesh, sdf, mended.note), warnings


def placement(mesh, rng: np.random.Generator, offset_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Where the object stands, as the demo places its objects: turned about z by a
    random yaw, its bounds' centre moved to a random point within ``offset_m`` of the
    origin in x and y, its lowest point on z = 0. Returns position (3,) m and
    quaternion (4,) w-first."""
    from forcelabel.meshes import quat_to_matrix

    yaw = rng.uniform(0.0, 2.0 * math.pi)
    shift = rng.uniform(-offset_m, offset_m, size=2)
    quat = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    lo, hi = np.asarray(mesh.bounds[0]), np.asarray(mesh.bounds[1])
    centre = quat_to_matrix(quat) @ (0.5 * (lo + hi))
    pos = np.array([shift[0] - centre[0], shift[1] - centre[1], -lo[2]])
    return np.round(pos, 9) + 0.0, quat  # + 0.0: no "-0.0" in the manifest


def grasp_kinds(n: int, kinds_wanted: tuple[str, ...] | None, rng: np.random.Generator) -> list[str]:
    """The kinds of an object's n grasps: the demo's mix (:func:`~forcelabel.datasets.
    demo.grasps.kinds`: 60 % power, 22 % precision, 18 % weak) when ``kinds_wanted`` is
    None, else the wanted ones in turn."""
    from forcelabel.datasets.demo.grasps import kinds

    if kinds_wanted is None:
        return kinds(n, rng)
    return [kinds_wanted[k % len(kinds_wanted)] for k in range(n)]


def write_plan(out: str | Path, meshes: Iterable[str | Path], settings: Settings, per_object: int,
               kinds_wanted: tuple[str, ...] | None = None, side: str = "right", seed: int = 0,
               progress: Callable[[str], None] | None = None) -> Path:
    """Plan ``per_object`` grasps of each mesh and write them into ``out`` (module
    docstring; ``plan`` settings, the built-in procedural hand whatever ``hand.model``
    says); return the manifest's path. ``kinds_wanted``: see :func:`grasp_kinds`.
    A progress line per object (and its warnings) goes to ``progress`` (default:
    stderr). Raises :class:`PlanError` before writing anything for a missing or
    unreadable mesh; the manifest is written last, so an interrupted plan leaves none."""
    from forcelabel.datasets.demo.grasps import GraspPlanner, plan_grasp
    from forcelabel.hand.procedural import ProceduralHand

    if progress is None:
        def progress(line: str) -> None:
            print(line, file=sys.stderr, flush=True)
    bad = [k for k in kinds_wanted or () if k not in KINDS]
    if bad or kinds_wanted == ():
        raise PlanError(f"--kinds: {','.join(bad) or 'none'} not among {','.join(KINDS)}")
    if per_object < 1:
        raise PlanError(f"--per-object: {per_object}, at least 1 grasp per mesh")
    if side not in ("right", "left"):
        raise PlanError(f"--side: {side!r} is neither right nor left")
    plan = settings.plan
    out = Path(out)
    paths = mesh_files(meshes)
    read = [read_object(p) for p in paths]  # every mesh read before anything is written
    hand = ProceduralHand(settings.hand.procedural)  # the built-in hand, whatever hand.model says
    labels = npy_bytes(hand.part_labels.astype(np.int64))
    rows = []
    for n_obj, (path, mesh_arrays) in enumerate(zip(paths, read), start=1):
        start = time.monotonic()
        obj, warnings = load_object(path, settings, mirrored=side == "left", mesh=mesh_arrays)
        for w in warnings:
            progress(f"WARNING {w}")
        rng = np.random.default_rng([seed, zlib.crc32(obj.object_id.encode())])
        kind_of = grasp_kinds(per_object, None if kinds_wanted is None else tuple(kinds_wanted), rng)
        mesh = obj.mesh
        # the object's mesh as the user gave it (mended), unmirrored
        own_v, own_f = mirror_left(mesh.vertices, mesh.faces) if side == "left" else (mesh.vertices, mesh.faces)
        object_rel = f"objects/{obj.object_id}.ply"
        write_bytes_atomic(out / object_rel, ply_bytes(own_v, own_f))
        for k in range(per_object):
            pos, quat = placement(mesh, rng, plan.offset_m)
            planner = GraspPlanner(hand, obj, pos, quat, hand.flexion_limits)
            grasp = plan_grasp(planner, rng, kind_of[k], tuple(plan.squeeze_m), plan.standoff_m, pos, quat)
            verts, faces = grasp.vertices, hand.faces
            if side == "left":
                verts, faces = mirror_left(verts, faces)
                pos, quat = mirror_pose(pos, quat)
            sample_id = f"{obj.object_id}_{k:03d}_{grasp.kind}"
            write_bytes_atomic(out / "hands" / f"{sample_id}.ply", ply_bytes(verts, faces))
            write_bytes_atomic(out / "hands" / f"{sample_id}.labels.npy", labels)
            rows.append(manifest_row(sample_id, f"hands/{sample_id}.ply", f"hands/{sample_id}.labels.npy", side,
                                     obj.object_id, object_rel, pos, quat))
        progress(f"plan: object {n_obj}/{len(paths)} {obj.object_id}: {per_object} {side} grasps "
                 f"({', '.join(f'{kind_of.count(k)} {k}' for k in KINDS if k in kind_of)}) "
                 f"in {time.monotonic() - start:.1f} s (signed distance grid and planning)")
    return write_manifest_tsv(out / "manifest.tsv", rows)

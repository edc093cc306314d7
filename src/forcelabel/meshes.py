"""Mesh and part-label reading, checking and mirroring, shared by the stages.

There is one implementation of "is this mesh readable, non-empty and finite" (and,
for an object, "has it a volume") and of "do these part labels fit this hand":
:func:`read_checked_mesh` (:func:`mesh_problems`) and :func:`label_problems`. The
manifest validator reports their causes as problems; the decomposition stage turns
them into failure records.

Left hands (docs/method.md 1) are mirrored to right hands by x -> -x with the faces
re-wound (:func:`mirror_left`). The object of a left-hand sample is mirrored with it:
x -> -x on its *world-frame* vertices. Because a reflection is not a rotation, the
mirrored object is placed as the mirrored object-frame mesh (:func:`mirror_left` of
the mesh or of its hulls) at the mirrored pose (:func:`mirror_pose`): position
(-x, y, z), quaternion (w, x, -y, -z). Both give the same world vertices.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np


class MeshError(ValueError):
    """A mesh or label file that cannot be used; ``cause`` says why, ``path`` which."""

    def __init__(self, path: str | Path, cause: str):
        super().__init__(f"{cause}: {path}")
        self.path = str(path)
        self.cause = cause


def object_key(path: str | Path) -> str:
    """The key of a mesh file by its content: sha256 of its bytes, first 16 hex digits.

    The same object under different file names or in different sample rows has one
    key, so it is decomposed once.
    """
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()[:16]


def _check_file(path: Path) -> None:
    if not path.exists():
        raise MeshError(path, "file not found")
    if not path.is_file():
        raise MeshError(path, "not a file")


def read_mesh(path: str | Path, merge: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Read a mesh file: vertices (V, 3) float64, faces (F, 3) int64.

    By default nothing is merged or reordered (``process=False``,
    ``maintain_order=True``), so vertex i of the file is vertex i here and per-vertex
    labels stay aligned: hands are read so. ``merge=True`` (objects) merges the
    vertices that coincide, as trimesh's processing does: an STL file stores each
    triangle's own three vertices, and read loose, a closed surface is a heap of
    triangles that CoACD would rebuild (slowly, coarsely) instead of decomposing.
    Raises :class:`MeshError` for a missing or unreadable file; no other checks (see
    :func:`mesh_problems`).
    """
    import trimesh

    path = Path(path)
    _check_file(path)
    try:
        mesh = trimesh.load(str(path), force="mesh", process=False, maintain_order=True)
    except Exception as err:  # trimesh raises many kinds for bad files
        raise MeshError(path, f"unreadable mesh ({type(err).__name__}: {err})") from None
    if not isinstance(mesh, trimesh.Trimesh):
        raise MeshError(path, f"unreadable mesh (trimesh read a {type(mesh).__name__})")
    vertices = np.asarray(mesh.vertices, dtype=np.float64).reshape(-1, 3)
    faces = np.asarray(mesh.faces, dtype=np.int64).reshape(-1, 3)
    if merge and len(vertices) and len(faces) and np.isfinite(vertices).all():
        if faces.min() >= 0 and faces.max() < len(vertices):
            vertices, faces = merge_vertices(vertices, faces)
    return vertices, faces


def merge_vertices(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mesh with coinciding vertices merged (trimesh's ``merge_vertices``: equal to
    its default precision, 1e-8 m) and unused ones dropped; faces re-indexed."""
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    mesh.merge_vertices()
    mesh.remove_unreferenced_vertices()
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def open_edges(faces: np.ndarray) -> int:
    """Edges (of a mesh's faces (F, 3)) used by one face only: 0 for a closed surface."""
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if not len(faces):
        return 0
    edges = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    return int((counts == 1).sum())


def thinnest_extent(vertices: np.ndarray) -> float:
    """The extent (m) of ``vertices`` (n, 3) along their thinnest principal axis (the
    least-variance direction of the centred vertices): 0 for a flat mesh, whatever
    its tilt; nan for none."""
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    if not len(vertices):
        return float("nan")
    centred = vertices - vertices.mean(axis=0)
    _, _, axes = np.linalg.svd(centred, full_matrices=False)
    return float(np.ptp(centred @ axes[-1]))


def flat_problem(vertices: np.ndarray, min_thickness_m: float) -> str | None:
    """The cause of an object mesh of zero volume (a flat sheet, closed or not): its
    extent along its thinnest principal axis is under ``min_thickness_m``
    (decompose.object.min_thickness_m; a tilted sheet stored in float32 or in a few
    decimals is 1e-9 to 1e-6 m thick, not 0). CoACD would give it hulls of a volume
    it does not have, and the scene a mass. None for a mesh with volume."""
    thickness = thinnest_extent(vertices)
    if not thickness < min_thickness_m:
        return None
    return (
        f"zero volume: the mesh is flat (its extent along its thinnest axis is {thickness:.3g} m, under "
        f"decompose.object.min_thickness_m = {min_thickness_m:g} m), so it has no volume to give a mass "
        "or to collide with; give the object its thickness"
    )


def mesh_problems(vertices: np.ndarray, faces: np.ndarray, min_thickness_m: float | None = None) -> list[str]:
    """What makes a mesh unusable: empty, non-finite vertices, bad face indices; with
    ``min_thickness_m`` (an object's), zero volume (:func:`flat_problem`)."""
    problems = []
    if len(vertices) == 0:
        problems.append("empty mesh: no vertices")
    elif len(faces) == 0:
        problems.append("empty mesh: no faces")
    bad = ~np.isfinite(vertices).all(axis=1)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        n = int(bad.sum())
        problems.append(
            f"non-finite vertex coordinates (NaN or inf) at {n} "
            f"{'vertex' if n == 1 else 'vertices'}, first vertex {first}"
        )
    if len(faces) and len(vertices) and (faces.min() < 0 or faces.max() >= len(vertices)):
        problems.append(f"face indices outside 0..{len(vertices) - 1}")
    if min_thickness_m is not None and not problems:
        flat = flat_problem(vertices, min_thickness_m)
        problems += [flat] if flat else []
    return problems


def read_checked_mesh(
    path: str | Path, merge: bool = False, min_thickness_m: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`read_mesh`, then raise :class:`MeshError` if :func:`mesh_problems`
    (``min_thickness_m``: an object's, refused flat)."""
    vertices, faces = read_mesh(path, merge=merge)
    problems = mesh_problems(vertices, faces, min_thickness_m)
    if problems:
        raise MeshError(path, "; ".join(problems))
    return vertices, faces


def read_labels(path: str | Path) -> np.ndarray:
    """Read per-vertex part labels: ``.npy`` integer array (V,) or ``.txt``, one per line.

    Returns int64 (V,). Raises :class:`MeshError` for a missing or unreadable file,
    a non-integer or non-1-D array.
    """
    path = Path(path)
    _check_file(path)
    suffix = path.suffix.lower()
    if suffix == ".npy":
        try:
            arr = np.load(path, allow_pickle=False)
        except Exception as err:
            raise MeshError(path, f"unreadable label file ({type(err).__name__}: {err})") from None
        if arr.ndim != 1:
            raise MeshError(path, f"labels must be a 1-D array, got shape {arr.shape}")
        if not np.issubdtype(arr.dtype, np.integer):
            raise MeshError(path, f"labels must be integers, got dtype {arr.dtype}")
        return arr.astype(np.int64)
    if suffix == ".txt":
        labels = []
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError) as err:
            raise MeshError(path, f"unreadable label file ({type(err).__name__}: {err})") from None
        for lineno, line in enumerate(text.splitlines(), start=1):
            line = line.strip()
            if not line:
                continue
            try:
                labels.append(int(line))
            except ValueError:
                raise MeshError(path, f"line {lineno}: {line[:40]!r} is not an integer") from None
        return np.asarray(labels, dtype=np.int64)
    raise MeshError(path, f"unsupported label file type {suffix!r} (use .npy or .txt)")


def label_problems(labels: np.ndarray, n_vertices: int, n_parts: int) -> list[str]:
    """What makes part labels unusable for a hand of ``n_vertices`` vertices."""
    problems = []
    if len(labels) != n_vertices:
        problems.append(f"{len(labels)} labels for a hand mesh of {n_vertices} vertices")
    bad = (labels < 0) | (labels >= n_parts)
    if bad.any():
        values = np.unique(labels[bad])
        shown = ", ".join(str(int(v)) for v in values[:5]) + (", ..." if len(values) > 5 else "")
        problems.append(f"{int(bad.sum())} labels outside 0..{n_parts - 1} (hand.n_parts): {shown}")
    return problems


#: x -> -x, the reflection M = diag(-1, 1, 1) across the yz plane (a row-vector factor).
REFLECT = np.array([-1.0, 1.0, 1.0])


def mirror_left(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mirror a mesh by x -> -x and re-wind its faces so the normals stay outward.

    Used on a left hand's world-frame mesh to make it a right hand (docs/method.md 1), and
    on the object-frame mesh (or hulls) of a left-hand sample's object, which is then
    placed at :func:`mirror_pose` of its pose: together that equals x -> -x on the
    object's world-frame vertices. Vertex order is kept, so labels stay aligned.
    """
    vertices = np.asarray(vertices, dtype=np.float64) * REFLECT
    faces = np.asarray(faces, dtype=np.int64)[:, [0, 2, 1]]
    return vertices, faces


def mirror_pose(position: np.ndarray, quaternion: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The pose of a mirrored object: position (-x, y, z), quaternion (w, x, -y, -z).

    With the object-frame mesh mirrored by :func:`mirror_left`, placing it at this
    pose gives x -> -x of the original world vertices: M (R u + p) = (M R M)(M u) + M p
    with M = diag(-1, 1, 1), and M R M is the rotation of quaternion (w, x, -y, -z)
    (w-first, MuJoCo's order).
    """
    position = np.asarray(position, dtype=np.float64) * REFLECT
    w, x, y, z = np.asarray(quaternion, dtype=np.float64)
    return position, np.array([w, x, -y, -z])


def largest_extent(vertices: np.ndarray) -> float:
    """The largest side (m) of the axis-aligned bounding box of ``vertices`` (n, 3); nan
    for none."""
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    return float(np.ptp(vertices, axis=0).max()) if len(vertices) else float("nan")


def quat_to_matrix(quaternion: np.ndarray) -> np.ndarray:
    """The rotation matrix of a unit quaternion (w, x, y, z); normalised first."""
    q = np.asarray(quaternion, dtype=np.float64)
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def turned_and_tilted(yaw: float, tilt: float, tilt_axis: float) -> np.ndarray:
    """An orientation (4,) w-first: turned by ``yaw`` rad about the vertical (+z), then
    tilted by ``tilt`` rad about the horizontal axis at ``tilt_axis`` rad from +x."""
    from scipy.spatial.transform import Rotation

    axis = np.array([math.cos(tilt_axis), math.sin(tilt_axis), 0.0])
    rot = Rotation.from_rotvec(axis * tilt) * Rotation.from_rotvec([0.0, 0.0, yaw])
    x, y, z, w = rot.as_quat()
    return np.array([w, x, y, z])


def transform(vertices: np.ndarray, position: np.ndarray, quaternion: np.ndarray) -> np.ndarray:
    """Object-frame vertices placed in the world by the pose: R(q) u + p."""
    return np.asarray(vertices, dtype=np.float64) @ quat_to_matrix(quaternion).T + np.asarray(
        position, dtype=np.float64
    )


def centre_of_mass(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The centre of mass (3,) m of a closed mesh of uniform density; of its surface
    otherwise. (A labelled sample's is its hulls', as simulated: the samples table's
    ``com_object``; this is for a mesh with no hulls, such as a new object.)"""
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    if mesh.is_volume:
        return np.asarray(mesh.center_mass, dtype=np.float64)
    return np.asarray(mesh.triangles_center.T @ mesh.area_faces / mesh.area, dtype=np.float64)


def ply_bytes(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    """A mesh (vertices (V, 3) m, faces (F, 3)) as binary PLY, exactly as given (no
    vertex merging or reordering)."""
    import trimesh

    return trimesh.exchange.ply.export_ply(trimesh.Trimesh(vertices, faces, process=False), encoding="binary")

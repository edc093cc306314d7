"""Label-sanity measures (made by stage 4, ``label``) and flags (drawn by stage 5,
``shard``): is a sample's label likely wrong?

A simulation labels whatever it is given. A hand 9 cm deep inside its object is
pushed out by contact forces of hundreds of newtons and may still come to rest
"stable"; an object given in millimetres is a 1000x too large world of its own.
Neither is an error of the pipeline, so the sample is labelled, but its label is
flagged (samples table ``flags``, ``flagged``), and training leaves it out by
default (``train.drop_flagged``). The measures, per labelled sample:

- ``penetration`` (m): the deepest hand vertex inside the object mesh at the start
  (the grasp as given; inside the object's hulls where the mesh is not closed, so
  that inside and outside are defined);
- ``hull_penetration`` (m): the deepest overlap of a hand hull and an object hull at
  the first frame, as MuJoCo starts the simulation (MuJoCo's contact distance).
  Convex hulls fill the gaps between fingers and the object's concavities, so this
  can exceed ``penetration``;
- ``normal_force_ratio``: the sum of the label's normal forces over the object's
  weight m |g| (a held object needs about 1 / friction; squeezing adds to it);
- ``object_size``, ``hand_size`` (m): the largest bounding-box extent of the object
  mesh and of the hand mesh.

Flags (``sanity`` in the config): ``penetration``, ``hull_penetration``,
``normal_force``, ``object_scale``, ``hand_scale``. The measures are in the label
file; the flags are drawn at the shard stage from them and the thresholds, so that
changing a threshold re-flags the shards and relabels nothing.
"""

from __future__ import annotations

import functools
import logging
from pathlib import Path

import numpy as np

from forcelabel.config import SanitySettings, Settings
from forcelabel.labelling.scene import OBJECTS_KEPT
from forcelabel.meshes import largest_extent  # the measure object_size and hand_size

log = logging.getLogger(__name__)

#: The label-file arrays of the measures (floats; NaN where one could not be made).
MEASURES = ("penetration", "hull_penetration", "normal_force_ratio", "object_size", "hand_size")


def normal_force_ratio(normal_forces: np.ndarray, mass_kg: float, gravity_m_s2) -> float:
    """sum_j N_j / (m |g|): the label's normal forces (N) over the object's weight."""
    weight = float(mass_kg) * float(np.linalg.norm(gravity_m_s2))
    return float(np.sum(normal_forces)) / weight if weight > 0 else float("nan")


def depth_in_convex(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """How deep (m) each point (n, 3) lies inside a convex hull (vertices (k, 3), faces
    (m, 3) wound outward): the least distance to a face plane, 0 outside."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    norm = np.linalg.norm(normals, axis=1)
    keep = norm > 0
    normals = normals[keep] / norm[keep, None]
    offsets = np.einsum("fk,fk->f", normals, tri[keep, 0])
    inside = offsets[None, :] - points @ normals.T  # >= 0 on the inner side of a plane
    return np.maximum(inside.min(axis=1), 0.0) if len(normals) else np.zeros(len(points))


def object_trimesh(path) -> "trimesh.Trimesh":  # noqa: F821
    """The object mesh of ``path``, read merged, as a ``trimesh.Trimesh``: kept for the
    next samples of the same object in this process (a shard job labels many), with
    what trimesh caches of it (its convex hull, its face tree). Keyed by path, size and
    modification time, so that a changed file is read again."""
    path = Path(path)
    stat = path.stat()
    return _object_trimesh(str(path), stat.st_size, stat.st_mtime_ns)


@functools.lru_cache(maxsize=OBJECTS_KEPT)
def _object_trimesh(path: str, size: int, mtime_ns: int):
    import trimesh

    from forcelabel.meshes import read_checked_mesh

    vertices, faces = read_checked_mesh(path, merge=True)
    return trimesh.Trimesh(vertices, faces, process=False)


def mesh_penetration(hand_vertices: np.ndarray, object_vertices: np.ndarray,
                     object_faces: np.ndarray | None = None) -> float | None:
    """The deepest of ``hand_vertices`` (n, 3) inside a closed object mesh (m), all in
    the object's frame; 0 if none is inside; None if the mesh is not closed. The mesh:
    ``object_vertices`` (k, 3) and ``object_faces`` (m, 3), or a ``trimesh.Trimesh``
    as ``object_vertices`` alone.

    Each point's nearest surface point decides (trimesh's ``closest_point``), its side
    by the angle-weighted pseudo-normal of the nearest feature (the face's normal, the
    sum of an edge's two faces' normals, a vertex's angle-weighted normal), which is
    exact for a closed mesh (Baerentzen and Aanaes 2005); a ray test per point would
    cost seconds a sample.
    """
    import trimesh

    if object_faces is None:
        mesh = object_vertices
    else:
        mesh = trimesh.Trimesh(object_vertices, object_faces, process=False)
    if not mesh.is_watertight:
        return None
    lo, hi = mesh.bounds
    pts = np.asarray(hand_vertices, dtype=np.float64).reshape(-1, 3)
    pts = pts[((pts >= lo) & (pts <= hi)).all(axis=1)]
    if not len(pts):
        return 0.0
    # inside the mesh is inside its convex hull, and no deeper in the mesh than in the
    # hull (the way out to the hull's surface crosses the mesh's): so the points are
    # taken deepest in the hull first, until no point left can beat the deepest found
    hull = mesh.convex_hull
    bound = _hull_depth(pts, hull.vertices, hull.faces)
    order = np.argsort(-bound, kind="stable")
    order = order[bound[order] > 0]
    deepest = 0.0
    for start in range(0, len(order), _BATCH_POINTS):
        batch = order[start : start + _BATCH_POINTS]
        if bound[batch[0]] < deepest - _BOUND_SLACK_M:
            break
        deepest = max(deepest, _deepest_inside(mesh, pts[batch]))
    return deepest


#: Points a call of trimesh's closest_point takes in :func:`mesh_penetration`, and the
#: slack (m) that keeps the hull depth's bound safe from rounding.
_BATCH_POINTS = 64
_BOUND_SLACK_M = 1e-9
#: Face planes of a hull that :func:`_hull_depth` tries first.
_FIRST_PLANES = 128


def _hull_depth(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """:func:`depth_in_convex` of ``points`` (n, 3) in a convex hull (m), its every face
    plane tried only for the points inside the polytope of :data:`_FIRST_PLANES` of them:
    a point outside that is outside the hull (depth 0). A hull of thousands of faces (a
    sphere's) then costs milliseconds, not a matrix of points by faces."""
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) <= 2 * _FIRST_PLANES:
        return depth_in_convex(points, vertices, faces)
    first = faces[np.linspace(0, len(faces) - 1, _FIRST_PLANES).astype(np.int64)]
    near = depth_in_convex(points, vertices, first) > 0
    depth = np.zeros(len(points))
    if near.any():
        depth[near] = depth_in_convex(points[near], vertices, faces)
    return depth


def _deepest_inside(mesh, pts: np.ndarray) -> float:
    """The deepest of ``pts`` (n, 3) inside the closed ``mesh`` (m), 0 if none is."""
    import trimesh

    closest, distance, tri = trimesh.proximity.closest_point(mesh, pts)
    faces = np.asarray(mesh.faces)
    normal = np.asarray(mesh.face_normals)[tri].copy()
    bary = trimesh.triangles.points_to_barycentric(mesh.triangles[tri], closest)
    on = bary > 1e-9  # the corners the nearest point is not opposite to
    n_on = on.sum(axis=1)
    at_vertex = np.flatnonzero(n_on == 1)
    normal[at_vertex] = np.asarray(mesh.vertex_normals)[faces[tri[at_vertex], np.argmax(bary[at_vertex], axis=1)]]
    at_edge = np.flatnonzero(n_on == 2)
    if len(at_edge):
        # the two faces of each edge (a closed mesh: every edge has two), by sorted edge code
        pairs = np.asarray(mesh.face_adjacency)
        edges = np.sort(np.asarray(mesh.face_adjacency_edges), axis=1)
        n_vertices = len(mesh.vertices)
        codes = edges[:, 0] * n_vertices + edges[:, 1]
        order = np.argsort(codes)
        ends = np.sort(faces[tri[at_edge]][on[at_edge]].reshape(-1, 2), axis=1)
        found = order[np.searchsorted(codes[order], ends[:, 0] * n_vertices + ends[:, 1])]
        face_normals = np.asarray(mesh.face_normals)
        normal[at_edge] = face_normals[pairs[found, 0]] + face_normals[pairs[found, 1]]
    inside = np.einsum("ij,ij->i", pts - closest, normal) < 0
    return float(distance[inside].max()) if inside.any() else 0.0


def hulls_penetration(points: np.ndarray, hulls) -> float:
    """The deepest of ``points`` (n, 3) inside any of the convex ``hulls`` (m)."""
    depth = 0.0
    for vertices, faces in hulls:
        lo, hi = np.min(vertices, axis=0), np.max(vertices, axis=0)
        pts = points[((points >= lo) & (points <= hi)).all(axis=1)]
        if len(pts):
            depth = max(depth, float(depth_in_convex(pts, vertices, faces).max()))
    return depth


def model_object_hulls(model, data, object_body: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """The object's hulls in the world frame of a MuJoCo model at ``data``'s state (after
    ``mj_kinematics``): each object mesh geom's vertices placed by its pose."""
    hulls = []
    for g in np.flatnonzero(model.geom_bodyid == object_body):
        mesh = model.geom_dataid[g]
        if mesh < 0:
            continue
        v0, nv = model.mesh_vertadr[mesh], model.mesh_vertnum[mesh]
        f0, nf = model.mesh_faceadr[mesh], model.mesh_facenum[mesh]
        local = np.asarray(model.mesh_vert[v0 : v0 + nv], dtype=np.float64)
        rot = data.geom_xmat[g].reshape(3, 3)
        hulls.append((local @ rot.T + data.geom_xpos[g], np.asarray(model.mesh_face[f0 : f0 + nf], dtype=np.int64)))
    return hulls


def flags(values: dict, sanity: SanitySettings) -> list[str]:
    """The sanity flags of one labelled sample: its measures (:data:`MEASURES`; None or
    NaN: not checked) against the thresholds of the ``sanity`` settings."""

    def over(name: str, limit: float) -> bool:
        v = values.get(name)
        return v is not None and np.isfinite(v) and v > limit

    def outside(name: str, bounds) -> bool:
        v = values.get(name)
        return v is not None and np.isfinite(v) and not (bounds[0] <= v <= bounds[1])

    out = []
    if over("penetration", sanity.max_penetration_m):
        out.append("penetration")
    if over("hull_penetration", sanity.max_hull_penetration_m):
        out.append("hull_penetration")
    if over("normal_force_ratio", sanity.max_normal_force_ratio):
        out.append("normal_force")
    if outside("object_size", sanity.object_size_m):
        out.append("object_scale")
    if outside("hand_size", sanity.hand_size_m):
        out.append("hand_scale")
    return out


def sample_measures(sample, hull_penetration: float, normal_forces: np.ndarray, model, data, index,
                    settings: Settings) -> dict[str, np.ndarray]:
    """The measures of one sample (:data:`MEASURES`, as label-file arrays), from its
    manifest files (``sample``: a manifest Sample, its hand a mesh or posed from its
    MANO parameters with ``settings.hand.mano_path``; None: the mesh measures are NaN)
    and its simulation (``model`` at the first frame's state in ``data``, the
    hand-object overlap found there, the label's normal forces, over the weight of
    ``settings.decompose.object_mass_kg`` under ``settings.world.gravity_m_s2``). A
    mesh that cannot be read here leaves its measures NaN (the stages before read it
    already)."""
    from forcelabel.meshes import REFLECT, MeshError, quat_to_matrix, read_checked_mesh

    out = {
        "hull_penetration": float(hull_penetration),
        "normal_force_ratio": normal_force_ratio(
            normal_forces, settings.decompose.object_mass_kg, settings.world.gravity_m_s2
        ),
        "penetration": float("nan"),
        "object_size": float("nan"),
        "hand_size": float("nan"),
    }
    if sample is not None:
        try:
            if getattr(sample, "mano", None) is not None:  # posed as the hand stage posed it
                from forcelabel.hand.params import pose_params

                hand_v = pose_params(sample.mano, settings.hand.mano_path).vertices
            else:
                hand_v, _ = read_checked_mesh(Path(sample.hand_mesh))
            obj = object_trimesh(sample.object_mesh)
        except (MeshError, OSError, ValueError) as err:
            log.warning("sample %s: no mesh sanity measures (%s)", sample.sample_id, err)
        else:
            out["hand_size"] = largest_extent(hand_v)
            out["object_size"] = largest_extent(obj.vertices)
            rot = quat_to_matrix(np.asarray(sample.quaternion, dtype=np.float64))
            hand_object = (hand_v - np.asarray(sample.position, dtype=np.float64)) @ rot  # R^T (x - p)
            depth = mesh_penetration(hand_object, obj)
            if depth is None:  # not closed: inside the hulls, as simulated (world frame)
                world = hand_v * REFLECT if sample.side == "left" else hand_v
                depth = hulls_penetration(world, model_object_hulls(model, data, index.object_body))
            out["penetration"] = float(depth)
    return {k: np.array(v, dtype=np.float64) for k, v in out.items()}


"""Stage 7: per-point training maps (METHOD.md 7), one Parquet shard per label shard.

For every labelled sample, n points p_i with outward normals n_i are sampled on the
object's surface (its own frame) and given

- the contact value C_i, ContactGen's contact map (Liu et al. 2023, which takes
  ContactOpt's capsule function): a capsule along n_i from p_i + top n_i to
  p_i + bottom n_i (0.5 mm outside to 1.5 mm inside), of radius r = 3 mm; with q_i the
  hand's nearest surface point, C_i = clip(1 / (dist(q_i, axis) / r + 1e-4), 0, 1):
  1 where the hand is within r of the axis, falling as r / distance beyond
  (C = 0.5 at 6.5 mm in front of the surface, 0.1 at 3 cm);
- the part h_i of the hand's nearest surface point q_i (the label of the nearest
  vertex of q_i's triangle);
- the force F_i: with the normal-fixed distance
  d({p1,n1},{p2,n2}) = |p1 - p2| + w (1 - n1.n2), w = points.normal_weight, each
  point with C_i > C_th joins the affinity set A_j of its nearest label j (contact
  point c_j with the object's outward normal there, -O_local[0]); F_i = N_j / |A_j|,
  and 0 outside every set. A label whose set is empty (another label is nearer to
  every point around it, or no point near it has C_i > C_th) gives its N_j to the
  point nearest to it: so sum_i F_i = sum_j N_j always (``n_fallback`` counts them);
- the force class: points.force_classes - 1 geometric bin edges from
  points.force_min_n to points.force_max_n (:func:`force_bin_edges`); class 0 is
  F_i below the first edge (no force), class k >= 1 is edges[k-1] <= F_i < edges[k],
  the last class F_i >= force_max_n. The edges are in each shard's metadata.

Frames. Everything is in the object's own frame, the frame of the contacts table's
``point_object``. Left-hand samples are labelled mirrored (METHOD.md 1: hand and
object x -> -x, see :mod:`forcelabel.meshes`), so their points are sampled on the
*mirrored* object mesh (x -> -x in its own frame) and their maps belong to that
mirror image (``mirrored`` is true); x -> -x of ``points`` and ``normals`` puts them
on the original object. The hand is brought into the object frame with the object's
pose *at the label frame*, recovered exactly from the labels themselves (the rigid
map point_object -> point_world, by Kabsch, when a sample has three or more
non-collinear contacts), so that contact map, part map and forces describe the one
state the forces were measured in; a sample with fewer contacts uses its manifest
pose (``pose_source``). ``rotation`` and ``translation`` place the object in the
world at that pose (world = R p + t), ``com`` is the object's centre of mass (the
mesh's, uniform density), ``gravity_object`` the gravity vector in the object frame.

The stage reads the manifest's meshes, the shard's samples and contacts tables, and
writes a table with a row per labelled sample (failed samples get no maps), one
row group per row, so that :mod:`forcelabel.data` reads one sample at a time.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from forcelabel import __version__
from forcelabel.config import section_settings as settings

POSE_CONTACTS = "contacts"
POSE_MANIFEST = "manifest"

#: A second singular value of the centred contact points under this (m) makes them
#: collinear for the pose fit; a fit residual over this (m) rejects the fit.
_COLLINEAR_M = 1e-4
_FIT_RESIDUAL_M = 1e-6


# ---------------------------------------------------------------------------- core


def force_bin_edges(force_min: float, force_max: float, n_classes: int) -> np.ndarray:
    """The ``n_classes - 1`` geometric bin edges (N) from ``force_min`` to ``force_max``."""
    if not 0 < force_min < force_max:
        raise ValueError(f"force bins need 0 < force_min_n < force_max_n, got {force_min}, {force_max}")
    return np.geomspace(force_min, force_max, n_classes - 1)


def force_class(force: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """The class of each force: the number of edges at or below it (0 .. len(edges))."""
    return np.searchsorted(edges, np.asarray(force, dtype=np.float64), side="right").astype(np.int64)


def class_values(edges: np.ndarray) -> np.ndarray:
    """A representative force (N) of each class: 0 for class 0, the geometric centre of
    each bin, and for the open last class its edge times half a bin ratio."""
    edges = np.asarray(edges, dtype=np.float64)
    ratio = edges[1] / edges[0] if len(edges) > 1 else 2.0
    centres = np.sqrt(edges[:-1] * edges[1:])
    return np.concatenate([[0.0], centres, [edges[-1] * np.sqrt(ratio)]])


def normal_fixed_distance(p1: np.ndarray, n1: np.ndarray, p2: np.ndarray, n2: np.ndarray, w: float) -> np.ndarray:
    """d({p1,n1},{p2,n2}) = |p1 - p2| + w (1 - n1.n2) of every pair: (len(p1), len(p2))."""
    p1, n1, p2, n2 = (np.asarray(a, dtype=np.float64).reshape(-1, 3) for a in (p1, n1, p2, n2))
    dist = np.linalg.norm(p1[:, None, :] - p2[None, :, :], axis=-1)
    return dist + w * (1.0 - n1 @ n2.T)


def capsule_contact(points, normals, hand_points, top: float, bottom: float, radius: float) -> np.ndarray:
    """ContactGen's contact value of each object point, given its nearest hand point.

    The capsule of point p (outward normal n) runs from p + top n to p + bottom n;
    C = clip(1 / (dist(q, segment) / radius + 1e-4), 0, 1).
    """
    points, normals, hand_points = (np.asarray(a, dtype=np.float64) for a in (points, normals, hand_points))
    tops = points + normals * top
    axis = normals * (bottom - top)
    delta = hand_points - tops
    h = np.clip(np.einsum("ij,ij->i", delta, axis) / np.einsum("ij,ij->i", axis, axis), 0.0, 1.0)
    dist = np.linalg.norm(delta - axis * h[:, None], axis=1)
    return np.clip(1.0 / (dist / radius + 1e-4), 0.0, 1.0)


def nearest_hand_points(
    query: np.ndarray,
    vertices: np.ndarray,
    faces: np.ndarray,
    labels: np.ndarray,
    n_samples: int = 50000,
    exact_within: float = 0.01,
    seed: int = 0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The hand's nearest surface point to each query point, its distance and part.

    A k-d tree over ``n_samples`` area-uniform surface samples (plus the vertices)
    finds it for every point; where that is nearer than ``exact_within`` (m) it is
    replaced by the exact nearest point of the mesh. The part is the label of the
    nearest vertex of the point's triangle.
    """
    import trimesh
    from scipy.spatial import cKDTree

    query = np.asarray(query, dtype=np.float64)
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    samples, sample_faces = trimesh.sample.sample_surface(mesh, n_samples, seed=seed)
    vertex_face = np.full(len(vertices), -1, dtype=np.int64)
    vertex_face[faces[:, 0]] = np.arange(len(faces))
    vertex_face[faces[:, 1]] = np.arange(len(faces))
    vertex_face[faces[:, 2]] = np.arange(len(faces))
    used = vertex_face >= 0
    cloud = np.concatenate([samples, vertices[used]])
    cloud_face = np.concatenate([sample_faces, vertex_face[used]])
    dist, idx = cKDTree(cloud).query(query)
    closest = cloud[idx]
    tri = cloud_face[idx]
    near = dist < exact_within
    if near.any():
        c_near, d_near, t_near = trimesh.proximity.closest_point(mesh, query[near])
        closest[near], dist[near], tri[near] = c_near, d_near, t_near
    corners = vertices[faces[tri]]  # (n, 3, 3)
    nearest_corner = np.argmin(np.linalg.norm(corners - closest[:, None, :], axis=-1), axis=1)
    part = labels[faces[tri, nearest_corner]]
    return closest, dist, part.astype(np.int64)


def affinity_sets(
    points: np.ndarray,
    normals: np.ndarray,
    contact: np.ndarray,
    label_points: np.ndarray,
    label_normals: np.ndarray,
    w: float,
    contact_threshold: float,
) -> tuple[np.ndarray, list[np.ndarray], int]:
    """The affinity sets A_j of eq. (1), with the fallback of an empty set.

    Returns the label of each point's set (-1: in none), the index array of each A_j
    (a label whose set would be empty gets the one point nearest to it, which keeps
    its own set too), and the number of such labels.
    """
    n, n_labels = len(points), len(label_points)
    if n_labels == 0:
        return np.full(n, -1, dtype=np.int64), [], 0
    d = normal_fixed_distance(points, normals, label_points, label_normals, w)
    nearest = np.argmin(d, axis=1)
    assign = np.where(np.asarray(contact) > contact_threshold, nearest, -1)
    sets, n_fallback = [], 0
    for j in range(n_labels):
        members = np.flatnonzero(assign == j)
        if len(members) == 0:
            members = np.array([int(np.argmin(d[:, j]))])
            n_fallback += 1
        sets.append(members)
    return assign, sets, n_fallback


def force_map(sets: list[np.ndarray], normal_force: np.ndarray, n: int) -> np.ndarray:
    """F_i = sum over the sets A_j holding i of N_j / |A_j|: each label's force shared."""
    force = np.zeros(n, dtype=np.float64)
    for members, n_j in zip(sets, np.asarray(normal_force, dtype=np.float64), strict=True):
        np.add.at(force, members, n_j / len(members))
    return force


@dataclass
class PointMaps:
    """The maps of one sample on its n object points (object frame)."""

    points: np.ndarray        # (n, 3) m
    normals: np.ndarray       # (n, 3) outward unit normals
    hand_distance: np.ndarray  # (n,) m, to the hand's nearest surface point
    contact: np.ndarray       # (n,) C_i in [0, 1]
    part: np.ndarray          # (n,) h_i, 0..15
    force: np.ndarray         # (n,) F_i, N
    force_class: np.ndarray   # (n,) 0..s-1
    affinity: np.ndarray      # (n,) j of the point's set A_j, -1 if none
    n_fallback: int           # labels whose set was empty (see affinity_sets)


def point_maps(
    points: np.ndarray,
    normals: np.ndarray,
    hand_vertices: np.ndarray,
    hand_faces: np.ndarray,
    hand_labels: np.ndarray,
    label_points: np.ndarray,
    label_normals: np.ndarray,
    normal_force: np.ndarray,
    config: dict,
    seed: int = 0,
) -> PointMaps:
    """The maps of one sample (pure: arrays in, arrays out; everything in one frame).

    ``label_normals`` are the object's outward normals at the labels (-O_local[0]).
    """
    pts = settings(config, "points")
    cap = pts["contact"]
    closest, dist, part = nearest_hand_points(
        points, hand_vertices, hand_faces, hand_labels, pts["hand_samples"], pts["exact_within_m"], seed
    )
    contact = capsule_contact(points, normals, closest, cap["capsule_top_m"], cap["capsule_bottom_m"], cap["capsule_radius_m"])
    assign, sets, n_fallback = affinity_sets(
        points, normals, contact, label_points, label_normals, pts["normal_weight"], pts["contact_threshold"]
    )
    force = force_map(sets, normal_force, len(points))
    edges = force_bin_edges(pts["force_min_n"], pts["force_max_n"], pts["force_classes"])
    return PointMaps(
        np.asarray(points), np.asarray(normals), dist, contact, part, force,
        force_class(force, edges), assign, n_fallback,
    )


def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """n area-uniform surface points of a mesh and their (face) normals, seeded."""
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    points, face_index = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(points), np.asarray(mesh.face_normals[face_index])


def centre_of_mass(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The centre of mass of a closed mesh of uniform density; of its surface otherwise."""
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    if mesh.is_volume:
        return np.asarray(mesh.center_mass, dtype=np.float64)
    return np.asarray(mesh.triangles_center.T @ mesh.area_faces / mesh.area, dtype=np.float64)


def fit_pose(point_object: np.ndarray, point_world: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The rigid pose (R, t), world = R p + t, mapping ``point_object`` onto ``point_world``.

    None when the points are fewer than three or collinear, or do not fit a rigid
    map to 1e-6 m (Kabsch's algorithm, proper rotations only).
    """
    p = np.asarray(point_object, dtype=np.float64).reshape(-1, 3)
    q = np.asarray(point_world, dtype=np.float64).reshape(-1, 3)
    if len(p) < 3:
        return None
    pc, qc = p.mean(axis=0), q.mean(axis=0)
    u, s, vt = np.linalg.svd((p - pc).T @ (q - qc))
    if np.linalg.svd(p - pc, compute_uv=False)[1] < _COLLINEAR_M:
        return None
    d = np.sign(np.linalg.det(vt.T @ u.T))
    rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    t = qc - rot @ pc
    if np.abs(p @ rot.T + t - q).max() > _FIT_RESIDUAL_M:
        return None
    return rot, t


def sample_seed(seed: int, sample_id: str) -> int:
    """The surface-sampling seed of a sample: from the config seed and its id only."""
    return int.from_bytes(hashlib.sha256(f"{seed}:{sample_id}".encode()).digest()[:4], "little")


# ---------------------------------------------------------------------------- table


def _field(name: str, type_: pa.DataType, unit: str, description: str, nullable: bool = False) -> pa.Field:
    return pa.field(name, type_, nullable=nullable, metadata={"unit": unit, "description": description})


_VEC3 = pa.list_(pa.float32(), 3)

POINTS_SCHEMA = pa.schema(
    [
        _field("sample_id", pa.string(), "", "the sample (manifest sample_id)"),
        _field("object_id", pa.string(), "", "the object (manifest object_id)"),
        _field("object_key", pa.string(), "", "the object mesh's content key"),
        _field("side", pa.string(), "", "the hand's side in the manifest"),
        _field("mirrored", pa.bool_(), "", "true for left samples: points and maps are on the mirrored object (x -> -x in its own frame)"),
        _field("weight", pa.float64(), "", "the sample's training weight (samples table)"),
        _field("stable", pa.bool_(), "", "the sample's displacement < label.d_th_m (samples table)"),
        _field("n_labels", pa.int32(), "", "contact labels of the sample"),
        _field("n_fallback", pa.int32(), "", "labels whose affinity set was empty: their N_j went to their nearest point"),
        _field("total_normal_force", pa.float64(), "N", "sum_j N_j = sum_i F_i"),
        _field("pose_source", pa.string(), "", "'contacts' (the label frame's pose, fitted to the labels) or 'manifest'"),
        _field("rotation", pa.list_(pa.float64(), 9), "", "R, row-major: world = R p + t at the label frame"),
        _field("translation", pa.list_(pa.float64(), 3), "m", "t of world = R p + t"),
        _field("com", pa.list_(pa.float64(), 3), "m", "the object's centre of mass, object frame"),
        _field("gravity_object", pa.list_(pa.float64(), 3), "m/s^2", "gravity in the object frame, R^T g"),
        _field("points", pa.list_(_VEC3), "m", "the n surface points p_i, object frame"),
        _field("normals", pa.list_(_VEC3), "", "their outward unit normals n_i"),
        _field("hand_distance", pa.list_(pa.float32()), "m", "distance from p_i to the hand's surface"),
        _field("contact", pa.list_(pa.float32()), "", "contact value C_i in [0, 1] (ContactGen's capsule function)"),
        _field("part", pa.list_(pa.int8()), "", "part h_i (0..15) of the hand's nearest point"),
        _field("force", pa.list_(pa.float64()), "N", "force F_i: N_j / |A_j| for i in A_j, else 0"),
        _field("force_class", pa.list_(pa.int8()), "", "force class of F_i (bin edges in the table metadata)"),
        _field("affinity", pa.list_(pa.int16()), "", "the contact_index j of the set A_j holding i, -1 if none"),
    ]
)


def table_metadata(config: dict) -> dict[bytes, bytes]:
    """The table-level metadata: the points settings and the force bin edges."""
    pts = settings(config, "points")
    edges = force_bin_edges(pts["force_min_n"], pts["force_max_n"], pts["force_classes"])
    meta = {
        "forcelabel.table": "points",
        "forcelabel.version": __version__,
        "forcelabel.points": json.dumps(pts, sort_keys=True),
        "forcelabel.force_bin_edges": json.dumps(edges.tolist()),
        "forcelabel.force_class_values": json.dumps(class_values(edges).tolist()),
    }
    return {k.encode(): v.encode() for k, v in meta.items()}


def read_bin_edges(path: str | Path) -> np.ndarray:
    """The force bin edges (N) stored in a points shard's metadata."""
    meta = pq.read_schema(path).metadata
    return np.asarray(json.loads(meta[b"forcelabel.force_bin_edges"]))


def _row(sample, key, srow, maps: PointMaps, n_labels, total_n, pose_source, rot, t, com, gravity) -> dict:
    return {
        "sample_id": sample.sample_id,
        "object_id": sample.object_id,
        "object_key": key,
        "side": sample.side,
        "mirrored": sample.side == "left",
        "weight": float(srow["weight"]),
        "stable": bool(srow["stable"]),
        "n_labels": int(n_labels),
        "n_fallback": int(maps.n_fallback),
        "total_normal_force": float(total_n),
        "pose_source": pose_source,
        "rotation": rot.reshape(9).tolist(),
        "translation": t.tolist(),
        "com": com.tolist(),
        "gravity_object": gravity.tolist(),
        "points": maps.points.astype(np.float32),
        "normals": maps.normals.astype(np.float32),
        "hand_distance": maps.hand_distance.astype(np.float32),
        "contact": maps.contact.astype(np.float32),
        "part": maps.part.astype(np.int8),
        "force": maps.force,
        "force_class": maps.force_class.astype(np.int8),
        "affinity": maps.affinity.astype(np.int16),
    }


def to_table(rows: list[dict], config: dict) -> pa.Table:
    """The points table of rows (dicts of the schema's fields, arrays for the maps)."""
    schema = POINTS_SCHEMA.with_metadata(table_metadata(config))
    cols = {}
    for f in POINTS_SCHEMA:
        values = [r[f.name] for r in rows]
        if f.name in ("points", "normals"):
            flat = np.concatenate([v.reshape(-1) for v in values]) if values else np.zeros(0, np.float32)
            inner = pa.FixedSizeListArray.from_arrays(pa.array(flat, pa.float32()), 3)
            offsets = np.concatenate([[0], np.cumsum([len(v) for v in values])]).astype(np.int32)
            cols[f.name] = pa.ListArray.from_arrays(pa.array(offsets), inner, type=f.type)
        elif isinstance(f.type, pa.ListType) and f.name not in ("rotation", "translation", "com", "gravity_object"):
            flat = np.concatenate(values) if values else np.zeros(0)
            offsets = np.concatenate([[0], np.cumsum([len(v) for v in values])]).astype(np.int32)
            cols[f.name] = pa.ListArray.from_arrays(pa.array(offsets), pa.array(flat, f.type.value_type), type=f.type)
        else:
            cols[f.name] = pa.array(values, f.type)
    return pa.table(cols, schema=schema)


def sample_maps(sample, srow: dict, contacts: dict, config: dict, meshes: dict | None = None):
    """The points row of one labelled sample: manifest ``sample``, its samples-table row
    and its contacts (columns as arrays). ``meshes`` caches meshes read by path."""
    from forcelabel.meshes import mirror_left, mirror_pose, quat_to_matrix, read_checked_mesh, read_labels

    meshes = {} if meshes is None else meshes

    def mesh(path):
        if path not in meshes:
            meshes[path] = read_checked_mesh(path)
        return meshes[path]

    pts = settings(config, "points")
    left = sample.side == "left"
    obj_v, obj_f = mesh(sample.object_mesh)
    hand_v, hand_f = read_checked_mesh(sample.hand_mesh)
    hand_labels = read_labels(sample.hand_labels)
    position, quaternion = sample.position, sample.quaternion
    if left:
        obj_v, obj_f = mirror_left(obj_v, obj_f)
        hand_v, hand_f = mirror_left(hand_v, hand_f)
        position, quaternion = mirror_pose(position, quaternion)

    p_obj = np.asarray(contacts["point_object"], dtype=np.float64).reshape(-1, 3)
    p_world = np.asarray(contacts["point_world"], dtype=np.float64).reshape(-1, 3)
    frames = np.asarray(contacts["o_local"], dtype=np.float64).reshape(-1, 3, 3)
    normal_force = np.asarray(contacts["normal_force"], dtype=np.float64).reshape(-1)
    pose = fit_pose(p_obj, p_world)
    if pose is not None:
        rot, t = pose
        pose_source = POSE_CONTACTS
    else:
        rot, t = quat_to_matrix(quaternion), np.asarray(position, dtype=np.float64)
        pose_source = POSE_MANIFEST
    hand_obj = (hand_v - t) @ rot  # R^T (x - t), row-wise
    label_normals = -(frames[:, 0, :] @ rot)  # outward object normal, object frame

    seed = sample_seed(pts["seed"], sample.sample_id)
    points, normals = sample_surface(obj_v, obj_f, pts["n_points"], seed)
    maps = point_maps(points, normals, hand_obj, hand_f, hand_labels, p_obj, label_normals, normal_force, config, seed)
    com = centre_of_mass(obj_v, obj_f)
    gravity = rot.T @ np.asarray(config["world"]["gravity_m_s2"], dtype=np.float64)
    return maps, dict(n_labels=len(p_obj), total_n=float(normal_force.sum()), pose_source=pose_source,
                      rot=rot, t=t, com=com, gravity=gravity)


def points_table(manifest, samples_table: pa.Table, contacts_table: pa.Table, config: dict) -> pa.Table:
    """The points table of one shard (labelled samples, in the samples table's order)."""
    from forcelabel.prepare import read_prepared
    from forcelabel.shard import STATUS_LABELLED

    prepared = read_prepared(manifest) if not hasattr(manifest, "sample") else manifest
    contacts = contacts_table.to_pydict()
    by_sample: dict[str, list[int]] = {}
    for k, sid in enumerate(contacts["sample_id"]):
        by_sample.setdefault(sid, []).append(k)
    columns = ("point_object", "point_world", "o_local", "normal_force")
    rows, meshes = [], {}
    for srow in samples_table.to_pylist():
        if srow["status"] != STATUS_LABELLED:
            continue
        sample = prepared.sample(srow["sample_id"])
        ks = sorted(by_sample.get(sample.sample_id, []), key=lambda k: contacts["contact_index"][k])
        mine = {c: [contacts[c][k] for k in ks] for c in columns}
        maps, extra = sample_maps(sample, srow, mine, config, meshes)
        rows.append(_row(sample, prepared.key(sample.sample_id), srow, maps, **extra))
    return to_table(rows, config)


def write_points_table(path, table: pa.Table) -> None:
    """Write a points table atomically, one sample per row group (zstd)."""
    import io

    from forcelabel.io import write_bytes_atomic

    buf = io.BytesIO()
    pq.write_table(table, buf, compression="zstd", row_group_size=1)
    write_bytes_atomic(path, buf.getvalue())


def run_points(manifest, samples_path, contacts_path, out_path, config: dict) -> None:
    """Edge of the stage: the points shard of one label shard, written atomically."""
    table = points_table(manifest, pq.read_table(samples_path), pq.read_table(contacts_path), config)
    write_points_table(out_path, table)


__all__ = [
    "POINTS_SCHEMA",
    "PointMaps",
    "affinity_sets",
    "capsule_contact",
    "centre_of_mass",
    "class_values",
    "fit_pose",
    "force_bin_edges",
    "force_class",
    "force_map",
    "nearest_hand_points",
    "normal_fixed_distance",
    "point_maps",
    "points_table",
    "read_bin_edges",
    "run_points",
    "sample_surface",
    "to_table",
    "write_points_table",
]

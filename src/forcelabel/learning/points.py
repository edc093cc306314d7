"""Stage 7 (rule ``points``, ``forcelabel points``): per-point training maps (docs/method.md 7),
one Parquet shard per label shard.

For every labelled sample, n points p_i with outward normals n_i are sampled on the
object's surface (its own frame) and given

- the hand's nearest surface point q_i by the *normal-fixed distance* of the
  appendix, d = |p - q| + w (1 + n_p . n_q) with the hand's outward normal n_q
  (reversed, so that a hand surface facing the object's surface costs nothing),
  w = points.normal_weight (:func:`nearest_hand_points`). Plain Euclidean nearness
  leaks through thin walls: a fingertip on one face of a 3 mm wall would be the
  nearest hand point of the far face too;
- the contact value C_i, ContactGen's contact map (Liu et al. 2023, which takes
  ContactOpt's capsule function) of q_i: a capsule along n_i from p_i + top n_i to
  p_i + bottom n_i (0.5 mm outside to 1.5 mm inside), of radius r = 3 mm;
  C_i = clip(1 / (dist(q_i, axis) / r + 1e-4), 0, 1): 1 where the hand is within r
  of the axis, falling as r / distance beyond (C = 0.5 at 6.5 mm in front of the
  surface, 0.1 at 3 cm);
- the part h_i of q_i (the label of the nearest vertex of q_i's triangle);
- the force F_i: with the normal-fixed distance
  d({p1,n1},{p2,n2}) = |p1 - p2| + w (1 - n1.n2), each point with C_i > C_th joins
  the affinity set A_j of its nearest label j (contact point c_j with the object's
  outward normal there, -O_local[0]); F_i = N_j / |A_j|, and 0 outside every set.
  A label whose set is empty (labels closer together than the point spacing, where
  a neighbour is nearer to every point) has its N_j spread over its contact patch:
  the contact points within points.patch_radius_m of it on its side of the surface,
  weighted by 1 - distance / radius (:func:`affinity_sets`). Every label's shares sum to
  its N_j, so sum_i F_i = sum_j N_j always (``n_empty_sets`` counts the spread ones).

Force classes are not made here: they are fitted to the training split's forces
when the model is trained (:mod:`forcelabel.learning.train`, :func:`fit_force_edges`).

Frames. The labels, the object's pose at the label frame and its centre of mass
come from the samples and contacts tables, in the frames of the manifest. The maps
are computed there, with the hand and the object as given. The model learns right
hands (docs/method.md 1): a left sample's row is then mirrored, x -> -x in the object's
own frame (``mirrored`` is true: its points lie on the object's mirror image, as
the left hand's grasp is the mirror image of a right hand's). ``rotation`` and
``translation`` place the (mirrored) object in the (mirrored) world at the label
frame (world = R p + t), ``com`` is its centre of mass (the hulls', as simulated),
``gravity_object`` the gravity vector in its frame.

The stage reads the manifest's meshes, the shard's samples and contacts tables, and
writes a table with a row per labelled sample (failed samples get no maps), one
row group per row, so that :mod:`forcelabel.learning.dataset` reads one sample at a time.
"""

from __future__ import annotations

import functools
import hashlib
import json
from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from forcelabel.config import PointsSettings, Settings
from forcelabel.meshes import REFLECT
from forcelabel.tables import schema_field, write_table
from forcelabel.version import __version__

#: Object points whose nearest hand point is resolved by brute force at a time.
_CHUNK = 256


# ---------------------------------------------------------------------------- force classes


def force_bin_edges(force_min: float, force_max: float, n_classes: int) -> np.ndarray:
    """The ``n_classes - 1`` geometric bin edges (N) from ``force_min`` to ``force_max``."""
    if not 0 < force_min < force_max:
        raise ValueError(f"force bins need 0 < force_min < force_max, got {force_min}, {force_max}")
    return np.geomspace(force_min, force_max, n_classes - 1)


def fit_force_edges(forces: np.ndarray, n_classes: int, sigmas: float = 3.0) -> np.ndarray:
    """Bin edges (N) fitted to forces (docs/method.md 7): log F ~ N(mu, sigma) over the
    forces above 0; ``n_classes - 1`` geometric edges from exp(mu - sigmas sigma) to
    exp(mu + sigmas sigma), i.e. ``n_classes - 2`` intervals, class 0 below them (no
    force) and one class above."""
    f = np.asarray(forces, dtype=np.float64).ravel()
    f = f[np.isfinite(f) & (f > 0)]
    if f.size < 2:
        raise ValueError("fitting force classes needs at least two forces above 0")
    log_f = np.log(f)
    mu, sigma = float(log_f.mean()), float(log_f.std())
    if sigma <= 0:
        raise ValueError("fitting force classes: every force is the same")
    return np.exp(np.linspace(mu - sigmas * sigma, mu + sigmas * sigma, n_classes - 1))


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


# ---------------------------------------------------------------------------- maps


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


def hand_face_normals(mesh) -> np.ndarray:
    """Outward unit normals (F, 3) of a hand mesh's faces (reversed for a mesh wound
    inward, whose signed volume is negative; an open MANO hand's sign still holds)."""
    normals = np.asarray(mesh.face_normals, dtype=np.float64)
    return -normals if mesh.volume < 0 else normals


def nearest_hand_points(
    query: np.ndarray,
    query_normals: np.ndarray,
    vertices: np.ndarray,
    faces: np.ndarray,
    labels: np.ndarray,
    w: float,
    n_samples: int = 50000,
    exact_within: float = 0.01,
    seed: int = 0,
    k: int = 16,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each query point's nearest hand surface point by the normal-fixed distance.

    For an object point p (outward normal n_p) and a hand point q (outward normal
    n_q), d = |p - q| + w (1 + n_p . n_q): the hand's normal reversed, as the hand
    surface that touches p faces it. Among ``n_samples`` area-uniform surface samples
    (plus the vertices, each with a face's normal) the minimiser is exact: the ``k``
    Euclidean-nearest candidates give a bound D, and a point whose k-th candidate is
    nearer than D is searched over every sample. Where D is under ``exact_within``
    (m) the minimiser is then found on the mesh itself: on a triangle the normal is
    constant, so its best point is its Euclidean closest point (every triangle within
    D is tried). The part is the label of the nearest vertex of the point's triangle.

    Returns the points (n, 3) m, their Euclidean distances (n,) m and parts (n,).
    """
    import trimesh
    from scipy.spatial import cKDTree
    from scipy.spatial.distance import cdist

    query = np.asarray(query, dtype=np.float64).reshape(-1, 3)
    qn = np.asarray(query_normals, dtype=np.float64).reshape(-1, 3)
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    face_normals = hand_face_normals(mesh)
    samples, sample_faces = trimesh.sample.sample_surface(mesh, n_samples, seed=seed)
    vertex_face = np.full(len(vertices), -1, dtype=np.int64)
    for corner in range(3):
        vertex_face[faces[:, corner]] = np.arange(len(faces))
    used = vertex_face >= 0
    cloud = np.concatenate([samples, vertices[used]])
    cloud_face = np.concatenate([sample_faces, vertex_face[used]])
    cloud_normal = face_normals[cloud_face]

    k = min(k, len(cloud))
    dist, idx = cKDTree(cloud).query(query, k=k)
    dist, idx = dist.reshape(len(query), k), idx.reshape(len(query), k)
    cost = dist + w * (1.0 + np.einsum("nd,nkd->nk", qn, cloud_normal[idx]))
    pick = np.argmin(cost, axis=1)
    rows = np.arange(len(query))
    best, bound = idx[rows, pick], cost[rows, pick]
    unresolved = np.flatnonzero(bound > dist[:, -1])
    for start in range(0, len(unresolved), _CHUNK):
        sel = unresolved[start : start + _CHUNK]
        c = cdist(query[sel], cloud) + w * (1.0 + qn[sel] @ cloud_normal.T)
        j = np.argmin(c, axis=1)
        best[sel], bound[sel] = j, c[np.arange(len(sel)), j]
    closest = cloud[best].copy()
    tri = cloud_face[best].copy()

    near = np.flatnonzero(bound < exact_within)
    if near.size:
        tree = mesh.triangles_tree
        pairs_point, pairs_face = [], []
        for i in near:
            lo, hi = query[i] - bound[i], query[i] + bound[i]
            cand = np.fromiter(tree.intersection(np.concatenate([lo, hi])), dtype=np.int64)
            pairs_point.append(np.full(cand.size, i))
            pairs_face.append(np.sort(cand))
        pp, pf = np.concatenate(pairs_point), np.concatenate(pairs_face)
        on_tri = trimesh.triangles.closest_point(mesh.triangles[pf], query[pp])
        c = np.linalg.norm(on_tri - query[pp], axis=1) + w * (1.0 + np.einsum("nd,nd->n", qn[pp], face_normals[pf]))
        order = np.lexsort((pf, c, pp))  # per point: least cost, then lowest face index
        first = order[np.r_[True, pp[order][1:] != pp[order][:-1]]]
        better = c[first] < bound[pp[first]]
        keep = first[better]
        closest[pp[keep]], tri[pp[keep]] = on_tri[keep], pf[keep]
    corners = vertices[faces[tri]]  # (n, 3, 3)
    nearest_corner = np.argmin(np.linalg.norm(corners - closest[:, None, :], axis=-1), axis=1)
    part = labels[faces[tri, nearest_corner]]
    return closest, np.linalg.norm(closest - query, axis=1), part.astype(np.int64)


def affinity_sets(
    points: np.ndarray,
    normals: np.ndarray,
    contact: np.ndarray,
    label_points: np.ndarray,
    label_normals: np.ndarray,
    w: float,
    contact_threshold: float,
    patch_radius: float,
) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]], int]:
    """The affinity sets A_j of eq. (1), and how each label's force is shared.

    Returns the label of each point's set (-1: in none); per label, the points that
    carry its force and the fraction of N_j each carries (summing to 1): its set
    A_j in equal shares, or, for a label whose set is empty, its contact patch, the
    points with C_i > C_th within ``patch_radius`` (m) of it on its side of the
    surface (normals less than 90 degrees apart, so not through a wall), weighted by
    1 - distance / patch_radius (failing those, such points of any C_i; failing
    those, its nearest point by the normal-fixed distance); and the number of
    empty sets.
    """
    points, normals = np.asarray(points, dtype=np.float64), np.asarray(normals, dtype=np.float64)
    n, n_labels = len(points), len(label_points)
    if n_labels == 0:
        return np.full(n, -1, dtype=np.int64), [], 0
    d = normal_fixed_distance(points, normals, label_points, label_normals, w)
    nearest = np.argmin(d, axis=1)
    in_contact = np.asarray(contact) > contact_threshold
    assign = np.where(in_contact, nearest, -1)
    shares, n_empty = [], 0
    for j in range(n_labels):
        members = np.flatnonzero(assign == j)
        if members.size:
            shares.append((members, np.full(members.size, 1.0 / members.size)))
            continue
        n_empty += 1
        dist = np.linalg.norm(points - label_points[j], axis=1)
        near = (dist < patch_radius) & (normals @ np.asarray(label_normals[j], dtype=np.float64) > 0)
        patch = np.flatnonzero(near & in_contact)
        if patch.size == 0:
            patch = np.flatnonzero(near)
        if patch.size == 0:
            patch, dist = np.array([int(np.argmin(d[:, j]))]), np.zeros(n)
        kernel = np.maximum(1.0 - dist[patch] / patch_radius, 1e-12)
        shares.append((patch, kernel / kernel.sum()))
    return assign, shares, n_empty


def force_map(shares: list[tuple[np.ndarray, np.ndarray]], normal_force: np.ndarray, n: int) -> np.ndarray:
    """F_i (n,) N: each label's N_j shared over its points (:func:`affinity_sets`)."""
    force = np.zeros(n, dtype=np.float64)
    for (members, fraction), n_j in zip(shares, np.asarray(normal_force, dtype=np.float64), strict=True):
        np.add.at(force, members, n_j * fraction)
    return force


@dataclass
class PointMaps:
    """The maps of one sample on its n object points (object frame)."""

    points: np.ndarray        # (n, 3) m
    normals: np.ndarray       # (n, 3) outward unit normals
    hand_distance: np.ndarray  # (n,) m, to the hand's nearest point q_i (normal-fixed)
    contact: np.ndarray       # (n,) C_i in [0, 1]
    part: np.ndarray          # (n,) h_i, 0..15
    force: np.ndarray         # (n,) F_i, N
    affinity: np.ndarray      # (n,) j of the point's set A_j, -1 if none
    n_empty_sets: int         # labels whose set was empty (spread over their patch)

    def mirrored(self) -> "PointMaps":
        """The maps of the mirror image, x -> -x (points and normals)."""
        return PointMaps(self.points * REFLECT, self.normals * REFLECT, self.hand_distance, self.contact,
                         self.part, self.force, self.affinity, self.n_empty_sets)


def point_maps(
    points: np.ndarray,
    normals: np.ndarray,
    hand_vertices: np.ndarray,
    hand_faces: np.ndarray,
    hand_labels: np.ndarray,
    label_points: np.ndarray,
    label_normals: np.ndarray,
    normal_force: np.ndarray,
    points_settings: PointsSettings,
    seed: int = 0,
) -> PointMaps:
    """The maps of one sample (pure: arrays in, arrays out; everything in one frame).

    ``points``, ``normals`` (n, 3) m and outward unit normals; the hand's vertices
    (V, 3) m, faces (F, 3) and part labels (V,); the labels' contact points (J, 3) m,
    ``label_normals`` (J, 3) the object's outward normals there (-O_local[0]) and
    ``normal_force`` (J,) N; ``points_settings`` the points section; ``seed`` the hand
    surface sampling's.
    """
    cap = points_settings.contact
    closest, dist, part = nearest_hand_points(
        points, normals, hand_vertices, hand_faces, hand_labels, points_settings.normal_weight,
        points_settings.hand_samples, points_settings.exact_within_m, seed,
    )
    contact = capsule_contact(points, normals, closest, cap.capsule_top_m, cap.capsule_bottom_m, cap.capsule_radius_m)
    assign, shares, n_empty = affinity_sets(
        points, normals, contact, label_points, label_normals, points_settings.normal_weight,
        points_settings.contact_threshold, points_settings.patch_radius_m,
    )
    force = force_map(shares, normal_force, len(points))
    return PointMaps(np.asarray(points), np.asarray(normals), dist, contact, part, force, assign, n_empty)


def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """n area-uniform surface points of a mesh and their (face) normals, seeded."""
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    points, face_index = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(points), np.asarray(mesh.face_normals[face_index])


def sample_seed(seed: int, sample_id: str) -> int:
    """The surface-sampling seed of a sample: from the config seed and its id only."""
    return int.from_bytes(hashlib.sha256(f"{seed}:{sample_id}".encode()).digest()[:4], "little")


# ---------------------------------------------------------------------------- table


#: A points-table column: :func:`forcelabel.tables.schema_field`, not nullable.
_field = functools.partial(schema_field, nullable=False)


_VEC3 = pa.list_(pa.float32(), 3)

POINTS_SCHEMA = pa.schema(
    [
        _field("sample_id", pa.string(), "", "the sample (manifest sample_id)"),
        _field("object_id", pa.string(), "", "the object (manifest object_id)"),
        _field("object_key", pa.string(), "", "the object mesh's content key"),
        _field("side", pa.string(), "", "the hand's side in the manifest"),
        _field("mirrored", pa.bool_(), "",
               "true for left samples: the row is the mirror image (x -> -x in the object's frame), "
               "the grasp of a right hand"),
        _field("weight", pa.float64(), "", "the sample's training weight (samples table)"),
        _field("stable", pa.bool_(), "", "the sample's displacement < label.d_th_m (samples table)"),
        _field("flagged", pa.bool_(), "",
               "the label-sanity checks flag the sample's label (samples table); training drops it "
               "(train.drop_flagged)"),
        _field("n_labels", pa.int32(), "", "contact labels of the sample"),
        _field("n_empty_sets", pa.int32(), "",
               "labels whose affinity set was empty: their N_j was spread over their contact patch"),
        _field("total_normal_force", pa.float64(), "N", "sum_j N_j = sum_i F_i"),
        _field("rotation", pa.list_(pa.float64(), 9), "", "R, row-major: world = R p + t at the label frame"),
        _field("translation", pa.list_(pa.float64(), 3), "m", "t of world = R p + t"),
        _field("com", pa.list_(pa.float64(), 3), "m",
               "the object's centre of mass, object frame (its hulls', as simulated)"),
        _field("gravity_object", pa.list_(pa.float64(), 3), "m/s^2", "gravity in the object frame, R^T g"),
        _field("points", pa.list_(_VEC3), "m", "the n surface points p_i, object frame"),
        _field("normals", pa.list_(_VEC3), "", "their outward unit normals n_i"),
        _field("hand_distance", pa.list_(pa.float32()), "m",
               "distance from p_i to its nearest hand point q_i (by the normal-fixed distance)"),
        _field("contact", pa.list_(pa.float32()), "", "contact value C_i in [0, 1] (ContactGen's capsule function)"),
        _field("part", pa.list_(pa.int8()), "", "part h_i (0..15) of the hand's nearest point"),
        _field("force", pa.list_(pa.float64()), "N",
               "force F_i: each label's N_j shared over its affinity set (or its patch)"),
        _field("affinity", pa.list_(pa.int16()), "", "the contact_index j of the set A_j holding i, -1 if none"),
    ]
)


def table_metadata(points_settings: PointsSettings) -> dict[bytes, bytes]:
    """The table-level metadata: the points settings (sorted JSON)."""
    meta = {
        "forcelabel.table": "points",
        "forcelabel.version": __version__,
        "forcelabel.points": json.dumps(points_settings.as_dict(), sort_keys=True),
    }
    return {k.encode(): v.encode() for k, v in meta.items()}


def _row(sample, key, srow, maps: PointMaps, n_labels, total_n, rot, t, com, gravity) -> dict:
    return {
        "sample_id": sample.sample_id,
        "object_id": sample.object_id,
        "object_key": key,
        "side": sample.side,
        "mirrored": sample.side == "left",
        "weight": float(srow["weight"]),
        "stable": bool(srow["stable"]),
        "flagged": bool(srow.get("flagged") or False),
        "n_labels": int(n_labels),
        "n_empty_sets": int(maps.n_empty_sets),
        "total_normal_force": float(total_n),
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
        "affinity": maps.affinity.astype(np.int16),
    }


def to_table(rows: list[dict], points_settings: PointsSettings) -> pa.Table:
    """The points table of rows (dicts of the schema's fields, arrays for the maps),
    with the points settings ``points_settings`` in its metadata."""
    schema = POINTS_SCHEMA.with_metadata(table_metadata(points_settings))
    cols = {}
    for f in POINTS_SCHEMA:
        values = [r.get(f.name, False) if f.name == "flagged" else r[f.name] for r in rows]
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


def sample_maps(sample, srow: dict, contacts: dict, settings: Settings, meshes: dict | None = None):
    """The points row of one labelled sample: manifest ``sample``, its samples-table row
    and its contacts (columns as arrays). Reads the points, hand and world sections;
    ``meshes`` caches meshes read by path. Returns the maps (:class:`PointMaps`) and
    the row's other values (:func:`_row`'s keywords)."""
    from forcelabel.meshes import quat_to_matrix, read_checked_mesh, read_labels

    meshes = {} if meshes is None else meshes

    def mesh(path):
        if path not in meshes:
            meshes[path] = read_checked_mesh(path)
        return meshes[path]

    points_settings = settings.points
    obj_v, obj_f = mesh(sample.object_mesh)
    if sample.mano is not None:  # a hand given by MANO parameters, posed as the hand stage posed it
        from forcelabel.hand.params import pose_params

        posed = pose_params(sample.mano, settings.hand.mano_path)
        hand_v, hand_f, hand_labels = posed.vertices, posed.faces, posed.part_labels
    else:
        hand_v, hand_f = read_checked_mesh(sample.hand_mesh)
        hand_labels = read_labels(sample.hand_labels)
    rot = quat_to_matrix(np.asarray(srow["object_quaternion"], dtype=np.float64))
    t = np.asarray(srow["object_position"], dtype=np.float64)
    com = np.asarray(srow["com_object"], dtype=np.float64)

    p_obj = np.asarray(contacts["point_object"], dtype=np.float64).reshape(-1, 3)
    frames = np.asarray(contacts["o_local"], dtype=np.float64).reshape(-1, 3, 3)
    normal_force = np.asarray(contacts["normal_force"], dtype=np.float64).reshape(-1)
    hand_obj = (hand_v - t) @ rot  # R^T (x - t), row-wise
    label_normals = -(frames[:, 0, :] @ rot)  # outward object normal, object frame

    seed = sample_seed(points_settings.seed, sample.sample_id)
    points, normals = sample_surface(obj_v, obj_f, points_settings.n_points, seed)
    maps = point_maps(points, normals, hand_obj, hand_f, hand_labels, p_obj, label_normals, normal_force,
                      points_settings, seed)
    gravity = rot.T @ np.asarray(settings.world.gravity_m_s2, dtype=np.float64)
    if sample.side == "left":
        m = np.diag(REFLECT)
        maps, rot, t, com, gravity = maps.mirrored(), m @ rot @ m, t * REFLECT, com * REFLECT, gravity * REFLECT
    return maps, dict(n_labels=len(p_obj), total_n=float(normal_force.sum()), rot=rot, t=t, com=com, gravity=gravity)


def points_table(manifest, samples_table: pa.Table, contacts_table: pa.Table, settings: Settings) -> pa.Table:
    """The points table of one shard (labelled samples, in the samples table's order)."""
    from forcelabel.datasets.prepare import read_prepared
    from forcelabel.labelling.shard import STATUS_LABELLED

    prepared = read_prepared(manifest) if not hasattr(manifest, "sample") else manifest
    contacts = contacts_table.to_pydict()
    by_sample: dict[str, list[int]] = {}
    for k, sid in enumerate(contacts["sample_id"]):
        by_sample.setdefault(sid, []).append(k)
    columns = ("point_object", "o_local", "normal_force")
    rows, meshes = [], {}
    for srow in samples_table.to_pylist():
        if srow["status"] != STATUS_LABELLED:
            continue
        sample = prepared.sample(srow["sample_id"])
        ks = sorted(by_sample.get(sample.sample_id, []), key=lambda k: contacts["contact_index"][k])
        mine = {c: [contacts[c][k] for k in ks] for c in columns}
        maps, extra = sample_maps(sample, srow, mine, settings, meshes)
        rows.append(_row(sample, prepared.key(sample.sample_id), srow, maps, **extra))
    return to_table(rows, settings.points)


def write_points_table(path, table: pa.Table) -> None:
    """Write a points table atomically, one sample per row group (zstd)."""
    write_table(path, table, row_group_size=1)


def run_points(manifest, samples_path, contacts_path, out_path, settings: Settings) -> None:
    """Edge of the stage: the points shard of one label shard, written atomically."""
    table = points_table(manifest, pq.ParquetFile(samples_path).read(), pq.ParquetFile(contacts_path).read(), settings)
    write_points_table(out_path, table)


__all__ = [
    "POINTS_SCHEMA",
    "PointMaps",
    "affinity_sets",
    "capsule_contact",
    "class_values",
    "fit_force_edges",
    "force_bin_edges",
    "force_class",
    "force_map",
    "nearest_hand_points",
    "normal_fixed_distance",
    "point_maps",
    "points_table",
    "run_points",
    "sample_surface",
    "to_table",
    "write_points_table",
]

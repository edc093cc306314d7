"""Stage 1's convex hulls (rules ``decompose_object``, ``decompose_hand``): the type
the stages pass between them, and their geometry.

A hull is ``(vertices (k, 3) float64, faces (m, 3) int64)``, its faces wound
counter-clockwise seen from outside, in the frame of the mesh it was made from
(metres).
"""

from __future__ import annotations

import numpy as np

from forcelabel.meshes import mirror_left

Hull = tuple[np.ndarray, np.ndarray]


def convex_hull(points: np.ndarray) -> Hull:
    """The convex hull of points: (vertices (k,3) float64, faces (m,3) int64, outward).

    Raises ValueError if the points span no volume (fewer than 4, collinear, coplanar).
    """
    from scipy.spatial import ConvexHull, QhullError

    points = np.asarray(points, dtype=np.float64)
    try:
        hull = ConvexHull(points, qhull_options="Qt")
    except (QhullError, ValueError) as err:
        raise ValueError(str(err).strip().splitlines()[0]) from None
    if not hull.volume > 0:
        raise ValueError("the hull has no volume")
    used = np.sort(hull.vertices)
    remap = np.full(len(points), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    faces = remap[hull.simplices].astype(np.int64)
    vertices = points[used]
    # Wind every facet counter-clockwise seen from outside (its normal along Qhull's).
    tri = vertices[faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    flip = np.einsum("ij,ij->i", normals, hull.equations[:, :3]) < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    return vertices, faces


def farthest_points(points: np.ndarray, k: int, start: int | None = None) -> np.ndarray:
    """Indices (k,), sorted, of ``k`` of ``points`` (n, 3) chosen by farthest-point
    sampling from point ``start`` (None: the point farthest from their centroid);
    deterministic."""
    points = np.asarray(points, dtype=np.float64)
    chosen = np.empty(k, dtype=np.int64)
    nearest = np.full(len(points), np.inf)
    if start is None:
        start = int(np.argmax(((points - points.mean(axis=0)) ** 2).sum(axis=1)))
    i = start
    for j in range(k):
        chosen[j] = i
        nearest = np.minimum(nearest, ((points - points[i]) ** 2).sum(axis=1))
        i = int(np.argmax(nearest))
    return np.sort(chosen)


def reduce_hull(hull: Hull, max_vertices: int) -> Hull:
    """A convex hull of at most ``max_vertices`` vertices: ``hull`` itself if it has no
    more, else the hull of that many of its vertices by farthest-point sampling (a
    polytope inside it, off by well under the points' spacing)."""
    vertices, faces = hull
    if len(vertices) <= max_vertices:
        return hull
    return convex_hull(np.asarray(vertices)[farthest_points(vertices, max_vertices)])


def mirror_hulls(hulls: list[Hull]) -> list[Hull]:
    """Each hull mirrored by x -> -x with faces re-wound (:func:`mirror_left`)."""
    return [mirror_left(v, f) for v, f in hulls]

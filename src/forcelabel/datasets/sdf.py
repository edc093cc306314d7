"""A fast signed distance (negative inside, metres) of any closed or nearly closed mesh.

The grasp planner (:mod:`forcelabel.datasets.demo.grasps`) asks an object's signed
distance at every hand vertex a few hundred times a grasp; trimesh's exact one is
positive inside and takes 0.3-4 s a call. :func:`grid_sdf` computes it once on a
regular grid and answers by trilinear interpolation (:class:`GridSDF`):

- **sign** at each grid node by ray parity: a ray from the node along -x, -y and -z
  crosses the surface an odd number of times when the node is inside; the three
  votes are combined by majority, so a ray through a small hole of a nearly closed
  mesh (or grazing an edge) is outvoted by the other two;
- **distance** exact at the nodes within ``band_m`` of the surface, where the
  planner's contacts are judged: the least point-to-triangle distance over the
  triangles of the surface points (a point at least every two grid steps on every
  triangle) nearest to the node, found with scipy's k-d tree; farther out,
  the distance to the nearest band node plus that node's own distance
  (scipy's Euclidean distance transform), an upper bound within about a grid step;
- **outside the grid** (``padding_m`` beyond the mesh's bounds): the value at the
  nearest grid point plus the distance to it.

:func:`repair` first mends what trimesh can (merges coinciding vertices, fills small
holes, makes the winding consistent and outward) and says in one line when the mesh
is still not closed. The grid's spacing, padding and band are ``plan.sdf`` in the
config.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: A tiny shift of the grid (m, per axis, irrational multiples) so that no ray from a
#: node runs exactly along a mesh edge or through a vertex, where parity is ambiguous.
_JITTER_M = 1e-9 * np.array([math.sqrt(2.0), math.sqrt(3.0), math.sqrt(5.0)])
#: Candidate (triangle, ray) pairs tested at once (bounds the memory of the parity test).
_PAIRS = 2_000_000
#: Candidate triangles per point of the exact distance (the owners of its nearest
#: surface samples).
_CANDIDATES = 4
#: Surface samples at least every this many grid steps on every triangle.
_SAMPLE_STEPS = 2.0


@dataclass(frozen=True)
class GridSDF:
    """A signed distance sampled on a grid: ``values`` (nx, ny, nz) m at nodes
    ``origin + spacing * (i, j, k)``; called on points (n, 3) m it returns (n,) m,
    negative inside, trilinear between nodes."""

    origin: np.ndarray
    spacing: float
    values: np.ndarray

    def __call__(self, points: np.ndarray) -> np.ndarray:
        from scipy.ndimage import map_coordinates

        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        top = self.origin + self.spacing * (np.array(self.values.shape) - 1)
        clamped = np.clip(points, self.origin, top)
        idx = (clamped - self.origin) / self.spacing
        inner = map_coordinates(self.values, idx.T, order=1, mode="nearest")
        return inner + np.linalg.norm(points - clamped, axis=1)


@dataclass(frozen=True)
class Repaired:
    """A mesh after :func:`repair`: the trimesh mesh, whether it is closed, and a
    one-line note on what was mended and how the sign is decided ('' if nothing)."""

    mesh: object
    watertight: bool
    note: str


def repair(vertices: np.ndarray, faces: np.ndarray) -> Repaired:
    """Mend a mesh (V, 3) m, (F, 3) as trimesh can: merge coinciding vertices, drop
    degenerate and duplicate faces, fill small holes, fix the winding and make the
    normals point outward."""
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64), process=True)
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    was_closed = mesh.is_watertight
    if not was_closed:
        trimesh.repair.fill_holes(mesh)
    trimesh.repair.fix_normals(mesh)
    closed = bool(mesh.is_watertight)
    note = ""
    if not was_closed and closed:
        note = "not closed: small holes filled by trimesh"
    elif not closed:
        from forcelabel.meshes import open_edges

        note = (f"not closed ({open_edges(mesh.faces)} open edges after trimesh's repair): inside is decided "
                "by majority vote of ray parity along x, y and z")
    return Repaired(mesh, closed, note)


def _crossings(tri: np.ndarray, origin: np.ndarray, spacing: float, shape: tuple, axis: int) -> np.ndarray:
    """Inside (nx, ny, nz) bool by the parity of surface crossings of a ray along
    -``axis`` from each node, for triangles (F, 3, 3) m; a ray through a hole or
    along an edge may be wrong (:func:`inside_grid` outvotes it)."""
    b, c = [k for k in range(3) if k != axis]
    p = (tri - origin) / spacing  # in grid units
    pb, pc, pa = p[..., b], p[..., c], p[..., axis]
    area = (pb[:, 1] - pb[:, 0]) * (pc[:, 2] - pc[:, 0]) - (pb[:, 2] - pb[:, 0]) * (pc[:, 1] - pc[:, 0])
    keep = np.abs(area) > 1e-18
    pb, pc, pa, area = pb[keep], pc[keep], pa[keep], area[keep]
    nb, nc, na = shape[b], shape[c], shape[axis]
    i0 = np.clip(np.ceil(pb.min(1)), 0, nb).astype(np.int64)
    i1 = np.clip(np.floor(pb.max(1)), -1, nb - 1).astype(np.int64)
    j0 = np.clip(np.ceil(pc.min(1)), 0, nc).astype(np.int64)
    j1 = np.clip(np.floor(pc.max(1)), -1, nc - 1).astype(np.int64)
    wi = np.maximum(i1 - i0 + 1, 0)
    wj = np.maximum(j1 - j0 + 1, 0)
    counter = np.zeros((nb, nc, na + 1), dtype=np.int32)
    count = wi * wj
    # candidate (triangle, column) pairs, in chunks of about _PAIRS to bound memory
    cum = np.cumsum(count)
    for sel in np.split(np.arange(len(count)),
                        np.searchsorted(cum, np.arange(_PAIRS, cum[-1] if len(cum) else 0, _PAIRS))):
        if not len(sel) or not count[sel].sum():
            continue
        t = np.repeat(sel, count[sel])
        offset = np.arange(len(t)) - np.repeat(np.cumsum(count[sel]) - count[sel], count[sel])
        ci = i0[t] + offset // wj[t]
        cj = j0[t] + offset % wj[t]
        qb, qc = ci.astype(np.float64), cj.astype(np.float64)
        x0, x1, x2 = pb[t, 0], pb[t, 1], pb[t, 2]
        y0, y1, y2 = pc[t, 0], pc[t, 1], pc[t, 2]
        w1 = ((qb - x0) * (y2 - y0) - (x2 - x0) * (qc - y0)) / area[t]
        w2 = ((x1 - x0) * (qc - y0) - (qb - x0) * (y1 - y0)) / area[t]
        w0 = 1.0 - w1 - w2
        hit = (w0 >= 0) & (w1 >= 0) & (w2 >= 0)
        z = w0[hit] * pa[t[hit], 0] + w1[hit] * pa[t[hit], 1] + w2[hit] * pa[t[hit], 2]
        k = np.clip(np.ceil(z), 0, na).astype(np.int64)
        np.add.at(counter, (ci[hit], cj[hit], k), 1)
    below = np.cumsum(counter[..., :na], axis=2) % 2 == 1  # crossings at or below each node
    return np.moveaxis(below, (0, 1, 2), (b, c, axis))


def _point_triangle(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Distance (n,) m of points p (n, 3) to triangles (a, b, c) (n, 3) each, exact
    (the closest point by the triangle's Voronoi regions, Ericson 5.1.5)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(1), (ac * ap).sum(1)
    bp = p - b
    d3, d4 = (ab * bp).sum(1), (ac * bp).sum(1)
    cp = p - c
    d5, d6 = (ab * cp).sum(1), (ac * cp).sum(1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v = np.where(denom != 0, vb / denom, 0.0)
        w = np.where(denom != 0, vc / denom, 0.0)
        closest = a + ab * v[:, None] + ac * w[:, None]  # inside the face
        # edges
        t_ab = np.where(d1 - d3 != 0, d1 / (d1 - d3), 0.0)
        t_ac = np.where(d2 - d6 != 0, d2 / (d2 - d6), 0.0)
        t_bc = np.where((d4 - d3) + (d5 - d6) != 0, (d4 - d3) / ((d4 - d3) + (d5 - d6)), 0.0)
    on_bc = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
    closest = np.where(on_bc[:, None], b + (c - b) * t_bc[:, None], closest)
    on_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    closest = np.where(on_ac[:, None], a + ac * t_ac[:, None], closest)
    on_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    closest = np.where(on_ab[:, None], a + ab * t_ab[:, None], closest)
    # vertices
    closest = np.where(((d6 >= 0) & (d5 <= d6))[:, None], c, closest)
    closest = np.where(((d3 >= 0) & (d4 <= d3))[:, None], b, closest)
    closest = np.where(((d1 <= 0) & (d2 <= 0))[:, None], a, closest)
    return np.linalg.norm(p - closest, axis=1)


def surface_distance(tri: np.ndarray, points: np.ndarray, spacing: float, k: int = _CANDIDATES) -> np.ndarray:
    """Unsigned distance (n,) m of points (n, 3) m to the surface of triangles (F, 3, 3)
    m: the least exact point-triangle distance over the triangles of the ``k`` surface
    points nearest to each point, the surface sampled at least every ``spacing`` m."""
    from scipy.spatial import cKDTree

    edge = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(1)
    m = np.maximum(np.ceil(edge / spacing), 1).astype(np.int64)
    samples, owner = [tri.mean(1)], [np.arange(len(tri))]
    for mm in np.unique(m):
        sel = np.flatnonzero(m == mm)
        i, j = np.meshgrid(np.arange(mm + 1), np.arange(mm + 1), indexing="ij")
        keep = i + j <= mm
        u, w = i[keep] / mm, j[keep] / mm  # barycentric weights of b and c
        t = tri[sel]
        pts = (t[:, None, 0] * (1 - u - w)[None, :, None] + t[:, None, 1] * u[None, :, None]
               + t[:, None, 2] * w[None, :, None])
        samples.append(pts.reshape(-1, 3))
        owner.append(np.repeat(sel, len(u)))
    samples, owner = np.vstack(samples), np.concatenate(owner)
    tree = cKDTree(samples)
    best = np.full(len(points), np.inf)
    for start in range(0, len(points), 200_000):
        chunk = points[start:start + 200_000]
        _, idx = tree.query(chunk, k=k)
        cand = np.sort(owner[idx].reshape(len(chunk), -1), axis=1)  # (n, k)
        view = best[start:start + len(chunk)]
        for col in range(cand.shape[1]):
            rows = np.arange(len(chunk)) if col == 0 else np.flatnonzero(cand[:, col] != cand[:, col - 1])
            t = tri[cand[rows, col]]
            view[rows] = np.minimum(view[rows], _point_triangle(chunk[rows], t[:, 0], t[:, 1], t[:, 2]))
    return best


def inside_grid(tri: np.ndarray, origin: np.ndarray, spacing: float, shape: tuple) -> np.ndarray:
    """Inside (nx, ny, nz) bool at the grid nodes for triangles (F, 3, 3) m: the
    majority of the ray-parity votes along x, y and z."""
    votes = sum(_crossings(tri, origin, spacing, shape, axis).astype(np.int8) for axis in range(3))
    return votes >= 2


def grid_sdf(mesh, spacing_m: float, padding_m: float, band_m: float, max_nodes: int) -> GridSDF:
    """The signed distance grid of a (repaired) trimesh ``mesh`` (m): nodes every
    ``spacing_m`` (coarsened so that there are at most ``max_nodes``) over its bounds
    grown by ``padding_m``; exact distance within ``band_m`` of the surface."""
    from scipy.ndimage import binary_dilation, distance_transform_edt

    lo = np.asarray(mesh.bounds[0], dtype=np.float64) - padding_m
    hi = np.asarray(mesh.bounds[1], dtype=np.float64) + padding_m
    spacing = float(spacing_m)
    while np.prod(np.ceil((hi - lo) / spacing) + 1) > max_nodes:
        spacing *= 1.25
    shape = tuple(int(n) for n in np.ceil((hi - lo) / spacing) + 1)
    origin = lo + _JITTER_M
    tri = np.asarray(mesh.triangles, dtype=np.float64)
    inside = inside_grid(tri, origin, spacing, shape)

    # the band: nodes next to a change of sign, or next to the surface's own points
    # (a part thinner than a grid step changes no node's sign)
    edge = inside ^ binary_dilation(inside) | inside ^ ~binary_dilation(~inside)
    near = np.clip(np.rint((np.vstack([mesh.vertices, mesh.triangles_center]) - origin) / spacing), 0,
                   np.array(shape) - 1).astype(np.int64)
    edge[near[:, 0], near[:, 1], near[:, 2]] = True
    steps = distance_transform_edt(~edge)
    band = steps * spacing <= band_m + spacing
    nodes = np.argwhere(band)
    dist = surface_distance(tri, origin + spacing * nodes, _SAMPLE_STEPS * spacing)
    unsigned = np.zeros(shape)
    unsigned[band] = dist
    # farther out: distance to the nearest band node plus its own
    far = ~band
    if far.any():
        steps2, nearest2 = distance_transform_edt(far, return_indices=True)
        ni = tuple(nearest2[:, far])
        unsigned[far] = steps2[far] * spacing + unsigned[ni]
    values = np.where(inside, -unsigned, unsigned)
    return GridSDF(origin, spacing, values)

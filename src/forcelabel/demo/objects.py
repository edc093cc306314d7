"""The demo dataset's household objects: a mesh and an exact signed distance each.

Every object is made with trimesh in its own frame, metres, standing on z = 0 and
centred on the z axis: a mug with a handle, a bottle, a can, a box, a ball and a
bowl, 7-20 cm. Each comes with a vectorised signed distance function (negative
inside) of the ideal shape that its mesh tessellates, so that the grasp planner
can close fingers against it quickly; the mesh is what the pipeline labels.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import trimesh

#: Signed distance (n,) m of points (n, 3) m; negative inside.
SDF = Callable[[np.ndarray], np.ndarray]

#: Sections of a revolved profile: the facets stay within 0.1 mm of the ideal shape.
_SECTIONS = 64


@dataclass(frozen=True)
class DemoObject:
    """A demo object: its id, mesh (object frame, m) and signed distance function."""

    object_id: str
    mesh: trimesh.Trimesh
    sdf: SDF


def _polygon_sdf(q: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Signed distance (n,) of (radius, z) points (n, 2) to a closed profile (m, 2).

    Negative inside. Edges on the axis (radius 0 at both ends) are no surface of the
    solid of revolution: they count for inside/outside but not for the distance.
    """
    a = poly
    b = np.roll(poly, -1, axis=0)
    ab = b - a  # (m, 2)
    surface = ~((a[:, 0] == 0) & (b[:, 0] == 0))
    aq = q[:, None, :] - a[None]  # (n, m, 2)
    t = np.clip((aq * ab).sum(-1) / (ab * ab).sum(-1), 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    dist = np.linalg.norm(q[:, None, :] - closest, axis=-1)[:, surface].min(axis=1)
    # even-odd rule for inside
    y = q[:, 1:2]
    cond = (a[None, :, 1] > y) != (b[None, :, 1] > y)
    x_cross = a[None, :, 0] + (y - a[None, :, 1]) * ab[None, :, 0] / np.where(ab[:, 1] == 0, 1e-300, ab[:, 1])[None]
    inside = (cond & (q[:, 0:1] < x_cross)).sum(axis=1) % 2 == 1
    return np.where(inside, -dist, dist)


def _revolved(profile: np.ndarray) -> tuple[trimesh.Trimesh, SDF]:
    """A solid of revolution about z of a profile (m, 2) of (radius, z), axis closed."""
    mesh = trimesh.creation.revolve(profile, sections=_SECTIONS)
    closed = np.vstack([profile, [[0.0, profile[-1, 1]]]]) if profile[-1, 0] != 0 else profile

    def sdf(p: np.ndarray) -> np.ndarray:
        q = np.stack([np.linalg.norm(p[:, :2], axis=1), p[:, 2]], axis=1)
        return _polygon_sdf(q, closed)

    return mesh, sdf


def _cylinder(radius: float, height: float) -> tuple[trimesh.Trimesh, SDF]:
    return _revolved(np.array([[0.0, 0.0], [radius, 0.0], [radius, height], [0.0, height]]))


def _box(extents: np.ndarray) -> tuple[trimesh.Trimesh, SDF]:
    half = np.asarray(extents) / 2.0
    centre = np.array([0.0, 0.0, half[2]])
    mesh = trimesh.creation.box(extents=extents)
    mesh.apply_translation(centre)

    def sdf(p: np.ndarray) -> np.ndarray:
        d = np.abs(p - centre) - half
        outside = np.linalg.norm(np.maximum(d, 0.0), axis=1)
        return outside + np.minimum(d.max(axis=1), 0.0)

    return mesh, sdf


def _ball(radius: float) -> tuple[trimesh.Trimesh, SDF]:
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=radius)
    centre = np.array([0.0, 0.0, radius])
    mesh.apply_translation(centre)
    return mesh, lambda p: np.linalg.norm(p - centre, axis=1) - radius


def _mug() -> tuple[trimesh.Trimesh, SDF]:
    radius, height, wall, bottom = 0.040, 0.095, 0.004, 0.006
    body, body_sdf = _revolved(
        np.array([[0.0, 0.0], [radius, 0.0], [radius, height], [radius - wall, height],
                  [radius - wall, bottom], [0.0, bottom]])
    )
    major, minor = 0.025, 0.0055
    centre = np.array([radius + 0.005, 0.0, height / 2.0])
    handle = trimesh.creation.torus(major, minor, major_sections=48, minor_sections=16)
    handle.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    handle.apply_translation(centre)
    mesh = trimesh.boolean.union([body, handle], engine="manifold")

    def sdf(p: np.ndarray) -> np.ndarray:
        d = p - centre  # the ring lies in the xz plane
        q = np.stack([np.hypot(d[:, 0], d[:, 2]) - major, d[:, 1]], axis=1)
        return np.minimum(body_sdf(p), np.linalg.norm(q, axis=1) - minor)

    return mesh, sdf


def demo_objects() -> list[DemoObject]:
    """The six demo objects, in a fixed order."""
    made = {
        "mug": _mug(),
        "bottle": _revolved(
            np.array([[0.0, 0.0], [0.033, 0.0], [0.033, 0.13], [0.014, 0.165],
                      [0.013, 0.20], [0.0, 0.20]])
        ),
        "can": _cylinder(0.033, 0.12),
        "box": _box(np.array([0.055, 0.08, 0.13])),
        "ball": _ball(0.035),
        "bowl": _revolved(
            np.array([[0.0, 0.0], [0.04, 0.0], [0.075, 0.06], [0.070, 0.06],
                      [0.036, 0.006], [0.0, 0.006]])
        ),
    }
    return [DemoObject(name, mesh, sdf) for name, (mesh, sdf) in made.items()]

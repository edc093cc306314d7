"""The demo dataset's household objects: a mesh and an exact signed distance each.

Every object is made with trimesh in its own frame, metres, standing on z = 0 and
centred on the z axis: a mug with a handle, a bottle, a can, a box, a ball and a
bowl, 7-20 cm, and, for a dataset of many distinct shapes (``demo.object_variants``),
variants of each of these six families with their dimensions scaled. Each comes
with a vectorised signed distance function (negative inside) of the ideal shape
that its mesh tessellates, so that the grasp planner can close fingers against it
quickly; the mesh is what the pipeline labels.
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


#: The canonical mug's height and bowl's rim radius (m): the handle and the foot
#: keep their proportions to them in every variant.
_MUG_HEIGHT_M = 0.095
_BOWL_RADIUS_M = 0.075


def _mug(radius: float, height: float) -> tuple[trimesh.Trimesh, SDF]:
    """A mug of outer ``radius`` and ``height`` (m); its handle's ring scales with the height."""
    wall, bottom = 0.004, 0.006
    body, body_sdf = _revolved(
        np.array([[0.0, 0.0], [radius, 0.0], [radius, height], [radius - wall, height],
                  [radius - wall, bottom], [0.0, bottom]])
    )
    major, minor = 0.025 * (height / _MUG_HEIGHT_M), 0.0055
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


def _bottle(radius: float, height: float, neck: float) -> tuple[trimesh.Trimesh, SDF]:
    """A bottle: body of ``radius``, shoulder at 0.65 of ``height``, a neck of radius
    ``neck`` (m), at most 0.6 of the body's."""
    neck = min(neck, 0.6 * radius)
    return _revolved(
        np.array([[0.0, 0.0], [radius, 0.0], [radius, 0.65 * height], [neck, 0.825 * height],
                  [neck - 0.001, height], [0.0, height]])
    )


def _bowl(radius: float, height: float) -> tuple[trimesh.Trimesh, SDF]:
    """A bowl of rim ``radius`` and ``height`` (m), a 6 mm bottom and 5 mm rim."""
    foot = 0.04 * (radius / _BOWL_RADIUS_M)
    return _revolved(
        np.array([[0.0, 0.0], [foot, 0.0], [radius, height], [radius - 0.005, height],
                  [foot - 0.004, 0.006], [0.0, 0.006]])
    )


#: The object families, in a fixed order: each maker's keyword arguments at the
#: canonical object (m). A variant scales each of them by its own factor.
FAMILIES: dict[str, tuple[Callable[..., tuple[trimesh.Trimesh, SDF]], dict[str, object]]] = {
    "mug": (_mug, {"radius": 0.040, "height": _MUG_HEIGHT_M}),
    "bottle": (_bottle, {"radius": 0.033, "height": 0.20, "neck": 0.014}),
    "can": (_cylinder, {"radius": 0.033, "height": 0.12}),
    "box": (_box, {"extents": np.array([0.055, 0.08, 0.13])}),
    "ball": (_ball, {"radius": 0.035}),
    "bowl": (_bowl, {"radius": _BOWL_RADIUS_M, "height": 0.06}),
}


def _variant_dimensions(canonical: dict, rng: np.random.Generator, scale: tuple[float, float]) -> dict:
    """``canonical`` with every dimension (each extent of an array too) scaled by a
    factor drawn uniformly from ``scale``, rounded to 0.1 mm."""
    out = {}
    for key, value in canonical.items():
        value = np.asarray(value, dtype=np.float64)
        factor = rng.uniform(*scale, size=value.shape)
        scaled = np.round(value * factor, 4)
        out[key] = scaled if scaled.ndim else float(scaled)
    return out


def demo_objects(variants: int = 1, seed: int = 0, scale: tuple[float, float] = (0.8, 1.25)) -> list[DemoObject]:
    """The demo objects: ``variants`` of each of the six families.

    Variant 0 of a family is its canonical object (id ``mug``, ``bottle``, ...);
    variant v >= 1 (id ``mug_v01``, ...) scales each of the family's dimensions by a
    factor from ``scale`` drawn with the generator of (``seed``, family, v), so that
    every variant is a new shape of a kind the others show. The order is variant by
    variant, each in the family order, so the first six are the canonical objects.
    """
    objects = []
    ids = iter(demo_object_ids(variants))
    for v in range(variants):
        for f, (make, canonical) in enumerate(FAMILIES.values()):
            if v == 0:
                mesh, sdf = make(**canonical)
            else:
                rng = np.random.default_rng([seed, f, v])
                mesh, sdf = make(**_variant_dimensions(canonical, rng, scale))
            objects.append(DemoObject(next(ids), mesh, sdf))
    return objects


def demo_object_ids(variants: int = 1) -> list[str]:
    """The ids of :func:`demo_objects` (``variants`` of each family), in its order,
    without building a mesh: ``mug``, ``bottle``, ..., then ``mug_v01``, ..."""
    return [name if v == 0 else f"{name}_v{v:02d}" for v in range(variants) for name in FAMILIES]

"""Stage 9, grasp metrics: SD, the simulation displacement of a grasp, by the field's
protocol (docs/method.md 9).

The protocol of ObMan / GraspTTA's ``simulate.py``, in the variant of the method's
authors: PyBullet (DIRECT), the hand a static triangle mesh (mass 0, concave), the
object its convex hulls (the labelling's cached CoACD hulls) as one compound body of
1 kg, lateral friction 3 on both, restitution 0 (hand) and 0.5 (object), time step
1/240 s, 35 steps, gravity (0, 0, -9.8); SD = |p_end - p_0| of the object's centre
of mass. PyBullet's default damping (linear and angular 0.04) stays, as in the
protocol: an object that nothing holds falls 10.68 cm (0.5 g t^2 = 10.42 cm; PyBullet's
semi-implicit steps give 10.72 before damping).

Every setting is ``metrics.sd`` of the config. A left hand needs no mirroring: the
hand, the object and its pose are used as the manifest gives them.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Sequence

import numpy as np

from forcelabel.config import MetricsSdSettings
from forcelabel.labelling.hulls import Hull, convex_hull


def reduce_vertices(vertices: np.ndarray, max_vertices: int) -> np.ndarray:
    """At most ``max_vertices`` of a hull's vertices (k, 3), by farthest-point sampling
    from its first vertex (deterministic): CoACD keeps its hulls' full resolution unless
    told to decimate (a sphere's hull: 2 562 vertices), and PyBullet's cost against a
    triangle-mesh hand grows with them."""
    v = np.asarray(vertices, dtype=np.float64)
    if len(v) <= max_vertices:
        return v
    chosen = [0]
    dist = np.linalg.norm(v - v[0], axis=1)  # distances, not squared: ties fall on these
    for _ in range(max_vertices - 1):
        j = int(np.argmax(dist))
        chosen.append(j)
        dist = np.minimum(dist, np.linalg.norm(v - v[j], axis=1))
    return v[np.sort(chosen)]


def _xyzw(quaternion: np.ndarray) -> list[float]:
    w, x, y, z = (float(v) for v in np.asarray(quaternion, dtype=np.float64) / np.linalg.norm(quaternion))
    return [x, y, z, w]


def simulation_displacement(
    hand_vertices: np.ndarray | None,
    hand_faces: np.ndarray | None,
    hulls: Sequence[Hull],
    position: np.ndarray,
    quaternion: np.ndarray,
    com: np.ndarray,
    sd: MetricsSdSettings,
    max_hull_vertices: int | None = None,
) -> float:
    """SD (m) of one grasp: the hand (V, 3) m and faces (F, 3), world frame (None: no
    hand); the object's hulls in its own frame, its pose (position (3,) m, quaternion
    (4,) w first: world = R u + position) and its centre of mass ``com`` (3,) m in its
    own frame; ``sd`` the ``metrics.sd`` section; each hull reduced to at most
    ``max_hull_vertices`` vertices (:func:`reduce_vertices`; None: as they are)."""
    import pybullet as pb

    rot = _rotation(quaternion)
    start = rot @ np.asarray(com, dtype=np.float64) + np.asarray(position, dtype=np.float64)
    client = pb.connect(pb.DIRECT)
    try:
        pb.setPhysicsEngineParameter(enableFileCaching=0, physicsClientId=client)
        pb.setGravity(*[float(g) for g in sd.gravity_m_s2], physicsClientId=client)
        pb.setTimeStep(float(sd.timestep_s), physicsClientId=client)
        friction = float(sd.lateral_friction)
        if hand_vertices is not None and len(hand_vertices):
            shape = pb.createCollisionShape(
                pb.GEOM_MESH, vertices=np.asarray(hand_vertices, dtype=np.float64).tolist(),
                indices=np.asarray(hand_faces, dtype=np.int64).ravel().tolist(),
                flags=pb.GEOM_FORCE_CONCAVE_TRIMESH, physicsClientId=client,
            )
            hand = pb.createMultiBody(baseMass=0, baseCollisionShapeIndex=shape, physicsClientId=client)
            pb.changeDynamics(hand, -1, lateralFriction=friction, restitution=float(sd.hand_restitution),
                              physicsClientId=client)
        # the body frame at the centre of mass, oriented as the object: hulls moved by
        # -com, each a convex mesh file (PyBullet's compound shapes take files only)
        with tempfile.TemporaryDirectory(prefix="forcelabel-sd-") as tmp:
            files = []
            for k, (v, f) in enumerate(hulls):
                files.append(str(Path(tmp) / f"hull_{k:03d}.obj"))
                v = np.asarray(v, dtype=np.float64)
                if max_hull_vertices is not None and len(v) > max_hull_vertices:
                    v, f = convex_hull(reduce_vertices(v, max_hull_vertices))
                _write_obj(files[-1], v - com, f)
            shapes = pb.createCollisionShapeArray(
                shapeTypes=[pb.GEOM_MESH] * len(hulls), fileNames=files, physicsClientId=client,
            )
            body = pb.createMultiBody(
                baseMass=float(sd.object_mass_kg), baseCollisionShapeIndex=shapes,
                basePosition=start.tolist(), baseOrientation=_xyzw(quaternion), physicsClientId=client,
            )
        pb.changeDynamics(body, -1, lateralFriction=friction, restitution=float(sd.object_restitution),
                          physicsClientId=client)
        first = np.array(pb.getBasePositionAndOrientation(body, physicsClientId=client)[0])
        for _ in range(int(sd.steps)):
            pb.stepSimulation(physicsClientId=client)
        end = np.array(pb.getBasePositionAndOrientation(body, physicsClientId=client)[0])
    finally:
        pb.disconnect(client)
    return float(np.linalg.norm(end - first))


def _write_obj(path: str, vertices: np.ndarray, faces: np.ndarray) -> None:
    """A mesh as Wavefront OBJ text, full precision."""
    lines = [f"v {x!r} {y!r} {z!r}" for x, y, z in vertices.tolist()]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in np.asarray(faces, dtype=np.int64).tolist()]
    Path(path).write_text("\n".join(lines) + "\n")


def _rotation(quaternion: np.ndarray) -> np.ndarray:
    from forcelabel.meshes import quat_to_matrix

    return quat_to_matrix(quaternion)

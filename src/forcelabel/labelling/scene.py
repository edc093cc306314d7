"""Stage 2 (rule ``scene``, ``forcelabel scene``): one MuJoCo scene (MJCF + mesh
files) per sample, built with ``MjSpec``.

The scene follows docs/method.md 3: the hand's part hulls are 16 static geoms of
the world body (no joints); the object is one body with a free joint (damping 1 on
its translation, see below), carrying its CoACD hulls, 1 kg spread uniformly over
them. Every number comes from the ``scene``, ``world`` and ``decompose`` settings.

Decisions the source leaves open, settled here:

- The object body's frame sits at the object's centre of mass, oriented as the
  object: a free joint's linear damping acts at the body frame's origin, and only at
  the centre of mass does a 1 kg body with damping 1 fall the 3.61 m of docs/method.md 6
  without spinning. The object-frame position of that centre is stored in the model
  as the numeric ``forcelabel_object_com`` (m), so that labels can be given in the
  object's own frame.
- The searched damping ratio r is set on the hand geoms' ``solref``, and the hand
  geoms get ``priority`` 1, so that a contact uses the hand's parameters as they are
  (MuJoCo would otherwise average the two geoms' solref). Friction, solimp and
  condim are equal on hand and object, so priority changes nothing else.
- The contact margin is set on the hand geoms alone (the object's are 0). MuJoCo
  combines the two geoms' margins of a pair (4.0.1 adds them; priority does not
  apply to margins), so a margin on both would make every contact count from twice
  ``scene.margin_m``; this way ``contact.includemargin`` is ``scene.margin_m``.
- Hand geoms are named ``hand_<PartName>`` (``hand_Thumb3``), object geoms
  ``object_hull_<k>``; the part of a contact is read from its hand geom's name.
- The free joint's damping (docs/method.md 3, 6: 1 N s/m, so that a 1 kg object falls
  the appendix's 3.61 m in 1 s) acts on the object's translation alone
  (``scene.free_joint_damping``); its rotation is damped by
  ``scene.free_joint_angular_damping`` (0 by default). A MuJoCo free joint's
  ``damping`` acts on all six DOFs alike, and 1 N m s/rad on an object of inertia
  ~1e-3 kg m^2 is a rotational time constant of ~1 ms: it holds objects balanced on
  one fingertip against gravity's torque, and the labelled contact forces of such
  "stable" samples would leave an unbalanced moment (the damping torque). The
  joint's ``damping`` is the angular value; three velocity actuators
  (``object_damper_x/y/z``, gear along one world axis each, force
  -(linear - angular) v) add the rest along the axes.

The scene folder is self-contained: ``scene.xml`` plus ``meshes/*.stl``. This stage
writes it with the hand's damping ratio at 1, the sweep's starting point
(``results/work/scenes/<sample>/``); once the sweep has chosen r, the label stage
writes the folder users open, ``results/scenes/<sample>/``, with the chosen r in it
and a keyframe ``label`` at the label frame (:func:`write_viewer_scene`), so that
MuJoCo's viewer replays the labelled run itself:
``python -m mujoco.viewer --mjcf=results/scenes/<sample>/scene.xml``.
"""

from __future__ import annotations

import hashlib
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import mujoco
import numpy as np

from forcelabel.config import SceneSettings, Settings, WorldSettings
from forcelabel.failures import Failure, StageFailure
from forcelabel.files import atomic_dir, write_json_atomic
from forcelabel.hand.parts import PART_NAMES
from forcelabel.labelling.hulls import Hull
from forcelabel.meshes import quat_to_matrix

OBJECT_BODY = "object"
OBJECT_COM_NUMERIC = "forcelabel_object_com"
HAND_GEOM_PREFIX = "hand_"
OBJECT_GEOM_PREFIX = "object_hull_"
DAMPER_PREFIX = "object_damper_"
SCENE_FILE = "scene.xml"
FAILURE_FILE = "failure.json"


def object_com(hulls: Sequence[Hull]) -> np.ndarray:
    """Centre of mass (3,) m of hulls of one uniform density, in their own frame."""
    volumes, centres = _mass_properties(hulls)
    if volumes.sum() <= 0:
        raise StageFailure("scene", "the object's hulls have no volume")
    return (centres * volumes[:, None]).sum(axis=0) / volumes.sum()


def hull_volumes(hulls: Sequence[Hull]) -> np.ndarray:
    """Volume (n,) m^3 of each hull."""
    return _mass_properties(hulls)[0].copy()


def hulls_digest(hulls: Sequence[Hull]) -> bytes:
    """A digest of hulls' vertices and faces: the key of what a process computes once
    per object's hulls (a shard's samples of one object share them)."""
    digest = hashlib.blake2b(digest_size=16)
    for verts, faces in hulls:
        for array in (np.ascontiguousarray(verts, dtype=np.float64), np.ascontiguousarray(faces, dtype=np.int64)):
            digest.update(str(array.shape).encode())
            digest.update(array.tobytes())
    return digest.digest()


#: Objects whose shared work (hull volumes, STL files, reduced hulls; the sanity
#: measures' meshes) a process keeps: a shard that cycles through more redoes it.
OBJECTS_KEPT = 8


def _memo(cache: dict, key, make):
    """``cache[key]``, made by ``make()`` when absent; at most :data:`OBJECTS_KEPT`
    entries kept, the oldest dropped first."""
    if key not in cache:
        if len(cache) >= OBJECTS_KEPT:
            cache.pop(next(iter(cache)))
        cache[key] = make()
    return cache[key]


_MASS: dict = {}
_OBJECT_STL: dict = {}
_REDUCED: dict = {}


def _mass_properties(hulls: Sequence[Hull]) -> tuple[np.ndarray, np.ndarray]:
    """Volume (n,) m^3 and centre of mass (n, 3) m of each hull (a hull of no volume:
    its vertices' mean), once per set of hulls in a process."""

    def make():
        import trimesh

        volumes, centres = [], []
        for verts, faces in hulls:
            mesh = trimesh.Trimesh(verts, faces, process=False)
            volumes.append(abs(mesh.volume))
            centres.append(mesh.center_mass if mesh.volume != 0 else np.asarray(verts).mean(axis=0))
        return np.asarray(volumes, dtype=np.float64), np.asarray(centres, dtype=np.float64).reshape(-1, 3)

    return _memo(_MASS, hulls_digest(hulls), make)


def hand_geom_names(part_ids: Sequence[int]) -> list[str]:
    """Geom (and mesh) names of the hand's hulls: ``hand_<PartName>``, ``_1``... for more."""
    names, seen = [], {}
    for part in part_ids:
        k = seen.get(part, 0)
        seen[part] = k + 1
        names.append(f"{HAND_GEOM_PREFIX}{PART_NAMES[part]}" + (f"_{k}" if k else ""))
    return names


def object_geom_names(n_hulls: int) -> list[str]:
    """Geom (and mesh) names of the object's hulls: ``object_hull_000``..."""
    return [f"{OBJECT_GEOM_PREFIX}{k:03d}" for k in range(n_hulls)]


def _set_contact(geom: mujoco.MjsGeom, scene: SceneSettings, margin: float) -> None:
    geom.solimp = list(scene.solimp)
    geom.margin = margin
    geom.friction = list(scene.friction)
    geom.condim = scene.condim


def build_spec(
    hand_hulls: Sequence[Hull],
    hand_part_ids: Sequence[int],
    object_hulls: Sequence[Hull],
    position: np.ndarray,
    quaternion: np.ndarray,
    scene: SceneSettings,
    world: WorldSettings,
    object_mass_kg: float,
    name: str = "forcelabel",
    mesh_files: dict[str, str] | None = None,
    dampratio: float = 1.0,
) -> mujoco.MjSpec:
    """The scene as an ``MjSpec``.

    Args:
      hand_hulls: the hand's part hulls in the world frame (m).
      hand_part_ids: the part (0..15, docs/method.md 1) of each hand hull.
      object_hulls: the object's hulls in the object's own frame (m).
      position, quaternion: the object's pose in the world, (3,) m and (4,) w-first.
      scene: the ``scene`` settings (time step, contact parameters, damping).
      world: the ``world`` settings (gravity).
      object_mass_kg: the object's mass (``decompose.object_mass_kg``), spread over
        its hulls by volume.
      name: the model's name (the sample id).
      mesh_files: mesh name -> file name relative to ``meshes/``; None puts the
        vertices into the spec itself (for tests and in-memory use).
      dampratio: the hand geoms' solref damping ratio r (the sweep sets it per
        simulation; this is the value written to the file).
    """
    spec = mujoco.MjSpec()
    spec.modelname = name
    spec.option.timestep = scene.timestep_s
    spec.option.gravity = list(world.gravity_m_s2)
    if mesh_files is not None:
        spec.meshdir = "meshes"

    def add_mesh(mesh_name: str, verts: np.ndarray, faces: np.ndarray) -> None:
        mesh = spec.add_mesh(name=mesh_name)
        if mesh_files is None:
            mesh.uservert = np.asarray(verts, dtype=np.float64).ravel().tolist()
            mesh.userface = np.asarray(faces, dtype=np.int64).ravel().tolist()
        else:
            mesh.file = mesh_files[mesh_name]

    for (verts, faces), geom_name in zip(hand_hulls, hand_geom_names(hand_part_ids), strict=True):
        add_mesh(geom_name, verts, faces)
        geom = spec.worldbody.add_geom(
            name=geom_name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=geom_name
        )
        _set_contact(geom, scene, scene.margin_m)
        geom.solref = [scene.solref_timeconst_s, dampratio]
        geom.priority = 1
        geom.rgba = [0.85, 0.65, 0.55, 1.0]

    quaternion = np.asarray(quaternion, dtype=np.float64)
    quaternion = quaternion / np.linalg.norm(quaternion)
    com = object_com(object_hulls)
    body = spec.worldbody.add_body(
        name=OBJECT_BODY,
        pos=(np.asarray(position, dtype=np.float64) + quat_to_matrix(quaternion) @ com).tolist(),
        quat=quaternion.tolist(),
    )
    joint = body.add_freejoint(name=OBJECT_BODY)
    linear, angular = scene.free_joint_damping, scene.free_joint_angular_damping
    # a free joint's damping acts on all six of its DOFs: the angular part here, the
    # rest of the linear part as three velocity dampers along the world axes
    joint.damping = [angular, 0.0, 0.0]
    if linear != angular:
        for axis in range(3):
            gear = [0.0] * 6
            gear[axis] = 1.0
            damper = spec.add_actuator(name=f"{DAMPER_PREFIX}{'xyz'[axis]}", target=OBJECT_BODY, gear=gear)
            damper.trntype = mujoco.mjtTrn.mjTRN_JOINT
            damper.gaintype = mujoco.mjtGain.mjGAIN_FIXED
            damper.gainprm = [0.0] * 10
            damper.biastype = mujoco.mjtBias.mjBIAS_AFFINE
            damper.biasprm = [0.0, 0.0, -(linear - angular)] + [0.0] * 7
    volumes = hull_volumes(object_hulls)
    mass = object_mass_kg
    for k, ((verts, faces), geom_name) in enumerate(zip(object_hulls, object_geom_names(len(object_hulls)))):
        add_mesh(geom_name, np.asarray(verts) - com, faces)
        geom = body.add_geom(
            name=geom_name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=geom_name
        )
        _set_contact(geom, scene, 0.0)
        geom.mass = mass * volumes[k] / volumes.sum()
        geom.rgba = [0.35, 0.55, 0.85, 1.0]

    spec.add_numeric(name=OBJECT_COM_NUMERIC, data=com.tolist(), size=3)
    return spec


#: Binary STL: an 80-byte header and the face count, then per face its unit normal,
#: its three corners (float32) and a zero attribute word.
_STL_HEADER = np.dtype([("header", "V80"), ("face_count", "<u4")])
_STL_FACE = np.dtype([("normals", "<f4", (3,)), ("vertices", "<f4", (3, 3)), ("attributes", "<u2")])


def _mesh_bytes(verts: np.ndarray, faces: np.ndarray) -> bytes:
    """A mesh (vertices (n, 3) m, faces (m, 3)) as binary STL: the bytes of trimesh's
    ``export_stl``, its face normals from ``trimesh.triangles.normals`` (a face of no
    area: zero), without building a ``Trimesh`` for each hull of each scene."""
    from trimesh.triangles import normals

    triangles = np.asarray(verts, dtype=np.float64)[np.asarray(faces)]
    unit, valid = normals(triangles)
    if not valid.all():
        padded = np.zeros((len(triangles), 3))
        padded[valid] = unit
        unit = padded
    header = np.zeros(1, dtype=_STL_HEADER)
    header["face_count"] = len(triangles)
    packed = np.zeros(len(triangles), dtype=_STL_FACE)
    packed["normals"] = unit
    packed["vertices"] = triangles
    return header.tobytes() + packed.tobytes()


def write_scene(
    scene_dir: str | Path,
    hand_hulls: Sequence[Hull],
    hand_part_ids: Sequence[int],
    object_hulls: Sequence[Hull],
    position: np.ndarray,
    quaternion: np.ndarray,
    settings: Settings,
    name: str,
) -> mujoco.MjModel:
    """Write ``scene.xml`` and ``meshes/*.stl`` into ``scene_dir``; return the model.

    The scene is :func:`build_spec`'s of the hulls and the object's pose under
    ``settings`` (``scene``, ``world``, ``decompose.object_mass_kg``), named ``name``.

    The folder is written beside its destination and renamed into place, so a
    scene is either complete or absent. Raises :class:`StageFailure` if MuJoCo
    will not compile the scene.
    """
    scene_dir = Path(scene_dir)
    with atomic_dir(scene_dir) as tmp:
        (tmp / "meshes").mkdir()
        com = object_com(object_hulls)
        mesh_files: dict[str, str] = {}
        hand_names = hand_geom_names(hand_part_ids)
        object_names = object_geom_names(len(object_hulls))
        object_stl = _memo(_OBJECT_STL, hulls_digest(object_hulls),
                           lambda: [_mesh_bytes(np.asarray(v) - com, f) for v, f in object_hulls])
        files = [*(_mesh_bytes(v, f) for v, f in hand_hulls), *object_stl]
        for data, geom_name in zip(files, [*hand_names, *object_names], strict=True):
            mesh_files[geom_name] = f"{geom_name}.stl"
            (tmp / "meshes" / mesh_files[geom_name]).write_bytes(data)
        spec = build_spec(
            hand_hulls, hand_part_ids, object_hulls, position, quaternion, settings.scene, settings.world,
            settings.decompose.object_mass_kg, name, mesh_files,
        )
        # mesh files are given relative to meshdir, read from the folder; the model
        # returned is the one compiled from the files written, as the later stages
        # load it (a compile error surfaces in to_xml or in the load)
        spec.modelfiledir = str(tmp)
        try:
            (tmp / SCENE_FILE).write_text(spec.to_xml())
            model = load_model(tmp)
        except Exception as err:  # MuJoCo's compiler raises ValueError
            # name the scene's own folder, not the temporary one it was built in
            message = str(err).replace(str(tmp), str(scene_dir)).strip()
            raise StageFailure("scene", f"MuJoCo will not compile the scene: {message}") from None
    return model


def write_scene_failure(scene_dir: str | Path, failure: Failure) -> None:
    """Write a scene folder that holds only the failure record of its sample."""
    with atomic_dir(scene_dir) as tmp:
        write_json_atomic(tmp / FAILURE_FILE, {"stage": failure.stage, "reason": failure.reason})


def read_scene_failure(scene_dir: str | Path) -> Failure | None:
    """The failure record of a scene folder, or None if it holds a scene."""
    import json

    path = Path(scene_dir) / FAILURE_FILE
    if not path.exists():
        return None
    record = json.loads(path.read_text())
    return Failure(record["stage"], record["reason"])


VIEWER_KEY = "label"
#: The numeric holding the label frame's solver warm start (qacc_warmstart, (nv,)).
VIEWER_WARMSTART = "forcelabel_label_warmstart"


def _xml_floats(values) -> str:
    """Floats as MJCF text that MuJoCo reads back exactly (Python's shortest repr;
    ``MjSpec.to_xml`` keeps 6 significant digits)."""
    return " ".join(repr(float(v)) for v in np.asarray(values, dtype=np.float64).ravel())


def viewer_scene_xml(
    xml: str, timeconst: float, dampratio: float, time_s: float, qpos: np.ndarray, qvel: np.ndarray,
    warmstart: np.ndarray | None = None,
) -> str:
    """The scene's MJCF text with the hand geoms' solref (timeconst s, the chosen
    damping ratio) and a keyframe ``label`` (time s, qpos (nq,), qvel (nv,)) at the
    label frame (pure); ``warmstart`` (nv,), the state's solver warm start
    (qacc_warmstart), goes into the numeric ``forcelabel_label_warmstart``: a
    keyframe has no place for it, and without it MuJoCo's solver starts elsewhere and
    can end slightly off the labelled forces.

    Every other attribute keeps its text, so the model compiled from the result is the
    one the sweep simulated with r set: MuJoCo's viewer replays the labelled run.
    """
    import xml.etree.ElementTree as ET

    root = ET.fromstring(xml)
    for geom in root.iter("geom"):
        if geom.get("name", "").startswith(HAND_GEOM_PREFIX):
            geom.set("solref", _xml_floats([timeconst, dampratio]))
    for old in root.findall("keyframe"):
        root.remove(old)
    if warmstart is not None:
        custom = root.find("custom")
        if custom is None:
            custom = ET.SubElement(root, "custom")
        for old in custom.findall("numeric"):
            if old.get("name") == VIEWER_WARMSTART:
                custom.remove(old)
        warmstart = np.asarray(warmstart, dtype=np.float64).ravel()
        ET.SubElement(custom, "numeric", name=VIEWER_WARMSTART, size=str(len(warmstart)), data=_xml_floats(warmstart))
    keyframe = ET.SubElement(root, "keyframe")
    ET.SubElement(
        keyframe, "key", name=VIEWER_KEY, time=_xml_floats([time_s]), qpos=_xml_floats(qpos), qvel=_xml_floats(qvel)
    )
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="unicode") + "\n"


def write_viewer_scene(
    scene_dir: str | Path, out_dir: str | Path, model: mujoco.MjModel, dampratio: float, state: np.ndarray,
    state_spec: int,
) -> None:
    """Write ``out_dir``: the scene of ``scene_dir`` with the chosen damping ratio and a
    keyframe ``label`` at the labelled ``state`` (a recorded ``state_spec`` state of
    ``model``; its warm start beside, see :func:`viewer_scene_xml`), its meshes the
    same files (hard links where the file system allows, else copies); written beside
    its destination and renamed into place."""
    out_dir = Path(out_dir)
    data = mujoco.MjData(model)
    mujoco.mj_setState(model, data, np.asarray(state, dtype=np.float64), state_spec)
    hand = index_scene(model).hand_geoms
    text = viewer_scene_xml(
        (Path(scene_dir) / SCENE_FILE).read_text(), float(np.max(model.geom_solref[hand, 0], initial=0.0)),
        dampratio, data.time, data.qpos, data.qvel, data.qacc_warmstart,
    )
    with atomic_dir(out_dir) as tmp:
        shutil.copytree(Path(scene_dir) / "meshes", tmp / "meshes", copy_function=_link_or_copy)
        (tmp / SCENE_FILE).write_text(text)


def _link_or_copy(src: str, dst: str) -> None:
    """``dst`` a hard link to ``src`` (a scene's mesh files are written once and never
    changed), or a copy where the file system has no hard links or they cross devices."""
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def load_model(scene_dir: str | Path) -> mujoco.MjModel:
    """Compile ``scene_dir/scene.xml`` (and its meshes) into an ``MjModel``."""
    return mujoco.MjModel.from_xml_path(str(Path(scene_dir) / SCENE_FILE))


@dataclass(frozen=True)
class SceneIndex:
    """What the later stages need to know of a compiled scene.

    hand_geoms: ids (h,) of the hand's geoms; hand_geom_part: their parts (h,);
    object_body: the object's body id; object_com: the centre of mass (3,) m in the
    object's own frame; free_qpos: the address of the free joint's 7 qpos values.
    """

    hand_geoms: np.ndarray
    hand_geom_part: np.ndarray
    object_body: int
    object_com: np.ndarray
    free_qpos: int


def index_scene(model: mujoco.MjModel) -> SceneIndex:
    """Find the hand geoms, their parts, and the object in a compiled scene."""
    part_of = {name: k for k, name in enumerate(PART_NAMES)}
    geoms, parts = [], []
    for g in range(model.ngeom):
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
        if name.startswith(HAND_GEOM_PREFIX):
            part_name = name[len(HAND_GEOM_PREFIX) :].split("_")[0]
            geoms.append(g)
            parts.append(part_of[part_name])
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, OBJECT_BODY)
    numeric = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_NUMERIC, OBJECT_COM_NUMERIC)
    adr = model.numeric_adr[numeric]
    joint = model.body_jntadr[body]
    return SceneIndex(
        hand_geoms=np.asarray(geoms, dtype=np.int64),
        hand_geom_part=np.asarray(parts, dtype=np.int64),
        object_body=int(body),
        object_com=np.array(model.numeric_data[adr : adr + 3], dtype=np.float64),
        free_qpos=int(model.jnt_qposadr[joint]),
    )


def n_steps(scene: SceneSettings) -> int:
    """Steps of one simulation: ``scene.duration_s`` / ``scene.timestep_s`` (1000 for
    docs/method.md's values)."""
    return int(round(scene.duration_s / scene.timestep_s))


__all__ = [
    "SceneIndex",
    "build_spec",
    "index_scene",
    "load_model",
    "n_steps",
    "object_com",
    "read_scene_failure",
    "viewer_scene_xml",
    "write_scene",
    "write_scene_failure",
    "write_viewer_scene",
]


def _bounded(hulls: Sequence[Hull], names: Sequence[str], limit: int, sample_id: str) -> list[Hull]:
    """``hulls`` with each one of more than ``limit`` (``scene.max_hull_vertices``)
    vertices reduced to that many (:func:`forcelabel.labelling.hulls.reduce_hull`), logged."""
    import logging

    from forcelabel.labelling.hulls import reduce_hull

    limit = int(limit)
    out = []
    for hull, name in zip(hulls, names, strict=True):
        if len(hull[0]) > limit:
            logging.getLogger(__name__).warning(
                "sample %s: hull %s has %d vertices, reduced to %d (scene.max_hull_vertices)",
                sample_id, name, len(hull[0]), limit,
            )
            hull = _memo(_REDUCED, (hulls_digest([hull]), limit), lambda hull=hull: reduce_hull(hull, limit))
        out.append(hull)
    return out


def run_scene(sample, hand_hulls_path, object_hulls_path, out_dir, settings: Settings) -> mujoco.MjModel | None:
    """Edge of the stage: write the scene folder of ``sample`` (a manifest Sample);
    return its compiled model (None when the folder holds a failure record).

    A failure record in either hull file is passed on as the scene folder's failure
    record; a scene MuJoCo will not compile is recorded as a failure of this stage.
    A hull of more than ``scene.max_hull_vertices`` vertices is reduced to that many
    first, so that MuJoCo never sees a hull it cannot read (its STL reader takes
    200 000 faces at most) or one that makes every step slow.
    A left hand's hulls are already mirrored (decompose_hand); its object is
    mirrored here, hulls and pose (docs/method.md 1).
    """
    import logging

    from forcelabel.labelling.hull_file import load_hulls
    from forcelabel.meshes import mirror_pose

    log = logging.getLogger(__name__)
    hand = load_hulls(hand_hulls_path)
    obj = load_hulls(object_hulls_path)
    for loaded in (hand, obj):
        if isinstance(loaded, Failure):
            write_scene_failure(out_dir, loaded)
            return None
    hand_hulls, part_ids = hand
    object_hulls, _ = obj
    limit = settings.scene.max_hull_vertices
    hand_hulls = _bounded(hand_hulls, hand_geom_names(part_ids), limit, sample.sample_id)
    object_hulls = _bounded(object_hulls, object_geom_names(len(object_hulls)), limit, sample.sample_id)
    position, quaternion = sample.position, sample.quaternion
    if sample.side == "left":
        from forcelabel.labelling.hulls import mirror_hulls

        object_hulls = mirror_hulls(object_hulls)
        position, quaternion = mirror_pose(position, quaternion)
    try:
        return write_scene(out_dir, hand_hulls, part_ids, object_hulls, position, quaternion, settings,
                           sample.sample_id)
    except StageFailure as err:
        log.error("sample %s: %s", sample.sample_id, err.reason)
        write_scene_failure(out_dir, Failure(err.stage, err.reason))
        return None

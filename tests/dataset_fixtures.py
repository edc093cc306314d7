"""Format-faithful synthetic datasets for the importer tests: a fake MANO, a GRAB tree and
an HO-3D tree. Nothing here is licensed data: every array is made from forcelabel's
own procedural hand and demo objects.

- :func:`write_fake_mano`: ``MANO_RIGHT.pkl`` / ``MANO_LEFT.pkl`` pickled as MANO's are
  (protocol 2, a chumpy ``Ch`` for ``shapedirs``, a ``scipy.sparse`` joint regressor),
  derived from the procedural right hand: its rest mesh as ``v_template``, one-hot
  skinning weights by part, a joint regressor that regresses the procedural hand's
  own joints exactly (affine weights over each part's vertices: posed with the same
  parameters, the fake MANO *is* the procedural hand, so the demo's grasp planner
  makes its grasps), zero pose blend shapes, and shape blend shapes that scale the
  hand about its wrist along x, y and z by 1-3 % per unit beta. The left model is the
  mirror image (x -> -x, faces re-wound), but, like MANO_LEFT.pkl, it stores the
  x components of its shapedirs unmirrored (the known left-hand bug).
- :func:`write_grab`: a GRAB root (``grab/s1/*.npz`` of 0-d object arrays, float32
  parameters, int8 contacts from the geometry, PLY meshes under ``tools/``) of two
  30-frame sequences, see :data:`GRAB_SEQUENCES`.
- :func:`write_ho3d`: an HO-3D root (three meta pickles, one with None fields, in an
  OpenGL camera's frame) and a YCB folder (``models/<name>/textured_simple.obj``).
"""

from __future__ import annotations

import json
import math
import pickle
import sys
import types
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import scipy.sparse
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from forcelabel.config import Settings, default_settings, load_settings
from forcelabel.hand.parts import PARENTS

M = np.diag([-1.0, 1.0, 1.0])
#: Shape blend shapes of the fake MANO: beta k scales the hand about its wrist along
#: axis k % 3 by SHAPE_SCALE[k // 3 % 3] per unit.
SHAPE_SCALE = (0.01, 0.02, 0.03)
#: An object vertex this near a hand vertex is in contact (GRAB's contact codes).
CONTACT_M = 0.004


class Ch:
    """A stand-in for chumpy's ``Ch``, pickled as ``chumpy.ch.Ch`` with its state layout."""

    def __init__(self, x):
        self.x = np.asarray(x, dtype=np.float64)
        self._dirty_vars = set()
        self._itr = None
        self._depends_on_deps = {}


Ch.__module__ = "chumpy.ch"


def procedural_hand(settings: Settings | None = None):
    """The built-in procedural hand of ``settings`` (default: the defaults), whatever
    its ``hand.model`` says."""
    from forcelabel.hand.procedural import ProceduralHand

    return ProceduralHand(load_settings(settings).hand.procedural)


def _regressor(vertices: np.ndarray, labels: np.ndarray, joints: np.ndarray) -> np.ndarray:
    """(16, V) affine weights over each part's vertices (min-norm offset from the mean)
    with regressor @ vertices = joints exactly."""
    reg = np.zeros((len(joints), len(vertices)))
    for j, target in enumerate(joints):
        idx = np.flatnonzero(labels == j)
        pts = vertices[idx]
        u = np.full(len(idx), 1.0 / len(idx))
        a = np.vstack([pts.T, np.ones(len(idx))])  # (4, n)
        b = np.append(target, 1.0)
        w = u + a.T @ np.linalg.solve(a @ a.T, b - a @ u)
        reg[j, idx] = w
    return reg


def fake_mano_params(hand, side: str) -> dict:
    """The pickled dict of a fake MANO model of ``side`` derived from the procedural hand."""
    v = np.asarray(hand.rest_vertices, dtype=np.float64)
    labels = np.asarray(hand.part_labels)
    reg = _regressor(v, labels, np.asarray(hand.rest_joints))
    root = reg[0] @ v
    shapedirs = np.zeros((len(v), 3, 10))
    for k in range(10):
        axis = k % 3
        shapedirs[:, axis, k] = SHAPE_SCALE[k // 3 % 3] * (v - root)[:, axis]
    faces = np.asarray(hand.faces)
    if side == "left":
        v, faces = v @ M, faces[:, [0, 2, 1]]
        # MANO_LEFT.pkl's bug: the x components are the right model's, not mirrored;
        # the y and z components are the mirrored hand's own (unchanged by x -> -x)
    weights = np.zeros((len(v), 16))
    weights[np.arange(len(v)), labels] = 1.0
    kintree = np.array([[np.iinfo(np.uint32).max if p < 0 else p for p in PARENTS], list(range(16))], dtype=np.int64)
    return {
        "v_template": v,
        "f": faces.astype(np.uint32),
        "weights": weights,
        "kintree_table": kintree,
        "J_regressor": scipy.sparse.csc_matrix(reg),
        "shapedirs": Ch(shapedirs),
        "posedirs": Ch(np.zeros((len(v), 3, 135))),
        "hands_components": np.eye(45),
        "hands_mean": np.full(45, 0.1),  # a model that adds it would bend every finger
        "bs_style": "lbs",
        "bs_type": "lrotmin",
    }


def write_fake_mano(folder: Path, settings: Settings | None = None, hands_components: np.ndarray | None = None,
                    root_shift: np.ndarray | None = None) -> Path:
    """Write MANO_RIGHT.pkl and MANO_LEFT.pkl (see the module docstring) into ``folder``;
    ``hands_components`` (45, 45) replaces the identity pose basis; ``root_shift`` (3,) m
    moves the template (and so its root joint) off the origin, as MANO's is."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    hand = procedural_hand(settings)
    chumpy, chumpy_ch = types.ModuleType("chumpy"), types.ModuleType("chumpy.ch")
    chumpy_ch.Ch, chumpy.ch = Ch, chumpy_ch
    saved = {k: sys.modules.get(k) for k in ("chumpy", "chumpy.ch")}
    sys.modules["chumpy"], sys.modules["chumpy.ch"] = chumpy, chumpy_ch
    try:
        for side, name in (("right", "MANO_RIGHT.pkl"), ("left", "MANO_LEFT.pkl")):
            params = fake_mano_params(hand, side)
            if hands_components is not None:
                params["hands_components"] = np.asarray(hands_components, dtype=np.float64)
            if root_shift is not None:
                params["v_template"] = params["v_template"] + np.asarray(root_shift, dtype=np.float64)
            (folder / name).write_bytes(pickle.dumps(params, protocol=2))
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v
    return folder


# ---------------------------------------------------------------------------- grasps


@dataclass
class Scene:
    """A hand holding an object, z up: the hand's MANO parameters (full pose), the
    object mesh (own frame) and its pose world = R u + p."""

    side: str
    global_orient: np.ndarray
    hand_pose: np.ndarray  # (45,)
    transl: np.ndarray
    mesh: trimesh.Trimesh
    rotation: np.ndarray
    position: np.ndarray

    def moved(self, rot: np.ndarray, shift: np.ndarray) -> "Scene":
        """The scene moved rigidly by x -> rot x + shift (the procedural wrist is at
        the origin, so the hand's parameters turn about it)."""
        go = Rotation.from_matrix(rot @ Rotation.from_rotvec(self.global_orient).as_matrix()).as_rotvec()
        return Scene(self.side, go, self.hand_pose, rot @ self.transl + shift, self.mesh,
                     rot @ self.rotation, rot @ self.position + shift)

    def mirrored(self) -> "Scene":
        """The left-hand scene: x -> -x of everything (the object, symmetric under
        y -> -y, keeps its own mesh, turned by half a turn about its z axis)."""
        flip = lambda r: -(M @ r)  # noqa: E731  axis-angle of M R M
        rz = Rotation.from_rotvec([0.0, 0.0, math.pi]).as_matrix()
        return Scene("left", flip(self.global_orient), np.concatenate([flip(r) for r in self.hand_pose.reshape(15, 3)]),
                     M @ self.transl, self.mesh, M @ self.rotation @ M @ rz, M @ self.position)

    def world_object(self) -> np.ndarray:
        return np.asarray(self.mesh.vertices) @ self.rotation.T + self.position


def plan_scene(object_name: str, seed: int, kind: str = "power", settings: Settings | None = None,
               yaw: float = 0.3) -> Scene:
    """A grasp of a demo object planned by the demo's planner with the procedural hand."""
    from forcelabel.datasets.demo.grasps import GraspPlanner, plan_grasp
    from forcelabel.datasets.demo.objects import demo_objects

    hand = procedural_hand(settings)
    obj = {o.object_id: o for o in demo_objects(1, 0, (0.8, 1.25))}[object_name]
    pos = np.array([0.02, -0.01, 0.0])
    quat = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
    rng = np.random.default_rng(seed)
    demo = (settings or default_settings()).demo
    grasp = plan_grasp(GraspPlanner(hand, obj, pos, quat, hand.flexion_limits), rng, kind, tuple(demo.squeeze_m),
                       demo.standoff_m, pos, quat)
    mesh = obj.mesh.copy()
    v, f = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=0.006)
    rot = Rotation.from_quat(quat, scalar_first=True).as_matrix()
    return Scene("right", np.asarray(grasp.global_orient, dtype=np.float64),
                 np.asarray(grasp.hand_pose, dtype=np.float64).reshape(45), np.asarray(grasp.transl, dtype=np.float64),
                 trimesh.Trimesh(v, f, process=False), rot, pos.copy())


def posed_fake_mano(mano_dir: Path, side: str, global_orient, hand_pose, transl, betas=None):
    from forcelabel.hand.params import ManoParams, pose_params

    params = ManoParams(side, tuple(np.ravel(global_orient)), tuple(np.ravel(hand_pose)), tuple(np.ravel(transl)),
                        None if betas is None else tuple(np.ravel(betas)), None, Path(mano_dir))
    return pose_params(params)


# ---------------------------------------------------------------------------- GRAB

#: The fixture's two sequences: (file, GRAB object name, demo object, planner seed,
#: side, frames of no contact, of one hand's, of both hands', of another body part's).
#: The seeds plan power grasps that hold their object (stable under forcelabel's
#: default labelling, as nearly nine in ten of the demo planner's power grasps are).
GRAB_SEQUENCES = (
    ("s1/toothpaste_pass_1.npz", "toothpaste", "box", 2, "right", range(0, 4), range(4, 24), range(24, 30), (10,)),
    ("s1/cylindermedium_lift.npz", "cylindermedium", "can", 6, "left", range(0, 3), range(3, 28), range(28, 30), ()),
)
GRAB_FRAMES = 30
#: What the importer must keep at the default stride (10): (sequence stem, frame, side).
GRAB_EXPECTED = (
    ("toothpaste_pass_1", 4, "right"), ("toothpaste_pass_1", 15, "right"),
    ("cylindermedium_lift", 3, "left"), ("cylindermedium_lift", 13, "left"), ("cylindermedium_lift", 23, "left"),
)  # fmt: skip
_PART_CODE = {"right": (22, 40), "left": (21, 25)}  # palm code, finger base offset (code = offset + part)


def _ply(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(trimesh.exchange.ply.export_ply(trimesh.Trimesh(vertices, faces, process=False),
                                                     encoding="binary"))


def _contact_codes(object_world: np.ndarray, hand_vertices: np.ndarray, labels: np.ndarray, side: str) -> np.ndarray:
    """GRAB's contact code of each object vertex: the touching hand part's, else 0."""
    dist, idx = cKDTree(hand_vertices).query(object_world)
    part = labels[idx]
    palm, offset = _PART_CODE[side]
    codes = np.where(part == 0, palm, offset + part)
    return np.where(dist < CONTACT_M, codes, 0).astype(np.int8)


def grab_frame_motion(k: int) -> tuple[np.ndarray, np.ndarray]:
    """The rigid motion of frame k of a fixture sequence: a lift of 2 mm and a turn of
    0.01 rad about z per frame."""
    return Rotation.from_rotvec([0.0, 0.0, 0.01 * k]).as_matrix(), np.array([0.0, 0.0, 0.002 * k])


def write_grab(root: Path, mano_dir: Path, settings: Settings | None = None) -> dict:
    """Write the GRAB fixture under ``root``; return {sequence stem: [Scene per frame]}."""
    root = Path(root)
    hand = procedural_hand(settings)
    labels = np.asarray(hand.part_labels)
    templates = {}
    for side, key in (("right", "rhand"), ("left", "lhand")):
        params = fake_mano_params(hand, side)
        rel = f"tools/subject_meshes/male/s1_{key}.ply"
        _ply(root / rel, params["v_template"], params["f"].astype(np.int64))
        templates[side] = rel
    scenes = {}
    for rel, name, demo_name, seed, side, none, single, both, body in GRAB_SEQUENCES:
        base = plan_scene(demo_name, seed, settings=settings)
        if side == "left":
            base = base.mirrored()
        mesh_rel = f"tools/object_meshes/contact_meshes/{name}.ply"
        _ply(root / mesh_rel, base.mesh.vertices, base.mesh.faces)
        t = GRAB_FRAMES
        p = {s: {"global_orient": np.zeros((t, 3)), "fullpose": np.zeros((t, 45)), "transl": np.zeros((t, 3))}
             for s in ("right", "left")}
        other = "left" if side == "right" else "right"
        p[other]["transl"][:] = [0.5, 0.5, 0.5]  # the other hand rests far away
        obj = {"global_orient": np.zeros((t, 3)), "transl": np.zeros((t, 3))}
        contact = np.zeros((t, len(base.mesh.vertices)), dtype=np.int8)
        frames = []
        for k in range(t):
            scene = base.moved(*grab_frame_motion(k))
            if k in none:  # the hand still on its way: 40 cm above
                scene = Scene(scene.side, scene.global_orient, scene.hand_pose, scene.transl + [0.0, 0.0, 0.4],
                              scene.mesh, scene.rotation, scene.position)
            frames.append(scene)
            p[side]["global_orient"][k], p[side]["fullpose"][k], p[side]["transl"][k] = (
                scene.global_orient, scene.hand_pose, scene.transl)
            obj["global_orient"][k] = Rotation.from_matrix(scene.rotation.T).as_rotvec()  # GRAB: v @ R + t
            obj["transl"][k] = scene.position
            posed = posed_fake_mano(mano_dir, side, scene.global_orient, scene.hand_pose, scene.transl)
            contact[k] = _contact_codes(scene.world_object(), posed.vertices, labels, side)
            if k in single:
                assert (contact[k] != 0).any(), f"{rel} frame {k}: the planned grasp touches nothing"
            else:
                assert k in none or k in both
            if k in both:  # the other hand touches too (palm and index)
                contact[k, :3] = _PART_CODE[other][0]
                contact[k, 3:6] = _PART_CODE[other][1] + 1
            if k in body:  # so does the forearm (GRAB code 19 or 20)
                contact[k, -2:] = 20
        f32 = lambda d: {k: np.asarray(v, dtype=np.float32) for k, v in d.items()}  # noqa: E731
        hands = {}
        for s, key in (("right", "rhand"), ("left", "lhand")):
            params = f32(p[s])
            params["hand_pose"] = np.zeros((t, 24), dtype=np.float32)  # the PCA pose: not to be used
            hands[key] = {"params": params, "vtemp": templates[s]}
        stem = Path(rel).stem
        data = {
            "gender": "male", "sbj_id": "s1", "obj_name": name, "motion_intent": stem.split("_")[1],
            "framerate": 120.0, "n_frames": t,
            "body": {"params": {"transl": np.zeros((t, 3), np.float32), "global_orient": np.zeros((t, 3), np.float32)},
                     "vtemp": "tools/subject_meshes/male/s1.ply"},
            **hands,
            "object": {"params": f32(obj), "object_mesh": mesh_rel},
            "table": {"params": {"transl": np.zeros((t, 3), np.float32), "global_orient": np.zeros((t, 3), np.float32)},
                      "table_mesh": "tools/object_meshes/contact_meshes/table.ply"},
            "contact": {"body": np.zeros((t, 16), dtype=np.int8), "object": contact},
        }  # fmt: skip
        out = root / "grab" / rel
        out.parent.mkdir(parents=True, exist_ok=True)
        np.savez(out, **{k: np.array(v, dtype=object) for k, v in data.items()})
        scenes[stem] = frames
    return scenes


# ---------------------------------------------------------------------------- HO-3D

HO3D_OBJECT = "005_tomato_soup_can"
HO3D_BETAS = np.array([0.3, -0.2, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
#: The camera that saw the fixture: world (z up) -> OpenGL camera, c = C w + t_c, the
#: world's down (-z) the camera's down (-y).
HO3D_CAMERA = (Rotation.from_rotvec([-math.pi / 2, 0.0, 0.0]).as_matrix(), np.array([0.05, -0.02, -0.5]))
HO3D_NONE_FRAME = "0001"


def write_ho3d(root: Path, ycb: Path, mano_dir: Path, settings: Settings | None = None) -> dict:
    """Write the HO-3D fixture (train/MC1/meta/0000..0002.pkl, frame 0001 with None
    fields) and its YCB model; return {frame: Scene in the world (z up)}."""
    from forcelabel.hand.params import mano_model, turn_params

    root, ycb = Path(root), Path(ycb)
    base = plan_scene("can", 0, settings=settings)
    model = ycb / "models" / HO3D_OBJECT
    model.mkdir(parents=True, exist_ok=True)
    v, f = base.mesh.vertices, base.mesh.faces
    uv = np.c_[v[:, 0] - v[:, 0].min(), v[:, 2] - v[:, 2].min()] * 5.0
    lines = ["mtllib textured_simple.obj.mtl", "usemtl material_0"]
    lines += [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in v]
    lines += [f"vt {a:.6f} {b:.6f}" for a, b in uv]
    lines += [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in f]
    (model / "textured_simple.obj").write_text("\n".join(lines) + "\n")
    (model / "textured_simple.obj.mtl").write_text("newmtl material_0\nKa 0.2 0.2 0.2\nKd 0.8 0.8 0.8\n")
    cam_rot, cam_t = HO3D_CAMERA
    root_joint = mano_model(mano_dir, "right").rest_root(HO3D_BETAS)
    scenes = {}
    for k, frame in enumerate(("0000", HO3D_NONE_FRAME, "0002")):
        scene = base.moved(*grab_frame_motion(k))
        go, tr = turn_params(scene.global_orient, scene.transl, root_joint, cam_rot, cam_t)
        meta = {
            "handPose": np.concatenate([go, scene.hand_pose]).astype(np.float32),
            "handTrans": tr.astype(np.float32),
            "handBeta": HO3D_BETAS.astype(np.float32),
            "objRot": Rotation.from_matrix(cam_rot @ scene.rotation).as_rotvec().reshape(3, 1).astype(np.float32),
            "objTrans": (cam_rot @ scene.position + cam_t).astype(np.float32),
            "objName": HO3D_OBJECT,
            "objLabel": 5,
            "camMat": np.array([[617.3, 0, 315.2], [0, 617.1, 242.3], [0, 0, 1]], dtype=np.float32),
            "handJoints3D": np.zeros((21, 3), dtype=np.float32),
            "objCorners3DRest": np.zeros((8, 3), dtype=np.float32),
            "objCorners3D": np.zeros((8, 3), dtype=np.float32),
        }
        if frame == HO3D_NONE_FRAME:  # an unannotated training frame
            meta.update(handPose=None, handTrans=None, handBeta=None)
        path = root / "train" / "MC1" / "meta" / f"{frame}.pkl"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(pickle.dumps(meta, protocol=2))
        scenes[frame] = scene
    return scenes


# ---------------------------------------------------------------------------- DexYCB

#: How far the DexYCB and OakInk fixtures' fake MANO moves its template (and root joint)
#: off the origin, as MANO's own is: their hands' translations are the planned ones less it.
ROOT_SHIFT = np.array([0.09, 0.005, 0.006])

DEXYCB_SUBJECT = "20200709-subject-01"
DEXYCB_OBJECT = "005_tomato_soup_can"  # YCB-Video class 4
DEXYCB_BETAS = np.array([0.2, 0.1, -0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
#: The AprilTag on the table, tag (= the world, z up) -> master camera (x right, y down,
#: z forward): c = T w + t, the world's down the camera's down-and-forward.
DEXYCB_TAG = (Rotation.from_rotvec([-2.0, 0.0, 0.0]).as_matrix(), np.array([0.03, 0.1, 0.6]))
DEXYCB_FRAMES = 10  # the grasp frame: 8


def dexycb_basis() -> np.ndarray:
    """A fixed orthonormal (45, 45) pose basis, so that a PCA read as axis-angle shows."""
    q, _ = np.linalg.qr(np.random.default_rng(7).normal(size=(45, 45)))
    return q


def write_dexycb(root: Path, mano_dir: Path, settings: Settings | None = None) -> dict:
    """Write the DexYCB fixture: one subject, a right-hand sequence and a left-hand one
    of DEXYCB_FRAMES frames each (frame 0 without a hand pose, frame 1 with the object
    unposed), its calibration (extrinsics with the AprilTag, the subject's MANO betas)
    and its YCB model; poses in the master camera's frame, the hand by 45 PCA
    coefficients of ``mano_dir``'s basis with flat_hand_mean false. Return {(sequence,
    frame): Scene in the world (z up)}."""
    import yaml

    from forcelabel.hand.params import mano_model, turn_params

    root = Path(root)
    tag_rot, tag_t = DEXYCB_TAG
    model = root / "models" / DEXYCB_OBJECT
    model.mkdir(parents=True, exist_ok=True)
    base = plan_scene("can", 0, settings=settings)
    v, f = base.mesh.vertices, base.mesh.faces
    lines = [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in v] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f]
    (model / "textured_simple.obj").write_text("\n".join(lines) + "\n")
    calib = root / "calibration"
    (calib / "extrinsics_20200702_151821").mkdir(parents=True, exist_ok=True)
    extrinsics = {"840412060917": [1.0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 1.0, 0],
                  "apriltag": np.c_[tag_rot, tag_t].reshape(-1).tolist()}
    (calib / "extrinsics_20200702_151821" / "extrinsics.yml").write_text(
        yaml.safe_dump({"extrinsics": extrinsics, "master": "840412060917"}))
    (calib / "mano_20200709_140042_subject-01_right").mkdir(parents=True, exist_ok=True)
    (calib / "mano_20200709_140042_subject-01_right" / "mano.yml").write_text(
        yaml.safe_dump({"betas": DEXYCB_BETAS.tolist()}))
    scenes = {}
    for sequence, side in (("20200709_141754", "right"), ("20200709_141841", "left")):
        hand = mano_model(mano_dir, side)
        root_joint = hand.rest_root(DEXYCB_BETAS)
        pose_m = np.zeros((DEXYCB_FRAMES, 1, 51), dtype=np.float32)
        pose_y = np.tile(np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], np.float32), (DEXYCB_FRAMES, 2, 1))
        for k in range(DEXYCB_FRAMES):
            scene = base.moved(*grab_frame_motion(k))
            if side == "left":
                scene = scene.mirrored()
            scene = replace(scene, transl=scene.transl - ROOT_SHIFT)  # the planned hand, with MANO's root
            go, tr = turn_params(scene.global_orient, scene.transl, root_joint, tag_rot, tag_t)
            pca = (scene.hand_pose - hand.hands_mean) @ np.linalg.inv(hand.hands_components)
            if k:
                pose_m[k, 0] = np.concatenate([go, pca, tr])
            rot = Rotation.from_matrix(tag_rot @ scene.rotation).as_quat()  # x, y, z, w
            if k != 1:
                pose_y[k, 1] = np.concatenate([rot, tag_rot @ scene.position + tag_t])
            pose_y[k, 0] = [0.0, 0.0, 0.0, 1.0, 0.1, 0.0, 0.5]  # another object, not grasped
            scenes[(sequence, k)] = scene
        folder = root / DEXYCB_SUBJECT / sequence
        folder.mkdir(parents=True, exist_ok=True)
        np.savez(folder / "pose.npz", pose_y=pose_y, pose_m=pose_m)
        meta = {"serials": ["840412060917"], "num_frames": DEXYCB_FRAMES, "ycb_ids": [1, 4], "ycb_grasp_ind": 1,
                "mano_sides": [side], "mano_calib": ["20200709_140042_subject-01_right"],
                "extrinsics": "20200702_151821"}
        (folder / "meta.yml").write_text(yaml.safe_dump(meta))
    return scenes


# ---------------------------------------------------------------------------- OakInk-Shape

OAKINK_OBJECT, OAKINK_VIRTUAL = "C90001", "V00001"
OAKINK_BETAS = np.array([0.1, -0.1, 0.2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
#: Where the fixture's mesh files put the object: canonical (bounding box centred) + this.
OAKINK_MESH_OFFSET = np.array([0.1, 0.2, 0.3])
OAKINK_GRASPS = ("0001", "0002")  # the grasp ids' last digits; the second one has a damaged hand_param


def write_oakink(root: Path, mano_dir: Path, settings: Settings | None = None) -> dict:
    """Write the OakInk-Shape fixture: a real object (C90001, a can) and a virtual one
    (V00001, the same mesh) whose mesh files stand off their canonical frame (the
    bounding box centred) by OAKINK_MESH_OFFSET; two grasps of the real object (the
    second's hand_param.pkl damaged) and the first transferred to the virtual object;
    each a manotorch-style hand (axis-angle pose, flat mean, tsl the wrist joint), z
    up. Return {grasp id: Scene in the canonical frame}."""
    import json

    from forcelabel.hand.params import mano_model

    root = Path(root) / "shape"
    base = plan_scene("can", 0, settings=settings, yaw=0.0)
    mesh = np.asarray(base.mesh.vertices)
    centre = (mesh.min(axis=0) + mesh.max(axis=0)) / 2
    canonical = base.moved(np.eye(3), -(base.position + centre))  # the object at its canonical frame
    lines = [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in mesh + OAKINK_MESH_OFFSET]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in base.mesh.faces]
    for kind, oid in (("OakInkObjectsV2", OAKINK_OBJECT), ("OakInkVirtualObjectsV2", OAKINK_VIRTUAL)):
        folder = root / kind / f"{oid}_can" / "align"
        folder.mkdir(parents=True, exist_ok=True)
        (folder / f"{oid}_can_align.obj").write_text("\n".join(lines) + "\n")
    (root / "metaV2").mkdir(parents=True, exist_ok=True)
    (root / "metaV2" / "object_id.json").write_text(json.dumps({OAKINK_OBJECT: {"name": f"{OAKINK_OBJECT}_can"}}))
    (root / "metaV2" / "virtual_object_id.json").write_text(
        json.dumps({OAKINK_VIRTUAL: {"name": f"{OAKINK_VIRTUAL}_can"}}))
    root_joint = mano_model(mano_dir, "right").rest_root(OAKINK_BETAS)
    scenes = {}
    for k, last in enumerate(OAKINK_GRASPS):
        gid = f"{OAKINK_OBJECT}{last}"  # 10 characters
        scene = canonical.moved(*grab_frame_motion(k))
        scene = replace(scene, transl=scene.transl - ROOT_SHIFT)  # the planned hand, with MANO's root
        folder = root / "oakink_shape_v2" / "can" / OAKINK_OBJECT / gid
        folder.mkdir(parents=True, exist_ok=True)
        params = {"pose": np.concatenate([scene.global_orient, scene.hand_pose]).astype(np.float32),
                  "shape": OAKINK_BETAS.astype(np.float32), "tsl": (root_joint + scene.transl).astype(np.float32)}
        (folder / "hand_param.pkl").write_bytes(pickle.dumps(params, protocol=2) if k == 0 else b"\x80\x02damaged")
        (folder / "source.txt").write_text(f"pass1/{OAKINK_OBJECT}_0002_0001/2021-10-01-10-00-0{k}\n")
        if k == 0:
            (folder / OAKINK_VIRTUAL).mkdir(exist_ok=True)
            (folder / OAKINK_VIRTUAL / "hand_param.pkl").write_bytes(pickle.dumps(params, protocol=2))
        scenes[gid] = scene
    _write_oakink_image(Path(root).parent, base, mano_dir, scenes)
    return scenes


OAKINK_SEQUENCE = f"{OAKINK_OBJECT}_0002_0000/2021-10-01-10-00-00"
OAKINK_IMAGE_FRAMES = (16, 20, 24)  # frame 24's general_info is damaged


def _write_oakink_image(root: Path, base: "Scene", mano_dir: Path, scenes: dict) -> None:
    """OakInk-Image's part of the fixture under ``root/image``: seq_all.json listing
    OAKINK_IMAGE_FRAMES of one sequence from two cameras each, their general_info
    pickles (torch tensors: the hand as w-first quaternions and the wrist's position, the
    object's canonical-to-world pose, in the capture's world, z up), the split files and
    the object mesh (offset like OakInk-Shape's); adds {("image", frame): Scene in the world}."""
    import json

    import torch

    from forcelabel.hand.params import mano_model

    anno = root / "image" / "anno"
    (anno / "general_info").mkdir(parents=True, exist_ok=True)
    (root / "image" / "obj").mkdir(parents=True, exist_ok=True)
    mesh = np.asarray(base.mesh.vertices)
    centre = (mesh.min(axis=0) + mesh.max(axis=0)) / 2
    lines = [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in mesh + OAKINK_MESH_OFFSET]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in base.mesh.faces]
    (root / "image" / "obj" / f"{OAKINK_OBJECT}.obj").write_text("\n".join(lines) + "\n")
    root_joint = mano_model(mano_dir, "right").rest_root(OAKINK_BETAS)
    entries = []
    for k, frame in enumerate(OAKINK_IMAGE_FRAMES):
        scene = base.moved(*grab_frame_motion(k))
        scene = replace(scene, transl=scene.transl - ROOT_SHIFT)  # the planned hand, with MANO's root
        rotvecs = np.concatenate([scene.global_orient[None], scene.hand_pose.reshape(15, 3)])
        quats = Rotation.from_rotvec(rotvecs).as_quat()[:, [3, 0, 1, 2]]  # w first
        obj = np.eye(4)
        obj[:3, :3], obj[:3, 3] = scene.rotation, scene.rotation @ centre + scene.position
        info = {"hand_anno": {"hand_pose": torch.tensor(quats, dtype=torch.float32),
                              "hand_shape": torch.tensor(OAKINK_BETAS, dtype=torch.float32),
                              "hand_tsl": torch.tensor(root_joint + scene.transl, dtype=torch.float32)},
                "cam_extr": torch.eye(4), "cam_intr": np.eye(3, dtype=np.float32), "obj_anno": obj.astype(np.float32)}
        for cam in (2, 0):  # two cameras of the same frame, listed out of order
            entries.append([OAKINK_SEQUENCE, 0, frame, cam])
            info_str = "__".join(map(str, (OAKINK_SEQUENCE, 0, frame, cam))).replace("/", "__")
            data = pickle.dumps(info, protocol=2) if frame != OAKINK_IMAGE_FRAMES[-1] else b"not a pickle"
            (anno / "general_info" / f"{info_str}.pkl").write_bytes(data)
        scenes[("image", frame)] = scene
    (anno / "seq_all.json").write_text(json.dumps(entries))
    (anno / "seq_status.json").write_text(json.dumps({OAKINK_SEQUENCE: 0}))
    (anno / "split" / "split0").mkdir(parents=True, exist_ok=True)
    (anno / "split" / "split0" / "seq_train.json").write_text(json.dumps(entries[:2]))
    (anno / "split" / "split0" / "seq_test.json").write_text(json.dumps(entries[2:]))


# ---------------------------------------------------------------------------- ARCTIC

ARCTIC_FRAMES = 25  # read with trim 10, stride 2: frames 10, 12, 14
ARCTIC_ANGLE = 0.2  # rad, the box's articulation: frozen at 11.0 degrees (1-degree steps)
ARCTIC_BETAS = np.array([0.1, 0.0, -0.2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])


def write_arctic(root: Path, mano_dir: Path, settings: Settings | None = None) -> dict:
    """Write the ARCTIC fixture under ``root`` (its ``arctic_data/data``): a "box"
    template (the demo can, millimetres; its upper half the part that articulates,
    parts.json 0) and one sequence s01/box_grab_01 of ARCTIC_FRAMES frames, both hands
    by smplx's convention (the pose relative to the mean), z up: the right hand grasps
    the box until frame 13, then moves 0.5 m off; the left hand stays 0.6 m away. Return
    {frame: (Scene of the right hand, the left hand's Scene)}."""
    from forcelabel.hand.params import mano_model

    root = Path(root)
    base = plan_scene("can", 0, settings=settings)
    v = np.asarray(base.mesh.vertices)
    template = root / "meta" / "object_vtemplates" / "box"
    template.mkdir(parents=True, exist_ok=True)
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in v * 1000.0]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in base.mesh.faces]
    (template / "mesh.obj").write_text("\n".join(lines) + "\n")
    mid = (v[:, 2].min() + v[:, 2].max()) / 2
    (template / "parts.json").write_text(json.dumps([0 if z > mid else 1 for z in v[:, 2]]))
    mean = {side: mano_model(mano_dir, side).hands_mean for side in ("right", "left")}
    hands = {side: {"rot": [], "pose": [], "trans": [], "fitting_err": []} for side in ("right", "left")}
    obj, scenes = [], {}
    for k in range(ARCTIC_FRAMES):
        scene = base.moved(*grab_frame_motion(k))
        right = scene if k <= 13 else scene.moved(np.eye(3), np.array([0.0, 0.5, 0.0]))
        left = scene.mirrored().moved(np.eye(3), np.array([0.6, 0.0, 0.0]))
        for side, hand in (("right", right), ("left", left)):
            hands[side]["rot"].append(hand.global_orient)
            hands[side]["pose"].append(hand.hand_pose - mean[side])
            hands[side]["trans"].append(hand.transl)
            hands[side]["fitting_err"].append(0.001)
        obj.append(np.concatenate([[ARCTIC_ANGLE], Rotation.from_matrix(scene.rotation).as_rotvec(),
                                   scene.position * 1000.0]))
        scenes[k] = (right, left)
    data = {side: {key: np.asarray(val, dtype=np.float32) for key, val in h.items()} for side, h in hands.items()}
    for side in data:
        data[side]["shape"] = ARCTIC_BETAS.astype(np.float32)
    seqs = root / "raw_seqs" / "s01"
    seqs.mkdir(parents=True, exist_ok=True)
    np.save(seqs / "box_grab_01.mano.npy", data, allow_pickle=True)
    np.save(seqs / "box_grab_01.object.npy", np.asarray(obj, dtype=np.float32))
    return scenes

"""Stage 10 (rule ``optimise_object``, ``forcelabel optimise``): grasps generated for an object.

For one object (a mesh in its own frame, metres, with the labelling's CoACD hulls),
``optimise.rotations`` random rotations of it (seeded; gravity stays -z: the world is
the model's frame, the object's centre of mass at the origin), ``optimise.draws``
latent draws of the trained model's maps each (:func:`forcelabel.learning.predict.predict_maps`),
and two methods on the same maps:

- ``force_aware``: keypoints from the force map (:mod:`forcelabel.generation.keypoints`),
  the rigid fit, the initialisation stage and the optimisation with L_kp
  (:mod:`forcelabel.generation.fit`);
- ``baseline``, the paper's: the contact and part maps alone; the same rigid fit and
  initialisation on targets from the contact and part maps
  (:func:`~forcelabel.generation.keypoints.contact_targets`, so that both start
  alike), and no L_kp in the optimisation.

Written under the stage's folder (``results/optimise/`` by default):

- ``grasps/<object>.parquet``: a row per grasp (:data:`GRASPS_SCHEMA`: method,
  rotation, draw, the object's pose, the hand's pose, keypoint parts and targets,
  final loss terms, seconds);
- ``<method>/hands/<sample>.ply``: the generated hands (the world frame), with
  ``<method>/hands/hand.labels.npy``, their part labels;
- ``<method>/manifest/<object>.tsv``: the generated grasps in the labeller's input
  format (docs/input.md), which the labelling and the grasp metrics read;
- ``<method>/labels/{samples,contacts}/<object>.parquet`` and
  ``<method>/scenes/<sample>/``: the generated grasps labelled by the same physics as
  the dataset (so their stability in our protocol is known and their MuJoCo scenes open
  in the viewer);
- ``w_pene/<w>/``, for each weight w of ``optimise.w_pene_sweep``: the same again, each
  method optimised from the same keypoints at the penetration weight w.
"""

from __future__ import annotations

import hashlib
import logging
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import torch

from forcelabel.config import OptimiseSettings, Settings
from forcelabel.generation import METHODS, sweep_folder
from forcelabel.generation.keypoints import Stability
from forcelabel.tables import schema_field
from forcelabel.version import __version__

log = logging.getLogger(__name__)


GRASPS_SCHEMA = pa.schema([
    schema_field("sample_id", pa.string(), "", "the generated grasp's id (its manifest row)"),
    schema_field("object_id", pa.string(), "", "the object"),
    schema_field("method", pa.string(), "", "force_aware or baseline"),
    schema_field("w_pene", pa.float64(), "", "the penetration weight it was optimised at (optimise.w_pene, or one of "
                 "optimise.w_pene_sweep)"),
    schema_field("rotation", pa.int32(), "", "index of the object's random rotation"),
    schema_field("draw", pa.int32(), "", "index of the latent draw"),
    schema_field("object_position", pa.list_(pa.float64(), 3), "m", "the object's pose: world = R u + position"),
    schema_field("object_quaternion", pa.list_(pa.float64(), 4), "", "R, w first"),
    schema_field("global_orient", pa.list_(pa.float64(), 3), "rad",
                 "the hand's global rotation (axis-angle, about the wrist)"),
    schema_field("hand_pose", pa.list_(pa.float64(), 45), "rad", "its 15 joint rotations (axis-angle, MANO's layout)"),
    schema_field("transl", pa.list_(pa.float64(), 3), "m", "its translation"),
    schema_field("start", pa.string(), "",
                 "what the hand started from: force keypoints, contact targets or above the object (no contact)"),
    schema_field("keypoint_parts", pa.list_(pa.int8()), "", "the keypoints' hand parts (0..15)"),
    schema_field("keypoint_targets", pa.list_(pa.float64()), "m", "their targets y_k, flattened (K x 3), world frame"),
    schema_field("keypoint_weights", pa.list_(pa.float64()), "", "their weights w_k"),
    schema_field("keypoint_residual", pa.float64(), "", "the chosen keypoints' stability residual (force_aware)"),
    schema_field("loss_contact", pa.float64(), "m", "final sum_i C_i |phi_h_i(p_i)|"),
    schema_field("loss_penetration", pa.float64(), "m", "final sum_i relu(-phi(p_i) - tol)"),
    schema_field("loss_keypoints", pa.float64(), "m^2",
                 "final L_kp (reported for both methods; the baseline does not minimise it)"),
    schema_field("loss_regulariser", pa.float64(), "rad^2", "final |pose|^2 + joint-limit penalty"),
    schema_field("loss_hand_penetration", pa.float64(), "m",
                 "final sum of the hand vertices' depths under the object's surface"),
    schema_field("loss_total", pa.float64(), "", "final weighted total the method minimised"),
    schema_field("seconds", pa.float64(), "s", "the grasp's share of its batch's optimisation time (not reproducible)"),
])


def object_points(vertices, faces, n: int, seed: int, key: str) -> tuple[np.ndarray, np.ndarray]:
    """n surface points (n, 3) and normals of a mesh, seeded by (seed, key)."""
    from forcelabel.learning.points import sample_surface

    s = int.from_bytes(hashlib.sha256(f"{seed}:{key}".encode()).digest()[:4], "little")
    return sample_surface(vertices, faces, n, s)


def _rel(path: Path, start: Path) -> str:
    import os

    return os.path.relpath(Path(path).resolve(), Path(start).resolve())


def _quaternion(rot: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(rot).as_quat()
    q = np.array([w, x, y, z])
    return q if q[0] >= 0 else -q


@dataclass(frozen=True)
class Grasp:
    """One grasp to generate: the object's rotation ``rotation`` (index) and latent draw
    ``draw`` (index); ``rot`` (3, 3), world = rot (u - com); the object's points
    ``points`` (N, 3) m and unit normals ``normals`` (N, 3) in the world frame (its centre
    of mass at the origin, gravity -z); and the draw's maps ``maps``: contact (N,) in
    [0, 1], part (N,), force (N,) N, force_class (N,)."""

    rotation: int
    draw: int
    rot: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    maps: dict[str, np.ndarray]


class HandFit:
    """The hand a method fits and what the fit reads of it: the posing, the part
    distances and anchors (:mod:`forcelabel.generation.fit`), the rest pose's anchors
    (16, 3) m and the palm's rest normal (3,) (the rigid fit's)."""

    def __init__(self, hand):
        from forcelabel.generation.anchors import Anchors, palmar_direction
        from forcelabel.generation.fit import Pose, Posing
        from forcelabel.generation.hand_sdf import part_sdf

        self.hand = hand
        self.posing, self.sdf, self.anchors = Posing(hand), part_sdf(hand), Anchors(hand)
        zero = torch.zeros((1, 3), dtype=torch.float64)
        rest_v, rest_j, rest_t = self.posing(Pose(zero, torch.zeros((1, 15, 3), dtype=torch.float64), zero))
        self.rest_anchors = self.anchors(rest_j, rest_v, rest_t)[0].numpy()
        self.palm_normal = palmar_direction(hand)  # the palm's grasping side at rest (the anchors' own)


def _object_com(hulls_path, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """The object's centre of mass (3,) m, its own frame: its CoACD hulls' (as the
    labelling simulates it) when ``hulls_path`` holds them, else its mesh's."""
    from forcelabel.failures import Failure
    from forcelabel.labelling.hull_file import load_hulls
    from forcelabel.labelling.scene import object_com
    from forcelabel.meshes import centre_of_mass

    hulls = load_hulls(hulls_path) if hulls_path is not None else None
    if hulls is not None and not isinstance(hulls, Failure):
        return object_com(hulls[0])
    return centre_of_mass(vertices, faces)


def _stability(meta: dict) -> Stability:
    """The stability residual's constants of a trained model (its checkpoint's
    metadata, :func:`forcelabel.learning.predict.load_model`)."""
    train = meta["train"]
    return Stability(gravity_m_s2=meta["gravity_m_s2"], mass_kg=float(meta["object_mass_kg"]),
                     mu=float(train["friction_mu"]), iterations=int(train["stability_iterations"]),
                     cone=train.get("friction_cone", "box"))  # as the checkpoint's version wrote it


def rotation_maps(model, meta: dict, points: np.ndarray, normals: np.ndarray, com: np.ndarray, object_id: str,
                  optimise_settings: OptimiseSettings) -> list[Grasp]:
    """The grasps to generate for an object: ``optimise.rotations`` random rotations
    (seeded by (seed, object id, index); uniform, or within ``optimise.max_tilt_deg`` of
    upright), the model's maps of each drawn
    ``optimise.draws`` times (:func:`forcelabel.learning.predict.predict_maps`, seeded
    by (seed, object id, rotation)); ``points`` (N, 3) m and ``normals`` (N, 3) the
    object's, in its own frame, ``com`` (3,) m its centre of mass. In rotation, then
    draw order."""
    from forcelabel.generation.fit import random_rotation
    from forcelabel.learning.predict import predict_maps

    seed, draws = int(optimise_settings.seed), int(optimise_settings.draws)
    grasps = []
    for r in range(int(optimise_settings.rotations)):
        rot = random_rotation(seed, object_id, r, optimise_settings.max_tilt_deg)
        maps = predict_maps(model, meta, points, normals, com, rot, draws,
                            seed=int.from_bytes(hashlib.sha256(f"{seed}:{object_id}:{r}".encode()).digest()[:4],
                                                "little"))
        wp, wn = (points - com) @ rot.T, normals @ rot.T
        for d in range(draws):
            grasps.append(Grasp(r, d, rot, wp, wn, {k: v[d] for k, v in maps.items()}))
    return grasps


def method_keypoints(method: str, grasps: list[Grasp], optimise_settings: OptimiseSettings, meta: dict) -> list:
    """Each grasp's keypoints (:class:`~forcelabel.generation.keypoints.Keypoints`) by
    ``method``: ``force_aware``, from its force map
    (:func:`~forcelabel.generation.keypoints.force_keypoints`), or where the map puts
    no force on a contact point, from its contact and part maps as the baseline's;
    ``baseline``, from its contact and part maps
    (:func:`~forcelabel.generation.keypoints.contact_targets`). The contact threshold
    and normal weight are the model's points settings (``meta``). A grasp whose maps
    name no contact at all has no keypoint (it starts above the object,
    :func:`start_above`)."""
    from forcelabel.generation.keypoints import contact_targets, force_keypoints

    contact_threshold = float(meta["points"]["contact_threshold"])

    def from_contact(g: Grasp):
        return contact_targets(g.points, g.normals, g.maps["contact"], g.maps["part"], optimise_settings,
                               contact_threshold=contact_threshold)

    if method != "force_aware":
        return [from_contact(g) for g in grasps]
    stability, normal_weight = _stability(meta), float(meta["points"]["normal_weight"])
    out = []
    for g in grasps:
        kp = force_keypoints(g.points, g.normals, g.maps["contact"], g.maps["part"], g.maps["force"],
                             optimise_settings, stability, contact_threshold=contact_threshold,
                             normal_weight=normal_weight)
        out.append(kp if len(kp.parts) else from_contact(g))
    return out


#: Against gravity in the world frame of :class:`Grasp` (gravity -z).
_UP = np.array([0.0, 0.0, 1.0])
#: What a grasp with no keypoint starts from (:data:`GRASPS_SCHEMA`'s ``start``).
START_ABOVE = "above the object"


def start_above(points: np.ndarray, fit: HandFit, offset_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The start of a grasp without keypoints: the rest hand, palm down over the
    object's centre of mass (the origin), raised until its lowest vertex is
    ``offset_m`` above the object's highest point (points (N, 3) m, the world frame of
    :class:`Grasp`): the whole hand outside the object. Global orientation (3,) rad,
    translation (3,) m."""
    from forcelabel.generation.fit import Pose, rigid_fit

    top = float(np.max(np.asarray(points) @ _UP))
    orient, transl = rigid_fit(fit.rest_anchors, fit.hand.rest_joints[0], np.array([0]), (top * _UP)[None],
                               np.ones(1), fit.palm_normal)
    as_t = lambda a: torch.as_tensor(np.asarray(a, dtype=np.float64))[None]  # noqa: E731
    verts, _, _ = fit.posing(Pose(as_t(orient), torch.zeros((1, 15, 3), dtype=torch.float64), as_t(transl)),
                             vertices=True)
    lowest = float((verts[0].numpy() @ _UP).min())
    return orient, transl + (top + offset_m - lowest) * _UP


def force_contact_weights(contact: np.ndarray, force: np.ndarray, contact_threshold: float) -> np.ndarray:
    """The contact term's per-point weights (N,) of ``optimise.contact_term: force``:
    C_i F_i / F_bar, with F_bar the mean force F (N) over the grasp's contact points
    (C_i > ``contact_threshold``), so that the term keeps the contact term's scale and
    draws the hand hardest to where the map puts force; C_i itself where the map puts
    no force on any contact point. ``contact`` (N,) in [0, 1], ``force`` (N,) N."""
    contact = np.asarray(contact, dtype=np.float64)
    force = np.clip(np.asarray(force, dtype=np.float64), 0.0, None)
    mask = contact > contact_threshold
    mean = float(force[mask].mean()) if mask.any() else 0.0
    return contact * force / mean if mean > 0 else contact


def _batch_problem(batch: list[int], grasps: list[Grasp], keypoints: list, fit: HandFit, offset_m: float, device,
                   contacts: list[np.ndarray] | None = None):
    """The :class:`~forcelabel.generation.fit.Problem` of grasps ``batch`` (indices),
    their keypoints padded to the batch's most (K; zero weights), and their initial
    :class:`~forcelabel.generation.fit.Pose` (B grasps): each rigid fit of the rest
    anchors to its keypoints' targets (no keypoint: :func:`start_above`, ``offset_m``
    above the object), the joints at rest. ``contacts[i]``: grasp i's contact-term
    weights (N,) (None: the contact maps). Float32 tensors on ``device``."""
    from forcelabel.generation.fit import Pose, Problem, rigid_fit

    hand = fit.hand
    init = [rigid_fit(fit.rest_anchors, hand.rest_joints[0], keypoints[i].parts, keypoints[i].targets,
                      keypoints[i].weights, fit.palm_normal) if len(keypoints[i].parts)
            else start_above(grasps[i].points, fit, offset_m) for i in batch]
    k_max = max(1, max(len(keypoints[i].parts) for i in batch))

    def pad(i, attr, shape, fill=0.0):
        a = np.full((k_max, *shape), fill, dtype=np.float64)
        v = getattr(keypoints[i], attr)
        a[: len(v)] = v
        return a

    t = lambda a, dt=torch.float32: torch.as_tensor(np.asarray(a), dtype=dt, device=device)  # noqa: E731
    problem = Problem(
        points=t([grasps[i].points for i in batch]),
        contact=t([grasps[i].maps["contact"] if contacts is None else contacts[i] for i in batch]),
        part=t([grasps[i].maps["part"] for i in batch], torch.int64),
        kp_parts=t([pad(i, "parts", ()) for i in batch], torch.int64),
        targets=t([pad(i, "targets", (3,)) for i in batch]),
        weights=t([pad(i, "weights", ()) for i in batch]),
        normals=t([grasps[i].normals for i in batch]),
    )
    pose = Pose(t([g for g, _ in init]), torch.zeros((len(batch), 15, 3), device=device), t([tr for _, tr in init]))
    return problem, pose


def optimise_method(method: str, grasps: list[Grasp], keypoints: list, fit: HandFit,
                    optimise_settings: OptimiseSettings, device, progress: bool, contact_threshold: float):
    """The hands of ``method`` fitted to every grasp, ``optimise.batch_size`` grasps at a
    time (:func:`forcelabel.generation.fit.optimise`; L_kp for ``force_aware`` alone;
    with ``optimise.contact_term: force`` its contact term weighted by the force map too,
    :func:`force_contact_weights` at ``contact_threshold``, the model's).
    Returns each grasp's pose (global orientation (3,) rad, joint rotations (15, 3)
    rad, translation (3,) m; float64), its final loss terms (name: float) and the
    seconds a grasp (the batches' time over the grasps)."""
    from forcelabel.generation.fit import optimise

    elapsed = 0.0
    poses, terms = [], []
    size = int(optimise_settings.batch_size)
    contacts = None
    if method == "force_aware" and optimise_settings.contact_term == "force":
        contacts = [force_contact_weights(g.maps["contact"], g.maps["force"], contact_threshold) for g in grasps]
    for start in range(0, len(grasps), size):
        batch = list(range(start, min(start + size, len(grasps))))
        t0 = time.perf_counter()
        problem, pose = _batch_problem(batch, grasps, keypoints, fit, float(optimise_settings.target_offset_m),
                                       device, contacts)
        pose, term = optimise(pose, problem, fit.posing, fit.sdf, fit.anchors, optimise_settings,
                              use_keypoints=method == "force_aware", progress=progress)
        elapsed += time.perf_counter() - t0
        poses += [(pose.global_orient[b].cpu().double().numpy(), pose.hand_pose[b].cpu().double().numpy(),
                   pose.transl[b].cpu().double().numpy()) for b in range(len(batch))]
        terms += [{k: float(v[b]) for k, v in term.items()} for b in range(len(batch))]
    return poses, terms, elapsed / max(1, len(grasps))


def write_method(folder: Path, method: str, object_id: str, object_mesh, hand, com: np.ndarray,
                 grasps: list[Grasp], keypoints: list, poses: list, terms: list[dict],
                 seconds: float) -> tuple[Path, list[dict]]:
    """Write a method's generated hands (``folder/hands/<sample>.ply``, the world frame,
    and ``hand.labels.npy`` once) and its manifest (``folder/manifest/<object>.tsv``,
    paths relative to it; the object placed by each grasp's rotation about its centre
    of mass ``com`` (3,) m). Returns the manifest's path and the grasps' rows of
    :data:`GRASPS_SCHEMA` (``seconds``: the method's seconds a grasp)."""
    from forcelabel.datasets.manifest import manifest_row, write_manifest_tsv
    from forcelabel.files import npy_bytes, write_bytes_atomic
    from forcelabel.meshes import ply_bytes

    labels_file = folder / "hands" / "hand.labels.npy"
    if not labels_file.exists():
        write_bytes_atomic(labels_file, npy_bytes(np.asarray(hand.part_labels, dtype=np.int64)))
    lines, rows = [], []
    for g, kp, (go, hp, tr), term in zip(grasps, keypoints, poses, terms):
        sample_id = f"{method}_{object_id}_r{g.rotation}_d{g.draw}"
        posed = hand.pose(go, hp, tr)
        write_bytes_atomic(folder / "hands" / f"{sample_id}.ply", ply_bytes(posed.vertices, posed.faces))
        position = -g.rot @ com
        quat = _quaternion(g.rot)
        here = folder / "manifest"  # paths relative to the manifest's folder
        lines.append(manifest_row(sample_id, _rel(folder / "hands" / f"{sample_id}.ply", here),
                                  _rel(labels_file, here), "right", object_id, _rel(Path(object_mesh), here),
                                  position, quat))
        rows.append({
            "sample_id": sample_id, "object_id": object_id, "method": method, "rotation": g.rotation, "draw": g.draw,
            "object_position": position.tolist(), "object_quaternion": quat.tolist(),
            "global_orient": go.tolist(), "hand_pose": hp.reshape(-1).tolist(), "transl": tr.tolist(),
            "start": kp.source if len(kp.parts) else START_ABOVE,
            "keypoint_parts": kp.parts.astype(np.int8).tolist(), "keypoint_targets": kp.targets.reshape(-1).tolist(),
            "keypoint_weights": kp.weights.tolist(),
            "keypoint_residual": None if not np.isfinite(kp.residual) else kp.residual,
            "loss_contact": term["contact"], "loss_penetration": term["penetration"],
            "loss_keypoints": term["keypoints"], "loss_regulariser": term["regulariser"],
            "loss_hand_penetration": term.get("hand_penetration", 0.0),
            "loss_total": term["total"], "seconds": seconds,
        })
    return write_manifest_tsv(folder / "manifest" / f"{object_id}.tsv", lines), rows


def write_grasps(out_dir: Path, object_id: str, rows: list[dict]) -> None:
    """The object's grasps table, ``out_dir/grasps/<object>.parquet`` (:data:`GRASPS_SCHEMA`)."""
    from forcelabel.tables import write_table

    meta_table = {"forcelabel.table": "generated_grasps", "forcelabel.version": __version__}
    write_table(out_dir / "grasps" / f"{object_id}.parquet",
                pa.Table.from_pylist(rows, schema=GRASPS_SCHEMA.with_metadata(meta_table)))


def optimise_object(model_dir, object_id: str, object_mesh, hulls_path, out_dir, settings: Settings,
                    device=None, progress: bool = True, label: bool = True) -> dict[str, float]:
    """Generate, write and label the grasps of one object (module docstring); return the
    seconds per grasp of each method.

    Reads the optimise and hand sections (and the labelling's, to label the grasps);
    the model's own points and train settings come with it. For each method in turn:
    its keypoints (:func:`method_keypoints`), its hands fitted (:func:`optimise_method`),
    its hands and manifest written (:func:`write_method`); then the grasps table of
    both; the same again in ``w_pene/<w>/`` at each weight of ``optimise.w_pene_sweep``
    (the same keypoints); and each method's grasps labelled (:func:`label_generated`,
    unless ``label`` is False).
    """
    from forcelabel.hand import make_hand
    from forcelabel.learning.predict import load_model
    from forcelabel.meshes import read_checked_mesh

    optimise_settings = settings.optimise
    out_dir = Path(out_dir)
    model, meta = load_model(model_dir, device)
    vertices, faces = read_checked_mesh(object_mesh)
    com = _object_com(hulls_path, vertices, faces)
    points, normals = object_points(vertices, faces, int(meta["points"]["n_points"]), int(optimise_settings.seed),
                                    object_id)
    hand = make_hand(settings)
    fit = HandFit(hand)
    grasps = rotation_maps(model, meta, points, normals, com, object_id, optimise_settings)

    keypoints = {method: method_keypoints(method, grasps, optimise_settings, meta) for method in METHODS}
    seconds, manifests = {}, {}
    variants = [(out_dir, "", optimise_settings)] + [
        (out_dir / sweep_folder(w), f" at w_pene {float(w):g}", settings.updated({"optimise": {"w_pene": w}}).optimise)
        for w in optimise_settings.w_pene_sweep]
    for folder, variant, opt in variants:
        rows = []
        for method in METHODS:
            name = method + variant
            poses, terms, seconds[name] = optimise_method(method, grasps, keypoints[method], fit, opt,
                                                          meta["device"], progress,
                                                          float(meta["points"]["contact_threshold"]))
            log.info("%s, %s: %d grasps, %.2f s a grasp", object_id, name, len(grasps), seconds[name])
            manifests[folder / method], method_rows = write_method(
                folder / method, method, object_id, object_mesh, hand, com, grasps, keypoints[method], poses, terms,
                seconds[name])
            rows += [{**r, "w_pene": float(opt.w_pene)} for r in method_rows]
        write_grasps(folder, object_id, rows)
    if label:
        for method_dir, manifest in manifests.items():
            label_generated(manifest, method_dir, object_id, hulls_path, settings)
    return seconds


def label_generated(manifest, results, object_id: str, hulls_path, settings: Settings) -> None:
    """Label the generated grasps of ``manifest`` by the dataset's own physics, in
    ``results`` (its labels/{samples,contacts}/<object>.parquet and scenes/), with the
    labelling's sections of ``settings``."""
    from forcelabel.datasets.prepare import prepare
    from forcelabel.labelling.label_shard import label_samples
    from forcelabel.labelling.paths import sample_paths
    from forcelabel.labelling.shard import run_shard

    prepared = prepare(manifest)
    results = Path(results)
    ids = list(prepared.ids)
    if hulls_path is not None and ids:
        target = sample_paths(results, ids[0], prepared.key(ids[0]))["object_hulls"]
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(hulls_path, target)
    labels = label_samples(prepared, ids, results, settings, nthread=1)
    prepared_path = results / "work" / f"{object_id}.manifest.parquet"
    from forcelabel.datasets.prepare import prepare_manifest

    prepare_manifest(manifest, prepared_path)
    run_shard(prepared_path, labels, results / "labels" / "samples" / f"{object_id}.parquet",
              results / "labels" / "contacts" / f"{object_id}.parquet", settings)

"""Stage 4 (rule ``label``, ``forcelabel label``): the label frame and the contact
labels (docs/method.md 5), and the scene for the viewer that replays them.

On the chosen trajectory p_0..p_T, a_i = |p_i + p_{i+2} - 2 p_{i+1}| is the
acceleration of frame i + 1 (times dt^2): MuJoCo's step from state k computes the
forces of state k and moves p_k to p_{k+1}, so p_{k-1} + p_{k+1} - 2 p_k = dt^2 a(k).
Among the frames k whose displacement |p_k - p_0| is under d_th, the label frame is
the one of least acceleration, and its forces are read at that same state k, the
state whose forces made that acceleration. At that frame every hand-object contact
gives a label: its point, its local frame, its force (and with condim > 3 its
torque) and the hand part that makes it.

Sign convention of the labels (ours; MuJoCo orders a contact's two geoms by its own
rules): every contact frame is turned so that its first row, the normal, points from
the hand into the object, and F_local is the force the *hand exerts on the object*
in that frame: F_local[0] = N_j >= 0 is the normal force, F_local[1:] the tangential
components. The global force, the same force in the world frame, is
O_local^T F_local. With condim 4 or 6 a contact also carries a torque (torsional,
then the two rolling components, N m), stored the same way: the whole wrench.

Frames. A left hand is simulated as its mirror image (docs/method.md 1), but its labels
are written in the frames the user gave: every point, force and frame is mirrored
back (:func:`mirror_labels`; the frame stays a rotation, its second tangent
reversed with its force component), and so is the object's pose at the label frame.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import mujoco
import numpy as np

from forcelabel.config import LabelSettings, SceneSettings, Settings
from forcelabel.labelling.scene import SceneIndex
from forcelabel.labelling.sweep import STATE_SPEC, set_dampratio
from forcelabel.meshes import REFLECT, mirror_pose


def accelerations(com: np.ndarray) -> np.ndarray:
    """a_i = |p_i + p_{i+2} - 2 p_{i+1}| (T - 1,) for a trajectory (T + 1, 3) m: the
    acceleration of frame i + 1, times dt^2 (m)."""
    com = np.asarray(com, dtype=np.float64)
    return np.linalg.norm(com[:-2] + com[2:] - 2.0 * com[1:-1], axis=1)


def label_frame(com: np.ndarray, d_th: float) -> int:
    """The frame k (1..T-1) of least acceleration |p_{k-1} + p_{k+1} - 2 p_k| among
    those displaced less than ``d_th`` m from p_0; its forces are read at state k.

    Ties go to the earliest frame; if no frame is that close (d_th under a step's
    fall), frame 1.
    """
    com = np.asarray(com, dtype=np.float64)
    acc = accelerations(com)  # acc[k - 1] belongs to frame k
    displacement = np.linalg.norm(com[1:-1] - com[0], axis=1)
    acc = np.where(displacement < d_th, acc, np.inf)
    if not np.isfinite(acc).any():
        return 1
    return int(np.argmin(acc)) + 1


def sample_weight(displacement: float, weight_scale: float) -> float:
    """The training weight min(1, weight_scale / displacement) (docs/method.md 5)."""
    if displacement <= 0:
        return 1.0
    return float(min(1.0, weight_scale / displacement))


def dampratio_at_edge(best_coarse: int, best_fine: int, n_coarse: int, n_fine: int) -> bool:
    """Whether the chosen r is the least or the greatest of every candidate searched
    (the first fine candidate below the first coarse one, or the last above the last):
    the optimum may lie outside the searched range (docs/method.md 4)."""
    return (best_coarse == 0 and best_fine == 0) or (best_coarse == n_coarse - 1 and best_fine == n_fine - 1)


@dataclass
class ContactLabels:
    """The contact labels of one frame; j indexes the contacts.

    point_world (j, 3) m; point_object (j, 3) m, in the object's own frame;
    frame (j, 3, 3), rows normal (hand into object), tangent, tangent;
    force_local (j, 3) N; force_world (j, 3) N, by the hand on the object;
    torque_local (j, 3) N m (torsional, rolling, rolling; zero with condim 3);
    torque_world (j, 3) N m; part (j,) the hand part 0..15; dist (j,) MuJoCo's
    signed contact distance, m.
    """

    point_world: np.ndarray
    point_object: np.ndarray
    frame: np.ndarray
    force_local: np.ndarray
    force_world: np.ndarray
    torque_local: np.ndarray
    torque_world: np.ndarray
    part: np.ndarray
    dist: np.ndarray

    def __len__(self) -> int:
        return len(self.part)


@dataclass(frozen=True)
class ObjectPose:
    """The object's pose: world = R(quaternion) u + position for u in its own frame;
    com (3,) m, its centre of mass in its own frame (the hulls', as simulated)."""

    position: np.ndarray
    quaternion: np.ndarray
    com: np.ndarray


def contact_labels(
    model: mujoco.MjModel,
    index: SceneIndex,
    dampratio: float,
    state: np.ndarray,
) -> ContactLabels:
    """The hand-object contacts and their forces at one recorded state (simulation frame).

    ``state`` is an integration state (``STATE_SPEC``) recorded by the sweep; with
    its warm start, ``mj_forward`` here computes exactly the contacts and forces of
    the simulation's own step from that state.
    """
    data = _forward(model, index, dampratio, state)
    part_of_geom = np.full(model.ngeom, -1, dtype=np.int64)
    part_of_geom[index.hand_geoms] = index.hand_geom_part
    object_geom = model.geom_bodyid == index.object_body

    body_pos = data.xpos[index.object_body].copy()
    body_rot = data.xmat[index.object_body].reshape(3, 3).copy()

    rows: list[tuple] = []
    wrench = np.zeros(6)
    for c in range(data.ncon):
        con = data.contact[c]
        g1, g2 = int(con.geom[0]), int(con.geom[1])
        if con.exclude != 0 or con.efc_address < 0:
            continue
        if part_of_geom[g1] >= 0 and object_geom[g2]:
            part, sign = part_of_geom[g1], 1.0  # normal points from geom1 to geom2
        elif part_of_geom[g2] >= 0 and object_geom[g1]:
            part, sign = part_of_geom[g2], -1.0
        else:
            continue
        mujoco.mj_contactForce(model, data, c, wrench)
        frame = con.frame.reshape(3, 3).copy()
        # MuJoCo's wrench acts on geom2 along +normal; turn the frame so that the
        # normal points into the object (flip normal and first tangent: a rotation)
        f_local, t_local = wrench[:3].copy(), wrench[3:].copy()
        if sign < 0:
            frame[0] *= -1.0
            frame[1] *= -1.0
            f_local[2] *= -1.0
            t_local[2] *= -1.0
        rows.append((con.pos.copy(), frame, f_local, t_local, part, float(con.dist)))

    if not rows:
        empty3 = np.zeros((0, 3))
        return ContactLabels(empty3, empty3, np.zeros((0, 3, 3)), empty3, empty3, empty3, empty3,
                             np.zeros(0, dtype=np.int64), np.zeros(0))
    point_world = np.array([r[0] for r in rows])
    frame = np.array([r[1] for r in rows])
    force_local = np.array([r[2] for r in rows])
    torque_local = np.array([r[3] for r in rows])
    part = np.array([r[4] for r in rows], dtype=np.int64)
    dist = np.array([r[5] for r in rows])
    force_world = np.einsum("jki,jk->ji", frame, force_local)
    torque_world = np.einsum("jki,jk->ji", frame, torque_local)
    # world -> object frame: the body frame is the object frame moved to its CoM
    point_object = (point_world - body_pos) @ body_rot + index.object_com
    return ContactLabels(point_world, point_object, frame, force_local, force_world, torque_local, torque_world,
                         part, dist)


def _forward(model: mujoco.MjModel, index: SceneIndex, dampratio: float, state: np.ndarray) -> mujoco.MjData:
    set_dampratio(model, index, dampratio)
    data = mujoco.MjData(model)
    mujoco.mj_setState(model, data, np.asarray(state, dtype=np.float64), STATE_SPEC)
    mujoco.mj_forward(model, data)
    return data


def object_pose(model: mujoco.MjModel, index: SceneIndex, state: np.ndarray) -> ObjectPose:
    """The object's pose at a recorded state (simulation frame)."""
    data = mujoco.MjData(model)
    mujoco.mj_setState(model, data, np.asarray(state, dtype=np.float64), STATE_SPEC)
    mujoco.mj_kinematics(model, data)
    rot = data.xmat[index.object_body].reshape(3, 3)
    return ObjectPose(
        position=data.xpos[index.object_body] - rot @ index.object_com,
        quaternion=data.xquat[index.object_body].copy(),
        com=index.object_com.copy(),
    )


def mirror_labels(labels: ContactLabels) -> ContactLabels:
    """The labels of a mirrored simulation in the frames the user gave (x -> -x).

    Points and forces are reflected; a frame's rows (normal n, tangents t1, t2) become
    (M n, M t1, -M t2), a rotation again, with the second tangential force component
    reversed, so that O^T f is the reflected force. A torque is a pseudovector: the
    reflected world torque is -M tau, its local components (-tau0, -tau1, tau2).
    """
    frame = labels.frame * REFLECT[None, None, :]
    frame[:, 2] *= -1.0
    force_local = labels.force_local * np.array([1.0, 1.0, -1.0])
    torque_local = labels.torque_local * np.array([-1.0, -1.0, 1.0])
    return replace(
        labels,
        point_world=labels.point_world * REFLECT,
        point_object=labels.point_object * REFLECT,
        frame=frame,
        force_local=force_local,
        force_world=labels.force_world * REFLECT,
        torque_local=torque_local,
        torque_world=-labels.torque_world * REFLECT,
    )


def mirror_object_pose(pose: ObjectPose) -> ObjectPose:
    """The pose of a mirrored simulation's object in the frames the user gave."""
    position, quaternion = mirror_pose(pose.position, pose.quaternion)
    return ObjectPose(position, quaternion, pose.com * REFLECT)


__all__ = [
    "ContactLabels",
    "ObjectPose",
    "accelerations",
    "contact_labels",
    "dampratio_at_edge",
    "label_frame",
    "mirror_labels",
    "mirror_object_pose",
    "object_pose",
    "sample_weight",
]


def label_arrays(
    sweep: dict[str, np.ndarray],
    labels: ContactLabels,
    pose: ObjectPose,
    frame: int,
    mirrored: bool,
    scene: SceneSettings,
    label: LabelSettings,
) -> dict[str, np.ndarray]:
    """The sample-level label and its contacts, as written to the stage's ``.npz``;
    ``labels`` and ``pose`` in the frames the user gave. The label time is ``frame``
    steps of ``scene.timestep_s``; stability and weight are ``label``'s
    (``d_th_m``, ``weight_scale_m``)."""
    com = sweep["com"]
    displacement = (com[-1] - com[0]) * (REFLECT if mirrored else 1.0)
    norm = float(np.linalg.norm(displacement))
    return {
        "dampratio": np.asarray(sweep["dampratio"]),
        "dampratio_at_edge": np.array(dampratio_at_edge(
            int(sweep["best_coarse"]), int(sweep["best_fine"]),
            len(sweep["coarse_dampratios"]), len(sweep["fine_dampratios"]),
        )),
        "displacement": displacement,
        "displacement_norm": np.array(norm),
        "label_frame": np.array(frame),
        "label_time": np.array(frame * scene.timestep_s),
        "stable": np.array(norm < label.d_th_m),
        "weight": np.array(sample_weight(norm, label.weight_scale_m)),
        "mirrored": np.array(mirrored),
        "object_position": pose.position,
        "object_quaternion": pose.quaternion,
        "com_object": pose.com,
        "coarse_dampratios": sweep["coarse_dampratios"],
        "coarse_displacements": sweep["coarse_displacements"],
        "fine_dampratios": sweep["fine_dampratios"],
        "fine_displacements": sweep["fine_displacements"],
        "point_world": labels.point_world,
        "point_object": labels.point_object,
        "frame": labels.frame,
        "force_local": labels.force_local,
        "force_world": labels.force_world,
        "torque_local": labels.torque_local,
        "torque_world": labels.torque_world,
        "part": labels.part,
        "dist": labels.dist,
    }


def run_label(
    scene_dir, sweep_path, out_path, viewer_dir, settings: Settings, mirrored: bool,
    model: mujoco.MjModel | None = None, sample=None, inputs: str = "",
) -> None:
    """Edge of the stage: label the chosen trajectory of ``sweep_path``; write the label
    file ``out_path`` and the scene users open, ``viewer_dir`` (the scene of
    ``scene_dir`` with the chosen r and a keyframe at the label frame).

    The label frame and the label's stability and weight follow ``settings.label``.
    A failure record in the sweep's output is passed on to both. ``mirrored``: the
    sample is a left hand, simulated mirrored; its labels are mirrored back. ``model``:
    the scene's compiled model when the caller holds it (its damping ratio is set
    here); otherwise it is loaded from ``scene_dir``. ``sample``: its manifest row,
    for the sanity measures of its meshes (:mod:`forcelabel.labelling.sanity`).
    ``inputs``: what the label was made from
    (:func:`forcelabel.labelling.settings.label_inputs`), recorded in the label file.
    """
    from forcelabel.failures import Failure, read_failure, write_failure
    from forcelabel.files import load_npz, save_npz
    from forcelabel.labelling.sanity import sample_measures
    from forcelabel.labelling.scene import index_scene, load_model, write_scene_failure, write_viewer_scene

    sweep = load_npz(sweep_path)
    failure = read_failure(sweep)
    if failure is not None:
        write_failure(out_path, failure)
        write_scene_failure(viewer_dir, Failure(failure.stage, failure.reason))
        return
    if model is None:
        model = load_model(scene_dir)
    index = index_scene(model)
    frame = label_frame(sweep["com"], settings.label.d_th_m)
    dampratio = float(sweep["dampratio"])
    state = sweep["state"][frame]
    labels = contact_labels(model, index, dampratio, state)
    # the start, as simulated: how deep the hand's and the object's hulls overlap
    first = _forward(model, index, dampratio, sweep["state"][0])
    start = contact_labels(model, index, dampratio, sweep["state"][0])
    hull_penetration = max(0.0, -float(start.dist.min())) if len(start) else 0.0
    measures = sample_measures(sample, hull_penetration, labels.force_local[:, 0], model, first, index, settings)
    pose = object_pose(model, index, state)
    if mirrored:
        labels, pose = mirror_labels(labels), mirror_object_pose(pose)
    write_viewer_scene(scene_dir, viewer_dir, model, dampratio, state, STATE_SPEC)
    # what made this label: a shard job skips the samples labelled from the same inputs
    save_npz(out_path, **label_arrays(sweep, labels, pose, frame, mirrored, settings.scene, settings.label),
             **measures, inputs=np.array(inputs))

"""Stage 5: the label frame and the contact labels (METHOD.md section 5).

On the chosen trajectory p_0..p_T, the acceleration of frame i is
a_i = |p_i + p_{i+2} - 2 p_{i+1}|; among the frames whose displacement |p_i - p_0|
is under d_th, the label frame is the one of least a_i. At that frame every
hand-object contact gives a label: its point, its local frame, its force and the
hand part that makes it.

Sign convention of the labels (ours; MuJoCo orders a contact's two geoms by its own
rules): every contact frame is turned so that its first row, the normal, points from
the hand into the object, and F_local is the force the *hand exerts on the object*
in that frame: F_local[0] = N_j >= 0 is the normal force, F_local[1:] the tangential
components. The global force, the same force in the world frame, is
O_local^T F_local.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from forcelabel.scene import SceneIndex
from forcelabel.sweep import STATE_SPEC, set_dampratio


def accelerations(com: np.ndarray) -> np.ndarray:
    """a_i = |p_i + p_{i+2} - 2 p_{i+1}| (T - 1,) for a trajectory (T + 1, 3) m."""
    com = np.asarray(com, dtype=np.float64)
    return np.linalg.norm(com[:-2] + com[2:] - 2.0 * com[1:-1], axis=1)


def label_frame(com: np.ndarray, d_th: float) -> int:
    """The frame of least acceleration among those displaced less than ``d_th`` m.

    Frames 0..T-2 have an acceleration; frame 0 (displacement 0) always qualifies.
    Ties go to the earliest frame.
    """
    com = np.asarray(com, dtype=np.float64)
    acc = accelerations(com)
    displacement = np.linalg.norm(com[: len(acc)] - com[0], axis=1)
    acc = np.where(displacement < d_th, acc, np.inf)
    return int(np.argmin(acc))


def sample_weight(displacement: float, weight_scale: float) -> float:
    """The training weight min(1, weight_scale / displacement) (METHOD.md 5)."""
    if displacement <= 0:
        return 1.0
    return float(min(1.0, weight_scale / displacement))


@dataclass
class ContactLabels:
    """The contact labels of one frame; j indexes the contacts.

    point_world (j, 3) m; point_object (j, 3) m, in the object's own frame;
    frame (j, 3, 3), rows normal (hand into object), tangent, tangent;
    force_local (j, 3) N; force_world (j, 3) N, by the hand on the object;
    part (j,) the hand part 0..15; dist (j,) MuJoCo's signed contact distance, m.
    """

    point_world: np.ndarray
    point_object: np.ndarray
    frame: np.ndarray
    force_local: np.ndarray
    force_world: np.ndarray
    part: np.ndarray
    dist: np.ndarray

    def __len__(self) -> int:
        return len(self.part)


def contact_labels(
    model: mujoco.MjModel,
    index: SceneIndex,
    dampratio: float,
    state: np.ndarray,
) -> ContactLabels:
    """The hand-object contacts and their forces at one recorded state.

    ``state`` is an integration state (``STATE_SPEC``) recorded by the sweep; with
    its warm start, ``mj_forward`` here computes exactly the contacts and forces of
    the simulation's own step from that state.
    """
    set_dampratio(model, index, dampratio)
    data = mujoco.MjData(model)
    mujoco.mj_setState(model, data, np.asarray(state, dtype=np.float64), STATE_SPEC)
    mujoco.mj_forward(model, data)

    part_of_geom = np.full(model.ngeom, -1, dtype=np.int64)
    part_of_geom[index.hand_geoms] = index.hand_geom_part
    object_geom = model.geom_bodyid == index.object_body

    body_pos = data.xpos[index.object_body].copy()
    body_rot = data.xmat[index.object_body].reshape(3, 3).copy()

    rows: list[tuple] = []
    force6 = np.zeros(6)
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
        mujoco.mj_contactForce(model, data, c, force6)
        frame = con.frame.reshape(3, 3).copy()
        # MuJoCo's force acts on geom2 along +normal; turn the frame so that the
        # normal points into the object (flip normal and first tangent: a rotation)
        f_local = force6[:3].copy()
        if sign < 0:
            frame[0] *= -1.0
            frame[1] *= -1.0
            f_local[2] *= -1.0
        rows.append((con.pos.copy(), frame, f_local, part, float(con.dist)))

    if not rows:
        empty3 = np.zeros((0, 3))
        return ContactLabels(empty3, empty3, np.zeros((0, 3, 3)), empty3, empty3,
                             np.zeros(0, dtype=np.int64), np.zeros(0))
    point_world = np.array([r[0] for r in rows])
    frame = np.array([r[1] for r in rows])
    force_local = np.array([r[2] for r in rows])
    part = np.array([r[3] for r in rows], dtype=np.int64)
    dist = np.array([r[4] for r in rows])
    force_world = np.einsum("jki,jk->ji", frame, force_local)
    # world -> object frame: the body frame is the object frame moved to its CoM
    point_object = (point_world - body_pos) @ body_rot + index.object_com
    return ContactLabels(point_world, point_object, frame, force_local, force_world, part, dist)


__all__ = [
    "ContactLabels",
    "accelerations",
    "contact_labels",
    "label_frame",
    "sample_weight",
]


def label_arrays(
    sweep: dict[str, np.ndarray],
    labels: ContactLabels,
    frame: int,
    config: dict,
) -> dict[str, np.ndarray]:
    """The sample-level label and its contacts, as written to the stage's ``.npz``."""
    com = sweep["com"]
    displacement = com[-1] - com[0]
    norm = float(np.linalg.norm(displacement))
    return {
        "dampratio": np.asarray(sweep["dampratio"]),
        "displacement": displacement,
        "displacement_norm": np.array(norm),
        "label_frame": np.array(frame),
        "label_time": np.array(frame * config["scene"]["timestep_s"]),
        "stable": np.array(norm < config["label"]["d_th_m"]),
        "weight": np.array(sample_weight(norm, config["label"]["weight_scale_m"])),
        "coarse_dampratios": sweep["coarse_dampratios"],
        "coarse_displacements": sweep["coarse_displacements"],
        "fine_dampratios": sweep["fine_dampratios"],
        "fine_displacements": sweep["fine_displacements"],
        "point_world": labels.point_world,
        "point_object": labels.point_object,
        "frame": labels.frame,
        "force_local": labels.force_local,
        "force_world": labels.force_world,
        "part": labels.part,
        "dist": labels.dist,
    }


def run_select(scene_dir, sweep_path, out_path, config: dict, model: mujoco.MjModel | None = None) -> None:
    """Edge of the stage: label the chosen trajectory of ``sweep_path``.

    A failure record in the sweep's output is passed on to ``out_path``. ``model``:
    the scene's compiled model when the caller holds it (its damping ratio is set
    here); otherwise it is loaded from ``scene_dir``.
    """
    from forcelabel.io import load_npz, read_failure, save_npz, write_failure
    from forcelabel.scene import index_scene, load_model

    sweep = load_npz(sweep_path)
    failure = read_failure(sweep)
    if failure is not None:
        write_failure(out_path, failure)
        return
    if model is None:
        model = load_model(scene_dir)
    index = index_scene(model)
    frame = label_frame(sweep["com"], config["label"]["d_th_m"])
    labels = contact_labels(model, index, float(sweep["dampratio"]), sweep["state"][frame])
    from forcelabel.label import settings_key

    # which settings made this label: a shard job skips samples labelled alike
    save_npz(out_path, **label_arrays(sweep, labels, frame, config), settings=np.array(settings_key(config)))

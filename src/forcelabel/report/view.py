"""``forcelabel view`` (beside stage 6, the label report): a labelled sample's scene in
MuJoCo's viewer, at its label frame.

The label stage writes, per sample, ``<results>/scenes/<sample>/scene.xml`` (see
:func:`forcelabel.labelling.scene.write_viewer_scene`): the simulated scene with the
chosen damping ratio r in full precision, a keyframe ``label`` holding the state
of the label frame (time, qpos, qvel) and, beside it, that state's solver warm
start (the numeric ``forcelabel_label_warmstart``, (nv,); a keyframe has no place
for it). The pure part here (:func:`labelled_state`) finds that scene, compiles it
and resets its data to the keyframe with the warm start restored, so that
``mj_forward`` computes exactly the contacts and forces that were labelled (without
the warm start MuJoCo's solver may converge elsewhere within its tolerance,
micronewtons off); :func:`view_settings` aims the camera at the object and scales
MuJoCo's contact-force arrows by the gallery's rule. :func:`launch` opens MuJoCo's
viewer on it (the only part that needs a display), paused at the label frame with
the contact forces shown: Space plays the rest of the labelled run in real time and
pauses it, Backspace returns to the label frame.

A sample that failed has a scene folder holding only its failure record
(``failure.json``); it has nothing to show, and :class:`ViewError` says why and
where the failure is recorded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from forcelabel.config import ReportSettings
from forcelabel.report.data import DEFAULT_RESULTS


class ViewError(Exception):
    """The sample has no scene to open (one line: the sample, the cause, where to look)."""


@dataclass
class LabelledState:
    """A sample's viewer scene compiled, its data at the label frame.

    scene: the scene.xml path; model/data: MuJoCo's, data reset to the keyframe
    ``label`` with its warm start and ``mj_forward`` run (contacts and forces of the
    label frame in ``data.contact``, ``mj_contactForce``); key: the keyframe's id.
    """

    sample_id: str
    scene: Path
    model: mujoco.MjModel
    data: mujoco.MjData
    key: int


def scene_dir(sample_id: str, results: str | Path = DEFAULT_RESULTS, scenes: str | Path | None = None) -> Path:
    """The scene folder of ``sample_id``: ``scenes/<sample>`` (default ``<results>/scenes``)."""
    return (Path(scenes) if scenes is not None else Path(results) / "scenes") / sample_id


def find_scene(sample_id: str, results: str | Path = DEFAULT_RESULTS, scenes: str | Path | None = None) -> Path:
    """The viewer scene file of ``sample_id``; raises :class:`ViewError` where there is
    none (a failed sample, one not labelled yet, scenes not kept)."""
    from forcelabel.labelling.scene import FAILURE_FILE, SCENE_FILE, read_scene_failure

    folder = scene_dir(sample_id, results, scenes)
    if (folder / SCENE_FILE).is_file():
        return folder / SCENE_FILE
    failure = read_scene_failure(folder) if folder.is_dir() else None
    if failure is not None:
        labels = Path(results) / "labels" / "samples"
        raise ViewError(
            f"sample {sample_id} has no scene: it failed at stage {failure.stage} ({failure.reason}); "
            f"recorded in {folder / FAILURE_FILE} and in {labels} (failed_stage, failed_reason)"
        )
    if not folder.parent.is_dir():
        raise ViewError(f"sample {sample_id}: no scenes folder {folder.parent} "
                        "(label the dataset first, or pass --results)")
    raise ViewError(
        f"sample {sample_id} has no scene in {folder.parent} (not labelled yet, not in the manifest, "
        "or scenes not kept: shard.keep_scenes)"
    )


def reset_to_label(model: mujoco.MjModel, data: mujoco.MjData) -> int:
    """Reset ``data`` to the keyframe ``label`` and its warm start (where the scene
    holds one), then ``mj_forward``; return the keyframe's id. Raises
    :class:`ViewError` if the scene has no such keyframe (a scene not written by the
    label stage)."""
    from forcelabel.labelling.scene import VIEWER_KEY, VIEWER_WARMSTART

    key = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, VIEWER_KEY)
    if key < 0:
        raise ViewError(f"the scene has no keyframe '{VIEWER_KEY}' (not a scene written by the label stage)")
    mujoco.mj_resetDataKeyframe(model, data, key)
    numeric = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_NUMERIC, VIEWER_WARMSTART)
    if numeric >= 0 and model.numeric_size[numeric] == model.nv:
        adr = model.numeric_adr[numeric]
        data.qacc_warmstart[:] = model.numeric_data[adr : adr + model.nv]
    mujoco.mj_forward(model, data)
    return int(key)


def labelled_state(
    sample_id: str, results: str | Path = DEFAULT_RESULTS, scenes: str | Path | None = None
) -> LabelledState:
    """Find, compile and reset the viewer scene of ``sample_id`` (see the module docstring)."""
    path = find_scene(sample_id, results, scenes)
    try:
        model = mujoco.MjModel.from_xml_path(str(path))
    except ValueError as err:
        raise ViewError(f"sample {sample_id}: MuJoCo cannot read {path}: {str(err).splitlines()[0]}") from None
    data = mujoco.MjData(model)
    try:
        key = reset_to_label(model, data)
    except ViewError as err:
        raise ViewError(f"sample {sample_id}: {path}: {err}") from None
    return LabelledState(sample_id, path, model, data, key)


@dataclass(frozen=True)
class ViewSettings:
    """How the viewer opens on a sample: the free camera looking at ``lookat`` (3,) m,
    the object's centre of mass, from ``distance`` m at ``azimuth_deg`` (across the
    line from the hand to the object); the contact forces shown as
    arrows ``arrow_width_m`` wide, coloured ``arrow_rgba``, ``force_m_per_n`` m per N (the gallery's rule: the
    largest contact force is ``report.arrow_size_fraction`` of the object's size,
    ``size_m``) into the object's geoms ``object_geoms``, drawn ``object_alpha``
    opaque so that the arrows show through."""

    lookat: np.ndarray
    distance: float
    azimuth_deg: float
    force_m_per_n: float
    size_m: float
    arrow_width_m: float
    object_geoms: np.ndarray
    object_alpha: float
    arrow_rgba: tuple[float, float, float, float]


def view_settings(state: LabelledState, report: ReportSettings) -> ViewSettings:
    """The camera and force-arrow scale of ``state`` (pure; ``report``: the camera's
    distance, the arrows' scale, width and colour, the object's opacity). The
    object's size is the largest extent of its geoms' bounding boxes, as the
    gallery's is of its hulls."""
    from forcelabel.labelling.scene import index_scene
    from forcelabel.report.gallery import arrow_scale

    model, data = state.model, state.data
    index = index_scene(model)
    com = data.xipos[index.object_body].copy()
    geoms = np.flatnonzero(model.geom_bodyid == index.object_body)
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    corners = [data.geom_xpos[g] + (model.geom_aabb[g, :3] + signs * model.geom_aabb[g, 3:])
               @ data.geom_xmat[g].reshape(3, 3).T for g in geoms]
    corners = np.concatenate(corners) if corners else np.zeros((1, 3))
    size = float((corners.max(axis=0) - corners.min(axis=0)).max()) or 0.1
    hand, obj = set(index.hand_geoms.tolist()), set(geoms.tolist())
    forces, wrench = [], np.zeros(6)
    for c in range(data.ncon):
        con = data.contact[c]
        g1, g2 = int(con.geom[0]), int(con.geom[1])
        if con.efc_address >= 0 and ((g1 in hand and g2 in obj) or (g2 in hand and g1 in obj)):
            mujoco.mj_contactForce(model, data, c, wrench)
            forces.append(wrench[:3].copy())
    weight = model.body_subtreemass[index.object_body] * model.opt.gravity
    scale = arrow_scale(np.array(forces).reshape(-1, 3), weight, size, report)
    # look across the line from the hand to the object, as the gallery's panels do
    towards = com - data.geom_xpos[index.hand_geoms].mean(axis=0) if len(index.hand_geoms) else np.zeros(3)
    azimuth = math.degrees(math.atan2(towards[1], towards[0])) + 90.0 if np.hypot(*towards[:2]) > 0 else 90.0
    return ViewSettings(lookat=com, distance=float(report.view_distance_sizes) * size, azimuth_deg=azimuth,
                        force_m_per_n=scale.m_per_n, size_m=size, arrow_width_m=float(report.view_arrow_width_m),
                        object_geoms=geoms, object_alpha=float(report.view_object_alpha),
                        arrow_rgba=tuple(float(x) for x in report.view_arrow_rgba))


def describe(state: LabelledState) -> str:
    """One line: what :func:`launch` opens (scene, keyframe time, contacts)."""
    from forcelabel.labelling.scene import index_scene

    hand = index_scene(state.model).hand_geoms
    r = float(state.model.geom_solref[hand[0], 1]) if len(hand) else float("nan")
    return f"{state.scene}: keyframe 'label' at t = {state.data.time:.4g} s, damping ratio r = {r!r}"


def display_missing() -> str | None:
    """Why no window can open here (Linux with neither X11 nor Wayland), or None."""
    import os
    import sys

    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        return "no display (neither DISPLAY nor WAYLAND_DISPLAY is set)"
    return None


#: GLFW's key codes of the keys :func:`launch` reads.
KEY_SPACE, KEY_BACKSPACE = 32, 259


def launch(state: LabelledState, view: ViewSettings) -> None:  # pragma: no cover - needs a display
    """Open MuJoCo's viewer on ``state``, paused at the label frame, the camera and
    force arrows as ``view`` says; blocks until the window is closed. Space plays and
    pauses (in real time), Backspace returns to the label frame. Raises
    :class:`ViewError` without a display. (On macOS outside ``mjpython``, where
    MuJoCo has no passive viewer, it opens running.)"""
    import sys
    import time

    import mujoco.viewer

    missing = display_missing()
    if missing:
        raise ViewError(f"MuJoCo's viewer needs a display: {missing}; --print says what it would open")
    model, data = state.model, state.data
    # MuJoCo draws a force |f| map.force / meanmass long and forcewidth meansize wide
    model.vis.map.force = view.force_m_per_n * model.stat.meanmass
    model.vis.scale.forcewidth = view.arrow_width_m / model.stat.meansize
    model.vis.rgba.contactforce[:] = view.arrow_rgba
    # the object see-through, so that the arrows into it show (display only: no physics reads rgba)
    model.geom_rgba[view.object_geoms, 3] = view.object_alpha
    if sys.platform == "darwin" and getattr(mujoco.viewer, "_MJPYTHON", None) is None:
        mujoco.viewer.launch(model, data)
        return
    # the viewer's own Backspace resets to the scene's start in the sync after the key:
    # back to the label frame after that sync, and after the next one to be sure
    control = {"play": False, "reset": 0}

    def on_key(key: int) -> None:
        if key == KEY_SPACE:
            control["play"] = not control["play"]
        elif key == KEY_BACKSPACE:
            control["reset"] = 2

    with mujoco.viewer.launch_passive(model, data, key_callback=on_key) as viewer:
        with viewer.lock():
            viewer.cam.type = mujoco.mjtCamera.mjCAMERA_FREE
            viewer.cam.lookat[:] = view.lookat
            viewer.cam.distance = view.distance
            viewer.cam.azimuth = view.azimuth_deg
            viewer.cam.elevation = -20.0
            viewer.opt.flags[mujoco.mjtVisFlag.mjVIS_CONTACTFORCE] = True
        while viewer.is_running():
            start = time.perf_counter()
            viewer.sync()
            with viewer.lock():
                if control["reset"]:
                    reset_to_label(model, data)
                    control["reset"] -= 1
                    control["play"] = False
                elif control["play"]:
                    mujoco.mj_step(model, data)
            time.sleep(max(0.0, model.opt.timestep - (time.perf_counter() - start)))

"""``forcelabel view``: a labelled sample's scene in MuJoCo's viewer, at its label frame.

The label stage writes, per sample, ``<results>/scenes/<sample>/scene.xml`` (see
:func:`forcelabel.labelling.scene.write_viewer_scene`): the simulated scene with the
chosen damping ratio r in full precision, a keyframe ``label`` holding the state
of the label frame (time, qpos, qvel) and, beside it, that state's solver warm
start (the numeric ``forcelabel_label_warmstart``, (nv,); a keyframe has no place
for it). The pure part here (:func:`labelled_state`) finds that scene, compiles it
and resets its data to the keyframe with the warm start restored, so that
``mj_forward`` computes exactly the contacts and forces that were labelled (without
the warm start MuJoCo's solver ends up to 3e-6 N off on one demo sample in 40;
tests/test_view.py); :func:`launch` opens MuJoCo's viewer on
it (the only part that needs a display), where pressing play replays the rest of
the labelled run from there.

A sample that failed has a scene folder holding only its failure record
(``failure.json``); it has nothing to show, and :class:`ViewError` says why and
where the failure is recorded.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco

#: The results folder a run writes by default (config.yaml ``results``).
DEFAULT_RESULTS = "results"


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
        raise ViewError(f"sample {sample_id}: no scenes folder {folder.parent} (label the dataset first, or pass --results)")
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


def launch(state: LabelledState) -> None:  # pragma: no cover - needs a display
    """Open MuJoCo's viewer on ``state`` (blocks until the window is closed); it
    starts running from the label frame. Raises :class:`ViewError` without a display."""
    import mujoco.viewer

    missing = display_missing()
    if missing:
        raise ViewError(f"MuJoCo's viewer needs a display: {missing}; --print says what it would open")

    mujoco.viewer.launch(state.model, state.data)

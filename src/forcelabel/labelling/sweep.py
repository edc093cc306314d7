"""Stage 3 (rule ``sweep``, ``forcelabel sweep``): the coarse-to-fine damping-ratio
sweep (docs/method.md 4).

For each candidate damping ratio r the scene is reset, the hand held fixed and the
object set free for ``scene.duration_s`` (1 s, 1000 steps); its score is the
distance its centre of mass moved, |p_T - p_0|. The ``sweep.coarse.n`` (25) coarse
candidates are spread uniformly in log space, eq. (3); the ``sweep.fine.n`` (20)
fine ones linearly between the best coarse candidate's neighbours, eqs. (4)-(6). The
result is the fine candidate of least score with its whole trajectory.

The candidates of one stage run together in one ``mujoco.batch.Batch`` on one model
whose hand-geom ``solref`` differs per simulation: MuJoCo steps them on its own
thread pool, bit-identical to a plain ``mj_step`` loop at any thread count.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import mujoco
import numpy as np
from mujoco import batch

from forcelabel.config import SceneSettings, Settings, SweepFineSettings, SweepSettings
from forcelabel.labelling.scene import SceneIndex, n_steps

#: The state recorded after every step: everything ``mj_forward`` needs to
#: reproduce that step's contacts and forces exactly (qpos, qvel, warm start, ...).
STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION


def coarse_candidates(n: int, log_r_min: float, log_r_max: float) -> np.ndarray:
    """Eq. (3): n damping ratios (n,), uniform in natural-log space.

    r_i = exp((n - i)/(n - 1) log r_min + (i - 1)/(n - 1) log r_max), i = 1..n,
    where log r_min and log r_max are given (docs/method.md: -3 and 3).
    """
    return np.array(
        [
            math.exp((n - i) / (n - 1) * log_r_min + (i - 1) / (n - 1) * log_r_max)
            for i in range(1, n + 1)
        ]
    )


def fine_range(
    coarse: np.ndarray, i0: int, low_end_factor: float, high_end_factor: float
) -> tuple[float, float]:
    """Eqs. (5), (6): the fine interval around the best coarse candidate.

    ``i0`` is 0-based here (the appendix counts from 1): the neighbours
    ``coarse[i0 - 1]`` and ``coarse[i0 + 1]`` where they exist, else
    ``low_end_factor * coarse[i0]`` at the low end and ``high_end_factor *
    coarse[i0]`` at the high end.
    """
    n = len(coarse)
    r_min = coarse[i0 - 1] if i0 >= 1 else low_end_factor * coarse[i0]
    r_max = coarse[i0 + 1] if i0 <= n - 2 else high_end_factor * coarse[i0]
    return float(r_min), float(r_max)


def fine_candidates(n: int, r_min: float, r_max: float) -> np.ndarray:
    """Eq. (4): n damping ratios (n,), linear from r_min to r_max (both included).

    r'_i = (n - i)/(n - 1) r'_min + (i - 1)/(n - 1) r'_max, i = 1..n.
    """
    return np.array(
        [(n - i) / (n - 1) * r_min + (i - 1) / (n - 1) * r_max for i in range(1, n + 1)]
    )


def fine_stage(coarse_r: np.ndarray, coarse_score: np.ndarray, fine: SweepFineSettings) -> tuple[int, np.ndarray]:
    """The best coarse candidate's index i0 (least score, (N,) m) and the fine
    candidates (N',) around it (eqs. 4-6); (-1, empty) where every coarse candidate
    was unstable."""
    if not np.isfinite(coarse_score).any():
        return -1, np.array([])
    i0 = int(np.argmin(coarse_score))
    r_min, r_max = fine_range(coarse_r, i0, fine.low_end_factor, fine.high_end_factor)
    return i0, fine_candidates(fine.n, r_min, r_max)


@dataclass
class Rollouts:
    """Simulations of one set of candidates.

    dampratios: (n,). com: the object's centre of mass p_0..p_T, (n, T + 1, 3) m.
    quat: the object's orientation, (n, T + 1, 4). state: the integration state
    (``STATE_SPEC``) of every frame, (n, T + 1, nstate), frame 0 the initial state.
    unstable: (n,) bool, a simulation that raised MuJoCo warnings or went non-finite;
    reason: its cause ('' if stable).
    """

    dampratios: np.ndarray
    com: np.ndarray
    quat: np.ndarray
    state: np.ndarray
    unstable: np.ndarray
    reason: list[str]

    @property
    def scores(self) -> np.ndarray:
        """|p_T - p_0| (n,) m; +inf for an unstable simulation."""
        score = np.linalg.norm(self.com[:, -1] - self.com[:, 0], axis=1)
        return np.where(self.unstable, np.inf, score)


def _com_from_qpos(qpos: np.ndarray, ipos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre of mass (..., 3) and quaternion (..., 4) from free-joint qpos (..., 7)."""
    pos, quat = qpos[..., :3], qpos[..., 3:7]
    w, v = quat[..., :1], quat[..., 1:]
    # rotate ipos by quat: v' = ipos + 2 w (v x ipos) + 2 v x (v x ipos)
    t = 2.0 * np.cross(v, np.broadcast_to(ipos, v.shape))
    return pos + ipos + w * t + np.cross(v, t), quat


def set_dampratio(model: mujoco.MjModel, index: SceneIndex, dampratio: float) -> None:
    """Write the damping ratio r into the hand geoms' solref of ``model``."""
    model.geom_solref[index.hand_geoms, 1] = dampratio


def batch_order(dampratios: np.ndarray) -> np.ndarray:
    """The order (n,) in which :func:`simulate` hands candidates to its threads: the
    greatest damping ratio first. A firmer grip keeps the object among the hand's
    contacts for the whole second, the costliest simulations, while the least r throws
    it clear in a few steps (the demo's power grasps: 5 ms to 0.4 s a candidate). The
    long ones first leave no thread alone with a long one at the end of the batch."""
    return np.argsort(-np.asarray(dampratios, dtype=np.float64), kind="stable")


def simulate(
    model: mujoco.MjModel,
    index: SceneIndex,
    dampratios: np.ndarray,
    nstep: int,
    nthread: int = 1,
) -> Rollouts:
    """Simulate every damping ratio of ``dampratios`` for ``nstep`` steps, in parallel.

    Each simulation starts from the model's reset state, hand fixed, object free.
    They are handed to the threads greatest r first (:func:`batch_order`); the
    results come back in the order of ``dampratios``.
    """
    dampratios = np.asarray(dampratios, dtype=np.float64)
    n = len(dampratios)
    order = batch_order(dampratios)
    sims = batch.Batch(model, n, nthread=nthread)
    solref = sims.expand("geom_solref")
    solref[:, index.hand_geoms, 1] = dampratios[order, None]
    sims.reset()
    qadr = index.free_qpos
    # the integration state starts with time, then qpos (mjtState's bit order)
    state_adr = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_TIME)
    state = np.empty((n, nstep + 1, mujoco.mj_stateSize(model, STATE_SPEC)))
    state[order, 0] = sims.state
    rec = np.empty_like(state[:, 1:])
    failed_msg = [""] * n
    try:
        sims.rollout(nstep, record=(STATE_SPEC,), out={STATE_SPEC: rec})
    except batch.SimulationError as err:
        # the simulations that raised are marked below; the others ran to the end
        for i in err.ids:
            failed_msg[int(order[int(i)])] = sims.error(int(i)) or str(err)
    state[order, 1:] = rec
    qpos = state[:, :, state_adr + qadr : state_adr + qadr + 7]
    com, quat = _com_from_qpos(qpos, model.body_ipos[index.object_body])
    warn = np.empty(sims.warning.shape[:2], dtype=sims.warning.dtype)
    warn[order] = sims.warning[:, :, 0]
    reason = []
    unstable = np.zeros(n, dtype=bool)
    for i in range(n):
        msg = failed_msg[i]
        if not msg and warn[i].any():
            names = [mujoco.mjtWarning(k).name for k in np.flatnonzero(warn[i])]
            msg = "MuJoCo warned " + ", ".join(names)
        if not msg and not np.isfinite(state[i]).all():
            msg = "the state became non-finite"
        unstable[i] = bool(msg)
        reason.append(msg)
    return Rollouts(dampratios, com, quat, state, unstable, reason)


def simulate_plain(
    model: mujoco.MjModel,
    index: SceneIndex,
    dampratios: np.ndarray,
    nstep: int,
) -> Rollouts:
    """The plain way, as the method's authors' code does it: for each candidate a
    reset and a Python loop of ``mj_step``. The reference that :func:`simulate` must
    equal bit for bit (and the baseline of ``bench/label_speed.py``)."""
    dampratios = np.asarray(dampratios, dtype=np.float64)
    data = mujoco.MjData(model)
    nstate = mujoco.mj_stateSize(model, STATE_SPEC)
    n = len(dampratios)
    state = np.empty((n, nstep + 1, nstate))
    saved = model.geom_solref[index.hand_geoms, 1].copy()
    reason = [""] * n
    try:
        for k, r in enumerate(dampratios):
            set_dampratio(model, index, r)
            mujoco.mj_resetData(model, data)
            mujoco.mj_forward(model, data)
            mujoco.mj_getState(model, data, state[k, 0], STATE_SPEC)
            for t in range(1, nstep + 1):
                if not reason[k]:
                    mujoco.mj_step(model, data)
                    warned = [w for w in range(len(data.warning)) if data.warning[w].number]
                    if warned:
                        reason[k] = "MuJoCo warned " + ", ".join(mujoco.mjtWarning(w).name for w in warned)
                mujoco.mj_getState(model, data, state[k, t], STATE_SPEC)
    finally:
        model.geom_solref[index.hand_geoms, 1] = saved
    adr = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_TIME) + index.free_qpos
    com, quat = _com_from_qpos(state[:, :, adr : adr + 7], model.body_ipos[index.object_body])
    unstable = np.array([bool(r) for r in reason])
    return Rollouts(dampratios, com, quat, state, unstable, reason)


@dataclass
class SweepResult:
    """The coarse and fine candidates, their scores (m), and the chosen simulation.

    coarse_r (N,), coarse_score (N,), fine_r (N',), fine_score (N',); best_coarse
    and best_fine index them; dampratio is the chosen r; com (T + 1, 3), quat
    (T + 1, 4) and state (T + 1, nstate) are its trajectory.
    """

    coarse_r: np.ndarray
    coarse_score: np.ndarray
    fine_r: np.ndarray
    fine_score: np.ndarray
    best_coarse: int
    best_fine: int
    dampratio: float
    com: np.ndarray
    quat: np.ndarray
    state: np.ndarray
    unstable_reason: str


def sweep_dampratio(
    model: mujoco.MjModel, index: SceneIndex, sweep: SweepSettings, scene: SceneSettings, nthread: int = 1,
    plain: bool = False,
) -> SweepResult:
    """The coarse then fine sweep of docs/method.md 4 on one scene: the candidates of
    ``sweep``, each simulated for :func:`~forcelabel.labelling.scene.n_steps` of
    ``scene``.

    If every coarse candidate is unstable the result's ``unstable_reason`` says why
    and ``dampratio`` is NaN; the caller records the sample as failed. ``plain``: the
    candidates run by :func:`simulate_plain` (the authors' way, the reference of the
    tests and the benchmark) instead of :func:`simulate`.
    """
    def rollouts(dampratios: np.ndarray) -> Rollouts:
        if plain:
            return simulate_plain(model, index, dampratios, nstep)
        return simulate(model, index, dampratios, nstep, nthread)

    nstep = n_steps(scene)
    coarse_r = coarse_candidates(sweep.coarse.n, sweep.coarse.log_r_min, sweep.coarse.log_r_max)
    coarse = rollouts(coarse_r)
    coarse_score = coarse.scores
    i0, fine_r = fine_stage(coarse_r, coarse_score, sweep.fine)
    if i0 < 0:
        reasons = sorted({r for r in coarse.reason if r})
        return SweepResult(
            coarse_r, coarse_score, fine_r, np.array([]), -1, -1, math.nan,
            coarse.com[0], coarse.quat[0], coarse.state[0],
            "every coarse candidate went unstable: " + "; ".join(reasons),
        )
    fine = rollouts(fine_r)
    fine_score = fine.scores
    if not np.isfinite(fine_score).any():
        reasons = sorted({r for r in fine.reason if r})
        return SweepResult(
            coarse_r, coarse_score, fine_r, fine_score, i0, -1, math.nan,
            fine.com[0], fine.quat[0], fine.state[0],
            "every fine candidate went unstable: " + "; ".join(reasons),
        )
    j0 = int(np.argmin(fine_score))
    return SweepResult(
        coarse_r, coarse_score, fine_r, fine_score, i0, j0, float(fine_r[j0]),
        fine.com[j0], fine.quat[j0], fine.state[j0], "",
    )


def sweep_arrays(result: SweepResult) -> dict[str, np.ndarray]:
    """The arrays of a sweep result, as written to the stage's ``.npz``."""
    return {
        "coarse_dampratios": result.coarse_r,
        "coarse_displacements": result.coarse_score,
        "fine_dampratios": result.fine_r,
        "fine_displacements": result.fine_score,
        "best_coarse": np.array(result.best_coarse),
        "best_fine": np.array(result.best_fine),
        "dampratio": np.array(result.dampratio),
        "com": result.com,
        "quat": result.quat,
        "state": result.state,
    }


def run_sweep(scene_dir, out_path, settings: Settings, nthread: int = 1, model: mujoco.MjModel | None = None,
              sweeper: Callable[[mujoco.MjModel, SceneIndex], SweepResult] | None = None) -> None:
    """Edge of the stage: sweep the scene in ``scene_dir`` (``settings.sweep``,
    ``settings.scene``), write ``out_path`` (.npz).

    A scene folder holding a failure record passes it on; a sweep whose every
    candidate went unstable is recorded as a failure of this stage. ``model``: the
    scene's model as :func:`forcelabel.labelling.scene.load_model` compiled it, when the caller
    holds it already (``forcelabel label-shard``); otherwise it is loaded.
    ``sweeper``: what makes the result instead of :func:`sweep_dampratio` (the warp
    backend's, :func:`forcelabel.labelling.sweep_warp.sweeper`).
    """
    import logging

    from forcelabel.failures import Failure, write_failure
    from forcelabel.files import save_npz
    from forcelabel.labelling.scene import index_scene, load_model, read_scene_failure

    log = logging.getLogger(__name__)
    failure = read_scene_failure(scene_dir)
    if failure is not None:
        write_failure(out_path, failure)
        return
    if model is None:
        model = load_model(scene_dir)
    index = index_scene(model)
    if sweeper is not None:
        result = sweeper(model, index)
    else:
        result = sweep_dampratio(model, index, settings.sweep, settings.scene, nthread=nthread)
    if result.unstable_reason:
        log.error("%s: simulation unstable: %s", scene_dir, result.unstable_reason)
        write_failure(out_path, Failure("sweep", result.unstable_reason))
        return
    log.info(
        "%s: r = %.4g, displacement %.4g m (coarse best %d, fine best %d)",
        scene_dir, result.dampratio, result.fine_score[result.best_fine],
        result.best_coarse, result.best_fine,
    )
    save_npz(out_path, **sweep_arrays(result))

"""Stage 3 on a GPU (``sweep.backend: warp``): the damping-ratio search of many samples
at once on MuJoCo Warp, the chosen r of each simulated again on the CPU (docs/scaling.md).

The search. K samples' sweep scenes (``sweep.warp.tile_samples``) are put side by side
in one model, each in its own tile of a square grid ``sweep.warp.tile_gap_m`` apart
(the objects fall along -z, so no two samples' bodies meet; a tile's geoms collide
only with geoms of their own colour, so even an object thrown out of its tile meets
no neighbour's). Each Warp world holds every tile and simulates one candidate damping
ratio: the coarse stage's candidates (eq. 3) first, the same in every tile, then each
sample's own fine candidates (eqs. 4-6) through a per-world, per-geom ``geom_solref``.
A world's constraints are solved together: where one tile's forces blow up past what
float32 holds, the other tiles' scores of that world are simulated again on the CPU.
Each candidate's score is |p_T - p_0|, as on the CPU; a sample one of whose contact
forces went NaN or beyond MuJoCo's limit (mjMAXVAL; where the CPU warns of a bad
acceleration) is unstable there (+inf).

The label. Warp steps in float32, so it only searches: the ``sweep.warp.cpu_candidates``
fine candidates it scored best for a sample are simulated once more by
:func:`forcelabel.labelling.sweep.simulate` (float64, the CPU path's own code), and the
least displaced of them makes the label. Where the search and the CPU agree on r the
label is the CPU pipeline's label, bit for bit; the sweep's candidate scores in it are
Warp's. A chosen r that the CPU finds unstable, or
a sample whose every candidate went unstable on Warp, is swept on the CPU instead.

MuJoCo Warp is an optional install (``pip install -r environment-warp.txt``);
:func:`require_warp` says so in one line where it is missing.
"""

from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Sequence

import mujoco
import numpy as np

from forcelabel.config import SceneSettings, Settings, SweepSettings
from forcelabel.labelling.scene import (
    HAND_GEOM_PREFIX,
    OBJECT_BODY,
    SCENE_FILE,
    SceneIndex,
    index_scene,
    load_model,
    n_steps,
)
from forcelabel.labelling.sweep import (
    SweepResult,
    _com_from_qpos,
    coarse_candidates,
    fine_stage,
    simulate,
    sweep_dampratio,
)

log = logging.getLogger(__name__)

#: The install that brings MuJoCo Warp (a file beside ``environment.txt``).
WARP_REQUIREMENTS = "environment-warp.txt"
#: Collision colours: a tile's geoms collide with geoms of the same colour only
#: (contype = conaffinity = one bit); colours repeat every COLOURS_X tiles along x and
#: COLOURS_Y along y, so two tiles of one colour are at least 5 tiles apart.
COLOURS_X, COLOURS_Y = 6, 5


#: The trajectory of a search's result, which the CPU simulates afterwards (:func:`label_trajectory`).
NO_TRAJECTORY = np.zeros((0, 0))


class WarpMissing(RuntimeError):
    """``sweep.backend: warp`` asked for, and MuJoCo Warp not installed."""


def require_warp():
    """The modules ``(warp, mujoco_warp)``, or :class:`WarpMissing` with the install line."""
    try:
        import mujoco_warp
        import warp
    except ImportError as err:
        raise WarpMissing(
            f"sweep.backend: warp needs MuJoCo Warp, which is not installed ({err.name} is missing): "
            f"pip install -r {WARP_REQUIREMENTS}"
        ) from None
    warp.config.log_level = warp.LOG_WARNING  # not a line for each kernel module loaded
    return warp, mujoco_warp


@dataclass(frozen=True)
class Tile:
    """One sample's place in a tiled model: its hand geoms (h,) and object body ids,
    its free joint's qpos address, its object's body-frame centre of mass (3,) m,
    and its tile's offset (3,) m from the sample's own frame."""

    hand_geoms: np.ndarray
    object_body: int
    free_qpos: int
    ipos: np.ndarray
    offset: np.ndarray


def tile_offsets(extents_m: np.ndarray, gap_m: float) -> np.ndarray:
    """Offsets (K, 3) m of K tiles on a square grid in the xy plane, centred on the
    origin (float32 resolves a position 1 m out to 0.06 um, 30 m out to 2 um): cells as
    wide as the largest scene's xy extent (``extents_m`` (K, 2) m) plus ``gap_m``."""
    k = len(extents_m)
    side = math.ceil(math.sqrt(k))
    cell = float(np.max(extents_m)) + gap_m
    i = np.arange(k)
    centre = (side - 1) / 2
    return np.stack([(i % side - centre) * cell, (i // side - centre) * cell, np.zeros(k)], axis=1)


def tile_scenes(scene_dirs: Sequence[str | Path], gap_m: float) -> tuple[mujoco.MjModel, list[Tile]]:
    """One model of the sweep scenes ``scene_dirs`` (each ``scene.xml``), side by side.

    Each scene is attached under the prefix ``t<k>/`` at its tile's offset
    (:func:`tile_offsets`); the first scene's options (time step, gravity) are the
    model's. Returns the compiled model and each sample's :class:`Tile`.
    """
    specs = [mujoco.MjSpec.from_file(str(Path(d) / SCENE_FILE)) for d in scene_dirs]
    extents = []
    for spec in specs:
        model = spec.compile()
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        lo = np.min(data.geom_xpos - model.geom_rbound[:, None], axis=0)
        hi = np.max(data.geom_xpos + model.geom_rbound[:, None], axis=0)
        extents.append((hi - lo)[:2])
    offsets = tile_offsets(np.array(extents), gap_m)
    parent = mujoco.MjSpec()
    parent.modelname = "forcelabel_tiles"
    parent.option.timestep = specs[0].option.timestep
    parent.option.gravity = specs[0].option.gravity
    side = math.ceil(math.sqrt(len(specs)))
    for k, spec in enumerate(specs):
        colour = 1 << ((k % side) % COLOURS_X + COLOURS_X * ((k // side) % COLOURS_Y))
        for geom in spec.geoms:
            geom.contype = colour
            geom.conaffinity = colour
        frame = parent.worldbody.add_frame(pos=offsets[k].tolist())
        parent.attach(spec, frame=frame, prefix=f"t{k}/")
    model = parent.compile()
    tiles = []
    for k in range(len(specs)):
        prefix = f"t{k}/"
        hand = [g for g in range(model.ngeom)
                if (mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or "").startswith(prefix + HAND_GEOM_PREFIX)]
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, prefix + OBJECT_BODY)
        tiles.append(Tile(
            hand_geoms=np.asarray(hand, dtype=np.int64),
            object_body=int(body),
            free_qpos=int(model.jnt_qposadr[model.body_jntadr[body]]),
            ipos=model.body_ipos[body].copy(),
            offset=offsets[k],
        ))
    return model, tiles


@functools.lru_cache(maxsize=1)
def _bad_force_kernel():
    """A Warp kernel that marks each (world, tile) one of whose contacts' constraint
    forces or reference accelerations went NaN or beyond ``limit``. Float32 cannot
    carry the stiffness of a tiny damping ratio: where MuJoCo on the CPU warns of a bad
    acceleration (mjWARN_BADQACC), Warp can end with forces of 1e12 N and an object
    that does not move (a score of 0), or with no force at all; this is the test that
    finds both."""
    warp, _ = require_warp()

    @warp.kernel
    def mark_bad_force(nacon: warp.array(dtype=int), worldid: warp.array(dtype=int),
                       geom: warp.array(dtype=warp.vec2i), efc_address: warp.array2d(dtype=int),
                       dim: warp.array(dtype=int), force: warp.array2d(dtype=float),
                       aref: warp.array2d(dtype=float),
                       tile_of_geom: warp.array(dtype=int), limit: float, bad: warp.array2d(dtype=int)):
        c = warp.tid()
        if c >= nacon[0]:
            return
        world = worldid[c]
        tile = tile_of_geom[geom[c][0]]
        if tile < 0:
            tile = tile_of_geom[geom[c][1]]
        for j in range(2 * (dim[c] - 1)):
            adr = efc_address[c, j]
            if adr >= 0:
                f = force[world, adr]
                a = aref[world, adr]
                if warp.isnan(f) or warp.abs(f) > limit or warp.isnan(a) or warp.abs(a) > limit:
                    bad[world, tile] = 1

    return mark_bad_force


@functools.lru_cache(maxsize=1)
def _peak_kernel():
    """A Warp kernel that keeps, on the device, the most contacts of all worlds
    (``peak[0]``) and constraint rows of one world (``peak[1]``) seen: the step loop
    then reads them once, not the device's counters every few steps."""
    warp, _ = require_warp()

    @warp.kernel
    def track_peaks(nacon: warp.array(dtype=int), nefc: warp.array(dtype=int), peak: warp.array(dtype=int)):
        world = warp.tid()
        warp.atomic_max(peak, 1, nefc[world])
        if world == 0:
            warp.atomic_max(peak, 0, nacon[0])

    return track_peaks


def warp_device(settings_device: str | None) -> str:
    """The Warp device to run on: ``settings_device`` (``sweep.warp.device``) where
    given, else the first GPU where Warp sees one, else its CPU."""
    warp, _ = require_warp()
    if settings_device:
        return settings_device
    return "cuda:0" if warp.get_cuda_device_count() > 0 else "cpu"


class TiledSimulator:
    """The tiled model on a Warp device, ready to simulate one set of candidates a tile.

    ``contacts_per_sample``: contact capacity per sample and world; a rollout that
    needs more raises (so that no contact is silently dropped)."""

    def __init__(self, model: mujoco.MjModel, tiles: list[Tile], nworld: int, contacts_per_sample: int,
                 device: str):
        warp, mjw = require_warp()
        self.warp, self.mjw = warp, mjw
        self.model, self.tiles, self.nworld, self.device = model, tiles, nworld, device
        self.naconmax = nworld * len(tiles) * contacts_per_sample
        # a pyramidal contact of condim c has 2 (c - 1) rows
        rows = 2 * (int(np.max(model.geom_condim)) - 1)
        self.njmax = len(tiles) * contacts_per_sample * rows
        with warp.ScopedDevice(device):
            self.m = mjw.put_model(model, batch_sizes={"geom_solref": nworld})
            data = mujoco.MjData(model)
            self.d = mjw.put_data(model, data, nworld=nworld, naconmax=self.naconmax, njmax=self.njmax)
        self.mark_bad_force = _bad_force_kernel()
        self.track_peaks = _peak_kernel()
        tile_of_geom = np.full(model.ngeom, -1, dtype=np.int32)
        for k, tile in enumerate(tiles):
            tile_of_geom[tile.hand_geoms] = k
            first = model.body_geomadr[tile.object_body]
            tile_of_geom[first : first + model.body_geomnum[tile.object_body]] = k
        with warp.ScopedDevice(device):
            self.tile_of_geom = warp.array(tile_of_geom, dtype=int)

    def rollout(self, dampratios: np.ndarray, nstep: int) -> tuple[np.ndarray, np.ndarray]:
        """Scores |p_T - p_0| (K, nworld) m of every tile's sample at ``dampratios``
        (K, nworld): tile k in world w has its hand geoms' damping ratio
        ``dampratios[k, w]``; +inf where one of its contacts' forces or reference
        accelerations went NaN or beyond
        MuJoCo's ``mjMAXVAL`` at any step (:func:`_bad_force_kernel`) or its state
        went non-finite; and which other scores (K, nworld) bool are suspect: a world's
        constraints are solved together, so forces beyond the limit in one tile can
        stop the solver for every tile of that world."""
        warp, mjw = self.warp, self.mjw
        solref = np.repeat(self.model.geom_solref[None].astype(np.float32), self.nworld, axis=0)
        for k, tile in enumerate(self.tiles):
            solref[:, tile.hand_geoms, 1] = dampratios[k][:, None]
        with warp.ScopedDevice(self.device):
            self.m.geom_solref = warp.array(solref, dtype=warp.vec2)
            mjw.reset_data(self.m, self.d)
            mjw.forward(self.m, self.d)
            q0 = self.d.qpos.numpy().astype(np.float64)
            bad = warp.zeros((self.nworld, len(self.tiles)), dtype=int)
            contact = self.d.contact
            peak = warp.zeros(2, dtype=int)
            for _ in range(nstep):
                mjw.step(self.m, self.d)
                warp.launch(self.mark_bad_force, dim=self.naconmax, outputs=[bad],
                            inputs=[self.d.nacon, contact.worldid, contact.geom, contact.efc_address, contact.dim,
                                    self.d.efc.force, self.d.efc.aref, self.tile_of_geom, float(mujoco.mjMAXVAL)])
                warp.launch(self.track_peaks, dim=self.nworld, inputs=[self.d.nacon, self.d.nefc], outputs=[peak])
            q1 = self.d.qpos.numpy().astype(np.float64)
            bad = bad.numpy().astype(bool)
            peak_con, peak_efc = (int(v) for v in peak.numpy())
        if peak_con > self.naconmax or peak_efc > self.njmax:
            raise RuntimeError(
                f"MuJoCo Warp ran out of contact room ({peak_con} contacts of {self.naconmax}, "
                f"{peak_efc} constraint rows of {self.njmax}): raise sweep.warp.contacts_per_sample"
            )
        scores = np.empty((len(self.tiles), self.nworld))
        for k, tile in enumerate(self.tiles):
            sl = slice(tile.free_qpos, tile.free_qpos + 7)
            c0, _ = _com_from_qpos(q0[:, sl], tile.ipos)
            c1, _ = _com_from_qpos(q1[:, sl], tile.ipos)
            score = np.linalg.norm(c1 - c0, axis=1)
            unstable = bad[:, k] | ~np.isfinite(score)
            scores[k] = np.where(unstable, np.inf, score)
        suspect = bad.any(axis=1)[None, :] & ~bad.T
        return scores, suspect


def search_tiles(model: mujoco.MjModel, tiles: list[Tile], sweep: SweepSettings, scene: SceneSettings,
                 scene_dirs: Sequence[str | Path], device: str | None = None) -> list[SweepResult]:
    """The coarse-to-fine search of docs/method.md 4 for every tile of ``model`` on
    MuJoCo Warp (``device``: a Warp device name; None: ``sweep.warp.device``, then the
    GPU where there is one, else the CPU). ``scene_dirs``: each tile's own scene, where
    a score that another tile's blow-up made suspect is simulated again on the CPU.

    Each result is a :class:`~forcelabel.labelling.sweep.SweepResult` whose trajectory
    (``com``, ``quat``, ``state``) is :data:`NO_TRAJECTORY`: the CPU makes it
    (:func:`label_trajectory`)."""
    nstep = n_steps(scene)
    k = len(tiles)
    nworld = max(sweep.coarse.n, sweep.fine.n)
    sim = TiledSimulator(model, tiles, nworld, sweep.warp.contacts_per_sample,
                         warp_device(device or sweep.warp.device))

    def scores(r: np.ndarray) -> np.ndarray:
        out, suspect = sim.rollout(r, nstep)
        for i in np.flatnonzero(suspect.any(axis=1)):
            own = load_model(scene_dirs[i])
            worlds = np.flatnonzero(suspect[i])
            out[i, worlds] = simulate(own, index_scene(own), r[i, worlds], nstep).scores
        return out

    coarse_r = coarse_candidates(sweep.coarse.n, sweep.coarse.log_r_min, sweep.coarse.log_r_max)
    r = np.ones((k, nworld))
    r[:, : sweep.coarse.n] = coarse_r
    coarse_score = scores(r)[:, : sweep.coarse.n]
    best_coarse, fine_r = zip(*(fine_stage(coarse_r, coarse_score[i], sweep.fine) for i in range(k)))
    r = np.ones((k, nworld))
    for i in range(k):
        r[i, : len(fine_r[i])] = fine_r[i]
    fine_score = scores(r)[:, : sweep.fine.n]
    out = []
    for i in range(k):
        untried = len(fine_r[i]) == 0
        finite = np.isfinite(fine_score[i]).any() and not untried
        j0 = int(np.argmin(fine_score[i])) if finite else -1
        out.append(SweepResult(
            coarse_r, coarse_score[i], fine_r[i], np.array([]) if untried else fine_score[i], best_coarse[i], j0,
            float(fine_r[i][j0]) if finite else math.nan, NO_TRAJECTORY, NO_TRAJECTORY, NO_TRAJECTORY,
            "" if finite else f"every {'coarse' if untried else 'fine'} candidate went unstable on MuJoCo Warp",
        ))
    return out


def label_trajectory(model: mujoco.MjModel, index: SceneIndex, found: SweepResult, sweep: SweepSettings,
                     scene: SceneSettings, nthread: int = 1) -> tuple[SweepResult, str]:
    """The sweep result of one sample from its Warp search: the ``sweep.warp.cpu_candidates``
    fine candidates Warp scored best simulated on the CPU (float64), the least
    displaced of them chosen, the search's candidates and (Warp's) scores beside it;
    or, where the search found no stable r or the CPU finds each of them unstable, the
    CPU's own sweep. Returns the result and how it was made (``warp`` or the
    fallback's cause)."""
    if math.isnan(found.dampratio):
        return sweep_dampratio(model, index, sweep, scene, nthread=nthread), "every Warp candidate unstable"
    finite = np.flatnonzero(np.isfinite(found.fine_score))
    best = finite[np.argsort(found.fine_score[finite], kind="stable")][: sweep.warp.cpu_candidates]
    rollouts = simulate(model, index, found.fine_r[best], n_steps(scene), nthread=nthread)
    scores = rollouts.scores
    if not np.isfinite(scores).any():
        reasons = "; ".join(sorted({r for r in rollouts.reason if r}))
        return sweep_dampratio(model, index, sweep, scene, nthread=nthread), f"the CPU: {reasons}"
    k = int(np.argmin(scores))
    result = replace(found, best_fine=int(best[k]), dampratio=float(found.fine_r[best[k]]),
                     com=rollouts.com[k], quat=rollouts.quat[k], state=rollouts.state[k])
    return result, "warp"


def sweeper(scene_dir: str | Path, settings: Settings, found: SweepResult | None = None, nthread: int = 1):
    """What :func:`forcelabel.labelling.sweep.run_sweep` calls to make the sweep result of
    ``scene_dir`` on the warp backend: :func:`label_trajectory` of ``found`` (the
    scene's search, when the caller searched many at once; else searched here)."""

    def sweep(model: mujoco.MjModel, index: SceneIndex) -> SweepResult:
        search = found if found is not None else search_scenes([scene_dir], settings)[0]
        result, how = label_trajectory(model, index, search, settings.sweep, settings.scene, nthread=nthread)
        if how != "warp":
            log.warning("%s: swept on the CPU instead (%s)", scene_dir, how)
        return result

    return sweep


def geom_pairs(ngeom: int) -> int:
    """The geom pairs MuJoCo Warp lists as it builds a model of ``ngeom`` geoms (every
    pair, before it filters them by contype and conaffinity)."""
    return ngeom * (ngeom - 1) // 2


def scene_geoms(scene_dirs: Sequence[str | Path]) -> list[int]:
    """The geom count of each sweep scene (``scene.xml``), from its spec: no compile."""
    return [len(mujoco.MjSpec.from_file(str(Path(d) / SCENE_FILE)).geoms) for d in scene_dirs]


def tile_groups(ngeoms: Sequence[int], per_tile: int, max_pairs: int) -> list[range]:
    """Consecutive groups of samples, one tiled model each: at most ``per_tile`` samples
    (``sweep.warp.tile_samples``), and fewer where their geoms (``ngeoms``, a sample's
    geom count) would make more than ``max_pairs`` (``sweep.warp.max_geom_pairs``)
    :func:`geom_pairs`. A sample beyond ``max_pairs`` alone is a group alone."""
    groups: list[range] = []
    start, n = 0, 0
    for i, count in enumerate(ngeoms):
        grown = n + int(count)
        if i > start and (i - start == per_tile or geom_pairs(grown) > max_pairs):
            groups.append(range(start, i))
            start, grown = i, int(count)
        n = grown
    if len(ngeoms):
        groups.append(range(start, len(ngeoms)))
    return groups


def search_scenes(scene_dirs: Sequence[str | Path], settings: Settings) -> list[SweepResult]:
    """:func:`search_tiles` over ``scene_dirs`` in tiles of :func:`tile_groups`."""
    warp = settings.sweep.warp
    ngeoms = scene_geoms(scene_dirs)
    out: list[SweepResult] = []
    for group in tile_groups(ngeoms, warp.tile_samples, warp.max_geom_pairs):
        chunk = [scene_dirs[i] for i in group]
        model, tiles = tile_scenes(chunk, warp.tile_gap_m)
        out.extend(search_tiles(model, tiles, settings.sweep, settings.scene, chunk))
        log.info("Warp searched %d of %d samples (a tile of %d, %d geoms)", group.stop, len(scene_dirs),
                 len(chunk), model.ngeom)
    return out


__all__ = [
    "Tile",
    "TiledSimulator",
    "WarpMissing",
    "geom_pairs",
    "label_trajectory",
    "require_warp",
    "scene_geoms",
    "search_scenes",
    "search_tiles",
    "sweeper",
    "tile_groups",
    "tile_offsets",
    "tile_scenes",
    "warp_device",
]

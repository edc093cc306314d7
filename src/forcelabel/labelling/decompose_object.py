"""Stage 1, the object (rule ``decompose_object``, ``forcelabel decompose-object``):
CoACD's convex hulls of an object mesh (docs/method.md 2), through a cache.

CoACD runs once per distinct object mesh *content*, in a child process with a time
limit in CPU seconds (:mod:`forcelabel.labelling.coacd_run`), again at finer
thresholds while its hulls depart from the mesh by more than
``decompose.object.accuracy.max_error_m`` (:func:`decompose_to_accuracy`); the
hulls' error is recorded with them. The mesh is read with
its coinciding vertices merged, and refused above ``decompose.object.max_faces``
(:func:`object_mesh_for_coacd`). Results are cached by content and by the CoACD
parameters that change the result, each key made under a lock of its own and each
entry checked against the sha256 it holds (:func:`run_decompose_object`). The
object of a left-hand sample is decomposed unmirrored (one cache entry per
content); the scene builder mirrors its hulls and its pose.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from forcelabel.config import DecomposeObjectSettings, Settings
from forcelabel.failures import Failure, StageFailure, write_failure
from forcelabel.files import file_lock, remove_stale_temporaries, write_bytes_atomic
from forcelabel.labelling.coacd_run import coacd_params, coacd_thresholds, decompose_object_isolated
from forcelabel.labelling.hull_error import HullError, hull_error
from forcelabel.labelling.hull_file import read_cache_entry, save_hulls
from forcelabel.labelling.hulls import Hull
from forcelabel.meshes import MeshError, object_key, open_edges, read_checked_mesh

log = logging.getLogger(__name__)


#: How an object mesh is read before CoACD (part of the cache key: a change of it
#: redoes the hulls): vertices merged (:func:`forcelabel.meshes.read_mesh`).
OBJECT_READER = "merged-vertices"


def object_mesh_for_coacd(
    mesh_path: str | Path, max_faces: int | None = None, min_thickness_m: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The object mesh as CoACD gets it: read with its coinciding vertices merged
    (:data:`OBJECT_READER`), checked (:func:`forcelabel.meshes.read_checked_mesh`),
    and refused when it has more than ``max_faces`` faces or is flat (thinner than
    ``min_thickness_m``: :func:`forcelabel.meshes.flat_problem`); a mesh that is not closed
    is logged as a warning (CoACD then rebuilds its surface first, which costs
    minutes and gives more, coarser hulls).

    Raises :class:`StageFailure` (stage ``decompose_object``).
    """
    mesh_path = Path(mesh_path)
    try:
        vertices, faces = read_checked_mesh(mesh_path, merge=True, min_thickness_m=min_thickness_m)
    except MeshError as err:
        raise StageFailure("decompose_object", str(err)) from None
    if max_faces is not None and len(faces) > max_faces:
        raise StageFailure(
            "decompose_object",
            f"the mesh has {len(faces)} faces, more than decompose.object.max_faces = {max_faces}: "
            f"simplify it first (for example trimesh's simplify_quadric_decimation, or MeshLab) "
            f"or raise the limit: {mesh_path}",
        )
    n_open = open_edges(faces)
    if n_open:
        log.warning(
            "object %s is not a closed surface (%d open edges after merging its vertices): CoACD "
            "rebuilds its surface first, which can take minutes and gives more, coarser hulls; "
            "close its holes for faster, truer hulls", mesh_path, n_open,
        )
    return vertices, faces


def cache_key(mesh_path: str | Path, obj: DecomposeObjectSettings) -> str:
    """``<content key>-<params key>`` of a mesh's hulls under the ``decompose.object``
    settings ``obj``: the mesh content, and the CoACD arguments and version and how
    the mesh is read (:data:`OBJECT_READER`).

    ``timeout_s``, ``wall_timeout_s``, ``max_faces`` and ``cache`` do not change the
    result and are not part of it; the accuracy the hulls must meet
    (``decompose.object.accuracy``) is.
    """
    from importlib.metadata import version

    blob = json.dumps(
        {"coacd": version("coacd"), "params": coacd_params(obj), "reader": OBJECT_READER,
         "accuracy": obj.accuracy.as_dict()}, sort_keys=True
    )
    return f"{object_key(mesh_path)}-{hashlib.sha256(blob.encode()).hexdigest()[:12]}"


@dataclass(frozen=True)
class ObjectResult:
    """What :func:`run_decompose_object` did: key, hull count, cache hit, failure, time."""

    key: str | None
    n_hulls: int
    cache_hit: bool
    seconds: float
    failure: Failure | None = None


def run_decompose_object(
    mesh_path: str | Path,
    out_path: str | Path,
    settings: Settings,
    cache_dir: str | Path | None = None,
) -> ObjectResult:
    """Object stage: CoACD hulls of a mesh, written to ``out_path``, through the cache.

    CoACD's arguments, limits and cache are ``settings.decompose.object``.
    ``cache_dir`` (default: ``decompose.object.cache``; none if that is empty) holds
    ``<content key>-<params key>.npz``. The entry of a key is looked up and made under
    a lock of that key (``locks/<key>.lock`` in the cache folder), so that runs
    sharing the cache decompose each object once: the others wait, then find it. An
    entry is used only if its arrays match the sha256 it holds; a hit is copied to
    ``out_path`` without running CoACD. Otherwise CoACD runs in a child
    process (:func:`decompose_object_isolated`) and its hulls go to ``out_path`` and
    the cache. A failure (bad or too large mesh, CoACD timing out or crashing)
    writes a failure record to ``out_path`` only.
    """
    obj = settings.decompose.object
    if cache_dir is None:
        cache_dir = obj.cache or None
    mesh_path = Path(mesh_path)
    start = time.monotonic()
    try:
        try:
            key = cache_key(mesh_path, obj)
        except OSError as err:
            cause = "file not found" if not mesh_path.exists() else f"unreadable file ({err})"
            raise StageFailure("decompose_object", f"{cause}: {mesh_path}") from None
        if cache_dir is None:
            return _decompose(mesh_path, out_path, obj, key, None, start)
        cache_dir = Path(cache_dir)
        cached = cache_dir / f"{key}.npz"
        entry = read_cache_entry(cached)  # the common case: a hit, no lock needed
        if entry is None:
            with file_lock(cache_dir / "locks" / f"{key}.lock"):
                entry = read_cache_entry(cached)  # made while this job waited?
                if entry is None:
                    remove_stale_temporaries(cache_dir)
                    return _decompose(mesh_path, out_path, obj, key, cached, start)
        data, n_hulls = entry
        write_bytes_atomic(out_path, data)
        log.info("cache hit for object key %s (%s, %d hulls)", key, mesh_path, n_hulls)
        return ObjectResult(key, n_hulls, True, time.monotonic() - start)
    except StageFailure as err:
        failure = Failure(err.stage, err.reason)
        log.error("object %s: %s", mesh_path, err.reason)
        write_failure(out_path, failure)
        return ObjectResult(None, 0, False, time.monotonic() - start, failure)


def kept_run(errors: list[HullError], max_error_m: float | None) -> int:
    """Which of CoACD's runs, in the order they ran, the object stage keeps: the first
    whose error is within ``max_error_m`` (None: no bound, the first), else the most
    accurate (the first of equals)."""
    within = [max_error_m is None or e.worst_m <= max_error_m for e in errors]
    return within.index(True) if any(within) else int(np.argmin([e.worst_m for e in errors]))


def decompose_to_accuracy(mesh: tuple[np.ndarray, np.ndarray], obj: DecomposeObjectSettings,
                          mesh_path: str | Path = "the mesh") -> tuple[list[Hull], HullError, float]:
    """CoACD's hulls of ``mesh`` (vertices (n, 3) m, faces (m, 3)) within the
    ``decompose.object.accuracy`` bound: CoACD at each of :func:`coacd_thresholds` in
    turn until the hulls' error (:func:`forcelabel.labelling.hull_error.hull_error`) is
    within ``max_error_m``. Returns the hulls :func:`kept_run` keeps, their error and
    the threshold that made them. Each CoACD run has the stage's time limits."""
    acc = obj.accuracy
    bound = None if acc.max_error_m is None else float(acc.max_error_m)
    params = coacd_params(obj)
    wall = obj.wall_timeout_s
    runs = []
    for threshold in coacd_thresholds(obj):
        hulls = decompose_object_isolated(mesh, {**params, "threshold": threshold}, float(obj.timeout_s),
                                          None if wall is None else float(wall), mesh_path=mesh_path)
        error = hull_error(mesh[0], mesh[1], hulls, int(acc.n_points), float(acc.quantile))
        log.info("object %s: CoACD threshold %g: %d hulls, error %.1f mm inside, %.1f mm outside, "
                 "%.2f mm uncovered", mesh_path, threshold, len(hulls), error.inside_m * 1e3,
                 error.outside_m * 1e3, error.uncovered_m * 1e3)
        runs.append((hulls, error, threshold))
        if bound is None or error.worst_m <= bound:
            break
    hulls, error, threshold = runs[kept_run([e for _, e, _ in runs], bound)]
    if bound is not None and error.worst_m > bound:
        log.warning("object %s: no CoACD threshold of %s meets decompose.object.accuracy.max_error_m = %g mm: "
                    "keeping threshold %g's hulls (%.1f mm)", mesh_path, [t for _, _, t in runs], bound * 1e3,
                    threshold, error.worst_m * 1e3)
    return hulls, error, threshold


def _decompose(mesh_path: Path, out_path, obj: DecomposeObjectSettings, key: str, cached: Path | None,
               start: float) -> ObjectResult:
    """CoACD on the mesh under the ``decompose.object`` settings ``obj`` (within its
    accuracy: :func:`decompose_to_accuracy`); its hulls and their error to ``out_path``
    and (``cached``) the cache."""
    max_faces = None if obj.max_faces is None else int(obj.max_faces)
    mesh = object_mesh_for_coacd(mesh_path, max_faces, obj.min_thickness_m)
    hulls, error, threshold = decompose_to_accuracy(mesh, obj, mesh_path)
    save_hulls(out_path, hulls, error=error, threshold=threshold)
    if cached is not None:
        write_bytes_atomic(cached, Path(out_path).read_bytes())
    seconds = time.monotonic() - start
    log.info(
        "CoACD run for object key %s (%d hulls, threshold %g, error %.1f mm, %.1f s): %s", key, len(hulls),
        threshold, error.worst_m * 1e3, seconds, mesh_path
    )
    return ObjectResult(key, len(hulls), False, seconds)

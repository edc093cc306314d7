"""Convex decomposition of the hand and the object (docs/method.md 2).

- Hand: the convex hull of each part's vertices (:func:`hand_part_hulls`).
- Object: CoACD (:func:`coacd_hulls`), once per distinct object mesh *content*, in a
  child process with a time limit in CPU seconds (:func:`decompose_object_isolated`),
  since CoACD can abort its host process on bad input. The mesh is read with its
  coinciding vertices merged, and refused above ``decompose.object.max_faces``
  (:func:`object_mesh_for_coacd`). Results are cached by content and by the CoACD
  parameters that change the result, each key made under a lock of its own and each
  entry checked against the sha256 it holds (:func:`run_decompose_object`).

Hull files (``.npz`` through :func:`forcelabel.io.save_npz`, byte-reproducible):

    vertices        (N, 3) float64   all hulls' vertices, concatenated
    faces           (M, 3) int64     indices local to each hull
    vertex_offsets  (H+1,) int64     hull h: vertices[vertex_offsets[h]:vertex_offsets[h+1]]
    face_offsets    (H+1,) int64     hull h: faces[face_offsets[h]:face_offsets[h+1]]
    part_ids        (H,)   int64     hands only: the part of each hull
    sha256          ()     str       of the arrays above (:func:`hulls_digest`)

or a failure record (:func:`forcelabel.io.write_failure`). Hulls are in the frame of
their mesh: the world frame for a (mirrored-to-right) hand, the object's own frame for
an object. The object of a left-hand sample is decomposed unmirrored (one cache entry
per content); the scene builder mirrors its hulls with :func:`mirror_hulls` and its
pose with :func:`forcelabel.meshes.mirror_pose`.

``python -m forcelabel.labelling.decompose _child IN.npz OUT.npz PARAMS.json`` is the child
process's entry point.
"""

from __future__ import annotations

import hashlib
import inspect
import io
import json
import logging
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from forcelabel.hand.parts import part_name
from forcelabel.io import (
    Failure,
    StageFailure,
    file_lock,
    load_npz,
    read_failure,
    remove_stale_temporaries,
    save_npz,
    write_bytes_atomic,
    write_failure,
)
from forcelabel.meshes import (
    MeshError,
    label_problems,
    mirror_left,
    object_key,
    open_edges,
    read_checked_mesh,
    read_labels,
)

log = logging.getLogger(__name__)

Hull = tuple[np.ndarray, np.ndarray]

# Keys of config["decompose"]["object"] that are not CoACD arguments.
_NOT_COACD = ("timeout_s", "wall_timeout_s", "cache", "max_faces", "min_thickness_m")
#: The hull file array holding the sha256 of the others.
DIGEST = "sha256"
#: How an object mesh is read before CoACD (part of the cache key: a change of it
#: redoes the hulls): vertices merged (:func:`forcelabel.meshes.read_mesh`).
OBJECT_READER = "merged-vertices"


# ---------------------------------------------------------------------------- hull files


def hulls_digest(arrays: dict[str, np.ndarray]) -> str:
    """sha256 (hex) of a hull file's arrays (every one but the digest itself): names,
    dtypes, shapes and bytes, in name order."""
    digest = hashlib.sha256()
    for name in sorted(arrays):
        if name == DIGEST:
            continue
        arr = np.ascontiguousarray(arrays[name])
        digest.update(f"{name}:{arr.dtype.str}:{arr.shape}:".encode())
        digest.update(arr.tobytes())
    return digest.hexdigest()


def save_hulls(
    path: str | Path, hulls: list[Hull], part_ids: list[int] | np.ndarray | None = None
) -> None:
    """Write hulls (list of (vertices (k,3), faces (m,3))) to ``path`` atomically, with
    the sha256 of their arrays inside (``sha256``), which :func:`load_hulls` checks."""
    vertices = [np.asarray(v, dtype=np.float64).reshape(-1, 3) for v, _ in hulls]
    faces = [np.asarray(f, dtype=np.int64).reshape(-1, 3) for _, f in hulls]
    arrays = {
        "vertices": np.concatenate(vertices) if vertices else np.zeros((0, 3)),
        "faces": np.concatenate(faces) if faces else np.zeros((0, 3), dtype=np.int64),
        "vertex_offsets": np.cumsum([0] + [len(v) for v in vertices]).astype(np.int64),
        "face_offsets": np.cumsum([0] + [len(f) for f in faces]).astype(np.int64),
    }
    if part_ids is not None:
        part_ids = np.asarray(part_ids, dtype=np.int64).reshape(-1)
        if len(part_ids) != len(hulls):
            raise ValueError(f"save_hulls: {len(part_ids)} part ids for {len(hulls)} hulls")
        arrays["part_ids"] = part_ids
    arrays[DIGEST] = np.array(hulls_digest(arrays))
    save_npz(path, **arrays)


def _unpack_hulls(arrays: dict[str, np.ndarray]) -> tuple[list[Hull], np.ndarray | None]:
    if DIGEST in arrays and str(arrays[DIGEST]) != hulls_digest(arrays):
        raise ValueError("hull file: its content does not match the sha256 it holds (damaged)")
    v, f = arrays["vertices"], arrays["faces"]
    vo, fo = arrays["vertex_offsets"], arrays["face_offsets"]
    if len(vo) != len(fo) or vo[-1] != len(v) or fo[-1] != len(f):
        raise ValueError("hull file: offsets do not match the vertex and face arrays")
    hulls = [(v[vo[h] : vo[h + 1]], f[fo[h] : fo[h + 1]]) for h in range(len(vo) - 1)]
    return hulls, arrays.get("part_ids")


def load_hulls(path: str | Path) -> tuple[list[Hull], np.ndarray | None] | Failure:
    """Read a hull file: (hulls, part_ids or None), or the :class:`Failure` it records.
    Raises ValueError for a file whose arrays do not match the sha256 inside it."""
    arrays = load_npz(path)
    failure = read_failure(arrays)
    if failure is not None:
        return failure
    return _unpack_hulls(arrays)


def farthest_points(points: np.ndarray, k: int) -> np.ndarray:
    """Indices (k,), sorted, of ``k`` of ``points`` (n, 3) chosen by farthest-point
    sampling from the point farthest from their centroid (deterministic)."""
    points = np.asarray(points, dtype=np.float64)
    chosen = np.empty(k, dtype=np.int64)
    nearest = np.full(len(points), np.inf)
    i = int(np.argmax(((points - points.mean(axis=0)) ** 2).sum(axis=1)))
    for j in range(k):
        chosen[j] = i
        nearest = np.minimum(nearest, ((points - points[i]) ** 2).sum(axis=1))
        i = int(np.argmax(nearest))
    return np.sort(chosen)


def reduce_hull(hull: Hull, max_vertices: int) -> Hull:
    """A convex hull of at most ``max_vertices`` vertices: ``hull`` itself if it has no
    more, else the hull of that many of its vertices by farthest-point sampling (a
    polytope inside it, off by well under the points' spacing)."""
    vertices, faces = hull
    if len(vertices) <= max_vertices:
        return hull
    return convex_hull(np.asarray(vertices)[farthest_points(vertices, max_vertices)])


def mirror_hulls(hulls: list[Hull]) -> list[Hull]:
    """Each hull mirrored by x -> -x with faces re-wound (:func:`mirror_left`)."""
    return [mirror_left(v, f) for v, f in hulls]


# ---------------------------------------------------------------------------- hand


def convex_hull(points: np.ndarray) -> Hull:
    """The convex hull of points: (vertices (k,3) float64, faces (m,3) int64, outward).

    Raises ValueError if the points span no volume (fewer than 4, collinear, coplanar).
    """
    from scipy.spatial import ConvexHull, QhullError

    points = np.asarray(points, dtype=np.float64)
    try:
        hull = ConvexHull(points, qhull_options="Qt")
    except (QhullError, ValueError) as err:
        raise ValueError(str(err).strip().splitlines()[0]) from None
    if not hull.volume > 0:
        raise ValueError("the hull has no volume")
    used = np.sort(hull.vertices)
    remap = np.full(len(points), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    faces = remap[hull.simplices].astype(np.int64)
    vertices = points[used]
    # Wind every facet counter-clockwise seen from outside (its normal along Qhull's).
    tri = vertices[faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    flip = np.einsum("ij,ij->i", normals, hull.equations[:, :3]) < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    return vertices, faces


def hand_part_hulls(
    vertices: np.ndarray, labels: np.ndarray, n_parts: int, min_vertices: int
) -> tuple[list[Hull | None], list[str]]:
    """The convex hull of each hand part's vertices (docs/method.md 2).

    Returns one (vertices, faces) per part, or None for a part with fewer than
    ``min_vertices`` vertices or whose vertices span no volume, and a problem string
    for each such part.
    """
    vertices = np.asarray(vertices, dtype=np.float64)
    labels = np.asarray(labels)
    hulls: list[Hull | None] = []
    problems: list[str] = []
    for part in range(n_parts):
        points = vertices[labels == part]
        name = f"part {part} ({part_name(part)})"
        if len(points) < min_vertices:
            hulls.append(None)
            problems.append(
                f"{name} has {len(points)} vertices, fewer than the "
                f"{min_vertices} a hull needs (decompose.hand.min_part_vertices)"
            )
            continue
        try:
            hulls.append(convex_hull(points))
        except ValueError as err:
            hulls.append(None)
            problems.append(f"{name}: its {len(points)} vertices span no volume ({err})")
    return hulls, problems


def run_decompose_hand(
    hand_mesh: str | Path,
    hand_labels: str | Path,
    side: str,
    out_path: str | Path,
    config: dict[str, Any],
    problem: str | None = None,
    mano=None,
) -> Failure | None:
    """Hand stage: part hulls of the (left: mirrored) hand mesh, written to ``out_path``.

    ``mano`` (:class:`forcelabel.hand.params.ManoParams`), for a hand given by its
    MANO parameters, is posed with the user's MANO (``hand.mano_path`` unless the row
    names a model) instead of reading ``hand_mesh`` and ``hand_labels``.
    A bad input writes a failure record (stage ``decompose_hand``) and returns it.
    ``problem``: why the sample's manifest row cannot be labelled
    (:meth:`forcelabel.datasets.prepare.Prepared.problem`); the sample's first stage,
    this one records it as its failure, stage ``manifest``, reading nothing.
    """
    n_parts = int(config["hand"]["n_parts"])
    min_vertices = int(config["decompose"]["hand"]["min_part_vertices"])
    if problem:
        failure = Failure("manifest", problem)
        log.error("hand %s: %s", "MANO parameters" if mano is not None else hand_mesh, problem)
        write_failure(out_path, failure)
        return failure
    try:
        if side not in ("right", "left"):
            raise StageFailure("decompose_hand", f"side {side!r} is neither 'right' nor 'left'")
        try:
            if mano is not None:
                vertices, faces, labels = _posed_mano(mano, config)
                hand_mesh = hand_labels = "MANO parameters"
            else:
                vertices, faces = read_checked_mesh(hand_mesh)
                labels = read_labels(hand_labels)
        except MeshError as err:
            raise StageFailure("decompose_hand", str(err)) from None
        problems = label_problems(labels, len(vertices), n_parts)
        if problems:
            raise StageFailure("decompose_hand", f"{'; '.join(problems)}: {hand_labels}")
        if side == "left":
            vertices, faces = mirror_left(vertices, faces)
        hulls, problems = hand_part_hulls(vertices, labels, n_parts, min_vertices)
        if problems:
            raise StageFailure("decompose_hand", f"{'; '.join(problems)}: {hand_mesh}")
    except StageFailure as err:
        failure = Failure(err.stage, err.reason)
        log.error("hand %s: %s", hand_mesh, err.reason)
        write_failure(out_path, failure)
        return failure
    save_hulls(out_path, hulls, part_ids=np.arange(n_parts))
    return None


def _posed_mano(mano, config: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A hand given by MANO parameters, posed: vertices (V, 3) m, faces, part labels."""
    from forcelabel.hand.params import pose_params

    try:
        posed = pose_params(mano, config["hand"].get("mano_path"))
    except MeshError:
        raise
    except Exception as err:  # a missing, foreign or mismatched model or template
        raise StageFailure("decompose_hand", f"cannot pose the MANO hand: {err}") from None
    return posed.vertices, posed.faces, posed.part_labels


# ---------------------------------------------------------------------------- object


def coacd_params(params: dict[str, Any]) -> dict[str, Any]:
    """The CoACD arguments in ``params`` (config["decompose"]["object"]), sorted by name.

    Every key that :func:`coacd.run_coacd` takes is passed on; ``timeout_s`` and
    ``cache`` are not CoACD's; any other key is an error.
    """
    import coacd

    accepted = set(inspect.signature(coacd.run_coacd).parameters) - {"mesh"}
    unknown = set(params) - accepted - set(_NOT_COACD)
    if unknown:
        raise ValueError(f"decompose.object: not CoACD parameters: {sorted(unknown)}")
    return {k: params[k] for k in sorted(params) if k in accepted}


def coacd_hulls(vertices: np.ndarray, faces: np.ndarray, params: dict[str, Any]) -> list[Hull]:
    """CoACD in this process: hulls (float64 vertices, int64 faces), deterministic order.

    ``params`` is config["decompose"]["object"] (see :func:`coacd_params`). The hulls
    are sorted by their vertex centroid (x, then y, then z).
    """
    import coacd

    coacd.set_log_level("error")
    mesh = coacd.Mesh(
        np.ascontiguousarray(vertices, dtype=np.float64),
        np.ascontiguousarray(faces, dtype=np.int32),
    )
    parts = coacd.run_coacd(mesh, **coacd_params(params))
    hulls = [
        (
            np.asarray(v, dtype=np.float64).reshape(-1, 3),
            np.asarray(f, dtype=np.int64).reshape(-1, 3),
        )
        for v, f in parts
    ]
    hulls = [h for h in hulls if len(h[0]) and len(h[1])]
    hulls.sort(key=lambda h: (*h[0].mean(axis=0).tolist(), len(h[0]), len(h[1])))
    return hulls


def _signal_name(returncode: int) -> str:
    try:
        return signal.Signals(-returncode).name
    except ValueError:
        return f"signal {-returncode}"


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


def _cpu_seconds(pid: int) -> float | None:
    """User + system CPU time (s) of process ``pid`` so far, all its threads (Linux's
    /proc); None where that cannot be read."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None


#: The poll interval (s) of the CoACD child's time limits.
_POLL_S = 0.02


def decompose_object_isolated(
    mesh_path: str | Path,
    params: dict[str, Any],
    timeout_s: float,
    wall_timeout_s: float | None = None,
    mesh: tuple[np.ndarray, np.ndarray] | None = None,
) -> list[Hull]:
    """CoACD on a mesh file in a child process, stopped when CoACD has used
    ``timeout_s`` seconds of CPU time (user + system, all its threads, counted from
    CoACD's start: a loaded machine does not shorten it), or after ``wall_timeout_s``
    seconds of wall-clock time (None: no such limit; a backstop for a child that
    stalls). Where the CPU time cannot be read (no /proc), ``timeout_s`` is a
    wall-clock limit. ``mesh``: the mesh as :func:`object_mesh_for_coacd` read it.

    Raises :class:`StageFailure` (stage ``decompose_object``) for an unusable mesh, a
    child that runs past a time limit (it is killed), exits non-zero or by a signal,
    or returns no hulls.
    """
    mesh_path = Path(mesh_path)
    vertices, faces = mesh if mesh is not None else object_mesh_for_coacd(mesh_path)
    with tempfile.TemporaryDirectory(prefix="forcelabel-coacd-") as tmp:
        tmp = Path(tmp)
        save_npz(tmp / "in.npz", vertices=vertices, faces=faces)
        (tmp / "params.json").write_text(json.dumps(coacd_params(params)))
        cmd = [
            sys.executable,
            "-m",
            "forcelabel.labelling.decompose",
            "_child",
            str(tmp / "in.npz"),
            str(tmp / "out.npz"),
            str(tmp / "params.json"),
        ]
        with open(tmp / "output.txt", "wb") as output:
            proc = subprocess.Popen(
                cmd,
                stdin=subprocess.DEVNULL,
                stdout=output,
                stderr=subprocess.STDOUT,
                start_new_session=True,
                preexec_fn=_die_with_parent,
            )
            try:
                _watch(proc, tmp / "started", mesh_path, float(timeout_s), wall_timeout_s)
            except BaseException:
                _kill(proc)
                raise
        text = (tmp / "output.txt").read_bytes().decode(errors="replace").strip()
        tail = text.splitlines()[-1] if text else "no output"
        if proc.returncode < 0:
            raise StageFailure(
                "decompose_object",
                f"CoACD was killed by {_signal_name(proc.returncode)} on {mesh_path} "
                f"(last output: {tail})",
            )
        if proc.returncode != 0:
            raise StageFailure(
                "decompose_object",
                f"CoACD exited with status {proc.returncode} on {mesh_path}: {tail}",
            )
        hulls, _ = _unpack_hulls(load_npz(tmp / "out.npz"))
    if not hulls:
        raise StageFailure("decompose_object", f"CoACD returned no hulls for {mesh_path}")
    return hulls


def _watch(proc: subprocess.Popen, started: Path, mesh_path: Path, cpu_limit: float,
           wall_limit: float | None) -> None:
    """Wait for the CoACD child; raise :class:`StageFailure` when it passes a limit
    (the caller kills it). Its CPU time counts from the moment it starts CoACD (it
    writes its CPU time then to ``started``): the interpreter's start is not CoACD's."""
    start = time.monotonic()
    baseline = None
    cpu_readable = _cpu_seconds(proc.pid) is not None
    while True:
        try:
            proc.wait(timeout=_POLL_S)
            return
        except subprocess.TimeoutExpired:
            pass
        wall = time.monotonic() - start
        if cpu_readable:
            if baseline is None and started.exists():
                try:
                    baseline = float(started.read_text())
                except ValueError:  # being written
                    pass
            cpu = _cpu_seconds(proc.pid)
            if baseline is not None and cpu is not None and cpu - baseline > cpu_limit:
                raise StageFailure(
                    "decompose_object",
                    f"CoACD ran past its {cpu_limit:g} s time limit (decompose.object.timeout_s, "
                    f"CPU seconds) on {mesh_path}",
                )
        elif wall > cpu_limit:
            raise StageFailure(
                "decompose_object",
                f"CoACD ran past its {cpu_limit:g} s time limit (decompose.object.timeout_s, "
                f"wall-clock seconds here: this system's CPU time cannot be read) on {mesh_path}",
            )
        if wall_limit is not None and wall > wall_limit:
            raise StageFailure(
                "decompose_object",
                f"CoACD ran past its wall-clock limit of {wall_limit:g} s "
                f"(decompose.object.wall_timeout_s; its CPU time limit is "
                f"decompose.object.timeout_s = {cpu_limit:g} s) on {mesh_path}",
            )


def _die_with_parent() -> None:
    """In the child: be killed when the job that started it dies (Linux), so that a
    ``kill -9`` of the workflow leaves no CoACD running on its own."""
    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(pr_set_pdeathsig, signal.SIGKILL)


def _kill(proc: subprocess.Popen) -> None:
    """Kill the child's whole process group and reap it."""
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.communicate()


def cache_key(mesh_path: str | Path, params: dict[str, Any]) -> str:
    """``<content key>-<params key>``: the mesh content, and the CoACD arguments and
    version and how the mesh is read (:data:`OBJECT_READER`).

    ``timeout_s``, ``wall_timeout_s``, ``max_faces`` and ``cache`` do not change the
    result and are not part of it.
    """
    from importlib.metadata import version

    blob = json.dumps(
        {"coacd": version("coacd"), "params": coacd_params(params), "reader": OBJECT_READER}, sort_keys=True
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


def read_cache_entry(path: Path) -> tuple[bytes, int] | None:
    """A cache entry's bytes and hull count, read once and checked (its sha256, at
    least one hull); None for a missing, damaged or torn entry."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return None
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
        if DIGEST not in arrays or read_failure(arrays) is not None:
            raise ValueError("not a hull file with its sha256")
        hulls, _ = _unpack_hulls(arrays)
    except Exception as err:  # a damaged entry (zip, npy, digest): recompute it
        log.warning("ignoring damaged cache entry %s (%s)", path, err)
        return None
    return (data, len(hulls)) if hulls else None


def run_decompose_object(
    mesh_path: str | Path,
    out_path: str | Path,
    config: dict[str, Any],
    cache_dir: str | Path | None = None,
) -> ObjectResult:
    """Object stage: CoACD hulls of a mesh, written to ``out_path``, through the cache.

    ``cache_dir`` (default: config["decompose"]["object"]["cache"]; none if that is
    empty) holds ``<content key>-<params key>.npz``. The entry of a key is looked up
    and made under a lock of that key (``locks/<key>.lock`` in the cache folder), so
    that runs sharing the cache decompose each object once: the others wait, then
    find it. An entry is used only if its arrays match the sha256 it holds; a hit is
    copied to ``out_path`` without running CoACD. Otherwise CoACD runs in a child
    process (:func:`decompose_object_isolated`) and its hulls go to ``out_path`` and
    the cache. A failure (bad or too large mesh, CoACD timing out or crashing)
    writes a failure record to ``out_path`` only.
    """
    params = config["decompose"]["object"]
    if cache_dir is None:
        cache_dir = params.get("cache") or None
    mesh_path = Path(mesh_path)
    start = time.monotonic()
    try:
        try:
            key = cache_key(mesh_path, params)
        except OSError as err:
            cause = "file not found" if not mesh_path.exists() else f"unreadable file ({err})"
            raise StageFailure("decompose_object", f"{cause}: {mesh_path}") from None
        if cache_dir is None:
            return _decompose(mesh_path, out_path, params, key, None, start)
        cache_dir = Path(cache_dir)
        cached = cache_dir / f"{key}.npz"
        entry = read_cache_entry(cached)  # the common case: a hit, no lock needed
        if entry is None:
            with file_lock(cache_dir / "locks" / f"{key}.lock"):
                entry = read_cache_entry(cached)  # made while this job waited?
                if entry is None:
                    remove_stale_temporaries(cache_dir)
                    return _decompose(mesh_path, out_path, params, key, cached, start)
        data, n_hulls = entry
        write_bytes_atomic(out_path, data)
        log.info("cache hit for object key %s (%s, %d hulls)", key, mesh_path, n_hulls)
        return ObjectResult(key, n_hulls, True, time.monotonic() - start)
    except StageFailure as err:
        failure = Failure(err.stage, err.reason)
        log.error("object %s: %s", mesh_path, err.reason)
        write_failure(out_path, failure)
        return ObjectResult(None, 0, False, time.monotonic() - start, failure)


def _decompose(mesh_path: Path, out_path, params: dict, key: str, cached: Path | None, start: float) -> ObjectResult:
    """CoACD on the mesh; its hulls to ``out_path`` and (``cached``) the cache."""
    max_faces = params.get("max_faces")
    mesh = object_mesh_for_coacd(
        mesh_path, None if max_faces is None else int(max_faces), params.get("min_thickness_m")
    )
    wall = params.get("wall_timeout_s")
    hulls = decompose_object_isolated(
        mesh_path, params, float(params["timeout_s"]), None if wall is None else float(wall), mesh=mesh
    )
    save_hulls(out_path, hulls)
    if cached is not None:
        write_bytes_atomic(cached, Path(out_path).read_bytes())
    seconds = time.monotonic() - start
    log.info(
        "CoACD run for object key %s (%d hulls, %.1f s): %s", key, len(hulls), seconds, mesh_path
    )
    return ObjectResult(key, len(hulls), False, seconds)


# ---------------------------------------------------------------------------- child


def _child(in_path: str, out_path: str, params_path: str) -> int:
    arrays = load_npz(in_path)
    params = json.loads(Path(params_path).read_text())
    import coacd  # noqa: F401  (imported before the clock starts)

    # the CPU time spent so far (starting Python, importing): not CoACD's
    write_bytes_atomic(Path(in_path).with_name("started"), repr(time.process_time()).encode())
    hulls = coacd_hulls(arrays["vertices"], arrays["faces"], params)
    save_hulls(out_path, hulls)
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 5 and sys.argv[1] == "_child":
        sys.exit(_child(*sys.argv[2:]))
    print(
        "usage: python -m forcelabel.labelling.decompose _child IN.npz OUT.npz PARAMS.json", file=sys.stderr
    )
    sys.exit(2)

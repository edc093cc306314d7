"""Stage 1, the object's CoACD run (rule ``decompose_object``, ``forcelabel
decompose-object``): CoACD's arguments from the ``decompose.object`` settings, CoACD
in this process, and in a child process stopped at a time limit in CPU seconds.

CoACD can abort its host process on bad input, and a mesh can keep it busy for
hours, so the object stage runs it in a child (:func:`decompose_object_isolated`),
killed with its whole process group when it passes ``decompose.object.timeout_s``
of CPU time (or ``wall_timeout_s`` of wall-clock time), and when the job that
started it dies.

``python -m forcelabel.labelling.coacd_run _child IN.npz OUT.npz PARAMS.json`` is the
child process's entry point (``PARAMS.json``: CoACD's keyword arguments).
"""

from __future__ import annotations

import inspect
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from forcelabel.failures import StageFailure
from forcelabel.files import load_npz, save_npz, write_bytes_atomic
from forcelabel.labelling.hull_file import save_hulls, unpack_hulls
from forcelabel.labelling.hulls import Hull

if TYPE_CHECKING:  # the CoACD child process does without the config's import
    from forcelabel.config import DecomposeObjectSettings


#: The keys of ``decompose.object`` that are not CoACD's arguments: they decide
#: whether CoACD may run (time limits, size limits) and where its hulls are kept, not
#: what it makes; a change of them redoes no hulls.
OPERATIONAL_KEYS = ("timeout_s", "wall_timeout_s", "max_faces", "min_thickness_m", "cache")
#: The keys of ``decompose.object`` that are not CoACD's arguments but change the
#: hulls: the accuracy they must meet (:mod:`forcelabel.labelling.hull_error`).
ACCURACY_KEYS = ("accuracy",)


def coacd_params(obj: DecomposeObjectSettings) -> dict[str, Any]:
    """CoACD's keyword arguments from the ``decompose.object`` settings, sorted by name.

    Every key that :func:`coacd.run_coacd` takes is passed on, with the value and type
    it has in the config; :data:`OPERATIONAL_KEYS` and :data:`ACCURACY_KEYS` are not
    CoACD's; any other key is an error (a CoACD that no longer takes it).
    """
    import coacd

    params = obj.as_dict()
    accepted = set(inspect.signature(coacd.run_coacd).parameters) - {"mesh"}
    unknown = set(params) - accepted - set(OPERATIONAL_KEYS) - set(ACCURACY_KEYS)
    if unknown:
        raise ValueError(f"decompose.object: not CoACD parameters: {sorted(unknown)}")
    return {k: params[k] for k in sorted(params) if k in accepted}


def coacd_thresholds(obj: DecomposeObjectSettings) -> list[float]:
    """The CoACD thresholds the object stage may run, in order: ``threshold`` and,
    under an accuracy bound (``accuracy.max_error_m``), each of
    ``accuracy.finer_thresholds`` below it."""
    first = float(obj.threshold)
    if obj.accuracy.max_error_m is None:
        return [first]
    return [first] + [float(t) for t in obj.accuracy.finer_thresholds if float(t) < first]


def coacd_hulls(vertices: np.ndarray, faces: np.ndarray, params: dict[str, Any]) -> list[Hull]:
    """CoACD in this process on a mesh (vertices (n, 3) m, faces (m, 3)): hulls
    (float64 vertices (k, 3) m, int64 faces), deterministic order.

    ``params`` are CoACD's keyword arguments (:func:`coacd_params`). The hulls are
    sorted by their vertex centroid (x, then y, then z).
    """
    import coacd

    coacd.set_log_level("error")
    mesh = coacd.Mesh(
        np.ascontiguousarray(vertices, dtype=np.float64),
        np.ascontiguousarray(faces, dtype=np.int32),
    )
    parts = coacd.run_coacd(mesh, **params)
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
    mesh: tuple[np.ndarray, np.ndarray],
    params: dict[str, Any],
    timeout_s: float,
    wall_timeout_s: float | None = None,
    mesh_path: str | Path = "the mesh",
) -> list[Hull]:
    """CoACD on ``mesh`` (vertices (n, 3) m, faces (m, 3)) in a child process, stopped
    when CoACD has used ``timeout_s`` seconds of CPU time (user + system, all its
    threads, counted from CoACD's start: a loaded machine does not shorten it), or
    after ``wall_timeout_s`` seconds of wall-clock time (None: no such limit; a
    backstop for a child that stalls). Where the CPU time cannot be read (no /proc),
    ``timeout_s`` is a wall-clock limit. ``params`` are CoACD's keyword arguments
    (:func:`coacd_params`); ``mesh_path`` names the mesh in messages.

    Raises :class:`StageFailure` (stage ``decompose_object``) for a child that runs
    past a time limit (it is killed), exits non-zero or by a signal, or returns no
    hulls.
    """
    vertices, faces = mesh
    with tempfile.TemporaryDirectory(prefix="forcelabel-coacd-") as tmp:
        tmp = Path(tmp)
        save_npz(tmp / "in.npz", vertices=vertices, faces=faces)
        (tmp / "params.json").write_text(json.dumps(params))
        cmd = [
            sys.executable,
            "-m",
            "forcelabel.labelling.coacd_run",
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
        hulls, _ = unpack_hulls(load_npz(tmp / "out.npz"))
    if not hulls:
        raise StageFailure("decompose_object", f"CoACD returned no hulls for {mesh_path}")
    return hulls


def _watch(proc: subprocess.Popen, started: Path, mesh_path: str | Path, cpu_limit: float,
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
        "usage: python -m forcelabel.labelling.coacd_run _child IN.npz OUT.npz PARAMS.json", file=sys.stderr
    )
    sys.exit(2)

"""The CoACD hull cache under concurrency: several processes writing and reading one
entry never see an error or a torn entry; processes decomposing one object through a
shared cache run CoACD once (a lock per key); a damaged entry is never used.

Real processes (``python -c``), real files, real CoACD; no mocks.
"""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from forcelabel.labelling.decompose_object import run_decompose_object
from forcelabel.labelling.hull_file import read_cache_entry, save_hulls

#: The writer and reader processes of the stress test, and how often each acts.
WRITERS, READERS, WRITES, READS = 4, 3, 250, 400

STRESS = textwrap.dedent(
    """
    import json, sys, time
    from pathlib import Path
    from forcelabel.files import write_bytes_atomic
    from forcelabel.labelling.hull_file import read_cache_entry

    role, entry, go, n = sys.argv[1], Path(sys.argv[2]), Path(sys.argv[3]), int(sys.argv[4])
    payloads = [Path(p).read_bytes() for p in sys.argv[5:]]
    while not go.exists():
        time.sleep(0.001)
    errors, torn, foreign = [], 0, 0
    for i in range(n):
        try:
            if role == "write":
                write_bytes_atomic(entry, payloads[0])
            else:
                data = entry.read_bytes()
                checked = read_cache_entry(entry)
                if checked is None:
                    torn += 1
                elif checked[0] not in payloads or data not in payloads:
                    foreign += 1
        except Exception as err:
            errors.append(f"{type(err).__name__}: {err}")
    print(json.dumps({"errors": errors, "torn": torn, "foreign": foreign}))
    """
)


def _payload(path: Path, seed: int) -> Path:
    """A valid cache entry of hulls of its own (each writer writes different bytes, so
    that a mix of two writers' bytes could not pass for either)."""
    rng = np.random.default_rng(seed)
    hulls = []
    for _ in range(3):
        hull = trimesh.convex.convex_hull(rng.normal(size=(400, 3)))
        hulls.append((hull.vertices, hull.faces))
    save_hulls(path, hulls)
    return path


def test_concurrent_writers_and_readers_of_one_entry_never_fail_or_tear(tmp_path):
    entry = tmp_path / "cache" / "0123456789abcdef-000000000000.npz"
    payloads = [_payload(tmp_path / f"payload{k}.npz", k) for k in range(WRITERS)]
    entry.parent.mkdir()
    entry.write_bytes(payloads[0].read_bytes())  # readers always find an entry
    go = tmp_path / "go"
    procs = []
    for k in range(WRITERS):
        others = [str(p) for p in payloads[k:] + payloads[:k]]  # its own first
        procs.append(_start("write", entry, go, WRITES, others))
    for _ in range(READERS):
        procs.append(_start("read", entry, go, READS, [str(p) for p in payloads]))
    time.sleep(1.0)  # every process is waiting at the start line
    go.touch()
    results = [_finish(p) for p in procs]
    assert [r["errors"] for r in results] == [[]] * len(procs)
    assert sum(r["torn"] for r in results) == 0
    assert sum(r["foreign"] for r in results) == 0
    # every write was renamed into place: no temporary is left
    assert sorted(p.name for p in entry.parent.iterdir()) == [entry.name]
    assert read_cache_entry(entry)[0] in [p.read_bytes() for p in payloads]


def _start(role, entry, go, n, payloads) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-c", STRESS, role, str(entry), str(go), str(n), *payloads],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def _finish(proc: subprocess.Popen) -> dict:
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    return json.loads(out.strip().splitlines()[-1])


DECOMPOSE = textwrap.dedent(
    """
    import json, logging, sys, time
    from pathlib import Path
    from forcelabel.config import load_settings
    from forcelabel.labelling.decompose_object import run_decompose_object

    mesh, out, cache, go, config = sys.argv[1:6]
    logging.basicConfig(level=logging.INFO, stream=sys.stderr)
    settings = load_settings(json.loads(Path(config).read_text()))
    while not Path(go).exists():
        time.sleep(0.001)
    result = run_decompose_object(mesh, out, settings, cache_dir=cache)
    print(json.dumps({"hit": result.cache_hit, "failure": result.failure is not None, "key": result.key}))
    """
)


def test_processes_sharing_a_cache_run_coacd_once_per_object(tmp_path):
    """Three jobs start on one object at once through one cache: one runs CoACD under
    the key's lock, the two others wait for it and take its entry."""
    from test_decompose import fast_settings, u_shape

    u_shape().export(tmp_path / "u.ply")
    config = tmp_path / "config.json"
    config.write_text(fast_settings().as_json())
    cache, go = tmp_path / "cache", tmp_path / "go"
    outs = [tmp_path / f"out{k}.npz" for k in range(3)]
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", DECOMPOSE, str(tmp_path / "u.ply"), str(out), str(cache), str(go), str(config)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        for out in outs
    ]
    time.sleep(2.0)  # every process has imported and waits at the start line
    go.touch()
    results, logs = [], ""
    for proc in procs:
        out, err = proc.communicate(timeout=300)
        assert proc.returncode == 0, err
        results.append(json.loads(out.strip().splitlines()[-1]))
        logs += err
    assert logs.count("CoACD run for object key") == 1, logs
    assert logs.count("cache hit for object key") == 2, logs
    assert sorted(r["hit"] for r in results) == [False, True, True]
    assert not any(r["failure"] for r in results)
    assert len({r["key"] for r in results}) == 1
    assert len({out.read_bytes() for out in outs}) == 1
    assert [p.name for p in cache.glob("*.npz")] == [f"{results[0]['key']}.npz"]


def test_a_damaged_cache_entry_is_recomputed_not_used(tmp_path, caplog):
    from test_decompose import fast_settings, u_shape

    u_shape().export(tmp_path / "u.ply")
    settings = fast_settings()
    cache = tmp_path / "cache"
    first = run_decompose_object(tmp_path / "u.ply", tmp_path / "a.npz", settings, cache_dir=cache)
    entry = cache / f"{first.key}.npz"
    good = entry.read_bytes()
    # one vertex coordinate changed: the zip and the array still read, the sha256 does not match
    from forcelabel.files import load_npz, save_npz

    arrays = load_npz(entry)
    arrays["vertices"] = arrays["vertices"].copy()
    arrays["vertices"][0, 0] += 1e-3
    save_npz(entry, **arrays)
    assert read_cache_entry(entry) is None
    caplog.set_level(logging.INFO, logger="forcelabel.labelling.decompose_object")
    again = run_decompose_object(tmp_path / "u.ply", tmp_path / "b.npz", settings, cache_dir=cache)
    assert not again.cache_hit and again.failure is None
    assert "ignoring damaged cache entry" in caplog.text and "sha256" in caplog.text
    assert entry.read_bytes() == good == (tmp_path / "b.npz").read_bytes()
    # a torn (truncated) entry: the same
    entry.write_bytes(good[: len(good) // 2])
    assert read_cache_entry(entry) is None
    third = run_decompose_object(tmp_path / "u.ply", tmp_path / "c.npz", settings, cache_dir=cache)
    assert not third.cache_hit and (tmp_path / "c.npz").read_bytes() == good


@pytest.mark.parametrize("damage", ["zip", "digest"])
def test_work_hull_files_are_verified_too(tmp_path, damage):
    """A hull file is checked against the sha256 it holds wherever it is read."""
    from forcelabel.files import load_npz, save_npz
    from forcelabel.labelling.hull_file import load_hulls

    path = _payload(tmp_path / "h.npz", 0)
    if damage == "zip":
        path.write_bytes(path.read_bytes()[:-50])
        with pytest.raises(Exception):
            load_hulls(path)
    else:
        arrays = load_npz(path)
        arrays["faces"] = arrays["faces"][:, ::-1].copy()
        save_npz(path, **arrays)
        with pytest.raises(ValueError, match="sha256"):
            load_hulls(path)


def test_a_killed_writers_temporary_is_swept_a_live_ones_kept(tmp_path):
    """Writes go through a temporary of the writer's own (host, process, random part);
    one that a kill -9 left behind is swept (the run summary sweeps the results
    folder); a live writer's, or another host's, is left alone."""
    import os
    import signal
    import socket

    from forcelabel.files import atomic_dir, atomic_path, remove_stale_temporaries, write_bytes_atomic

    target = tmp_path / "sub" / "x.npz"
    killed = subprocess.Popen([sys.executable, "-c", textwrap.dedent(f"""
        import time
        from forcelabel.files import atomic_path
        with atomic_path({str(target)!r}) as tmp:
            tmp.write_bytes(b"half")
            print(tmp, flush=True)
            time.sleep(60)
    """)], stdout=subprocess.PIPE, text=True)
    left = Path(killed.stdout.readline().strip())
    os.kill(killed.pid, signal.SIGKILL)
    killed.wait()
    assert left.exists() and not target.exists()
    host = socket.gethostname()
    mine = tmp_path / "sub" / f".y.npz.{host}.{os.getpid()}.0123abcd.tmp"
    other_host = tmp_path / "sub" / f".z.npz.{host}-elsewhere.1.0123abcd.tmp"
    mine.write_bytes(b"")
    other_host.write_bytes(b"")
    assert remove_stale_temporaries(tmp_path) == [left]
    assert mine.exists() and other_host.exists()
    # a folder replaced whole; a failed write leaves nothing
    write_bytes_atomic(target, b"whole")
    with atomic_dir(tmp_path / "scene") as tmp:
        (tmp / "a").write_text("1")
    with atomic_dir(tmp_path / "scene") as tmp:
        (tmp / "b").write_text("2")
    assert [p.name for p in (tmp_path / "scene").iterdir()] == ["b"]
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half")
            raise RuntimeError("disk full")
    assert target.read_bytes() == b"whole"
    assert sorted(p.name for p in (tmp_path / "sub").iterdir()) == sorted([mine.name, other_host.name, "x.npz"])

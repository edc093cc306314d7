"""Files shared by the stages: atomic writes, byte-reproducible ``.npz``, locks, file states.

Nothing is ever half-written: files are written next to their destination, under a
name of their own writer's, and renamed into place, so that two processes writing
one path (two runs sharing a CoACD cache) never mix their bytes, and a reader sees
the old file or the new one, whole.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import secrets
import shutil
import socket
from pathlib import Path
from typing import Iterator

import numpy as np

#: Temporary names: ``.<name>.<host>.<pid>.<random>.tmp`` beside the destination.
_TMP_SUFFIX = ".tmp"


def _tmp_name(name: str) -> str:
    """A temporary name for ``name`` that no other writer uses: this host, this
    process and a random part (two threads, or a file and its folder, never meet)."""
    return f".{name}.{socket.gethostname()}.{os.getpid()}.{secrets.token_hex(4)}{_TMP_SUFFIX}"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    return True


def remove_stale_temporaries(folder: str | Path, depth: int = 3) -> list[Path]:
    """Remove, in ``folder`` and its sub-folders ``depth`` levels down, the temporaries
    that killed writers left behind: those of this host whose process is gone.
    Another host's, and a live writer's, are left alone. Returns what was removed.

    A write never looks for them itself (that would list a folder of 10^5 label
    files on every write); the run summary sweeps the results folder at the end of
    every run (3 levels: ``work/labels/`` and the like, and the scene folders' tops),
    and a CoACD cache entry's writer sweeps the cache folder.
    """
    import re

    pattern = re.compile(rf"^\..+\.{re.escape(socket.gethostname())}\.(\d+)\.[0-9a-f]{{8}}{re.escape(_TMP_SUFFIX)}$")
    removed = []
    top = len(Path(folder).parts)
    for root, dirs, files in os.walk(folder):
        if len(Path(root).parts) - top >= depth - 1:
            dirs_below = list(dirs)
            dirs[:] = []  # list this folder, descend no further
        else:
            dirs_below = dirs
        for name in [*files, *dirs_below]:
            m = pattern.match(name)
            if m is None or _pid_alive(int(m[1])):
                continue
            tmp = Path(root) / name
            try:
                shutil.rmtree(tmp) if tmp.is_dir() and not tmp.is_symlink() else tmp.unlink()
            except FileNotFoundError:
                continue
            removed.append(tmp)
            if name in dirs:
                dirs.remove(name)
    return sorted(removed)


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; rename it into place on success.

    The temporary name is the writer's own (:func:`_tmp_name`): two processes that
    write the same path at once each rename a whole file of theirs, the last one
    wins, and no reader ever sees a mix. A temporary that a killed writer left is
    removed by :func:`remove_stale_temporaries`.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp_path = path.with_name(_tmp_name(path.name))
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    finally:
        if tmp_path.is_dir() and not tmp_path.is_symlink():
            shutil.rmtree(tmp_path, ignore_errors=True)
        elif tmp_path.exists() or tmp_path.is_symlink():
            tmp_path.unlink()


@contextlib.contextmanager
def atomic_dir(path: str | Path) -> Iterator[Path]:
    """Yield a new, empty temporary folder next to ``path``; on success it takes the
    place of ``path`` (an older folder there is first moved aside under a temporary
    name and removed after): a reader finds the old folder, the new one, or for a
    moment none, never a half-written one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(_tmp_name(path.name))
    tmp.mkdir()
    try:
        yield tmp
        for _ in range(10):  # another writer of the same folder may come between
            old = None
            if path.is_dir() and not path.is_symlink():
                old = path.with_name(_tmp_name(path.name))
                try:
                    os.rename(path, old)
                except FileNotFoundError:
                    old = None
            elif path.exists() or path.is_symlink():
                path.unlink(missing_ok=True)
            try:
                os.rename(tmp, path)
            except OSError:  # a folder appeared there (ENOTEMPTY, EEXIST): again
                continue
            finally:
                if old is not None:
                    shutil.rmtree(old, ignore_errors=True)
            return
        raise OSError(f"could not move a new folder into place at {path}")
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


@contextlib.contextmanager
def file_lock(path: str | Path) -> Iterator[None]:
    """Hold an exclusive lock on ``path`` (created if needed) while the block runs;
    another process that asks for it waits. POSIX record locks (``fcntl.lockf``):
    they work across processes and, with lock support, on NFS, and are released
    when the holder dies, even by ``kill -9``."""
    import fcntl

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.lockf(fd, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.lockf(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    write_bytes_atomic(path, text.encode())


def save_npz(path: str | Path, **arrays: np.ndarray) -> None:
    """Write arrays to an uncompressed ``.npz`` atomically, byte-reproducibly.

    ``np.savez`` stamps zip entries with the current time; writing through a fixed
    timestamp keeps the same arrays giving the same bytes.
    """
    import zipfile

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_STORED) as zf:
        for name in sorted(arrays):
            arr = np.asarray(arrays[name])
            if arr.dtype == object:
                raise TypeError(f"save_npz: {name} is an object array")
            member = io.BytesIO()
            np.lib.format.write_array(member, arr, allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            zf.writestr(info, member.getvalue())
    write_bytes_atomic(path, buf.getvalue())


def npy_bytes(array: np.ndarray) -> bytes:
    """An array as ``.npy`` bytes (no pickle)."""
    buf = io.BytesIO()
    np.save(buf, np.ascontiguousarray(array), allow_pickle=False)
    return buf.getvalue()


def load_npz(path: str | Path) -> dict[str, np.ndarray]:
    """Read an ``.npz`` written by :func:`save_npz` into a plain dict."""
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


def write_json_atomic(path: str | Path, obj: object) -> None:
    """Write ``obj`` as sorted, indented JSON atomically."""
    write_text_atomic(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


def files_state(paths) -> str:
    """A hash (16 hex digits) of each path's size and modification time (ns), or of
    its absence: it changes when a file is written, added or removed, without reading
    it. A rule's param in place of per-sample input files."""
    digest = hashlib.sha256()
    for path in paths:
        try:
            st = os.stat(path)
            digest.update(f"{path}\0{st.st_size}\0{st.st_mtime_ns}\n".encode())
        except OSError:
            digest.update(f"{path}\0missing\n".encode())
    return digest.hexdigest()[:16]

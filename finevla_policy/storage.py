"""Atomic writes and stable ids, shared by both packages (finevla_policy never imports
finevla_pipeline; ``finevla_pipeline.storage`` re-exports these with its data-root layout).

Writes go to a temporary sibling named with the writer's pid and host, then rename; a
directory is swapped in with renameat2(RENAME_EXCHANGE) where the kernel has it, and stale
siblings of killed writers are swept at the next write of the same target.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import errno
import functools
import hashlib
import json
import os
import re
import shutil
import socket
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import polars as pl


def _umask() -> int:
    """The process umask (read without changing it where /proc allows)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except OSError:
        pass
    old = os.umask(0o022)
    os.umask(old)
    return old


STALE_AFTER_S = 24 * 3600.0  # a temp sibling whose owner cannot be checked: swept when older


def _host() -> str:
    return re.sub(r"[^A-Za-z0-9]", "", socket.gethostname())[:32]


def _owner_tag() -> str:
    """``p<pid>h<host>``: in every temp sibling's name, so a later writer can tell whether
    the process that made it is gone."""
    return f"p{os.getpid()}h{_host()}"


def pid_alive(pid: int) -> bool:
    """Is a process with this pid running on this host (a foreign one counts as alive)?"""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _stale(entry: os.DirEntry[str], name: str, now: float) -> bool:
    """Is ``entry`` a temp sibling of ``name`` made by these helpers and abandoned?"""
    rest = entry.name[len(name) + 2:]  # after ".<name>."
    m = re.match(r"^p(\d+)h([A-Za-z0-9]*)\.[a-z0-9_]+.*\.tmp$", rest)
    if m and m.group(2) == _host():
        return int(m.group(1)) != os.getpid() and not pid_alive(int(m.group(1)))
    ours = m or re.match(r"^[a-z0-9_]{8}.*\.tmp$", rest) or re.match(r"^old-\d+$", rest)
    try:
        age = now - entry.stat(follow_symlinks=False).st_mtime
    except OSError:
        return False
    return bool(ours) and age > STALE_AFTER_S


def sweep_stale_siblings(path: str | os.PathLike[str]) -> list[Path]:
    """Remove the temp siblings of ``path`` left by killed writers (see :func:`_stale`):
    only names these helpers make (``.<name>.<owner>.<random>….tmp``), only when their
    process is no longer running on this host, or (another host, older names) after
    :data:`STALE_AFTER_S`. Returns what was removed."""
    target = Path(path)
    prefix, now, removed = f".{target.name}.", time.time(), []
    try:
        entries = [e for e in os.scandir(target.parent) if e.name.startswith(prefix)]
    except FileNotFoundError:
        return []
    for e in entries:
        if _stale(e, target.name, now):
            p = Path(e.path)
            if e.is_dir(follow_symlinks=False):
                shutil.rmtree(p, ignore_errors=True)
            else:
                p.unlink(missing_ok=True)
            removed.append(p)
    return removed


def _tmp_sibling(path: Path, suffix: str = "") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    sweep_stale_siblings(path)
    fd, name = tempfile.mkstemp(prefix=f".{path.name}.{_owner_tag()}.", suffix=suffix + ".tmp",
                                dir=path.parent)
    # mkstemp makes the file 0600; the output gets the mode a plain open() would give it
    os.fchmod(fd, 0o666 & ~_umask())
    os.close(fd)
    return Path(name)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary file path next to ``path``; rename it over ``path`` on success.

    On an exception the temporary file is removed and ``path`` is left untouched.
    """
    target = Path(path)
    tmp = _tmp_sibling(target, suffix=target.suffix)
    try:
        yield tmp
        os.replace(tmp, target)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def atomic_dir(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a fresh temporary directory next to ``path``; swap it in on success.

    The old directory (if any) is moved aside and deleted only after the new one is in
    place, so readers never see a half-written directory.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    sweep_stale_siblings(target)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.{_owner_tag()}.", suffix=".tmp",
                                dir=target.parent))
    os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes it 0700; give it a plain mkdir's mode
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if target.exists() and _exchange(tmp, target):
        shutil.rmtree(tmp, ignore_errors=True)  # tmp now holds the old directory
        return
    old = None
    if target.exists():  # no atomic exchange here: a short window without ``path``
        old = target.parent / f".{target.name}.old-{os.getpid()}"
        shutil.rmtree(old, ignore_errors=True)
        os.replace(target, old)
    os.replace(tmp, target)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


_RENAME_EXCHANGE = 2  # linux/fs.h
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap two paths with Linux's ``renameat2(RENAME_EXCHANGE)``.

    Returns False where the call is unavailable (other OS, old kernel or libc, a file
    system without support), so the caller falls back to two renames."""
    fn = _renameat2()
    if fn is None:
        return False
    rc = fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP, errno.EXDEV):
        return False
    raise OSError(err, f"renameat2 exchange {a} <-> {b}: {os.strerror(err)}")


@functools.cache
def _libc() -> ctypes.CDLL | None:
    name = ctypes.util.find_library("c")
    if sys.platform != "linux" or not name:
        return None
    return ctypes.CDLL(name, use_errno=True)


@functools.cache
def _renameat2():
    """libc's ``renameat2`` with its signature set, or None where libc lacks it."""
    libc = _libc()
    fn = getattr(libc, "renameat2", None) if libc is not None else None
    if fn is not None:
        fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p,
                       ctypes.c_uint]
        fn.restype = ctypes.c_int
    return fn


def write_parquet(df: pl.DataFrame, path: str | os.PathLike[str]) -> Path:
    """Write a polars frame atomically (zstd, statistics on). Returns the path."""
    target = Path(path)
    with atomic_path(target) as tmp:
        df.write_parquet(tmp, compression="zstd", statistics=True)
    return target


def write_bytes(data: bytes, path: str | os.PathLike[str]) -> Path:
    target = Path(path)
    with atomic_path(target) as tmp:
        tmp.write_bytes(data)
    return target


def write_json(obj: Any, path: str | os.PathLike[str]) -> Path:
    return write_bytes(
        (json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n").encode(), path
    )


def content_hash(*parts: Any) -> str:
    """Stable sha256 of JSON-serialisable parts (sorted keys), first 16 hex digits."""
    h = hashlib.sha256()
    for part in parts:
        if isinstance(part, bytes):
            h.update(part)
        else:
            h.update(json.dumps(part, sort_keys=True, default=str).encode())
        h.update(b"\x00")
    return h.hexdigest()[:16]


def file_hash(path: str | os.PathLike[str], chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def episode_id(source: str, episode_index: int) -> str:
    """The stable episode id of DESIGN.md: ``"<source>/<episode_index>"``."""
    return f"{source}/{int(episode_index)}"

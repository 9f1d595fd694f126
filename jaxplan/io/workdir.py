"""Run directories: read-only checks before anything is written, an exclusive lock, atomic files.

A run (``train.py``) or an evaluation (``eval.py``) that writes to ``DIR`` first checks, without
writing, that ``DIR`` can be used (:func:`check_dir`, :func:`check_kind`), then holds
:class:`WorkdirLock` on ``DIR/.lock`` for as long as it writes. The lock is ``fcntl.flock``:
non-blocking, exclusive, and released by the kernel when the process ends, however it ends, so a
killed run never leaves a stale lock. The lock file keeps the holder's pid for the error message.

Every error is a :class:`WorkdirError` with a one-line message that names the path.
"""

from __future__ import annotations

import errno
import fcntl
import os
import uuid
from pathlib import Path

from jaxplan.io.checkpoint import _fsync_dir, write_error

__all__ = [
    "LOCK_FILE",
    "WorkdirError",
    "WorkdirLock",
    "atomic_write",
    "check_dir",
    "check_kind",
    "check_unlocked",
]

LOCK_FILE = ".lock"


class WorkdirError(ValueError):
    """The workdir cannot be used (with this config). The message is one line."""


def check_kind(path: Path, kind: str) -> None:
    """Checks that ``path``, if it exists, is a ``"file"`` or a ``"dir"``.

    Raises:
        WorkdirError: it exists and is the other kind.
    """
    if not path.exists():
        return
    found = "dir" if path.is_dir() else "file"
    if found != kind:
        want = "a directory" if kind == "dir" else "a file"
        raise WorkdirError(f"{path} is {'a directory' if found == 'dir' else 'a file'}, not {want}")


def check_dir(path: Path, what: str) -> None:
    """Checks, without writing, that ``path`` is (or can be created as) a writable directory.

    Args:
        path: the directory.
        what: how the message names it, e.g. ``"--workdir"``.

    Raises:
        WorkdirError: ``path`` or one of its ancestors is a file, or the directory (or the
            nearest existing ancestor, where it would be created) is not writable.
    """
    path = Path(os.path.abspath(path))
    existing = path
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        if existing == path:
            raise WorkdirError(f"{what} {path} is a file, not a directory")
        raise WorkdirError(f"{what} {path} cannot be created: {existing} is a file")
    if not os.access(existing, os.W_OK | os.X_OK):
        if existing == path:
            raise WorkdirError(f"{what} {path} is not writable")
        raise WorkdirError(f"{what} {path} cannot be created: {existing} is not writable")


def atomic_write(path: Path, data: str | bytes) -> None:
    """Writes ``path`` so that it is either the old or the new content: tmp + fsync + replace.

    Raises:
        OSError: naming ``path`` (a full disk, a file-size limit, ...); nothing is left of the
            new content and the old one is untouched.
    """
    path = Path(path)
    raw = data.encode() if isinstance(data, str) else data
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")
    try:
        with open(tmp, "wb") as f:
            f.write(raw)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise write_error(path, e) from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def _flock(fd: int, workdir: Path) -> None:
    """Takes the exclusive lock on ``fd`` or closes it and raises a one-line error."""
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as e:
        holder = os.read(fd, 64).decode(errors="replace").strip()
        os.close(fd)
        if e.errno not in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
            raise WorkdirError(f"cannot lock workdir {workdir}: {e.strerror}") from None
        pid = f" (pid {holder})" if holder.isdigit() else ""
        raise WorkdirError(
            f"workdir {workdir} is in use by another run{pid}: wait for it to end "
            "or use another --workdir"
        ) from None


def check_unlocked(workdir: str | os.PathLike) -> None:
    """Checks, without writing, that no other process holds the lock of ``workdir``.

    Raises:
        WorkdirError: it is held (naming the holder's pid when known).
    """
    path = Path(workdir) / LOCK_FILE
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return  # no lock file (or none readable): nobody has held it
    _flock(fd, Path(workdir))
    os.close(fd)  # releases the probe's lock


class WorkdirLock:
    """Exclusive, non-blocking lock on ``DIR/.lock`` (created with ``DIR`` if missing).

    Use as a context manager; the lock is released on exit or when the process dies.

    Raises:
        WorkdirError: another process holds the lock (its pid is named when known), or the lock
            file cannot be created.
    """

    def __init__(self, workdir: str | os.PathLike) -> None:
        self.workdir = Path(workdir)
        self.path = self.workdir / LOCK_FILE
        self._fd: int | None = None

    def __enter__(self) -> WorkdirLock:
        try:
            self.workdir.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            raise WorkdirError(
                f"cannot lock workdir {self.workdir}: {e.strerror} ({self.path})"
            ) from None
        _flock(fd, self.workdir)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd
        return self

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            os.ftruncate(self._fd, 0)  # no stale pid for the next holder's rivals to read
            os.close(self._fd)  # closing the descriptor releases the flock
            self._fd = None

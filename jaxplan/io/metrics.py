"""Crash-safe JSON-lines metrics log.

One JSON object per line, written strictly (no ``NaN``/``Infinity`` tokens: non-finite floats
are stored as ``null``). Each :meth:`MetricsLog.append` flushes and fsyncs its line, so after a
crash at most the last line is damaged; :func:`read` skips such a line. On resume,
:func:`truncate_after` drops the rows written after the restored checkpoint so that the resumed
run's log equals that of a run that was never killed.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from jaxplan.io.checkpoint import write_error
from jaxplan.io.workdir import atomic_write

__all__ = ["MetricsLog", "read", "rewrite", "to_jsonable", "truncate_after"]


def to_jsonable(x: Any) -> Any:
    """Converts a metrics value to plain JSON types.

    numpy / jax scalars and 0-d arrays become Python ``bool``/``int``/``float``; larger arrays
    become nested lists; mappings and sequences are converted recursively (mapping keys become
    ``str``); non-finite floats become ``None``.

    Args:
        x: the value.

    Returns:
        A value that ``json.dumps(..., allow_nan=False)`` accepts.

    Raises:
        TypeError: for values with no JSON equivalent.
    """
    if x is None or isinstance(x, (str, bool)):
        return x
    if isinstance(x, int):
        return int(x)
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, Mapping):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [to_jsonable(v) for v in x]
    if isinstance(x, (np.ndarray, np.generic)) or hasattr(x, "__array__"):
        arr = np.asarray(x)
        if arr.dtype.kind == "b":
            return arr.tolist()
        if arr.dtype.kind in "iu":
            return arr.tolist()
        if arr.dtype.kind == "f" or arr.dtype.name == "bfloat16":
            return to_jsonable(arr.astype(np.float64).tolist())
        if arr.dtype.kind in "US":
            return arr.tolist()
        raise TypeError(f"cannot log an array of dtype {arr.dtype}")
    raise TypeError(f"cannot log a value of type {type(x).__name__}")


def _repair_tail(path: Path) -> None:
    """Makes sure the file ends in a newline so that the next line starts cleanly.

    An unterminated last line is the remnant of an interrupted append: it is kept (terminated)
    if it is valid JSON, otherwise cut off.
    """
    if not path.exists():
        return
    with open(path, "rb+") as f:
        f.seek(0, os.SEEK_END)
        size = f.tell()
        if size == 0:
            return
        f.seek(size - 1)
        if f.read(1) == b"\n":
            return
        f.seek(0)
        data = f.read()
        start = data.rfind(b"\n") + 1
        try:
            json.loads(data[start:])
            f.seek(0, os.SEEK_END)
            f.write(b"\n")
        except ValueError:
            f.truncate(start)
        f.flush()
        os.fsync(f.fileno())


class MetricsLog:
    """Append-only JSON-lines metrics file.

    The file is opened for each :meth:`append` (cheap next to the fsync), so it is safe to call
    :func:`truncate_after` on the same path between appends.

    Args:
        path: the ``.jsonl`` file; parent directories are created. An existing file is appended
            to (after repairing a damaged last line).
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        _repair_tail(self.path)

    def append(self, row: Mapping[str, Any]) -> None:
        """Appends one row as a line, then flushes and fsyncs it.

        Args:
            row: mapping of metric name to value (see :func:`to_jsonable` for accepted values).
        """
        line = json.dumps(to_jsonable(dict(row)), allow_nan=False, separators=(",", ":"))
        data = memoryview((line + "\n").encode())
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            start = os.lseek(fd, 0, os.SEEK_END)
            try:
                while data:
                    data = data[os.write(fd, data) :]
                os.fsync(fd)
            except OSError as e:  # a full disk or a file-size limit: no partial line is kept
                try:
                    os.ftruncate(fd, start)
                except OSError:
                    pass  # _repair_tail cuts it off at the next open
                raise write_error(self.path, e) from None
        finally:
            os.close(fd)

    @staticmethod
    def read(path: str | os.PathLike) -> list[dict[str, Any]]:
        """Same as the module-level :func:`read`."""
        return read(path)


def read(path: str | os.PathLike) -> list[dict[str, Any]]:
    """Reads all rows of a metrics file.

    Args:
        path: the ``.jsonl`` file. A missing file reads as no rows.

    Returns:
        The rows in file order. A damaged (unparsable or non-object) last line, the trace of a
        crash mid-append, is skipped; blank lines are ignored.

    Raises:
        ValueError: a line other than the last is damaged.
    """
    path = Path(path)
    if not path.exists():
        return []
    lines = [(i, ln) for i, ln in enumerate(path.read_bytes().split(b"\n"), 1) if ln.strip()]
    rows = []
    for j, (lineno, line) in enumerate(lines):
        try:
            row = json.loads(line)
            if not isinstance(row, dict):
                raise ValueError("not a JSON object")
        except (ValueError, UnicodeDecodeError) as e:
            if j == len(lines) - 1:
                break
            raise ValueError(f"metrics file {path} is damaged at line {lineno}: {e}") from None
        rows.append(row)
    return rows


def truncate_after(path: str | os.PathLike, step_key: str, step: int | float) -> None:
    """Atomically rewrites a metrics file keeping only rows with ``row[step_key] <= step``.

    Rows without ``step_key`` (or with ``null`` there) are dropped, as is a damaged last line.
    A missing file is left missing.

    Args:
        path: the ``.jsonl`` file.
        step_key: name of the step column, e.g. ``"step"``.
        step: last step to keep (the step of the checkpoint being resumed).
    """
    path = Path(path)
    if not path.exists():
        return
    kept = [
        r
        for r in read(path)
        if isinstance(r.get(step_key), (int, float))
        and not isinstance(r.get(step_key), bool)
        and r[step_key] <= step
    ]
    rewrite(path, kept)


def rewrite(path: str | os.PathLike, rows: list[Mapping[str, Any]]) -> None:
    """Atomically replaces a metrics file by ``rows`` (tmp file + fsync + ``os.replace``).

    Args:
        path: the ``.jsonl`` file (created if missing).
        rows: the rows, in file order (see :func:`to_jsonable` for accepted values).
    """
    lines = [json.dumps(to_jsonable(dict(r)), allow_nan=False, separators=(",", ":")) for r in rows]
    atomic_write(Path(path), "".join(line + "\n" for line in lines))

"""Safe, atomic, pickle-free checkpoints of arbitrary pytrees.

On-disk format (``"jaxplan-ckpt-1"``)::

    <ckpt_root>/
        step_0000001000/
            state.msgpack   # flax.serialization.msgpack_serialize(to_state_dict(pytree)), numpy
            meta.json       # {"step", "config_hash", "sha256", "format", **extra}
        .tmp-step_0000002000-<pid>-<hex>/   # a save in progress (or a crashed one): ignored

``state.msgpack`` holds only msgpack maps, strings, numbers and flax's ndarray extension (shape,
dtype name, raw bytes), so loading it cannot run code: nothing here ever touches ``pickle``.
``meta.json`` carries the SHA-256 of ``state.msgpack``, which is verified before decoding.

A save writes everything into a temporary sibling directory, fsyncs the files and the directory,
then ``os.replace``-s it into place, so a ``step_*`` directory is either complete or absent.
Older checkpoints are pruned only after the new one is in place. A single writer per
``ckpt_root`` is assumed (``train.py`` holds the workdir lock, see ``jaxplan.io.workdir``).

Why not orbax's ``CheckpointManager`` (orbax-checkpoint 0.12.13, tried for issue 11): it gives
atomic step folders (``step_prefix="step"``, ``step_format_fixed_length=10`` even name them as
here), keep-N and the latest step, but it cannot keep two guarantees. (1) A damaged checkpoint
is not detected: with one byte of a ``StandardSave`` of a float32 array flipped in its OCDBT
data file, ``restore`` returned the wrong numbers without an error (we verify a SHA-256 of
``state.msgpack`` first, ``tests/test_io.py::test_error_flipped_byte``). (2) Its step folder
holds ``_CHECKPOINT_METADATA``, ``commit_success.txt`` and an item folder of tensorstore files,
so the layout the kill-and-resume and damaged-checkpoint tests check (``meta.json`` +
``state.msgpack``) does not hold unchanged. Neither it nor this module ever unpickles.
"""

from __future__ import annotations

import errno
import hashlib
import json
import operator
import os
import re
import shutil
import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import serialization, traverse_util

from jaxplan import params as table

__all__ = [
    "FORMAT",
    "CheckpointError",
    "check_networks",
    "config_hash",
    "write_error",
    "all_steps",
    "latest_step",
    "read_meta",
    "restore",
    "save",
    "step_dir",
]

FORMAT = "jaxplan-ckpt-1"
STATE_FILE = "state.msgpack"
META_FILE = "meta.json"
_RESERVED_META = ("step", "config_hash", "sha256", "format")
_STEP_RE = re.compile(r"^step_(\d+)$")
_TMP_PREFIX = ".tmp-"
_HASH_LEN = 16  # hex chars of the config hash (64 bits)


class CheckpointError(ValueError):
    """A checkpoint is missing, damaged, from another config, or does not fit the target."""


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------


def config_hash(config_json_str: str | Mapping[str, Any]) -> str:
    """Hashes a configuration independently of key order and whitespace.

    Args:
        config_json_str: the configuration as a JSON string (a mapping is accepted too and
            treated as ``json.dumps(mapping)``).

    Returns:
        The first 16 hex characters of the SHA-256 of the canonical JSON (sorted keys, no
        whitespace, ASCII) of :func:`jaxplan.params.hash_view` of the config: keys added to the
        config after the first release are left out while they hold their default, so a run
        made before they existed has the same hash (and resumes).
    """
    obj = json.loads(config_json_str) if isinstance(config_json_str, str) else config_json_str
    obj = table.hash_view(obj)
    canonical = json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(canonical.encode("utf-8")).hexdigest()[:_HASH_LEN]


def step_dir(ckpt_root: str | os.PathLike, step: int) -> Path:
    """Path of the checkpoint directory of ``step`` (it need not exist)."""
    return Path(ckpt_root) / f"step_{operator.index(step):010d}"


def _fsync_dir(path: Path) -> None:
    """fsyncs a directory so that renames/creations in it are durable (best effort)."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_error(path: str | os.PathLike, err: OSError) -> OSError:
    """``err`` of a failed write as a one-line ``OSError`` that names ``path`` (same errno).

    A failing ``write()`` / ``fsync()`` names no file (``[Errno 27] File too large``); the
    caller knows which file it was writing, and says so: ``[Errno 27] cannot write PATH: File
    too large (a file-size limit: ulimit -f?)``.
    """
    hints = {errno.ENOSPC: " (the disk is full)", errno.EFBIG: " (a file-size limit: ulimit -f?)"}
    reason = (err.strerror or str(err)).replace("\n", " ")
    return OSError(err.errno, f"cannot write {path}: {reason}{hints.get(err.errno, '')}")


def _write_file(path: Path, data: bytes, name: Path | None = None) -> None:
    """Writes and fsyncs ``path``; an ``OSError`` names ``name`` (default ``path``)."""
    try:
        with open(path, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    except OSError as e:
        raise write_error(name or path, e) from None


def _is_prng_key(x: Any) -> bool:
    return isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def _leaf_to_numpy(x: Any) -> Any:
    """Converts an array-like leaf to a host numpy array; other leaves (str, None) pass."""
    if _is_prng_key(x):
        return np.asarray(jax.random.key_data(x))
    if isinstance(x, (jax.Array, np.ndarray, np.generic, bool, int, float, complex)):
        return np.asarray(x)
    return x


def _list_steps(root: Path) -> list[int]:
    if not root.is_dir():
        return []
    steps = []
    for entry in root.iterdir():
        m = _STEP_RE.match(entry.name)
        if m and entry.is_dir():
            steps.append(int(m.group(1)))
    return sorted(steps)


def _flat(state: Any) -> dict[tuple[str, ...], Any]:
    if not isinstance(state, dict):
        return {(): state}
    return traverse_util.flatten_dict(state, keep_empty_nodes=True)


def _fmt_key(key: tuple[str, ...]) -> str:
    return "/".join(str(k) for k in key) or "<root>"


# --------------------------------------------------------------------------------------------
# Public API
# --------------------------------------------------------------------------------------------


def latest_step(ckpt_root: str | os.PathLike) -> int | None:
    """Newest checkpointed step under ``ckpt_root``, or ``None`` when there is none.

    Only ``step_<N>`` directories count; temporary directories of unfinished saves are ignored.
    """
    steps = _list_steps(Path(ckpt_root))
    return steps[-1] if steps else None


def all_steps(ckpt_root: str | os.PathLike) -> list[int]:
    """Every checkpointed step under ``ckpt_root``, oldest first."""
    return _list_steps(Path(ckpt_root))


def read_meta(ckpt_root: str | os.PathLike, step: int) -> dict[str, Any]:
    """The checked ``meta.json`` of the checkpoint of ``step`` (the state is not read).

    Raises:
        CheckpointError: it is missing, unreadable or not of this format.
    """
    return _read_meta(step_dir(ckpt_root, step))


def save(
    ckpt_root: str | os.PathLike,
    step: int,
    pytree: Any,
    config_hash: str,
    extra: Mapping[str, Any] | None = None,
    keep: int | None = 3,
) -> Path:
    """Atomically writes a checkpoint of ``pytree`` at ``step``.

    Args:
        ckpt_root: directory holding all checkpoints of a run (created if missing).
        step: non-negative training step; an existing checkpoint of the same step is replaced.
        pytree: any flax-serialisable pytree (dicts, lists, tuples, namedtuples such as optax
            states, flax struct dataclasses) of arrays / scalars. Typed PRNG keys are stored as
            their raw key data.
        config_hash: hash of the run's configuration (see :func:`config_hash`).
        extra: further JSON-serialisable entries for ``meta.json`` (must not use the reserved
            keys ``step``, ``config_hash``, ``sha256``, ``format``).
        keep: number of newest checkpoints to keep (``None`` keeps all). The one just written
            is never deleted.

    Returns:
        The path of the new checkpoint directory.

    Raises:
        ValueError: bad ``step``/``keep``/``extra``.
    """
    step = operator.index(step)
    if step < 0:
        raise ValueError(f"checkpoint step must be >= 0, got {step}")
    if keep is not None and keep < 1:
        raise ValueError(f"keep must be >= 1 or None, got {keep}")
    extra = dict(extra or {})
    clash = sorted(set(extra) & set(_RESERVED_META))
    if clash:
        raise ValueError(f"extra metadata uses reserved keys {clash}")

    root = Path(ckpt_root)
    root.mkdir(parents=True, exist_ok=True)
    final = step_dir(root, step)

    state = jax.tree.map(_leaf_to_numpy, serialization.to_state_dict(pytree))
    data = serialization.msgpack_serialize(state)
    meta = {
        "step": step,
        "config_hash": str(config_hash),
        "sha256": hashlib.sha256(data).hexdigest(),
        "format": FORMAT,
        **extra,
    }
    meta_bytes = (json.dumps(meta, indent=2, sort_keys=True, allow_nan=False) + "\n").encode()

    tmp = root / f"{_TMP_PREFIX}{final.name}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        _write_file(tmp / STATE_FILE, data, final / STATE_FILE)
        _write_file(tmp / META_FILE, meta_bytes, final / META_FILE)
        _fsync_dir(tmp)
        if final.exists():
            # rename() cannot replace a non-empty directory: move the old one aside first.
            old = root / f"{_TMP_PREFIX}old-{final.name}-{uuid.uuid4().hex[:8]}"
            os.replace(final, old)
            os.replace(tmp, final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, final)
        _fsync_dir(root)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise

    # Prune only now that the new checkpoint is durable.
    if keep is not None:
        steps = _list_steps(root)
        for old_step in steps[:-keep]:
            if old_step != step:
                shutil.rmtree(step_dir(root, old_step), ignore_errors=True)
    # Leftovers of crashed saves (single writer per root assumed).
    for entry in root.iterdir():
        if entry.name.startswith(_TMP_PREFIX) and entry.is_dir():
            shutil.rmtree(entry, ignore_errors=True)
    _fsync_dir(root)
    return final


def _read_meta(path: Path) -> dict[str, Any]:
    meta_path = path / META_FILE
    try:
        meta = json.loads(meta_path.read_text())
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint at {path} is damaged: {META_FILE} is missing") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise CheckpointError(
            f"checkpoint at {path} is damaged: cannot read {META_FILE} ({e})"
        ) from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"checkpoint at {path} is damaged: {META_FILE} is not an object")
    if meta.get("format") != FORMAT:
        raise CheckpointError(
            f"checkpoint at {path} has format {meta.get('format')!r}, expected {FORMAT!r}"
        )
    missing = [k for k in _RESERVED_META if k not in meta]
    if missing:
        raise CheckpointError(f"checkpoint at {path} is damaged: {META_FILE} lacks {missing}")
    return meta


def _check_keys(path: Path, tgt_flat: dict, got_flat: dict) -> None:
    """Raises ``CheckpointError`` naming up to three missing and three unexpected keys."""
    missing = sorted(set(tgt_flat) - set(got_flat))
    unexpected = sorted(set(got_flat) - set(tgt_flat))
    if missing or unexpected:
        parts = []
        if missing:
            parts.append(f"missing keys {[_fmt_key(k) for k in missing[:3]]}")
        if unexpected:
            parts.append(f"unexpected keys {[_fmt_key(k) for k in unexpected[:3]]}")
        more = len(missing) + len(unexpected) - min(len(missing), 3) - min(len(unexpected), 3)
        suffix = f" (+{more} more)" if more > 0 else ""
        raise CheckpointError(
            f"checkpoint at {path} does not match the target structure: {'; '.join(parts)}{suffix}"
        )


def _fill_leaf(path: Path, name: str, want: Any, got: Any) -> Any:
    """The checkpoint's leaf ``got`` as the target's leaf ``want`` holds it (type, shape,
    dtype checked; ``name`` is its key in the error)."""
    if want is traverse_util.empty_node or want is None or isinstance(want, str):
        if type(got) is not type(want) and not (want is None and got is None):
            raise CheckpointError(
                f"checkpoint at {path} does not match the target structure at {name}: "
                f"expected {type(want).__name__}, found {type(got).__name__}"
            )
        return got
    if not isinstance(got, (np.ndarray, np.generic, bool, int, float, complex)):
        raise CheckpointError(
            f"checkpoint at {path} does not match the target structure at {name}: "
            f"expected an array, found {type(got).__name__}"
        )
    got = np.asarray(got)
    is_key = _is_prng_key(want)
    ref = jax.random.key_data(want) if is_key else want
    want_shape = tuple(getattr(ref, "shape", np.shape(ref)))
    want_dtype = np.dtype(getattr(ref, "dtype", np.asarray(ref).dtype))
    if got.shape != want_shape:
        raise CheckpointError(
            f"checkpoint at {path} does not match the target structure at {name}: "
            f"shape {got.shape} != target shape {want_shape}"
        )
    if got.dtype != want_dtype and not np.can_cast(got.dtype, want_dtype, "same_kind"):
        raise CheckpointError(
            f"checkpoint at {path} does not match the target structure at {name}: "
            f"dtype {got.dtype} cannot be cast to target dtype {want_dtype}"
        )
    if is_key:
        value = jax.random.wrap_key_data(
            jnp.asarray(got, want_dtype), impl=jax.random.key_impl(want)
        )
    elif isinstance(want, (jax.Array, jax.ShapeDtypeStruct)):
        value = jnp.asarray(got, dtype=want_dtype)
    elif isinstance(want, (np.ndarray, np.generic)):
        value = np.array(got, dtype=want_dtype)  # copy: the decoded buffer is read-only
        if isinstance(want, np.generic):
            value = value[()]
    elif isinstance(want, (bool, int, float, complex)):
        value = type(want)(got.item())
    else:
        value = np.array(got, dtype=want_dtype)
    return value


def _check_and_fill(path: Path, target: Any, state: Any) -> Any:
    """Checks ``state`` against ``target``'s structure and returns it restored into ``target``."""
    tgt_state = serialization.to_state_dict(target)
    tgt_flat, got_flat = _flat(tgt_state), _flat(state)
    _check_keys(path, tgt_flat, got_flat)
    out_flat = {
        key: _fill_leaf(path, _fmt_key(key), want, got_flat[key]) for key, want in tgt_flat.items()
    }
    if not isinstance(tgt_state, dict):
        filled = out_flat[()]
    else:
        filled = traverse_util.unflatten_dict(out_flat)
    try:
        return serialization.from_state_dict(target, filled)
    except (ValueError, KeyError, TypeError) as e:
        raise CheckpointError(
            f"checkpoint at {path} does not match the target structure: {e}"
        ) from None


def restore(
    ckpt_root: str | os.PathLike,
    target: Any,
    config_hash: str,
    step: int | None = None,
) -> tuple[Any, dict[str, Any]]:
    """Restores a checkpoint into the structure of ``target``.

    Checks, in order: the checkpoint exists, ``meta.json`` is readable and of this format, the
    config hash matches, the SHA-256 of ``state.msgpack`` matches, msgpack decoding succeeds,
    and keys / shapes (and castable dtypes) match ``target``.

    Args:
        ckpt_root: directory holding the run's checkpoints.
        target: pytree with the expected structure (concrete arrays or ``jax.ShapeDtypeStruct``
            leaves). Leaves come back with the target's dtype: jax arrays (on the default
            device) for jax/abstract leaves, numpy for numpy leaves, Python scalars for Python
            scalars. ``None`` returns the raw nested state dict without structure checks.
        config_hash: hash of the current configuration; must equal the stored one.
        step: step to restore; ``None`` means :func:`latest_step`.

    Returns:
        ``(pytree, meta)``: the restored pytree and the parsed ``meta.json``.

    Raises:
        CheckpointError: with a one-line message naming the checkpoint path.
    """
    root = Path(ckpt_root)
    if step is None:
        step = latest_step(root)
        if step is None:
            raise CheckpointError(f"no checkpoint found under {root}")
    path = step_dir(root, step)
    if not path.is_dir():
        raise CheckpointError(f"checkpoint at {path} does not exist")

    meta = _read_meta(path)
    if meta["config_hash"] != config_hash:
        raise CheckpointError(
            f"checkpoint at {path} was written by a different config "
            f"(hash {meta['config_hash']} != {config_hash}); "
            "use a new --workdir or the original config"
        )
    if meta["step"] != step:
        raise CheckpointError(
            f"checkpoint at {path} is damaged: {META_FILE} says step {meta['step']}"
        )

    state_path = path / STATE_FILE
    try:
        data = state_path.read_bytes()
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint at {path} is damaged: {STATE_FILE} is missing") from None
    except OSError as e:
        raise CheckpointError(
            f"checkpoint at {path} is damaged: cannot read {STATE_FILE} ({e})"
        ) from None
    digest = hashlib.sha256(data).hexdigest()
    if digest != meta["sha256"]:
        raise CheckpointError(
            f"checkpoint at {path} is damaged: sha256 of {STATE_FILE} is {digest[:12]}..., "
            f"{META_FILE} says {str(meta['sha256'])[:12]}..."
        )
    try:
        state = serialization.msgpack_restore(data)
    except Exception as e:  # msgpack raises a zoo of exception types on bad input
        raise CheckpointError(
            f"checkpoint at {path} is damaged: cannot decode {STATE_FILE} "
            f"({type(e).__name__}: {e})".replace("\n", " ")
        ) from None

    if target is None:
        return state, meta
    return _check_and_fill(path, target, state), meta


def check_networks(path: str | os.PathLike, params: Any, template: Any) -> Any:
    """Checks restored network params against ``template``'s dtypes and for finite values.

    A file cast to another dtype (``int32`` weights) or holding NaN / inf (a diverged run, a
    damaged write) would load and drive (at 0.26 m/s, issue 38): refused instead.

    Args:
        path: the file ``params`` were read from (named in the error).
        params: the restored pytree (the structure of ``template``, e.g. from
            ``flax.serialization.from_state_dict``).
        template: freshly initialised params of the same networks.

    Returns:
        ``params``.

    Raises:
        CheckpointError: ``PATH: LEAF has dtype int32, these networks need float32`` or
            ``PATH: LEAF holds N non-finite values (NaN or inf) of M``, for the first bad leaf.
    """
    want = traverse_util.flatten_dict(serialization.to_state_dict(template), sep="/")
    got = traverse_util.flatten_dict(serialization.to_state_dict(params), sep="/")
    for name, w in want.items():
        x = np.asarray(got[name])
        dtype = np.asarray(w).dtype
        if x.dtype != dtype:
            raise CheckpointError(
                f"{path}: {name} has dtype {x.dtype}, these networks need {dtype} "
                "(a file cast or written by another tool?)"
            )
        if x.dtype.kind in "fc":
            bad = int(np.size(x) - np.count_nonzero(np.isfinite(x)))
            if bad:
                raise CheckpointError(
                    f"{path}: {name} holds {bad} non-finite values (NaN or inf) of {x.size}: "
                    "the networks are unusable (a diverged run or a damaged file)"
                )
    return params

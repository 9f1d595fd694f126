"""Process-wide JAX settings: host devices on a CPU-only machine, the compilation cache.

Both are opt-in calls for entry points (scripts, ``tests/conftest.py``); importing jaxplan
changes nothing.

* :func:`use_host_devices` splits the CPU into ``n`` XLA host devices
  (``--xla_force_host_platform_device_count``) so that a batch sharded over ``jax.devices()``
  runs on every core. It must run before JAX initialises its backends (before the first
  ``jax.devices()``, array or ``jit``); importing ``jax`` first is fine. Overrides, strongest
  first: a ``--xla_force_host_platform_device_count`` already in ``XLA_FLAGS`` (left as is),
  ``JAXPLAN_HOST_DEVICES=N`` (``0`` or ``1``: one device), the ``n`` argument. The flag only
  affects the CPU platform: on a machine with an accelerator ``jax.devices()`` is still the
  accelerators.
* :func:`use_compilation_cache` turns on JAX's persistent compilation cache in
  ``$JAXPLAN_CACHE_DIR`` (default ``~/.cache/jaxplan/xla``; ``JAXPLAN_CACHE_DIR=off``
  disables it). A ``JAX_COMPILATION_CACHE_DIR`` set by the user wins. Compiled programs that
  took at least ``min_compile_s`` to compile are written there and reused by later processes
  with the same program, jax version and flags.

Typical entry point::

    from jaxplan import runtime
    runtime.use_host_devices()      # before anything touches a JAX device
    runtime.use_compilation_cache()
"""

from __future__ import annotations

import os
import sys

DEVICES_VAR = "JAXPLAN_HOST_DEVICES"
CACHE_VAR = "JAXPLAN_CACHE_DIR"
DEFAULT_CACHE_DIR = os.path.join("~", ".cache", "jaxplan", "xla")
_FLAG = "--xla_force_host_platform_device_count"
_OFF = ("0", "off", "false", "no", "none")


def _backends_initialised() -> bool:
    if "jax" not in sys.modules:
        return False
    from jax._src import xla_bridge

    return xla_bridge.backends_are_initialized()


def use_host_devices(n: int = 2) -> int:
    """Asks XLA for ``n`` host (CPU) devices; returns the count that will be in effect.

    Args:
        n: devices to split the CPU into when neither ``XLA_FLAGS`` nor ``JAXPLAN_HOST_DEVICES``
            says otherwise (2: this project's 2-core machine measured faster with two, see
            BENCHMARKS.md).

    Returns:
        The host device count the flags now ask for (1 when left at XLA's default).

    Raises:
        RuntimeError: JAX's backends are already initialised (the flag would be ignored).
    """
    flags = os.environ.get("XLA_FLAGS", "").split()
    for f in flags:
        if f.startswith(_FLAG + "="):
            return int(f.split("=", 1)[1])
    env = os.environ.get(DEVICES_VAR, "").strip()
    if env:
        if env.lower() in _OFF:
            return 1
        try:
            n = int(env)
        except ValueError:
            raise ValueError(
                f"{DEVICES_VAR}={env!r} is invalid: a positive integer (0 or 1: one device)"
            ) from None
    if n < 1:
        raise ValueError(f"n={n!r} is invalid: an int >= 1")
    if n == 1:
        return 1
    if _backends_initialised():
        raise RuntimeError(
            "use_host_devices() must run before JAX initialises its backends (before the first "
            "jax.devices(), array or jit); call it at the top of the entry point"
        )
    os.environ["XLA_FLAGS"] = " ".join(flags + [f"{_FLAG}={n}"])
    return n


def cache_dir() -> str | None:
    """The persistent compilation cache directory in use by default, or None when disabled."""
    user = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    if user:
        return user
    path = os.environ.get(CACHE_VAR, "").strip()
    if path.lower() in _OFF:
        return None
    return os.path.expanduser(path or DEFAULT_CACHE_DIR)


def use_compilation_cache(path: str | None = None, min_compile_s: float = 0.5) -> str | None:
    """Turns on JAX's persistent compilation cache; returns its directory (None: disabled).

    Args:
        path: the directory (None: :func:`cache_dir`).
        min_compile_s: only programs that took at least this long to compile are stored.
    """
    import jax

    path = path or cache_dir()
    if path is None:
        return None
    os.makedirs(path, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_s))
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path

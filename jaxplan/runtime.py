"""Process-wide JAX settings: host devices, several processes, the compilation cache.

All are opt-in calls for entry points (scripts, ``tests/conftest.py``); importing jaxplan
changes nothing.

* :func:`use_host_devices` splits the CPU into ``n`` XLA host devices
  (``--xla_force_host_platform_device_count``) so that a batch sharded over ``jax.devices()``
  runs on every core. It must run before JAX initialises its backends (before the first
  ``jax.devices()``, array or ``jit``); importing ``jax`` first is fine. Overrides, strongest
  first: a ``--xla_force_host_platform_device_count`` already in ``XLA_FLAGS`` (left as is),
  ``JAXPLAN_HOST_DEVICES=N`` (``0`` or ``1``: one device), the ``n`` argument. The flag only
  affects the CPU platform: on a machine with an accelerator ``jax.devices()`` is still the
  accelerators.
* :func:`use_distributed` joins this process to a multi-process run (``jax.distributed``): the
  coordinator's ``host:port``, the number of processes and this one's id, from its arguments
  or ``JAX_COORDINATOR_ADDRESS`` / ``JAX_NUM_PROCESSES`` / ``JAX_PROCESS_ID``. It must run
  before JAX initialises its backends as well; afterwards ``jax.devices()`` holds every
  process's devices. On CPU the cross-process collectives are gloo's (JAX's default).
* :func:`use_compilation_cache` turns on JAX's persistent compilation cache in
  ``$JAXPLAN_CACHE_DIR`` (default ``~/.cache/jaxplan/xla``; ``JAXPLAN_CACHE_DIR=off``
  disables it). A ``JAX_COMPILATION_CACHE_DIR`` set by the user wins. Compiled programs that
  took at least ``min_compile_s`` to compile are written there and reused by later processes
  with the same program, jax version and flags; ``JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS``
  set by the user sets that threshold (the tests use 0: their eager comparisons compile
  hundreds of tiny programs, each cheaper to read back than to compile again).

Typical entry point::

    from jaxplan import runtime
    runtime.use_host_devices()      # before anything touches a JAX device
    runtime.use_distributed()       # ditto; a no-op without a coordinator
    runtime.use_compilation_cache()
"""

from __future__ import annotations

import os
import sys

__all__ = [
    "CACHE_VAR",
    "COORDINATOR_VAR",
    "DEFAULT_CACHE_DIR",
    "DEFAULT_JOIN_TIMEOUT_S",
    "DEFAULT_MIN_COMPILE_S",
    "DEVICES_VAR",
    "MIN_COMPILE_VAR",
    "NUM_PROCESSES_VAR",
    "PROCESS_ID_VAR",
    "backends_initialised",
    "batch_sharding",
    "cache_dir",
    "constrain",
    "make_mesh",
    "min_compile_seconds",
    "place",
    "replicated",
    "use_compilation_cache",
    "use_distributed",
    "use_host_devices",
]

DEVICES_VAR = "JAXPLAN_HOST_DEVICES"
COORDINATOR_VAR = "JAX_COORDINATOR_ADDRESS"  # read by jax.distributed itself too
NUM_PROCESSES_VAR = "JAX_NUM_PROCESSES"
PROCESS_ID_VAR = "JAX_PROCESS_ID"
CACHE_VAR = "JAXPLAN_CACHE_DIR"
DEFAULT_CACHE_DIR = os.path.join("~", ".cache", "jaxplan", "xla")
_FLAG = "--xla_force_host_platform_device_count"
_OFF = ("0", "off", "false", "no", "none")
DEFAULT_JOIN_TIMEOUT_S = 300  # how long use_distributed waits for every process [s]


def backends_initialised() -> bool:
    """Whether JAX has initialised its backends in this process (device flags are then fixed)."""
    return _backends_initialised()


def _backends_initialised() -> bool:
    if "jax" not in sys.modules:
        return False
    from jax._src import xla_bridge

    return xla_bridge.backends_are_initialized()


def use_host_devices(n: int = 2) -> int:
    """Asks XLA for ``n`` host (CPU) devices; returns the count that will be in effect.

    Args:
        n: devices to split the CPU into when neither ``XLA_FLAGS`` nor ``JAXPLAN_HOST_DEVICES``
            says otherwise (2: on this project's 2-core machine the environment benchmark
            measured faster with two; ``train.py`` passes 1, training measured slower with two,
            see BENCHMARKS.md).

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


def _int_of(name: str, value, low: int) -> int:
    try:
        n = int(value)
    except (TypeError, ValueError):
        n = None
    if n is None or n < low or str(value).strip() != str(n):
        raise ValueError(f"{name}={value!r} is invalid: an integer >= {low}")
    return n


def use_distributed(
    coordinator: str | None = None,
    num_processes: int | str | None = None,
    process_id: int | str | None = None,
    timeout_s: int | str = DEFAULT_JOIN_TIMEOUT_S,
) -> tuple[int, int]:
    """Joins a multi-process run through ``jax.distributed.initialize``; returns (id, count).

    Each argument left ``None`` is read from its environment variable (``JAX_COORDINATOR_ADDRESS``,
    ``JAX_NUM_PROCESSES``, ``JAX_PROCESS_ID``). Without a coordinator (or with one process) this
    is a single-process run and nothing is initialised.

    The join says on stderr at once that it waits, for how many processes, where and how long.
    When they have not all joined within ``timeout_s`` the process prints a one-line
    ``error: ...`` and exits with code 2 (``os._exit``: JAX's coordination client would
    otherwise abort the process with a C++ stack trace, which Python cannot catch).

    Args:
        coordinator: ``host:port`` of process 0's coordinator service (e.g. ``127.0.0.1:9876``).
        num_processes: processes in the run (>= 1).
        process_id: this process's id in ``[0, num_processes)``.
        timeout_s: how long to wait for every process to join [s], an integer >= 1
            (``train.py --distributed_timeout``).

    Returns:
        ``(process_id, num_processes)`` in effect (``(0, 1)``: a single-process run).

    Raises:
        ValueError: a missing or invalid value (named in the message).
        RuntimeError: JAX's backends are already initialised.
    """
    timeout = _int_of("distributed_timeout", timeout_s, 1)
    coordinator = coordinator or os.environ.get(COORDINATOR_VAR, "").strip() or None
    if num_processes is None:
        num_processes = os.environ.get(NUM_PROCESSES_VAR)
    if process_id is None:
        process_id = os.environ.get(PROCESS_ID_VAR)
    if coordinator is None:
        if num_processes not in (None, "", 1, "1"):
            raise ValueError(
                f"num_processes={num_processes} needs a coordinator (--coordinator=HOST:PORT or "
                f"{COORDINATOR_VAR})"
            )
        return 0, 1
    host, _, port = coordinator.rpartition(":")
    if not host or not port.isdigit():
        raise ValueError(f"coordinator={coordinator!r} is invalid: HOST:PORT")
    if num_processes in (None, ""):
        raise ValueError(f"a coordinator needs num_processes (or {NUM_PROCESSES_VAR})")
    n = _int_of("num_processes", num_processes, 1)
    if process_id in (None, ""):
        raise ValueError(f"a coordinator needs process_id (or {PROCESS_ID_VAR})")
    i = _int_of("process_id", process_id, 0)
    if i >= n:
        raise ValueError(f"process_id={i} is invalid: must be < num_processes={n}")
    if n == 1:
        return 0, 1
    if _backends_initialised():
        raise RuntimeError(
            "use_distributed() must run before JAX initialises its backends (before the first "
            "jax.devices(), array or jit); call it at the top of the entry point"
        )
    import threading

    import jax

    who = f"process {i} of {n}"
    print(
        f"{who}: waiting up to {timeout} s for the other {n - 1} process(es) at coordinator "
        f"{coordinator} (--distributed_timeout=SECONDS)",
        file=sys.stderr,
        flush=True,
    )

    def give_up() -> None:
        print(
            f"error: {who}: the run's {n} processes did not all join at coordinator "
            f"{coordinator} within {timeout} s: start every --process_id in [0, {n}) with the "
            "same --coordinator and --num_processes, or raise --distributed_timeout",
            file=sys.stderr,
            flush=True,
        )
        os._exit(2)

    watchdog = threading.Timer(timeout, give_up)
    watchdog.daemon = True
    watchdog.start()
    try:  # JAX's own deadline later than the watchdog's, so that the watchdog speaks first
        jax.distributed.initialize(coordinator, n, i, initialization_timeout=timeout + 60)
    finally:
        watchdog.cancel()
    return i, n


def cache_dir() -> str | None:
    """The persistent compilation cache directory in use by default, or None when disabled."""
    user = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    if user:
        return user
    path = os.environ.get(CACHE_VAR, "").strip()
    if path.lower() in _OFF:
        return None
    return os.path.expanduser(path or DEFAULT_CACHE_DIR)


MIN_COMPILE_VAR = "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"
DEFAULT_MIN_COMPILE_S = 0.5


def min_compile_seconds() -> float:
    """The cache's threshold [s]: ``$JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS``, else 0.5."""
    text = os.environ.get(MIN_COMPILE_VAR, "").strip()
    if not text:
        return DEFAULT_MIN_COMPILE_S
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value >= 0:  # NaN too
        raise ValueError(f"{MIN_COMPILE_VAR}={text!r} is invalid: a number of seconds >= 0")
    return value


def use_compilation_cache(
    path: str | None = None, min_compile_s: float | None = None
) -> str | None:
    """Turns on JAX's persistent compilation cache; returns its directory (None: disabled).

    Args:
        path: the directory (None: :func:`cache_dir`).
        min_compile_s: only programs that took at least this long to compile [s] are stored
            (None: ``$JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS``, else 0.5).
    """
    import jax

    path = path or cache_dir()
    if path is None:
        return None
    if min_compile_s is None:
        min_compile_s = min_compile_seconds()
    os.makedirs(path, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", float(min_compile_s))
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
    return path


# ---------------------------------------------------------------------------------------------
# Sharding the scenario batch over devices (and processes): a configuration change
# ---------------------------------------------------------------------------------------------
def make_mesh(devices=None):
    """A 1-D ``jax.sharding.Mesh`` named ``batch`` over ``devices`` (default ``jax.devices()``)."""
    import jax
    import numpy as np
    from jax.sharding import Mesh

    devices = jax.devices() if devices is None else devices
    return Mesh(np.asarray(devices), ("batch",))


def batch_sharding(mesh):
    """Sharding of arrays whose leading axis is the scenario batch (None: no constraint)."""
    from jax.sharding import NamedSharding, PartitionSpec

    return None if mesh is None else NamedSharding(mesh, PartitionSpec("batch"))


def replicated(mesh):
    """The sharding that holds a full copy on every device of ``mesh``."""
    from jax.sharding import NamedSharding, PartitionSpec

    return NamedSharding(mesh, PartitionSpec())


def place(x, sharding):
    """``jax.device_put(x, sharding)``; with several processes (``jax.distributed``) the global
    array is assembled from this process's copy of ``x`` (every process holds the same value)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    x = jnp.asarray(x)
    if jax.process_count() == 1:
        return jax.device_put(x, sharding)
    if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
        data = place(jax.random.key_data(x), sharding)
        return jax.random.wrap_key_data(data, impl=jax.random.key_impl(x))
    host = np.asarray(jax.device_get(x))
    return jax.make_array_from_callback(host.shape, sharding, lambda idx: host[idx])


def constrain(tree, mesh):
    """Inside a traced function: every leaf of ``tree`` sharded on its leading (batch) axis."""
    import jax

    if mesh is None:
        return tree
    s = batch_sharding(mesh)
    return jax.tree.map(lambda x: jax.lax.with_sharding_constraint(x, s), tree)

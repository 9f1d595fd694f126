"""Suite-wide hooks: JAX's persistent compilation cache (see :mod:`jaxplan.runtime`), shared with
the tests' subprocesses.

Compiled programs are stored in ``$JAXPLAN_CACHE_DIR`` (default ``~/.cache/jaxplan/xla``) and
reused by the next run of the tests; ``JAXPLAN_CACHE_DIR=off`` runs without it.

XLA flags are part of the cache's key. The tests run on one host device, and say so in
``XLA_FLAGS`` exactly as the ``subprocess_env`` fixture's one-device subprocesses do, so that a
``train.py`` subprocess loads what a test compiled in process (and the other way round) instead
of compiling it again.
"""

from __future__ import annotations

import os

import pytest

DEVICE_FLAG = "--xla_force_host_platform_device_count"


def _flags_with_devices(n: int) -> str:
    flags = [f for f in os.environ.get("XLA_FLAGS", "").split() if not f.startswith(DEVICE_FLAG)]
    return " ".join(flags + [f"{DEVICE_FLAG}={n}"])


def pytest_configure(config):
    from jaxplan import runtime

    if DEVICE_FLAG not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = _flags_with_devices(1)  # JAX's default, spelled out
    runtime.use_compilation_cache()


@pytest.fixture
def subprocess_env(tmp_path):
    """``make(devices=1)``: the environment of a subprocess on ``devices`` host devices.

    Its compilation cache is the suite's (a fresh one next to ``tmp_path`` when that is off),
    storing every program.
    """
    from jaxplan import runtime

    def make(devices: int = 1) -> dict[str, str]:
        env = dict(os.environ)
        env["XLA_FLAGS"] = _flags_with_devices(devices)
        env["JAX_COMPILATION_CACHE_DIR"] = runtime.cache_dir() or str(tmp_path.parent / "jax_cache")
        env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
        return env

    return make

"""Suite-wide hooks: JAX's persistent compilation cache (see :mod:`jaxplan.runtime`), shared with
the tests' subprocesses.

Compiled programs are stored in ``$JAXPLAN_CACHE_DIR`` (default ``~/.cache/jaxplan/xla``) and
reused by the next run of the tests; ``JAXPLAN_CACHE_DIR=off`` runs without it. The tests store
every program, however fast it compiled (threshold 0; ``train.py`` and ``eval.py`` keep 0.5 s):
the eager comparisons compile hundreds of one-operation programs.

XLA flags are part of the cache's key. The tests run on one host device, and say so in
``XLA_FLAGS`` exactly as the ``subprocess_env`` fixture's one-device subprocesses do, so that a
``train.py`` subprocess loads what a test compiled in process (and the other way round) instead
of compiling it again.

The suite runs on pytest-xdist workers (``pyproject.toml``: ``-n auto``, at most 4, whole files
per worker so that module fixtures are built once; ``pytest -n 0`` runs it in one process). The
files that take longest are collected first (:data:`LONGEST_FIRST`) so that no worker starts one
of them last; xdist hands the files out in collection order (``--no-loadscope-reorder``).
"""

from __future__ import annotations

import os

import pytest

DEVICE_FLAG = "--xla_force_host_platform_device_count"


def _flags_with_devices(n: int) -> str:
    flags = [f for f in os.environ.get("XLA_FLAGS", "").split() if not f.startswith(DEVICE_FLAG)]
    return " ".join(flags + [f"{DEVICE_FLAG}={n}"])


# Quiet 2-core machine, 2026-12-16, `pytest -n 0 --durations=80`: seconds per file (sum 834 s).
LONGEST_FIRST = (
    "test_train.py",  # 156
    "test_eval.py",  # 130
    "test_trainer.py",  # 130
    "test_probes_trained.py",  # 100 (alone)
    "test_play.py",  # ~180 warm (issue 37's scripted drives)
    "test_stress_trained.py",  # ~90 warm, after the shared trained workdir
    "test_workdir_errors.py",  # 71
    "test_distributed.py",  # 67
    "test_scenes.py",  # 55
    "test_env.py",  # 50
)


def pytest_collection_modifyitems(session, config, items):
    """Puts the files of :data:`LONGEST_FIRST` first, in that order; keeps every file's own
    order of tests and the other files' order."""
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


def pytest_configure(config):
    from jaxplan import runtime

    if DEVICE_FLAG not in os.environ.get("XLA_FLAGS", ""):
        os.environ["XLA_FLAGS"] = _flags_with_devices(1)  # JAX's default, spelled out
    # Every program is stored: the eager comparisons compile hundreds of tiny ones, and
    # reading one back is several times cheaper than compiling it (docs/experiments/perf_history.md,
    # "The suite: every program in the cache").
    runtime.use_compilation_cache(min_compile_s=0.0)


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


@pytest.fixture
def run_script(subprocess_env):
    """``run(script, devices=2, timeout=600) -> dict``: runs ``python -c script`` from the
    repository root on ``devices`` host devices (:func:`subprocess_env`) and returns the JSON
    object of its last line of stdout; a failed run fails the test with its stderr's end."""
    import json
    import pathlib
    import subprocess
    import sys

    root = pathlib.Path(__file__).resolve().parent.parent

    def run(script: str, devices: int = 2, timeout: float = 600) -> dict:
        res = subprocess.run(
            [sys.executable, "-c", script],
            env=subprocess_env(devices),
            capture_output=True,
            cwd=root,
            timeout=timeout,
        )
        assert res.returncode == 0, res.stderr.decode()[-3000:]
        return json.loads(res.stdout.decode().strip().splitlines()[-1])

    return run


def _script_loader(folder: str):
    """``load(name)``: the module ``FOLDER/NAME.py``, imported from its file (``bench/`` and
    ``tools/`` are folders of scripts, not packages)."""
    import importlib.util
    import pathlib

    root = pathlib.Path(__file__).resolve().parent.parent / folder

    def load(name: str):
        spec = importlib.util.spec_from_file_location(name, root / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module

    return load


@pytest.fixture(scope="session")
def bench_module():
    """``load(name)``: the timing script ``bench/NAME.py`` as a module."""
    return _script_loader("bench")


@pytest.fixture(scope="session")
def tools_module():
    """``load(name)``: the diagnostic script ``tools/NAME.py`` as a module."""
    return _script_loader("tools")


def _source_key(args: tuple[str, ...]) -> str:
    """A hash of everything a training's result depends on: the package's source and configs,
    jax's version and the config arguments."""
    import hashlib
    import pathlib

    import jax

    root = pathlib.Path(__file__).resolve().parent.parent / "jaxplan"
    h = hashlib.sha256(jax.__version__.encode())
    for path in sorted(root.rglob("*.py")):
        h.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes())
    h.update("\0".join(args).encode())
    return h.hexdigest()[:20]


@pytest.fixture(scope="session")
def trained_workdir(tmp_path_factory):
    """``get(name, args) -> Path``: a train.py workdir of ``args`` (config arguments), trained
    once per version of the code and shared by every test file, xdist worker and later run of
    the suite: it is kept beside the compilation cache (``<cache>/../trained/NAME-KEY``, the key
    a hash of the package's source, jax's version and ``args``), made under a file lock by the
    first worker that asks and read by the others. With the cache off, once per session."""
    import fcntl
    import pathlib
    import shutil

    from jaxplan import config as cfglib
    from jaxplan import experiment, runtime

    cache = runtime.cache_dir()
    base = (
        pathlib.Path(cache).parent / "trained"
        if cache
        else tmp_path_factory.getbasetemp() / "trained"
    )

    def get(name: str, args: tuple[str, ...]) -> pathlib.Path:
        base.mkdir(parents=True, exist_ok=True)
        wd = base / f"{name}-{_source_key(args)}"
        with open(base / f"{wd.name}.lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # another worker training it: wait for it
            if not (wd / "params.msgpack").is_file():
                tmp = base / f"{wd.name}.partial"
                shutil.rmtree(tmp, ignore_errors=True)
                experiment.train(cfglib.parse_args(list(args))[0], tmp, progress=False)
                tmp.rename(wd)  # complete, or absent
        return wd

    return get

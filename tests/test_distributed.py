"""train.py as two processes (jax.distributed on 127.0.0.1, the CPU backend's gloo collectives).

Both processes get the same config and workdir; the 8 scenarios are sharded over their two
devices (one each), and only process 0 writes. The run must match one process on one device
(same metrics, same networks, within float tolerance: the sums are reduced in another order).
If this machine's CPU backend cannot run cross-process collectives, the tests are skipped with
the error as the reason.
"""

from __future__ import annotations

import os
import pathlib
import socket
import subprocess
import sys

import chex
import jax
import numpy as np
import pytest

from jaxplan import config as cfglib
from jaxplan import experiment, runtime
from jaxplan.agents import trainer as trainer_lib
from jaxplan.io.metrics import read

ROOT = pathlib.Path(__file__).resolve().parent.parent
TIMEOUT_S = 300  # per process pair
TINY = (
    "--config=smoke",
    "--config.train.num_envs=8",
    "--config.train.num_steps=4",
    "--config.train.total_env_steps=96",  # 3 updates of 8 x 4 decisions
    "--config.train.updates_per_chunk=1",  # 3 chunks: 3 checkpoints written by process 0
    "--config.train.hidden=(16,)",
    "--config.env.num_vehicles=3",
    "--config.train.phases=('lane_keep',)",
)
PROBE = """
import sys
import jax
jax.distributed.initialize(sys.argv[1], 2, int(sys.argv[2]), initialization_timeout=60)
import jax.numpy as jnp, numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
mesh = Mesh(np.array(jax.devices()), ("batch",))
x = jax.make_array_from_callback((2,), NamedSharding(mesh, P("batch")), lambda i: np.ones(2)[i])
assert float(jax.jit(jnp.sum)(x)) == 2.0
print("collectives ok")
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(tmp_path) -> dict:
    env = dict(os.environ)
    env["XLA_FLAGS"] = "--xla_force_host_platform_device_count=1"
    # The suite's compilation cache (tests/conftest.py), where the next run finds these programs.
    env["JAX_COMPILATION_CACHE_DIR"] = runtime.cache_dir() or str(tmp_path.parent / "jax_cache")
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    return env


def _pair(cmd_of, env) -> list[subprocess.CompletedProcess]:
    """Runs ``cmd_of(process_id)`` for ids 0 and 1 at once; kills both at the timeout."""
    procs = [
        subprocess.Popen(
            cmd_of(i), env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE
        )
        for i in (0, 1)
    ]
    out = []
    try:
        for p in procs:
            stdout, stderr = p.communicate(timeout=TIMEOUT_S)
            out.append(subprocess.CompletedProcess(p.args, p.returncode, stdout, stderr))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
    return out


def _last_error(res: subprocess.CompletedProcess) -> str:
    lines = [ln for ln in res.stderr.decode(errors="replace").splitlines() if ln.strip()]
    return lines[-1] if lines else f"exit code {res.returncode}, no stderr"


@pytest.fixture(scope="module")
def collectives(tmp_path_factory):
    """Skips the module unless two local CPU processes can run a cross-process reduction."""
    env = _env(tmp_path_factory.mktemp("probe"))
    addr = f"127.0.0.1:{_free_port()}"
    try:
        res = _pair(lambda i: [sys.executable, "-c", PROBE, addr, str(i)], env)
    except subprocess.TimeoutExpired as e:
        pytest.skip(f"the CPU backend's cross-process collectives timed out: {e}")
    for r in res:
        if r.returncode != 0 or b"collectives ok" not in r.stdout:
            pytest.skip(f"the CPU backend cannot run cross-process collectives: {_last_error(r)}")


def test_train_py_two_processes_match_one(collectives, tmp_path):
    wd = tmp_path / "two"
    addr = f"127.0.0.1:{_free_port()}"

    def cmd(i):
        flags = [f"--coordinator={addr}", "--num_processes=2", f"--process_id={i}"]
        return [
            sys.executable,
            str(ROOT / "train.py"),
            *TINY,
            f"--workdir={wd}",
            "--no_progress",
        ] + flags

    res = _pair(cmd, _env(tmp_path))
    for i, r in enumerate(res):
        assert r.returncode == 0, (i, r.stderr.decode(errors="replace")[-3000:])
    assert b"process 1: done" in res[1].stdout, res[1].stdout
    assert b"lane_keep: reward/decision" in res[0].stdout, res[0].stdout
    # Process 0 wrote everything once (process 1 neither took the lock nor appended a row).
    rows = read(wd / "metrics.jsonl")
    assert [r["global_chunk"] for r in rows] == [0, 1, 2]
    assert len(list((wd / "checkpoints").iterdir())) == 3
    # The same run in one process on one device (this one).
    one = tmp_path / "one"
    experiment.train(cfglib.parse_args(list(TINY))[0], one, progress=False)
    ref = read(one / "metrics.jsonl")
    timing = set(experiment.TIMING_KEYS)
    for a, b in zip(rows, ref, strict=True):
        for k, v in b.items():
            if k in timing:
                continue
            if isinstance(v, float):
                assert np.isclose(a[k], v, rtol=1e-4, atol=1e-5, equal_nan=True), (k, a[k], v)
            else:
                assert a[k] == v, k
    target = trainer_lib.make_train(cfglib.parse_args(list(TINY))[0], "lane_keep").networks.init(
        jax.random.PRNGKey(0)
    )
    two_p = experiment.load_params(wd / "params.msgpack", target)
    one_p = experiment.load_params(one / "params.msgpack", target)
    chex.assert_trees_all_close(two_p, one_p, rtol=1e-4, atol=1e-5)


def test_bad_process_flags_are_one_line_errors(tmp_path):
    base = [sys.executable, str(ROOT / "train.py"), *TINY, f"--workdir={tmp_path / 'w'}"]
    for flags, words in (
        (["--num_processes=2"], "needs a coordinator"),
        (["--coordinator=127.0.0.1", "--num_processes=2", "--process_id=0"], "HOST:PORT"),
        (["--coordinator=127.0.0.1:1", "--num_processes=2", "--process_id=2"], "< num_processes"),
        (["--coordinator=127.0.0.1:1", "--num_processes=two", "--process_id=0"], "integer"),
    ):
        res = subprocess.run(
            base + flags, env=_env(tmp_path), capture_output=True, cwd=ROOT, timeout=120
        )
        err = res.stderr.decode()
        assert res.returncode == 2 and words in err and err.count("\n") == 1, (flags, err)
    assert not (tmp_path / "w").exists()

"""Issue 38: the doors a user or client opens (no empty mask, hostile inputs, client types)."""

from __future__ import annotations

import json
import os
import pathlib
import socket
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan import config as cfglib
from jaxplan.sim.distribution import env_from_config, sample_training_params
from jaxplan.sim.types import lane_centres, nearest_lane


def _masked_choice(key: jax.Array, mask: jax.Array) -> jax.Array:
    """A uniform draw among the True entries of ``mask`` (int32); 0 when none is True."""
    g = jax.random.gumbel(key, mask.shape)
    return jnp.argmax(jnp.where(mask, g, -jnp.inf)).astype(jnp.int32)


def test_paths_reach_the_ego_lane_when_the_target_is_two_lanes_away():
    """The cause of the empty masks: ego in lane 0, target lane 2 (changes chosen while
    standing), 3 lanes. Relative paths counted from the target led to lanes 3, 2, 1: none to
    the lane the ego is in, so the gap check could mask all of them. They must include lane 0."""
    cfg = cfglib.validate(cfglib.load(None))
    env, params = env_from_config(cfg)
    _, state = env.reset(jax.random.key(0), params)
    lane0 = lane_centres(params.num_lanes, params.lane_width, env.cfg.max_lanes)[0]
    ego = state.ego.replace(l=lane0, v=jnp.float32(0.0), target_lane=jnp.int32(2))
    assert int(nearest_lane(ego.l, params.num_lanes, params.lane_width)) == 0
    lanes, valid = env.path_lanes(ego, params)
    assert 0 in np.asarray(lanes)[np.asarray(valid)]


def test_masked_random_actions_never_reach_an_empty_mask():
    """>= 1e5 decisions of masked random actions on 2-, 3- and 4-lane roads (the default config
    with 4 lane slots, lane counts drawn from [2, 4]): every state offers a path and a speed.
    On d9ea749 this met ~16 states without an allowed path per 12,800 decisions."""
    cfg = cfglib.load(None)
    cfg.env.num_lanes = 4
    cfg.env.min_lanes = 2
    cfg = cfglib.validate(cfg)
    env, base = env_from_config(cfg)
    b, t = 256, 400
    params = sample_training_params(jax.random.key(1), cfg, b, base)

    @jax.jit
    def run(key):
        k_reset, k_steps = jax.random.split(key)
        obs, state = jax.vmap(env.reset)(jax.random.split(k_reset, b), params)

        def body(carry, k):
            obs, state = carry
            k_i, k_j, k_env = jax.random.split(k, 3)
            i = jax.vmap(_masked_choice)(jax.random.split(k_i, b), obs.path_mask)
            j = jax.vmap(_masked_choice)(jax.random.split(k_j, b), obs.speed_mask)
            out = (jnp.any(obs.path_mask, -1), jnp.any(obs.speed_mask, -1))
            obs, state, *_ = jax.vmap(env.step)(
                jax.random.split(k_env, b), state, jnp.stack([i, j], -1), params
            )
            return (obs, state), out

        (obs, _), (any_path, any_speed) = jax.lax.scan(
            body, (obs, state), jax.random.split(k_steps, t)
        )
        return any_path, any_speed, jnp.any(obs.path_mask, -1), jnp.any(obs.speed_mask, -1)

    any_path, any_speed, last_path, last_speed = jax.device_get(run(jax.random.key(0)))
    lanes = np.asarray(params.num_lanes).astype(int)
    assert any_path.size >= 100_000
    for n in (2, 3, 4):
        assert np.sum(lanes == n) * t >= 20_000, f"too few {n}-lane decisions"
        empty = ~any_path[:, lanes == n]
        assert not empty.any(), f"{n} lanes: {empty.sum()} states without an allowed path"
    assert any_speed.all() and last_path.all() and last_speed.all()


# 2. Inputs that were still mishandled ----------------------------------------------------------
ROOT = pathlib.Path(__file__).resolve().parent.parent


def _one_line(text: str, *words: str) -> None:
    assert "\n" not in text.strip() and "Traceback" not in text, text
    for w in words:
        assert w in text, (w, text)


@pytest.fixture(scope="module")
def fake_workdir(tmp_path_factory):
    """A workdir as train.py leaves it, without training: the smoke config and fresh networks."""
    from jaxplan import experiment
    from jaxplan.agents.networks import Networks

    wd = tmp_path_factory.mktemp("wd")
    cfg = cfglib.validate(cfglib.load("smoke"))
    (wd / "config.json").write_text(cfglib.to_json(cfg))
    env, _ = env_from_config(cfg)
    params = jax.jit(Networks(env, cfg.train.hidden).init)(jax.random.PRNGKey(0))
    experiment.save_params(wd / "params.msgpack", params)
    return wd, params


@pytest.mark.parametrize("damage", ["nan", "int32"])
def test_eval_refuses_nan_or_cast_networks(fake_workdir, tmp_path, damage, capsys):
    """All-NaN or int32-cast networks loaded and drove at 0.26 m/s (rc 0) on d9ea749."""
    from jaxplan import eval as eval_py
    from jaxplan import experiment
    from jaxplan.evaluation.run import load_workdir
    from jaxplan.io.checkpoint import CheckpointError

    src, params = fake_workdir
    wd = tmp_path / "wd"
    wd.mkdir()
    (wd / "config.json").write_text((src / "config.json").read_text())
    if damage == "nan":
        bad = jax.tree.map(lambda x: np.full(np.shape(x), np.nan, np.float32), params)
        words = ("params.msgpack", "non-finite values (NaN or inf)")
    else:
        bad = jax.tree.map(lambda x: np.asarray(x).astype(np.int32), params)
        words = ("params.msgpack", "has dtype int32, these networks need float32")
    experiment.save_params(wd / "params.msgpack", bad)
    with pytest.raises(CheckpointError) as e:
        load_workdir(wd)
    _one_line(str(e.value), str(wd / "params.msgpack"), *words)
    load_workdir(src)  # the intact networks load
    capsys.readouterr()
    assert eval_py.main([f"--workdir={wd}", "--only=figures", "--no_progress"]) == 2
    err = capsys.readouterr().err.strip()
    _one_line(err, "error: ", *words)
    assert not (wd / "eval").exists()


def test_distributed_join_says_it_waits_and_times_out_in_one_line(tmp_path, subprocess_env):
    """No second process: silent for 300 s (not settable) on d9ea749."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cmd = [
        sys.executable,
        "-m",
        "jaxplan.train",
        "--config=smoke",
        f"--workdir={tmp_path / 'wd'}",
        "--num_processes=2",
        "--process_id=0",
        f"--coordinator=127.0.0.1:{port}",
        "--distributed_timeout=2",
    ]
    t0 = time.monotonic()
    res = subprocess.run(
        cmd, env=subprocess_env(), cwd=ROOT, capture_output=True, text=True, timeout=180
    )
    assert time.monotonic() - t0 < 120
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert lines[0] == (
        f"process 0 of 2: waiting up to 2 s for the other 1 process(es) at coordinator "
        f"127.0.0.1:{port} (--distributed_timeout=SECONDS)"
    )
    _one_line(lines[-1], "error: process 0 of 2", f"127.0.0.1:{port} within 2 s")
    assert len(lines) == 2, res.stderr
    assert not (tmp_path / "wd").exists()
    with pytest.raises(ValueError, match="distributed_timeout='0' is invalid: an integer >= 1"):
        from jaxplan import runtime

        runtime.use_distributed("127.0.0.1:1", 2, 0, timeout_s="0")


CONFIG_FILES = {
    "raises.py": ("def get_config():\n    raise RuntimeError('no such thing')\n", "no such thing"),
    "wrong_type.py": (
        "from jaxplan import config\n\n"
        "def get_config():\n"
        "    c = config.load_base('smoke')\n"
        "    c.train.num_envs = 'lots'\n"
        "    return c\n",
        "num_envs",
    ),
    "fresh_wrong_type.py": (
        "import ml_collections\nfrom jaxplan import config\n\n"
        "def get_config():\n"
        "    c = config.load_base('smoke')\n"
        "    c.train = ml_collections.ConfigDict({**c.train.to_dict(), 'num_envs': 'lots'})\n"
        "    return c\n",
        "config.train.num_envs='lots' is invalid",
    ),
}


@pytest.mark.parametrize("name", sorted(CONFIG_FILES))
def test_config_file_errors_name_the_file(tmp_path, name, capsys):
    """A get_config that raises or sets a wrong-type field: a traceback on d9ea749."""
    text, words = CONFIG_FILES[name]
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(cfglib.ConfigError) as e:
        cfglib.parse_args([f"--config={path}"])
    _one_line(str(e.value), f"--config={path}", words)
    capsys.readouterr()
    assert cfglib.main([f"--config={path}"]) == 2
    _one_line(capsys.readouterr().err, "error: ", str(path))


def test_config_listing_into_a_closed_pipe_exits_quietly(subprocess_env):
    """`python -m jaxplan.config | head`: BrokenPipeError traceback, rc 1 on d9ea749."""
    r, w = os.pipe()
    proc = subprocess.Popen(
        [sys.executable, "-m", "jaxplan.config"],
        stdout=w,
        stderr=subprocess.PIPE,
        env=subprocess_env(),
        cwd=ROOT,
    )
    os.close(w)
    os.close(r)  # the reader is gone before the listing is written
    _, err = proc.communicate(timeout=120)
    assert err.decode().strip() == "" and proc.returncode == 0, err.decode()


FSIZE_SCRIPT = r"""
import json, os, resource, sys, pathlib
import numpy as np
from jaxplan.io import checkpoint as ckpt
from jaxplan.io.metrics import MetricsLog
from jaxplan.io.workdir import atomic_write
root = pathlib.Path(sys.argv[1])
(root / "old.json").write_text("old")
log = MetricsLog(root / "metrics.jsonl")
log.append({"step": 0})
resource.setrlimit(resource.RLIMIT_FSIZE, (50_000, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))
out = {}
for name, write in [
    ("atomic", lambda: atomic_write(root / "old.json", b"x" * 200_000)),
    ("checkpoint", lambda: ckpt.save(root / "ckpt", 3, {"w": np.zeros(50_000, np.float32)}, "h")),
    ("metrics", lambda: log.append({"blob": "y" * 200_000})),
]:
    try:
        write()
        out[name] = None
    except OSError as e:
        out[name] = str(e)
print(json.dumps(out))
"""


def test_failed_writes_name_the_file_and_leave_nothing_partial(tmp_path, subprocess_env):
    """A 50 kB file-size limit (ulimit -f): `[Errno 27] File too large`, no file named, before."""
    res = subprocess.run(
        [sys.executable, "-c", FSIZE_SCRIPT, str(tmp_path)],
        env=subprocess_env(),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["atomic"] == f"[Errno 27] cannot write {tmp_path / 'old.json'}: File too large " + (
        "(a file-size limit: ulimit -f?)"
    )
    final = tmp_path / "ckpt" / "step_0000000003" / "state.msgpack"
    _one_line(out["checkpoint"], f"cannot write {final}", "File too large")
    _one_line(out["metrics"], f"cannot write {tmp_path / 'metrics.jsonl'}", "File too large")
    # Nothing partial: the old file as it was, no temporary files, no checkpoint, no half line.
    assert (tmp_path / "old.json").read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt", "metrics.jsonl", "old.json"]
    assert list((tmp_path / "ckpt").iterdir()) == []
    assert (tmp_path / "metrics.jsonl").read_text() == '{"step":0}\n'


def test_rings_too_short_for_their_cars_are_refused():
    """ring_length = 10 m with 6 cars passed validation (85% of steps crashed) on d9ea749.

    By hand: 6 cars and the ego of 4.5 m with idm_s0 = 2 m need 7 x 6.5 = 45.5 m of lane, on
    3 lanes a ring of 15.1667 m (on the smoke config's 2 lanes, its fewest, 22.75 m)."""
    from jaxplan.sim.types import EnvParams
    from jaxplan.sim.validate import check_params

    f32 = lambda x: jnp.float32(x)  # noqa: E731
    p = EnvParams(num_active=f32(6), num_lanes=f32(3))
    with pytest.raises(ValueError) as e:
        check_params(p.replace(ring_length=f32(10.0)))
    _one_line(
        str(e.value),
        "EnvParams.ring_length=10.0 is invalid: 6 cars and the ego",
        "on 3 lanes: must be >= 15.17 m",
    )
    check_params(p.replace(ring_length=f32(15.17)))
    with pytest.raises(ValueError, match="ring_length=15.1"):
        check_params(p.replace(ring_length=f32(15.16)))
    batched = jax.tree.map(lambda x: jnp.broadcast_to(x, (3,) + jnp.shape(x)), p)
    with pytest.raises(ValueError, match="ring_length=10.0"):
        check_params(batched.replace(ring_length=jnp.asarray([400.0, 10.0, 400.0], jnp.float32)))
    with pytest.raises(cfglib.ConfigError) as e:
        cfglib.parse_args(["--config=smoke", "--config.env.ring_length=22.7"])
    _one_line(str(e.value), "env.ring_length is too short for its cars")
    cfglib.parse_args(["--config=smoke", "--config.env.ring_length=22.8"])
    for name in cfglib.packaged_configs():
        env_from_config(cfglib.validate(cfglib.load(name)))  # every packaged scene fits


def test_eval_lane_count_override_reaches_the_scenes(fake_workdir):
    """`--config.env.num_lanes=2` / `=4` on a 3-lane workdir: the random scenes' params, the
    lane slots and the reset scenes (every vehicle's lane) follow the override."""
    from jaxplan.evaluation.run import load_workdir, random_scene_params

    wd, _ = fake_workdir
    seen = {}
    for n in (2, 4):
        _, env, base, _, _ = load_workdir(wd, {"env.num_lanes": str(n)})
        assert env.cfg.max_lanes == n and float(random_scene_params(base).num_lanes) == n
        states = jax.jit(jax.vmap(env.reset_env, in_axes=(0, None)))(
            jax.random.split(jax.random.key(0), 64), base
        )
        lanes = np.asarray(states.others.lane)[np.asarray(states.others.active)]
        seen[n] = set(lanes.tolist())
    assert seen[2] == {0, 1} and seen[4] == {0, 1, 2, 3}


# 3. The client surface ------------------------------------------------------------------------
def _hand_trace(l, num=4):
    """``num`` decisions at these lateral offsets, everything else still (metrics' inputs)."""
    from jaxplan.evaluation.rollout import Trace

    z = np.zeros(num, np.float32)
    fields = {f: z for f in Trace.__dataclass_fields__}
    fields.update(
        l=np.asarray(l, np.float32),
        v=np.full(num, 10.0, np.float32),
        action=np.ones((num, 2), np.int32),
        a_tau=np.zeros((num, 5), np.float32),
        a_n=np.zeros((num, 5), np.float32),
        crashed=np.zeros(num, bool),
        collision_kind=np.zeros(num, np.int32),
        ego_at_fault=np.zeros(num, bool),
        alive=np.ones(num, bool),
        gap_front=np.full(num, 50.0, np.float32),
        ttc=np.full(num, np.inf, np.float32),
    )
    for k in ("others_s", "others_l", "others_yaw", "others_v", "peds_s", "peds_l"):
        fields[k] = z[:, None]
    return Trace(**fields)


def test_scene_metrics_take_the_params():
    """scene_metrics(trace, params, dt) reads num_lanes and lane_width from the params (the
    older (trace, dt, num_lanes, lane_width) still works). l: 3.5 -> 0 -> 0 -> -3.5 is lanes
    0, 1, 1, 2 on a 3-lane road of 3.5 m lanes (centres 3.5, 0, -3.5): two lane changes; none
    on a 1-lane road, none on 3 lanes of 10 m (centres 10, 0, -10: all nearest the middle)."""
    from jaxplan.evaluation import metrics as mt
    from jaxplan.sim.types import EnvParams

    tr = _hand_trace([3.5, 0.0, 0.0, -3.5])
    three = EnvParams(num_lanes=3.0, lane_width=3.5)
    new = mt.scene_metrics(tr, three, 0.1)
    old = mt.scene_metrics(tr, 0.1, 3, 3.5)
    assert set(new) == set(old) and all(float(new[k]) == float(old[k]) for k in new)
    assert float(new["lane_changes"]) == 2.0
    assert float(mt.scene_metrics(tr, EnvParams(num_lanes=1.0), 0.1)["lane_changes"]) == 0.0
    assert float(mt.scene_metrics(tr, three.replace(lane_width=10.0), 0.1)["lane_changes"]) == 0.0
    assert all(v.dtype == jnp.float32 for v in new.values())
    with pytest.raises(TypeError, match="give dt"):
        mt.scene_metrics(tr, three)


# Modules whose __all__ their authors chose narrower than everything they define.
CURATED = {"jaxplan.experiment", "jaxplan.sim.features"}


def test_version_and_public_modules_say_what_they_export():
    """``jaxplan.__version__``; ``__all__`` in every public module outside those being rewritten
    (agents/, sim/env.py, sim/traffic.py, sim/reward.py, sim/collision.py), naming names that
    exist and every public function and class the module defines."""
    import importlib
    import inspect
    import pkgutil

    import jaxplan

    assert isinstance(jaxplan.__version__, str) and jaxplan.__version__.count(".") >= 2
    skip = {"jaxplan.sim.env", "jaxplan.sim.traffic", "jaxplan.sim.reward", "jaxplan.sim.collision"}
    checked = 0
    for info in pkgutil.walk_packages(jaxplan.__path__, "jaxplan."):
        name = info.name
        if name in skip or name.startswith("jaxplan.agents") or info.ispkg:
            continue
        if name.startswith("jaxplan.play"):  # another helper's new module
            continue
        module = importlib.import_module(name)
        assert hasattr(module, "__all__"), f"{name} has no __all__"
        missing = [n for n in module.__all__ if not hasattr(module, n)]
        assert not missing, f"{name}.__all__ names {missing}, which it lacks"
        own = [
            n
            for n, v in vars(module).items()
            if not n.startswith("_")
            and (inspect.isfunction(v) or inspect.isclass(v))
            and getattr(v, "__module__", None) == name
        ]
        if name not in CURATED:
            assert set(own) <= set(module.__all__), (name, sorted(set(own) - set(module.__all__)))
        checked += 1
    assert checked >= 30


def test_the_wheel_ships_py_typed(tmp_path):
    """PEP 561: a type checker reads the package's hints only with py.typed in the wheel."""
    import shutil
    import zipfile

    src = tmp_path / "src"
    keep = ("jaxplan", "pyproject.toml", "README.md")
    src.mkdir()
    for name in keep:
        if (ROOT / name).is_dir():
            shutil.copytree(ROOT / name, src / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy(ROOT / name, src / name)
    res = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(tmp_path), "."],
        cwd=src,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    (wheel,) = tmp_path.glob("jaxplan-*.whl")
    assert "jaxplan/py.typed" in zipfile.ZipFile(wheel).namelist()

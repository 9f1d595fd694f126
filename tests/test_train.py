"""A2C training: learning beats a random policy, sharding, kill-and-resume, workdir errors."""

import pathlib
import subprocess
import sys

import jax
import numpy as np
import pytest

from jaxplan import config as cfglib
from jaxplan import experiment
from jaxplan.agents import rollout as rollout_lib
from jaxplan.agents import trainer as trainer_lib
from jaxplan.io import checkpoint as ckpt
from jaxplan.io.metrics import read
from jaxplan.sim import distribution
from jaxplan.sim.distribution import sample_styles

ROOT = pathlib.Path(__file__).resolve().parent.parent
SMOKE = str(ROOT / "configs" / "smoke.py")
TIMING = set(experiment.TIMING_KEYS)


def smoke(*overrides):
    return cfglib.parse_args([f"--config={SMOKE}", *overrides])[0]


def _strip(rows):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory):
    """An unkilled smoke run, in process."""
    wd = tmp_path_factory.mktemp("ref")
    experiment.train(smoke(), wd, progress=False)
    return wd


def test_workdir_contents(reference_run):
    wd = reference_run
    for name in (
        "config.json",
        "metrics.jsonl",
        "params.msgpack",
        "summary.json",
        "fig6_learning_curves.png",
    ):
        assert (wd / name).is_file(), name
    rows = read(wd / "metrics.jsonl")
    cfg = smoke()
    per_phase = cfg.train.total_env_steps // (cfg.train.num_envs * cfg.train.num_steps)
    chunks = -(-per_phase // cfg.train.updates_per_chunk)
    assert len(rows) == 2 * chunks
    assert [r["network"] for r in rows] == ["lane_keep"] * chunks + ["lane_change"] * chunks
    for key in (
        "env_steps",
        "env_steps_per_s",
        "wall_s",
        "mean_episode_return",
        "reward",
        "safety",
        "efficiency",
        "comfort",
        "collision_rate",
        "actor_loss",
        "critic_loss",
        "entropy",
    ):
        assert key in rows[0], key
    assert rows[-1]["env_steps"] == chunks * cfg.train.updates_per_chunk * 32 * 5
    assert ckpt.latest_step(wd / "checkpoints") == 2 * chunks - 1
    # The first phase trains the lane-keep network over C_s = 3 speed candidates plus the
    # emergency one: the entropy of its near-uniform initial 4-way policy is close to log 4.
    assert abs(rows[0]["entropy"] - np.log(4)) < 0.05


def test_kill_and_resume_matches_unkilled(reference_run, tmp_path, subprocess_env):
    wd = tmp_path / "killed"
    env = subprocess_env()
    cmd = [
        sys.executable,
        str(ROOT / "train.py"),
        f"--config={SMOKE}",
        f"--workdir={wd}",
        "--no_progress",
    ]
    first = subprocess.run(
        cmd + ["--kill_after_chunks=1"], env=env, capture_output=True, cwd=ROOT, timeout=300
    )
    assert first.returncode == -9, first.stderr.decode()[-2000:]
    assert len(read(wd / "metrics.jsonl")) == 1
    second = subprocess.run(cmd, env=env, capture_output=True, cwd=ROOT, timeout=300)
    assert second.returncode == 0, second.stderr.decode()[-2000:]
    assert _strip(read(wd / "metrics.jsonl")) == _strip(read(reference_run / "metrics.jsonl"))
    assert (wd / "params.msgpack").read_bytes() == (reference_run / "params.msgpack").read_bytes()


def test_two_devices_match_one(tmp_path, run_script):
    script = f"""
import json, sys
from jaxplan import config as cfglib, experiment
from jaxplan.io.metrics import read
import jax
assert len(jax.devices()) == 2, jax.devices()
# A2C: one Adam step per update, so the two runs agree to float rounding (PPO's 16 steps per
# update amplify the different summation order of the sharded batch to ~0.2% in approx_kl).
cfg = cfglib.parse_args(
    ["--config={SMOKE}", "--config.train.phases=('lane_keep',)", "--config.train.algo=a2c"]
)[0]
out = {{}}
for n in (1, 2):
    wd = "{tmp_path}/dev%d" % n
    experiment.train(cfg, wd, progress=False, num_devices=n)
    out[n] = read(wd + "/metrics.jsonl")
print(json.dumps(out))
"""
    out = run_script(script, devices=2, timeout=300)
    one, two = _strip(out["1"]), _strip(out["2"])
    assert len(one) == len(two) > 0
    for a, b in zip(one, two, strict=True):
        for k in a:
            if isinstance(a[k], float) and a[k] is not None and b[k] is not None:
                assert a[k] == pytest.approx(b[k], rel=1e-4, abs=1e-5), k
            else:
                assert a[k] == b[k], k


def test_incompatible_workdir_and_damaged_checkpoint(reference_run, tmp_path):
    with pytest.raises(experiment.WorkdirError, match="different config.*train.num_envs"):
        experiment.train(smoke("--config.train.num_envs=16"), reference_run, progress=False)
    # A damaged checkpoint is an error naming it, never a silent restart.
    wd = tmp_path / "damaged"
    import shutil

    shutil.copytree(reference_run, wd)
    last = ckpt.latest_step(wd / "checkpoints")
    state = ckpt.step_dir(wd / "checkpoints", last) / "state.msgpack"
    data = bytearray(state.read_bytes())
    data[len(data) // 2] ^= 0xFF
    state.write_bytes(bytes(data))
    before = (wd / "metrics.jsonl").read_text()
    with pytest.raises(ckpt.CheckpointError, match=str(state.parent)):
        experiment.train(smoke(), wd, progress=False)
    assert (wd / "metrics.jsonl").read_text() == before  # nothing written is lost


def test_train_py_errors(tmp_path):
    res = subprocess.run(
        [
            sys.executable,
            str(ROOT / "train.py"),
            "--config.train.actor_lr=-1",
            f"--workdir={tmp_path}/x",
        ],
        capture_output=True,
        cwd=ROOT,
        timeout=120,
    )
    assert res.returncode == 2
    assert res.stderr.decode().strip() == (
        "error: config.train.actor_lr=-1.0 is invalid: must be a number > 0"
    )


LEARN = (
    "--config.train.num_envs=64",
    "--config.train.num_steps=5",
    "--config.train.total_env_steps=48000",
    "--config.train.updates_per_chunk=50",
)


def _mean_reward(cfg, params, mode, phase, key):
    trainer = trainer_lib.make_train(cfg, "lane_keep")
    env, nets = trainer.env, trainer.networks
    base = distribution.env_from_config(cfg)[1]
    env_params = sample_styles(jax.random.PRNGKey(7), base, 128, 0.1, 0.9)
    out = jax.jit(
        lambda p, k: rollout_lib.policy_rollout(env, nets, p, env_params, k, 60, mode, phase)
    )(params, key)
    name = "lane_keep" if phase == "lane_keep" else "lane_change"
    return float(np.mean(out[name])), float(np.mean(out["crashed"]))


@pytest.fixture(scope="module")
def learned(trained_workdir):
    cfg = smoke(*LEARN)
    wd = trained_workdir("learn", (f"--config={SMOKE}", *LEARN))
    target = trainer_lib.make_train(cfg, "lane_keep").networks.init(jax.random.PRNGKey(0))
    return cfg, experiment.load_params(wd / "params.msgpack", target)


def test_lane_keep_network_beats_random(learned):
    """Mean lane-keep reward per decision, greedy vs uniformly random speed candidates.

    Margin from measurement (200 updates, 256k decisions): trained 1.195 vs random 1.157 on
    these 128 scenes x 60 decisions (it was 1.35 vs 1.15 before pedestrians, parked cars and the
    5 m/s TH floor entered the scenes); the test asks for about half of that gap.
    """
    cfg, params = learned
    key = jax.random.PRNGKey(3)
    trained, crash_t = _mean_reward(cfg, params, "greedy", "lane_keep", key)
    random, crash_r = _mean_reward(cfg, params, "random", "lane_keep", key)
    assert trained > random + LK_MARGIN, (trained, random)


def test_lane_change_network_beats_random(learned):
    """Lane-change reward, greedy vs uniformly random path candidates (speed: the trained
    lane-keep network). Measured 0.70 vs 0.13; the test asks for about half of that gap."""
    cfg, params = learned
    key = jax.random.PRNGKey(4)
    trained, _ = _mean_reward(cfg, params, "greedy", "lane_change", key)
    random, _ = _mean_reward(cfg, params, "random", "lane_change", key)
    assert trained > random + LC_MARGIN, (trained, random)


LK_MARGIN = 0.02
LC_MARGIN = 0.3

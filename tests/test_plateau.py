"""Phases that end at their plateau (issue 34): the rule by hand, the host loop against it, and
a run stopped right after a plateau resumes to the same parameters."""

import pathlib

import numpy as np
import pytest

from jaxplan import config as cfglib
from jaxplan import experiment
from jaxplan.io.metrics import read

ROOT = pathlib.Path(__file__).resolve().parent.parent
SMOKE = str(ROOT / "configs" / "smoke.py")
# 8 chunks per phase (6,400 decisions / (32 scenes x 5 decisions x 5 updates)), window 1.
LONGER = (
    f"--config={SMOKE}",
    "--config.train.total_env_steps=6400",
    "--config.train.plateau_window=1",
)


def test_plateau_rule_by_hand():
    # Window 3: last (4, 5, 6) against (1, 2, 3): +3 above, the standard error of the
    # difference sqrt((1 + 1) / 3) = 0.816: still rising.
    assert not experiment.plateaued([1, 2, 3, 4, 5, 6], 3)
    # (1.0, 1.05, 0.95) against (1.0, 1.1, 0.9): +0, noise sqrt((0.0025 + 0.01) / 3) = 0.065.
    assert experiment.plateaued([1.0, 1.1, 0.9, 1.0, 1.05, 0.95], 3)
    # +0.05 is within that noise; +0.1 is not.
    assert experiment.plateaued([1.0, 1.1, 0.9, 1.05, 1.1, 1.0], 3)
    assert not experiment.plateaued([1.0, 1.1, 0.9, 1.1, 1.15, 1.05], 3)
    # Only the last two windows count; too few chunks, or window 0, never stop.
    assert experiment.plateaued([0.0, 0.0, 0.0, 1.0, 1.05, 0.95, 1.0, 1.05, 0.95], 3)
    assert not experiment.plateaued([1.0, 1.0, 1.0, 1.0, 1.0], 3)
    assert not experiment.plateaued([1.0] * 50, 0)
    # Window 1: no noise estimate: stops as soon as a chunk is no better than the one before.
    assert experiment.plateaued([1.0, 1.0], 1) and experiment.plateaued([2.0, 1.0], 1)
    assert not experiment.plateaued([1.0, 1.5], 1)


def test_plateau_window_is_validated():
    with pytest.raises(cfglib.ConfigError, match=r"train.plateau_window=-1 .* >= 0"):
        cfglib.parse_args([f"--config={SMOKE}", "--config.train.plateau_window=-1"])
    assert cfglib.load("paper").train.plateau_window == 0  # Algorithm 1: the full lengths


@pytest.fixture(scope="module")
def stopped_run(tmp_path_factory):
    wd = tmp_path_factory.mktemp("plateau")
    experiment.train(cfglib.parse_args(list(LONGER))[0], wd, progress=False)
    return wd


def test_each_phase_runs_until_the_rule_says_stop(stopped_run):
    """Every phase ran exactly as many chunks as the rule allows on its own rewards, and at
    least one stopped before its 8 (the rule acts in this run)."""
    rows = read(stopped_run / "metrics.jsonl")
    ran = []
    for p in (0, 1):
        rewards = [r["reward"] for r in rows if r["phase"] == p]
        n = len(rewards)
        assert 1 <= n <= 8
        assert not any(experiment.plateaued(rewards[:k], 1) for k in range(n))
        assert n == 8 or experiment.plateaued(rewards, 1)
        ran.append(n)
    assert min(ran) < 8, ran
    assert [r["global_chunk"] for r in rows] == list(range(ran[0])) + list(range(8, 8 + ran[1]))


def test_stopped_right_after_a_plateau_resumes_to_the_same_params(stopped_run, tmp_path):
    rows = read(stopped_run / "metrics.jsonl")
    last_keep = max(r["global_chunk"] for r in rows if r["phase"] == 0)

    class Stop(Exception):
        pass

    def stop(event):
        if event.global_chunk == last_keep:
            raise Stop

    cfg = cfglib.parse_args(list(LONGER))[0]
    with pytest.raises(Stop):
        experiment.train(cfg, tmp_path, progress=False, on_chunk=stop)
    assert len(read(tmp_path / "metrics.jsonl")) == last_keep + 1
    experiment.train(cfg, tmp_path, progress=False)
    strip = lambda rs: [{k: v for k, v in r.items() if k not in experiment.TIMING_KEYS} for r in rs]  # noqa: E731
    assert strip(read(tmp_path / "metrics.jsonl")) == strip(rows)
    got = (tmp_path / "params.msgpack").read_bytes()
    assert got == (stopped_run / "params.msgpack").read_bytes()
    assert np.isfinite([r["reward"] for r in rows]).all()

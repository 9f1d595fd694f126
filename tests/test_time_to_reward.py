"""bench/time_to_reward.py without Stable-Baselines3 or training: its metric reader and its
skip message (the timings themselves are in BENCHMARKS.md)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from jaxplan.io.metrics import MetricsLog


@pytest.fixture(scope="module")
def ttr(bench_module):
    return bench_module("time_to_reward")


def _row(network, chunk, lk, **extra):
    row = {"network": network, "chunk": chunk, "env_steps": (chunk + 1) * 102400}
    row.update(wall_s=5.0 + 2.0 * chunk, reward=lk, **extra)
    if network == "lane_keep":
        row["lk_reward"] = lk
    return row


def test_first_reaching_reads_the_lane_keep_reward_of_a_metrics_file(ttr, tmp_path):
    log = MetricsLog(tmp_path / "metrics.jsonl")
    for c, r in enumerate([0.52, 1.10, 1.29, 1.2951, 1.31]):
        log.append(_row("lane_keep", c, r))
    log.append(_row("lane_change", 0, 2.0))  # another phase's reward never counts
    with open(log.path, "a") as f:
        f.write('{"network": "lane_keep", "lk_rew')  # a row being written: skipped
    rows = ttr.read_rows(log.path)
    assert len(rows) == 6
    hit = ttr.first_reaching(rows, 1.295)
    assert hit["chunk"] == 3 and hit["env_steps"] == 4 * 102400
    assert ttr.lane_keep_reward(hit) == pytest.approx(1.2951)
    assert ttr.first_reaching(rows, 1.5) is None  # the lane-change row's 2.0 is not lane keep
    assert ttr.read_rows(tmp_path / "missing.jsonl") == []
    check = ttr.plateau_check(rows)  # lane-keep rows only; plateau: the last 20% (one row)
    assert check["first"] == 0.52 and check["plateau"] == 1.31
    assert check["rise_95"] == pytest.approx(0.52 + 0.95 * (1.31 - 0.52))


def test_lane_keep_reward_prefers_lk_reward_and_ignores_non_numbers(ttr):
    assert ttr.lane_keep_reward({"network": "lane_keep", "lk_reward": 1.2, "reward": 0.0}) == 1.2
    assert ttr.lane_keep_reward({"network": "lane_keep", "reward": 0.7}) == 0.7
    assert ttr.lane_keep_reward({"network": "lane_keep", "lk_reward": None}) is None
    assert ttr.lane_keep_reward({"network": "joint", "lk_reward": 1.2}) is None


def test_masked_speed_is_replaced_by_the_fastest_allowed_slower_one(ttr):
    mask = np.array([True, True, False, False])
    assert [ttr.allowed_speed(j, mask) for j in range(4)] == [0, 1, 1, 1]
    assert ttr.allowed_speed(3, np.array([True, False, False, True])) == 3
    assert ttr.allowed_speed(2, np.array([True, False, False, True])) == 0


def test_sb3_side_is_skipped_with_a_message_where_it_is_not_installed(ttr, monkeypatch, capsys):
    monkeypatch.setattr(ttr, "sb3_available", lambda python=None: False)
    assert ttr.main(["--skip_jaxplan", "--json"]) == 0
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["sb3"] == {} and out["ratios"] == {}
    assert "stable-baselines3 is not installed" in out["sb3_skipped"]
    assert ttr.main(["--skip_jaxplan"]) == 0
    assert "skipped: stable-baselines3 is not installed" in capsys.readouterr().out

"""The trainer's shape (issue 9): PPO and A2C, phases, schedules, diagnostics, config errors.

Tiny shapes (8 scenarios, 16-unit networks): these check what each phase trains and what it
reports, not that it learns (tests/test_train.py and tests/test_probes.py do that).
"""

from __future__ import annotations

import dataclasses

import chex
import jax
import numpy as np
import pytest

from jaxplan import config as cfglib
from jaxplan import experiment
from jaxplan.agents import branch as branch_lib
from jaxplan.agents import networks as agent_nets
from jaxplan.agents import rollout as rollout_lib
from jaxplan.agents import trainer as trainer_lib

TINY = (
    "--config=smoke",
    "--config.train.num_envs=8",
    "--config.train.num_steps=4",
    "--config.train.total_env_steps=96",  # 3 updates of 8 x 4 decisions
    "--config.train.updates_per_chunk=3",
    "--config.train.hidden=(16,)",
    "--config.env.num_vehicles=3",
)


def cfg_of(*overrides):
    return cfglib.parse_args([*TINY, *overrides])[0]


def _changed(before: dict, after: dict) -> dict[str, bool]:
    return {
        k: not all(
            np.array_equal(a, b)
            for a, b in zip(jax.tree.leaves(before[k]), jax.tree.leaves(after[k]), strict=True)
        )
        for k in before
    }


@pytest.fixture(scope="module")
def ppo_runs():
    """One chunk of each phase with PPO (2 epochs x 4 minibatches), entropy 0.1 -> 0.

    Also returns the Adam step count of the lane-keep actor after the lane-keep chunk.
    """
    cfg = cfg_of(
        "--config.train.algo=ppo",
        "--config.train.num_epochs=2",
        "--config.train.num_minibatches=4",
        "--config.train.entropy_coef=0.1",
        "--config.train.entropy_coef_end=0.0",
    )
    out = {}
    params = None
    for phase in ("lane_keep", "lane_change", "joint"):
        tr = trainer_lib.make_train(cfg, phase)
        runner = jax.jit(tr.init)(jax.random.PRNGKey(1), params)
        before = runner.params
        runner, m = jax.jit(tr.update_chunk)(runner)
        out[phase] = (tr, before, runner.params, jax.device_get(m))
        if phase == "lane_keep":
            lk_steps = int(runner.states["lk_actor"].step)
        params = runner.params
    return cfg, out, lk_steps


def test_each_phase_trains_exactly_its_networks(ppo_runs):
    _, out, _ = ppo_runs
    want = {
        "lane_keep": {"lk_actor", "lk_critic"},
        "lane_change": {"lc_actor", "lc_critic"},
        "joint": set(agent_nets.NET_NAMES),
    }
    for phase, (tr, before, after, _) in out.items():
        changed = {k for k, c in _changed(before, after).items() if c}
        assert changed == want[phase], phase
        assert set(tr.heads) == {n[:2] for n in want[phase]}


def test_diagnostics_per_network(ppo_runs):
    _, out, _ = ppo_runs
    for phase, (tr, _, _, m) in out.items():
        for k, v in m.items():
            if k not in experiment.EPISODE_MEANS:
                assert np.isfinite(v), (phase, k)
        cp, cs = tr.networks.num_actions
        # The histograms are fractions of the executed actions: they sum to 1 per head.
        assert sum(m[f"lc_hist_{i}"] for i in range(cp)) == pytest.approx(1.0, abs=1e-5)
        assert sum(m[f"lk_hist_{i}"] for i in range(cs)) == pytest.approx(1.0, abs=1e-5)
        for h in tr.heads:
            for key in ("explained_var", "actor_grad_norm", "critic_grad_norm", "approx_kl"):
                assert f"{h}_{key}" in m, (phase, h, key)
            assert m[f"{h}_explained_var"] <= 1.0
            assert m[f"{h}_actor_grad_norm"] > 0 and m[f"{h}_critic_grad_norm"] > 0
            assert 0.0 <= m[f"{h}_entropy_norm"] <= 1.0 + 1e-5
        for h in {"lc", "lk"} - set(tr.heads):
            assert f"{h}_explained_var" not in m  # only trained heads have a critic metric
    # In the lane-keep phase the path is the keep-lane rule: always the middle (own lane).
    m_lk = out["lane_keep"][3]
    assert m_lk["lc_hist_1"] == pytest.approx(1.0) and "lc_entropy" not in m_lk


def test_entropy_schedule_by_hand(ppo_runs):
    # 3 updates, coef 0.1 -> 0 linearly over update 0..2: 0.1, 0.05, 0.0; the chunk mean 0.05.
    _, out, _ = ppo_runs
    assert out["lane_keep"][3]["entropy_coef"] == pytest.approx(0.05, rel=1e-5)


def test_a2c_is_one_step_per_rollout(ppo_runs):
    """A2C takes exactly one Adam step per update on each trained network (Algorithm 1); PPO
    (the lane-keep chunk of ``ppo_runs``: 2 epochs x 4 minibatches) one per minibatch."""
    cfg = cfg_of("--config.train.algo=a2c")
    tr = trainer_lib.make_train(cfg, "lane_keep")
    runner = jax.jit(tr.init)(jax.random.PRNGKey(0))
    runner, _ = jax.jit(tr.update_chunk)(runner)
    assert int(runner.states["lk_actor"].step) == 3
    _, _, ppo_steps = ppo_runs
    assert ppo_steps == 3 * 2 * 4  # updates x epochs x minibatches (not 3 x (2 + 4))


def test_trainer_is_frozen():
    tr = trainer_lib.make_train(cfg_of(), "lane_keep")
    with pytest.raises(dataclasses.FrozenInstanceError):
        tr.num_chunks = 5  # type: ignore[misc]
    assert tr.num_updates == 3 and tr.num_chunks == 1 and tr.chunk_env_steps == 96


@pytest.mark.parametrize(
    "override, words",
    [
        ("--config.train.algo=sac", ("train.algo", "'sac'", "'a2c', 'ppo'")),
        ("--config.train.phases=('lane_change',)", ("lane_change", "lane_keep")),
        ("--config.train.phases=('lane_keep','swim')", ("train.phases", "'joint'")),
        ("--config.train.gae_lambda=1.5", ("train.gae_lambda", "[0, 1]")),
        ("--config.train.lr_schedule=cosine", ("train.lr_schedule", "'linear'")),
        ("--config.train.entropy_floor=-0.1", ("train.entropy_floor", "[0, 1)")),
        ("--config.train.lc_estimator=vine", ("train.lc_estimator", "'vine'", "'branch'")),
        ("--config.train.lc_temperature=0", ("train.lc_temperature", "> 0")),
    ],
)
def test_bad_learner_config_is_one_line_error(override, words):
    with pytest.raises(cfglib.ConfigError) as e:
        cfglib.parse_args([*TINY, override])
    msg = str(e.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, (w, msg)


def test_minibatches_must_divide_the_batch():
    with pytest.raises(cfglib.ConfigError, match="num_minibatches must divide"):
        cfglib.parse_args([*TINY, "--config.train.algo=ppo", "--config.train.num_minibatches=5"])


def _rows(rewards, ent, head="lc"):
    return [
        {"reward": r, f"{head}_entropy_norm": e, "chunk": i, "network": "lane_change"}
        for i, (r, e) in enumerate(zip(rewards, ent, strict=True))
    ]


def test_entropy_warning_by_hand():
    floor = 0.05
    # Entropy below the floor while the reward still rises (0.6 -> 0.9): a warning naming it.
    msg = experiment.entropy_warning(
        _rows([0.5, 0.6, 0.6, 0.7, 0.8, 0.9], [0.9, 0.5, 0.2, 0.1, 0.04, 0.01]), "lc", floor
    )
    assert msg is not None and "lane-change" in msg and "0.010" in msg and "chunk 5" in msg
    # The same entropy after the reward has plateaued: no warning.
    flat = _rows([0.9, 0.9, 0.9, 0.9, 0.9, 0.9], [0.9, 0.5, 0.2, 0.1, 0.04, 0.01])
    assert experiment.entropy_warning(flat, "lc", floor) is None
    # Entropy above the floor: no warning.
    high = _rows([0.5, 0.6, 0.6, 0.7, 0.8, 0.9], [0.9, 0.8, 0.7, 0.6, 0.5, 0.4])
    assert experiment.entropy_warning(high, "lc", floor) is None


def test_rollout_step_batch_matches_vmapped_step():
    # The trainer's rollout (rollout.collect, TrafficEnv.step_batch: the reset drawn only for the
    # scenes that ended) gives the same transitions as jax.vmap(env.step) for a fixed key, over
    # steps where some scenes crash (<= K = 1 of 8 end) and all reach the 2 s horizon (> K).
    cfg = cfg_of("--config.env.horizon=2.0")
    tr = trainer_lib.make_train(cfg, "joint")
    runner = jax.jit(tr.init)(jax.random.PRNGKey(3))
    act = rollout_lib.behaviour(tr.env, tr.networks, runner.params, "joint", "sample")

    def roll(step):
        return rollout_lib.collect(
            tr.env, act, runner.carry, runner.env_params, 9, lambda t: t.total, step=step
        )

    want = jax.jit(lambda: roll("vmap"))()
    got = jax.jit(lambda: roll("batch"))()
    chex.assert_trees_all_close(got, want, rtol=1e-5, atol=1e-5)
    done = np.asarray(want[1].info.done)
    assert done.all(axis=1).any() and (done.sum(axis=1) == 0).any(), done.sum(axis=1)
    with pytest.raises(ValueError, match="'batch', 'vmap'"):
        rollout_lib.batched_step(tr.env, how="loop")


def test_branch_values_are_forced_copies_with_common_random_numbers():
    # Copy p of every scene (rows p * B .. p * B + B - 1) takes path p at the first decision and
    # is exactly the rollout of the original scenes forced onto p (the same per-scene keys), and
    # Q(s0, p) is its N-step return, worked out here in numpy from its rewards and values.
    cfg = cfg_of("--config.env.horizon=1.5", "--config.env.min_lanes=3")
    tr = trainer_lib.make_train(cfg, "lane_change")
    runner = jax.jit(tr.init)(jax.random.PRNGKey(5))
    env, nets, params = tr.env, tr.networks, runner.params
    b, cp, steps, gamma = 8, nets.num_actions[0], 4, 0.9
    reward_of = rollout_lib.phase_reward("lane_change")
    q, ret, v, traj, after = jax.jit(
        lambda c, ep: branch_lib.branch_values(
            env, nets, params, c, ep, steps, gamma, reward_of, later="greedy"
        )
    )(runner.carry, runner.env_params)
    chex.assert_shape(q, (b, cp))
    chex.assert_tree_all_finite((q, ret, v))
    first = np.asarray(traj.action[0, :, 0]).reshape(cp, b)
    np.testing.assert_array_equal(first, np.repeat(np.arange(cp)[:, None], b, 1))
    greedy = rollout_lib.behaviour(env, nets, params, "both", "greedy")
    jnp = jax.numpy

    # One program for every forced path (p is an argument, not a constant): one trace of the
    # two collects instead of C_p.
    @jax.jit
    def plain(c, ep, p):
        def forced(key, obs, st, ep):
            path = jnp.full((b,), p, jnp.int32)
            speed = jnp.argmax(nets.lk_logits(params, obs, path), -1).astype(jnp.int32)
            zero = jnp.zeros((b, 2))
            return jnp.stack([path, speed], -1), zero, zero

        c1, t0 = rollout_lib.collect(env, forced, c, ep, 1, reward_of)
        _, t1 = rollout_lib.collect(env, greedy, c1, ep, steps - 1, reward_of)
        return jax.tree.map(lambda x, y: jnp.concatenate([x, y]), t0, t1)

    for p in range(cp):
        want = plain(runner.carry, runner.env_params, jnp.int32(p))
        got = jax.tree.map(lambda x, p=p: x[:, p * b : (p + 1) * b], traj)
        chex.assert_trees_all_close(got.reward, want.reward, atol=1e-5)
        chex.assert_trees_all_close(got.action, want.action)
        chex.assert_trees_all_close(got.info.speed, want.info.speed, atol=1e-5)
    # Q by hand: r_0 + g r_1 + ... + g^(N-1) r_(N-1) + g^N V(s_N), cut at a termination and
    # bootstrapped from V(final obs) at a truncation.
    r = np.asarray(traj.reward[..., 0])
    term, trunc = np.asarray(traj.term), np.asarray(traj.trunc)
    v_boot = np.asarray(nets.value(params, traj.final_obs, "lc"))
    last = np.asarray(nets.value(params, after.obs, "lc"))  # V(s_N)
    want_q = np.zeros(cp * b)
    for k in range(cp * b):
        g, total = 1.0, 0.0
        for t in range(steps):
            total += g * r[t, k]
            g *= gamma
            if term[t, k]:
                break
            if trunc[t, k]:
                total += g * v_boot[t, k]
                break
        else:
            total += g * last[k]
        want_q[k] = total
    np.testing.assert_allclose(np.asarray(q).T.reshape(-1), want_q, rtol=1e-5, atol=1e-5)
    assert trunc.any(), "the 1.5 s horizon truncates some copies inside the 4 decisions"


def test_branch_phase_trains_the_lane_change_networks_only():
    cfg = cfg_of("--config.train.lc_estimator=branch")
    lk = trainer_lib.make_train(cfg, "lane_keep")
    r0 = jax.jit(lk.init)(jax.random.PRNGKey(2))
    tr = trainer_lib.make_train(cfg, "lane_change")
    # 96 driven decisions: 3 updates of 8 scenes x 4 decisions (each simulates C_p = 3 copies).
    assert tr.num_updates == 3 and tr.chunk_env_steps == 96
    runner = jax.jit(tr.init)(jax.random.PRNGKey(1), r0.params)
    before = runner.params
    runner, m = jax.jit(tr.update_chunk)(runner)
    changed = _changed(before, runner.params)
    assert changed == {"lc_actor": True, "lc_critic": True, "lk_actor": False, "lk_critic": False}
    m = jax.device_get(m)
    for k in ("lc_branch_gain", "lc_branch_agree", "lc_approx_kl", "lc_explained_var"):
        assert np.isfinite(m[k]), k
    assert m["lc_branch_gain"] >= 0 and 0 <= m["lc_branch_agree"] <= 1
    chex.assert_tree_all_finite(runner.params)

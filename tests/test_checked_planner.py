"""The learned planner behind the rule-based planner's safety check (``learned+check``).

``planners.checked_planner`` lets the networks decide among the candidates that
``candidate_scores`` finds free of contact over the horizon. Checked here: by hand, a network
that wants to accelerate into a parked car 1.5 m ahead is held to a free candidate of its lane;
and as properties over random scenes and random networks, against the scores computed
separately: the choice is free whenever a candidate is, it is the learned planner's own choice
whenever that one is free and allowed, and the rule-based planner's where no candidate is free.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan import config as cfglib
from jaxplan.agents.networks import Networks, speed_mask
from jaxplan.evaluation import planners as pl
from jaxplan.evaluation import scenarios as sc
from jaxplan.sim.distribution import env_from_config, sample_training_params
from jaxplan.sim.env import TrafficEnv


@pytest.fixture(scope="module")
def env_base():
    return env_from_config(cfglib.parse_args([])[0])


def _biased(params: dict, head: str, index: int) -> dict:
    """The networks' params with the output bias of ``head``'s actor raised by 100 at ``index``."""
    mlp = params[f"{head}_actor"]["params"]["mlp"]
    bias = mlp["head"]["bias"].at[index].add(100.0)
    new = {**mlp, "head": {**mlp["head"], "bias": bias}}
    return {**params, f"{head}_actor": {"params": {"mlp": new}}}


@functools.partial(jax.jit, static_argnums=(0, 1))
def _decide(cfg, hidden, net_params, state, params):
    env = TrafficEnv(cfg)
    nets = Networks(env, hidden)
    obs = env.observe(state, params)
    learned = pl.learned_planner(nets, net_params)(None, obs, state, params)
    checked = pl.checked_planner(env, nets, net_params)(None, obs, state, params)
    rule = pl.rule_based_planner(env)(None, obs, state, params)
    scores = pl.candidate_scores(env, state, params)
    path_ok = obs.path_mask
    allowed = path_ok[:, None] & jax.vmap(lambda i: speed_mask(obs, i))(jnp.arange(path_ok.size))
    return learned, checked, rule, scores["collides"], jnp.isfinite(scores["total"]), allowed


def test_a_network_that_would_drive_into_a_parked_car_is_held_back(env_base):
    """Standing 1.5 m (bumper gap) behind a parked car: accelerating in lane hits it within the
    2 s horizon (a_e T^2 / 2 = 4 m), braking does not. A lane-keep network biased to the
    fastest candidate and a lane-change network biased to keep the lane: the learned planner
    drives into the car, the checked one keeps the lane and takes a free speed."""
    env, base = env_base
    scen = sc.interaction(env, base)
    o = scen.state.others
    o = o.replace(
        active=jnp.zeros_like(o.active).at[0].set(True),
        s=o.s.at[0].set(5.0 + 6.0),
        l=o.l.at[0].set(0.0),
        v=o.v.at[0].set(0.0),
        v_des=o.v_des.at[0].set(0.0),
        parked=o.parked.at[0].set(True),
        lane=o.lane.at[0].set(1),
    )
    ego = scen.state.ego.replace(l=jnp.float32(0.0), v=jnp.float32(0.0), target_lane=jnp.int32(1))
    state = scen.state.replace(ego=ego, others=o)
    spec = scen.env.cfg.spec
    fast = int(spec.emergency) + spec.num_speed - 1
    keep = int(scen.env.keep_lane_action(state, scen.params))
    hidden = (16, 16)
    nets = Networks(scen.env, hidden)
    w = _biased(_biased(nets.init(jax.random.PRNGKey(0)), "lk", fast), "lc", keep)
    learned, checked, _, collides, finite, _ = _decide(scen.env.cfg, hidden, w, state, scen.params)
    collides = np.asarray(collides)
    assert tuple(np.asarray(learned)) == (keep, fast) and collides[keep, fast]
    i, j = (int(x) for x in checked)
    assert i == keep and not collides[i, j] and bool(np.asarray(finite)[i, j])


@pytest.mark.parametrize("seed", range(3))
def test_checked_choice_against_the_scores_on_random_scenes(env_base, seed):
    env, base = env_base
    cfg = cfglib.parse_args([])[0]
    n = 48
    key = jax.random.PRNGKey(100 + seed)
    k_p, k_s, k_w = jax.random.split(key, 3)
    params = sample_training_params(k_p, cfg, n, base)
    states = jax.vmap(env.reset_env)(jax.random.split(k_s, n), params)
    hidden = (16, 16)
    w = Networks(env, hidden).init(k_w)
    out = jax.vmap(lambda st, p: _decide(env.cfg, hidden, w, st, p))(states, params)
    learned, checked, rule, collides, finite, allowed = (np.asarray(x) for x in out)
    free = ~collides & finite
    seen = {"free_learned": 0, "held": 0, "none_free": 0}
    for b in range(n):
        i, j = checked[b]
        li, lj = learned[b]
        if free[b].any():
            assert free[b, i, j], b
            if (free[b] & allowed[b]).any():
                assert allowed[b, i, j], b
        else:
            assert (i, j) == tuple(rule[b]), b
            seen["none_free"] += 1
        if free[b, li, lj] and allowed[b, li, lj]:
            assert (i, j) == (li, lj), b
            seen["free_learned"] += 1
        else:
            seen["held"] += 1
    assert seen["free_learned"] > 0  # the property was exercised where the networks are safe

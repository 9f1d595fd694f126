"""Issue 38: the doors a user or client opens (no empty mask, hostile inputs, client types)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxplan import config as cfglib
from jaxplan.sim.scenarios import env_from_config, sample_training_params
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

"""Tests of jaxplan.agents.networks and jaxplan.agents.returns (tiny shapes: compile time)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan.agents import networks as nets
from jaxplan.agents.returns import advantages, n_step_returns

# --------------------------------------------------------------------------------------------
# Returns
# --------------------------------------------------------------------------------------------


def _reference_returns(rewards, boot, term, trunc, last_value, gamma):
    """Plain Python loop, written straight from the recursion in the module docstring."""
    T, B = rewards.shape
    out = np.zeros((T, B))
    for b in range(B):
        nxt = float(last_value[b])
        for t in reversed(range(T)):
            if term[t, b]:
                tail = 0.0
            elif trunc[t, b]:
                tail = float(boot[t, b])
            else:
                tail = nxt
            out[t, b] = float(rewards[t, b]) + gamma * tail
            nxt = out[t, b]
    return out


def test_returns_hand_computed_three_steps():
    gamma = 0.5
    rewards = np.array([[1.0, 1.0, 1.0, 1.0], [2.0, 2.0, 2.0, 2.0], [3.0, 3.0, 3.0, 3.0]])
    boot = np.array([[0.0, 0.0, 8.0, 0.0], [0.0, 10.0, 0.0, 100.0], [0.0, 0.0, 0.0, 0.0]])
    term = np.array([[0, 0, 0, 0], [0, 0, 0, 1], [0, 0, 1, 0]], bool)
    trunc = np.array([[0, 0, 1, 0], [0, 1, 0, 1], [0, 0, 0, 0]], bool)
    last_value = np.array([4.0, 4.0, 4.0, 4.0])
    # col 0, no flags:             R2 = 3 + .5*4 = 5,  R1 = 2 + .5*5 = 4.5, R0 = 1 + .5*4.5 = 3.25
    # col 1, trunc@1 (boot 10):    R2 = 5,             R1 = 2 + .5*10 = 7,  R0 = 1 + .5*7 = 4.5
    # col 2, term@2, trunc@0 (8):  R2 = 3,             R1 = 2 + .5*3 = 3.5, R0 = 1 + .5*8 = 5
    # col 3, term&trunc@1:         R2 = 5,             R1 = 2 (term wins),  R0 = 1 + .5*2 = 2
    expected = np.array([[3.25, 4.5, 5.0, 2.0], [4.5, 7.0, 3.5, 2.0], [5.0, 5.0, 3.0, 5.0]])
    got = n_step_returns(rewards, boot, term, trunc, last_value, gamma)
    np.testing.assert_allclose(np.asarray(got), expected, rtol=1e-6)


def test_returns_match_python_loop_random():
    T, B, gamma = 7, 5, 0.9
    rng = np.random.default_rng(0)
    rewards = rng.normal(size=(T, B)).astype(np.float32)
    boot = rng.normal(size=(T, B)).astype(np.float32)
    last_value = rng.normal(size=(B,)).astype(np.float32)
    term = rng.random((T, B)) < 0.25
    trunc = rng.random((T, B)) < 0.25
    # Force the edge cases: both flags at once, at the first and at the last step.
    term[0, 0] = trunc[0, 0] = True
    term[T - 1, 1] = trunc[T - 1, 1] = True
    trunc[T - 1, 2], term[T - 1, 2] = True, False
    term[0, 3], trunc[0, 3] = True, False
    term[3, 4] = trunc[3, 4] = True
    term[:, 2:3] &= False  # column 2: truncations only
    expected = _reference_returns(rewards, boot, term, trunc, last_value, gamma)
    got = n_step_returns(
        jnp.asarray(rewards), jnp.asarray(boot), term, trunc.astype(np.float32), last_value, gamma
    )
    assert got.shape == (T, B) and got.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(got), expected, rtol=1e-5, atol=1e-5)

    values = rng.normal(size=(T, B)).astype(np.float32)
    np.testing.assert_allclose(
        np.asarray(advantages(got, values)), expected - values, rtol=1e-5, atol=1e-5
    )


def test_returns_jit_and_extra_batch_axes():
    T = 4
    rewards = jnp.ones((T, 2, 3))
    flags = jnp.zeros((T, 2, 3), bool)
    got = jax.jit(n_step_returns)(rewards, rewards, flags, flags, jnp.zeros((2, 3)), 1.0)
    np.testing.assert_allclose(np.asarray(got[:, 0, 0]), [4.0, 3.0, 2.0, 1.0])


# --------------------------------------------------------------------------------------------
# Networks
# --------------------------------------------------------------------------------------------

OBS_DIM, NUM_ACTIONS, HIDDEN = 4, 5, (8, 8)


@pytest.fixture(scope="module")
def actor_and_params():
    actor = nets.Actor(NUM_ACTIONS, HIDDEN)
    params = actor.init(jax.random.key(0), jnp.zeros((OBS_DIM,)))
    return actor, params


@pytest.fixture(scope="module")
def batch():
    obs = jax.random.normal(jax.random.key(1), (3, OBS_DIM))
    mask = jnp.array(
        [
            [True, False, True, False, True],
            [False, False, False, False, True],
            [False, False, False, False, False],  # all masked: must stay finite
        ]
    )
    return obs, mask


def test_shapes_and_init_scales(actor_and_params):
    actor, params = actor_and_params
    x = jnp.zeros((2, 3, OBS_DIM))
    assert actor.apply(params, x).shape == (2, 3, NUM_ACTIONS)

    critic = nets.Critic(HIDDEN)
    cparams = critic.init(jax.random.key(2), x)
    assert critic.apply(cparams, x).shape == (2, 3)
    assert critic.apply(cparams, jnp.zeros((OBS_DIM,))).shape == ()

    sv = lambda w: np.linalg.svd(np.asarray(w), compute_uv=False)  # noqa: E731
    p = params["params"]["mlp"]
    np.testing.assert_allclose(sv(p["hidden_0"]["kernel"]), math.sqrt(2.0), rtol=1e-4)
    np.testing.assert_allclose(sv(p["hidden_1"]["kernel"]), math.sqrt(2.0), rtol=1e-4)
    np.testing.assert_allclose(sv(p["head"]["kernel"]), 0.01, rtol=1e-4)
    np.testing.assert_allclose(sv(cparams["params"]["mlp"]["head"]["kernel"]), 1.0, rtol=1e-4)
    assert not np.any(np.asarray(p["head"]["bias"]))

    tanh = nets.MLP(hidden=(3,), out=2, activation="tanh")
    tp = tanh.init(jax.random.key(3), jnp.ones((OBS_DIM,)))
    hid = np.tanh(np.ones(OBS_DIM) @ np.asarray(tp["params"]["hidden_0"]["kernel"]))
    expected = hid @ np.asarray(tp["params"]["head"]["kernel"])
    np.testing.assert_allclose(np.asarray(tanh.apply(tp, jnp.ones((OBS_DIM,)))), expected, 1e-5)


def test_masked_probabilities(actor_and_params, batch):
    actor, params = actor_and_params
    obs, mask = batch
    logits = nets.masked_logits(actor.apply(params, obs), mask)
    np.testing.assert_array_equal(np.asarray(actor.apply(params, obs, mask)), np.asarray(logits))
    probs = np.asarray(jax.nn.softmax(logits, axis=-1))
    assert np.all(np.isfinite(probs))
    np.testing.assert_allclose(probs.sum(-1), 1.0, rtol=1e-6)
    assert np.all(probs[:2][~np.asarray(mask[:2])] < 1e-6)
    np.testing.assert_allclose(probs[1, 4], 1.0, rtol=1e-6)
    np.testing.assert_allclose(probs[2], 1.0 / NUM_ACTIONS, rtol=1e-5)  # all masked: uniform

    ent = np.asarray(nets.entropy(logits))
    assert np.all(np.isfinite(ent))
    np.testing.assert_allclose(ent[1], 0.0, atol=1e-6)
    # -inf logits (not produced by masked_logits, but possible) must not give NaN either.
    ent_inf = nets.entropy(jnp.array([0.0, -jnp.inf, 0.0]))
    np.testing.assert_allclose(float(ent_inf), math.log(2.0), rtol=1e-6)
    assert float(nets.entropy(jnp.zeros(4))) == pytest.approx(math.log(4.0), rel=1e-6)

    lp = nets.log_prob(logits, jnp.array([2, 4, 0]))
    np.testing.assert_allclose(np.asarray(lp), np.log(probs[[0, 1, 2], [2, 4, 0]]), rtol=1e-5)

    # float16 masking stays finite too (-1e9 would overflow to -inf there).
    l16 = nets.masked_logits(jnp.zeros(3, jnp.float16), jnp.array([True, False, True]))
    assert np.all(np.isfinite(np.asarray(l16)))


def test_masked_gradients_finite(actor_and_params, batch):
    actor, params = actor_and_params
    obs, mask = batch
    actions = jnp.array([0, 4, 1])

    def loss(p):
        logits = actor.apply(p, obs, mask)
        return -jnp.mean(nets.log_prob(logits, actions)) - 0.01 * jnp.mean(nets.entropy(logits))

    grads = jax.grad(loss)(params)
    for g in jax.tree.leaves(grads):
        assert np.all(np.isfinite(np.asarray(g)))


@pytest.mark.parametrize("adv", [1.0, -1.0])
def test_policy_gradient_step_direction(actor_and_params, batch, adv):
    actor, params = actor_and_params
    obs, mask = batch
    obs, mask, action = obs[:1], mask[:1], jnp.array([2])

    def lp(p):
        return nets.log_prob(actor.apply(p, obs, mask), action)[0]

    grads = jax.grad(lambda p: -lp(p) * adv)(params)
    new_params = jax.tree.map(lambda w, g: w - 0.1 * g, params, grads)
    before, after = float(lp(params)), float(lp(new_params))
    if adv > 0:
        assert after > before + 1e-4
    else:
        assert after < before - 1e-4


def test_sample_and_greedy():
    logits = nets.masked_logits(
        jnp.array([[5.0, 0.0, 1.0], [0.0, 0.0, 0.0]]), jnp.array([[False, True, True], [True] * 3])
    )
    np.testing.assert_array_equal(np.asarray(nets.greedy(logits)), [2, 0])
    keys = jax.random.split(jax.random.key(4), 200)
    acts = np.asarray(jax.vmap(nets.sample, in_axes=(0, None))(keys, logits))
    assert acts.shape == (200, 2) and acts.dtype == np.int32
    assert not np.any(acts[:, 0] == 0)  # masked action never sampled
    assert set(np.unique(acts[:, 1])) == {0, 1, 2}

"""Tests of jaxplan.agents.losses and returns.gae: numbers worked out by hand or in numpy."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan.agents import losses
from jaxplan.agents.returns import gae, n_step_returns


def test_a2c_policy_loss_by_hand():
    logp = jnp.log(jnp.array([0.5, 0.25]))
    adv = jnp.array([1.0, -2.0])
    ent = jnp.array([0.6, 0.2])
    loss, st = losses.policy_loss(logp, logp, adv, ent, algo="a2c", clip_eps=0.2, entropy_coef=0.1)
    want = -np.mean([np.log(0.5) * 1.0, np.log(0.25) * -2.0]) - 0.1 * 0.4
    assert float(loss) == pytest.approx(want, rel=1e-6)
    assert float(st.entropy) == pytest.approx(0.4)
    assert float(st.approx_kl) == pytest.approx(0.0, abs=1e-7)


def test_ppo_clipping_by_hand():
    # ratios 1.5 (adv +1: clipped to 1.2), 0.5 (adv -1: clipped to 0.8 -> -0.8 is the min),
    # 1.1 (inside the range, adv +2: 2.2), 0.7 (adv +1: min(0.7, 0.8) = 0.7, unclipped side).
    ratio = np.array([1.5, 0.5, 1.1, 0.7])
    adv = np.array([1.0, -1.0, 2.0, 1.0])
    logp_old = np.log(np.array([0.2, 0.4, 0.3, 0.5]))
    logp = logp_old + np.log(ratio)
    loss, st = losses.policy_loss(
        jnp.asarray(logp),
        jnp.asarray(logp_old),
        jnp.asarray(adv),
        jnp.zeros(4),
        algo="ppo",
        clip_eps=0.2,
        entropy_coef=0.0,
    )
    assert float(loss) == pytest.approx(-np.mean([1.2, -0.8, 2.2, 0.7]), rel=1e-5)
    assert float(st.clip_frac) == pytest.approx(3 / 4)  # 1.5, 0.5 and 0.7 are outside
    kl = np.mean((ratio - 1) - np.log(ratio))
    assert float(st.approx_kl) == pytest.approx(kl, rel=1e-5)


def test_a2c_and_ppo_have_the_same_gradient_at_ratio_one():
    key = jax.random.PRNGKey(0)
    logits = jax.random.normal(key, (16, 4))
    actions = jax.random.randint(jax.random.PRNGKey(1), (16,), 0, 4)
    adv = jax.random.normal(jax.random.PRNGKey(2), (16,))
    old = jax.nn.log_softmax(logits)[jnp.arange(16), actions]

    def f(lg, algo):
        logp = jax.nn.log_softmax(lg)[jnp.arange(16), actions]
        return losses.policy_loss(
            logp, old, adv, jnp.zeros(16), algo=algo, clip_eps=0.2, entropy_coef=0.0
        )[0]

    g_a2c = jax.grad(f)(logits, "a2c")
    g_ppo = jax.grad(f)(logits, "ppo")
    np.testing.assert_allclose(np.asarray(g_a2c), np.asarray(g_ppo), rtol=1e-5, atol=1e-7)
    assert float(jnp.abs(g_a2c).max()) > 1e-3  # a real gradient, not zero on both sides


def test_unknown_algo_is_refused():
    z = jnp.zeros(2)
    with pytest.raises(ValueError, match="algo='sac'.*'a2c', 'ppo'"):
        losses.policy_loss(z, z, z, z, algo="sac", clip_eps=0.2, entropy_coef=0.0)


def test_normalize_and_explained_variance_against_numpy():
    x = np.random.default_rng(0).normal(3.0, 2.5, size=1000).astype(np.float32)
    n = np.asarray(losses.normalize(jnp.asarray(x)))
    assert abs(n.mean()) < 1e-5 and n.std() == pytest.approx(1.0, rel=1e-4)
    t = np.random.default_rng(1).normal(size=500)
    v = t + np.random.default_rng(2).normal(scale=0.5, size=500)
    ev = float(losses.explained_variance(jnp.asarray(v), jnp.asarray(t)))
    assert ev == pytest.approx(1 - np.var(t - v) / np.var(t), rel=1e-4)
    assert float(losses.explained_variance(jnp.asarray(t), jnp.asarray(t))) == pytest.approx(1.0)
    assert float(losses.explained_variance(jnp.zeros(5), jnp.ones(5))) == 0.0  # no variance
    vl = float(losses.value_loss(jnp.asarray(v), jnp.asarray(t)))
    assert vl == pytest.approx(np.mean((v - t) ** 2), rel=1e-4)


def _gae_numpy(r, v, boot, term, trunc, last, gamma, lam):
    T = r.shape[0]
    adv = np.zeros_like(r)
    nxt_adv = np.zeros_like(last)
    for t in reversed(range(T)):
        nxt_v = last if t == T - 1 else v[t + 1]
        nxt_v = np.where(term[t], 0.0, np.where(trunc[t], boot[t], nxt_v))
        delta = r[t] + gamma * nxt_v - v[t]
        cut = term[t] | trunc[t]
        adv[t] = delta + gamma * lam * np.where(cut, 0.0, nxt_adv)
        nxt_adv = adv[t]
    return adv


def test_gae_by_hand_and_against_numpy():
    # Three steps, one env: r = 1, 2, 3; V = 0.5, 0.4, 0.3; last V = 10; no flags; gamma 0.5,
    # lambda 0.5. deltas: 1 + .5*.4 - .5 = .7; 2 + .5*.3 - .4 = 1.75; 3 + .5*10 - .3 = 7.7.
    # A2 = 7.7; A1 = 1.75 + .25*7.7 = 3.675; A0 = .7 + .25*3.675 = 1.61875.
    r = jnp.array([[1.0], [2.0], [3.0]])
    v = jnp.array([[0.5], [0.4], [0.3]])
    f = jnp.zeros((3, 1), bool)
    adv, ret = gae(r, v, jnp.zeros((3, 1)), f, f, jnp.array([10.0]), 0.5, 0.5)
    np.testing.assert_allclose(np.asarray(adv[:, 0]), [1.61875, 3.675, 7.7], rtol=1e-6)
    np.testing.assert_allclose(np.asarray(ret), np.asarray(adv + v), rtol=1e-6)

    rng = np.random.default_rng(3)
    T, B = 12, 7
    r = rng.normal(size=(T, B)).astype(np.float32)
    vv = rng.normal(size=(T, B)).astype(np.float32)
    boot = rng.normal(size=(T, B)).astype(np.float32)
    term = rng.random((T, B)) < 0.15
    trunc = rng.random((T, B)) < 0.15
    last = rng.normal(size=B).astype(np.float32)
    got, _ = gae(r, vv, boot, term, trunc, last, 0.9, 0.8)
    want = _gae_numpy(r, vv, boot, term, trunc, last, 0.9, 0.8)
    np.testing.assert_allclose(np.asarray(got), want, rtol=1e-5, atol=1e-5)
    # lambda = 1 is the n-step return minus the value (Algorithm 1's advantage).
    g1, _ = gae(r, vv, boot, term, trunc, last, 0.9, 1.0)
    ret = n_step_returns(r, boot, term, trunc, last, 0.9)
    np.testing.assert_allclose(np.asarray(g1), np.asarray(ret) - vv, rtol=1e-5, atol=1e-5)


def test_boltzmann_policy_loss_by_hand():
    # State 0: three valid actions; state 1: the last action masked (its value is ignored).
    logits = np.array([[0.0, np.log(2.0), np.log(5.0)], [np.log(3.0), 0.0, -1e9]])
    q = np.array([[1.0, 1.0 + np.log(3.0) * 0.5, 1.0], [2.0, 2.0 - np.log(4.0) * 0.5, 100.0]])
    mask = np.array([[True, True, True], [True, True, False]])
    # tau = 0.5: targets exp(q / tau) normalised: state 0 (1, 3, 1) / 5, state 1 (1, 1/4) / 1.25.
    target = np.array([[0.2, 0.6, 0.2], [0.8, 0.2, 0.0]])
    pi = np.array([[1 / 8, 2 / 8, 5 / 8], [3 / 4, 1 / 4, 0.0]])
    ce = np.mean([-(target[0] * np.log(pi[0])).sum(), -(target[1, :2] * np.log(pi[1, :2])).sum()])
    kl = np.mean(
        [
            (target[0] * np.log(target[0] / pi[0])).sum(),
            (target[1, :2] * np.log(target[1, :2] / pi[1, :2])).sum(),
        ]
    )
    loss, st = losses.boltzmann_policy_loss(
        jnp.asarray(logits), jnp.asarray(q), jnp.asarray(mask), temperature=0.5
    )
    assert float(loss) == pytest.approx(ce, rel=1e-6)
    assert float(st.approx_kl) == pytest.approx(kl, rel=1e-5)
    # The gradient in the logits is (pi - pi*) / N, also where pi has collapsed: logits that give
    # the preferred action 1e-6 still get a full-size push towards it.
    g = jax.grad(
        lambda z: losses.boltzmann_policy_loss(
            z, jnp.asarray(q), jnp.asarray(mask), temperature=0.5
        )[0]
    )(jnp.asarray(logits))
    np.testing.assert_allclose(np.asarray(g), (pi - target) / 2, atol=1e-6)
    collapsed = jnp.asarray([[0.0, np.log(1e-6), 0.0]])
    g = jax.grad(
        lambda z: losses.boltzmann_policy_loss(
            z, jnp.asarray(q[:1]), jnp.asarray(mask[:1]), temperature=0.5
        )[0]
    )(collapsed)
    assert float(g[0, 1]) == pytest.approx(1e-6 / (2 + 1e-6) - 0.6, abs=1e-6)

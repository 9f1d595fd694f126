"""n-step bootstrapped returns over a time-major rollout with gymnax-style auto-reset.

Rollout arrays are ``(T, B...)``: step ``t`` of environment ``b`` yields reward ``r_t`` and two
flags:

* ``terminated[t]``: the episode ended in a true terminal state; nothing is bootstrapped.
* ``truncated[t]``: the episode hit its time limit; bootstrap from the critic's value of the
  final pre-reset observation, ``values_next_bootstrap[t]``.

Because the environment auto-resets, the next rollout row already belongs to a new episode, so
the recursion is cut at either flag (Algorithm 1 of the paper)::

    R_T = last_value
    R_t = r_t + gamma * (0                        if term_t
                         values_next_bootstrap[t] if trunc_t (and not term_t)
                         R_{t+1}                  otherwise)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["advantages", "gae", "n_step_returns"]


def n_step_returns(
    rewards: jax.Array,
    values_next_bootstrap: jax.Array,
    terminated: jax.Array,
    truncated: jax.Array,
    last_value: jax.Array,
    gamma: float | jax.Array,
) -> jax.Array:
    """Discounted returns, bootstrapped at truncations and at the end of the rollout.

    Args:
        rewards: ``(T, B...)`` rewards ``r_t``.
        values_next_bootstrap: ``(T, B...)`` critic value of the final pre-reset observation of
            step ``t``; only read where ``truncated[t] & ~terminated[t]``.
        terminated: ``(T, B...)`` bool (or 0/1), true terminal state at step ``t``.
        truncated: ``(T, B...)`` bool (or 0/1), time-limit end at step ``t``; ``terminated``
            wins when both are set.
        last_value: ``(B...)`` critic value of the observation after the last step.
        gamma: discount factor in ``[0, 1]``.

    Returns:
        ``(T, B...)`` returns ``R_t`` in the dtype of ``rewards`` (promoted with the values).
    """
    dtype = jnp.result_type(rewards, values_next_bootstrap, last_value)
    rewards = jnp.asarray(rewards, dtype)
    boot = jnp.asarray(values_next_bootstrap, dtype)
    term = jnp.asarray(terminated).astype(bool)
    trunc = jnp.asarray(truncated).astype(bool)
    carry0 = jnp.broadcast_to(jnp.asarray(last_value, dtype), rewards.shape[1:])
    gamma = jnp.asarray(gamma, dtype)

    def step(next_return, xs):
        r, v_boot, te, tr = xs
        nxt = jnp.where(te, jnp.zeros_like(r), jnp.where(tr, v_boot, next_return))
        ret = r + gamma * nxt
        return ret, ret

    _, returns = jax.lax.scan(step, carry0, (rewards, boot, term, trunc), reverse=True)
    return returns


def advantages(returns: jax.Array, values: jax.Array) -> jax.Array:
    """Advantage estimates ``A_t = R_t - V(s_t)``.

    Args:
        returns: ``(T, B...)`` returns from :func:`n_step_returns`.
        values: ``(T, B...)`` critic values of the observations the actions were taken in.

    Returns:
        ``(T, B...)`` advantages.
    """
    return returns - values


def gae(
    rewards: jax.Array,
    values: jax.Array,
    values_next_bootstrap: jax.Array,
    terminated: jax.Array,
    truncated: jax.Array,
    last_value: jax.Array,
    gamma: float | jax.Array,
    lam: float | jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """Generalised advantage estimates (Schulman et al. 2016) with the same cuts as above.

    ``delta_t = r_t + gamma * V_next_t - V(s_t)`` where ``V_next_t`` is 0 at a termination, the
    value of the final pre-reset observation at a truncation and ``V(s_{t+1})`` otherwise
    (``last_value`` after the last step); ``A_t = delta_t + gamma * lam * A_{t+1}``, cut at
    either flag. ``lam = 1`` gives ``n_step_returns - values`` exactly.

    Args:
        rewards, terminated, truncated, values_next_bootstrap, last_value, gamma: as
            :func:`n_step_returns`.
        values: ``(T, B...)`` critic values ``V(s_t)``.
        lam: the GAE lambda in ``[0, 1]``.

    Returns:
        ``(advantages, value_targets)``, both ``(T, B...)``; targets are ``A + V``.
    """
    dtype = jnp.result_type(rewards, values, values_next_bootstrap, last_value)
    rewards = jnp.asarray(rewards, dtype)
    values = jnp.asarray(values, dtype)
    boot = jnp.asarray(values_next_bootstrap, dtype)
    term = jnp.asarray(terminated).astype(bool)
    trunc = jnp.asarray(truncated).astype(bool)
    last = jnp.broadcast_to(jnp.asarray(last_value, dtype), rewards.shape[1:])
    next_values = jnp.concatenate([values[1:], last[None]], axis=0)
    v_next = jnp.where(term, 0.0, jnp.where(trunc, boot, next_values))
    deltas = rewards + gamma * v_next - values
    cut = term | trunc
    gl = jnp.asarray(gamma, dtype) * jnp.asarray(lam, dtype)

    def step(next_adv, xs):
        d, c = xs
        adv = d + gl * jnp.where(c, 0.0, next_adv)
        return adv, adv

    _, adv = jax.lax.scan(step, jnp.zeros_like(last), (deltas, cut), reverse=True)
    return adv, adv + values

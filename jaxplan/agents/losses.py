"""The losses of one trained network: A2C (Algorithm 1) or PPO's clipped surrogate.

Pure functions of arrays (brax ``losses.py`` shape): the update rules
(:mod:`jaxplan.agents.policy_gradient`, :mod:`jaxplan.agents.branch`) compute logits and values
and hand them here, so each piece can be tested with numbers
worked out by hand (``tests/test_losses.py``).

* :func:`policy_loss`: ``"a2c"`` is ``-mean(log pi(a) A)``, the paper's actor update;
  ``"ppo"`` is ``-mean(min(rho A, clip(rho, 1 - eps, 1 + eps) A))`` with ``rho = pi / pi_old``
  (at ``rho = 1`` both have the same gradient). Both subtract ``entropy_coef * mean(H)``.
* :func:`boltzmann_policy_loss`: the cross-entropy to ``softmax(Q / tau)`` for action values
  known for every action (the lane-change branch estimator simulates every path candidate from
  the same state, ``train.lc_estimator = "branch"``): soft policy iteration, whose gradient
  does not vanish on an action the policy has stopped taking.
* :func:`value_loss`: ``mean((V - target)^2)`` (the paper's critic loss).
* :func:`normalize`: advantages to zero mean and unit standard deviation over the batch, which
  keeps the actor's step size independent of the reward scale (without it an advantage RMS near
  3 collapsed the first build's lane-change network within 30 updates).
* :func:`explained_variance`: ``1 - Var(target - V) / Var(target)``, the critic's diagnostic.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

__all__ = [
    "ALGOS",
    "PolicyStats",
    "boltzmann_policy_loss",
    "explained_variance",
    "normalize",
    "policy_loss",
    "value_loss",
]

ALGOS = ("a2c", "ppo")


class PolicyStats(NamedTuple):
    """Diagnostics of one policy-loss evaluation (scalars)."""

    surrogate: jax.Array  # the loss without the entropy term
    entropy: jax.Array  # mean entropy [nats]
    approx_kl: jax.Array  # mean of (ratio - 1) - log ratio, >= 0 [nats]; 0 for a2c at rho = 1
    clip_frac: jax.Array  # fraction of samples whose ratio left [1 - eps, 1 + eps]


def normalize(x: jax.Array, eps: float = 1e-8) -> jax.Array:
    """``(x - mean(x)) / (std(x) + eps)`` over all elements."""
    return (x - x.mean()) / (x.std() + eps)


def policy_loss(
    logp: jax.Array,
    logp_old: jax.Array,
    adv: jax.Array,
    entropy: jax.Array,
    *,
    algo: str,
    clip_eps: float | jax.Array,
    entropy_coef: float | jax.Array,
) -> tuple[jax.Array, PolicyStats]:
    """The actor's loss.

    Args:
        logp: ``(N,)`` log-probabilities of the taken actions under the current parameters.
        logp_old: ``(N,)`` the same under the parameters that collected the rollout.
        adv: ``(N,)`` advantages (constants: no gradient flows into them).
        entropy: ``(N,)`` policy entropies under the current parameters.
        algo: ``"a2c"`` or ``"ppo"``.
        clip_eps: PPO's clip range (unused by a2c).
        entropy_coef: weight of the entropy bonus.

    Returns:
        ``(loss, stats)``.
    """
    if algo not in ALGOS:
        raise ValueError(f"algo={algo!r} is invalid: must be one of {ALGOS}")
    adv = jax.lax.stop_gradient(adv)
    log_ratio = logp - jax.lax.stop_gradient(logp_old)
    ratio = jnp.exp(log_ratio)
    if algo == "a2c":
        surrogate = -(logp * adv).mean()
    else:
        clipped = jnp.clip(ratio, 1.0 - clip_eps, 1.0 + clip_eps)
        surrogate = -jnp.minimum(ratio * adv, clipped * adv).mean()
    ent = entropy.mean()
    stats = PolicyStats(
        surrogate=surrogate,
        entropy=ent,
        approx_kl=jax.lax.stop_gradient(((ratio - 1.0) - log_ratio).mean()),
        clip_frac=jax.lax.stop_gradient((jnp.abs(ratio - 1.0) > clip_eps).mean()),
    )
    return surrogate - entropy_coef * ent, stats


def boltzmann_policy_loss(
    logits: jax.Array,
    q: jax.Array,
    mask: jax.Array,
    *,
    temperature: float | jax.Array,
) -> tuple[jax.Array, PolicyStats]:
    """Cross-entropy of the policy to the Boltzmann policy of known action values.

    Args:
        logits: ``(N, A)`` logits under the current parameters (invalid actions masked).
        q: ``(N, A)`` value of each action (constants); read only where ``mask``.
        mask: ``(N, A)`` bool, ``True`` = valid action.
        temperature: ``tau > 0`` in the units of ``q``: an action better by ``tau`` gets ``e``
            times the probability.

    Returns:
        ``(loss, stats)``: ``-mean_n sum_a pi*(a|n) log pi(a|n)`` with
        ``pi* = softmax(q / tau)`` over the valid actions. Its gradient in the logits is
        ``(pi - pi*) / N``: unlike the policy gradient ``-pi (A - sum pi A)`` it does not vanish
        where ``pi`` has fallen to 0 on an action that ``q`` prefers (one step of soft policy
        iteration per update).
    """
    q = jax.lax.stop_gradient(q)
    neg = jnp.asarray(-1e9, q.dtype)
    target = jax.nn.softmax(jnp.where(mask, q / temperature, neg), axis=-1)
    target = jnp.where(mask, target, 0.0)
    logp = jax.nn.log_softmax(logits, axis=-1)
    pi = jnp.exp(logp)
    loss = -(target * jnp.where(mask, logp, 0.0)).sum(-1).mean()
    ent = -(jnp.where(pi > 0, pi * logp, 0.0)).sum(-1).mean()
    kl = (jnp.where(target > 0, target * (jnp.log(jnp.maximum(target, 1e-30)) - logp), 0.0)).sum(-1)
    stats = PolicyStats(
        surrogate=loss,
        entropy=jax.lax.stop_gradient(ent),
        approx_kl=jax.lax.stop_gradient(kl.mean()),  # KL(pi* || pi): how far from its target
        clip_frac=jnp.zeros((), loss.dtype),
    )
    return loss, stats


def value_loss(values: jax.Array, targets: jax.Array) -> jax.Array:
    """``mean((V - target)^2)``; the targets are constants."""
    return jnp.mean((values - jax.lax.stop_gradient(targets)) ** 2)


def explained_variance(values: jax.Array, targets: jax.Array) -> jax.Array:
    """``1 - Var(target - V) / Var(target)``: 1 is a perfect critic, 0 predicts the mean.

    NaN-free: where the targets have no variance the result is 0.
    """
    var = jnp.var(targets)
    return jnp.where(var > 1e-12, 1.0 - jnp.var(targets - values) / jnp.maximum(var, 1e-12), 0.0)

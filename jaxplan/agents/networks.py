"""Actor and critic networks (flax.linen) and categorical-policy helpers.

Both networks take a flat observation ``(..., obs_dim)``; any number of leading batch axes is
allowed. Initialisation follows the usual PPO/A2C recipe: orthogonal weights with gain
``sqrt(2)`` in hidden layers, ``0.01`` for the policy head (near-uniform initial policy) and
``1.0`` for the value head; zero biases.

Action masks are boolean with ``True`` marking a *valid* action. :func:`masked_logits` replaces
invalid logits by a large finite negative number, so softmax, log-probabilities, entropy and
their gradients stay finite (no ``-inf``/``NaN``), even if every action is masked.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

__all__ = [
    "MLP",
    "Actor",
    "Critic",
    "entropy",
    "greedy",
    "log_prob",
    "masked_logits",
    "sample",
]

_ACTIVATIONS = {"relu": nn.relu, "tanh": nn.tanh}


class MLP(nn.Module):
    """Fully connected network ``(..., in) -> (..., out)``.

    Attributes:
        hidden: widths of the hidden layers.
        out: width of the (linear) output layer.
        activation: hidden activation, ``"relu"`` or ``"tanh"``.
        out_scale: orthogonal-init gain of the output layer.
    """

    hidden: Sequence[int] = (100, 100, 100)
    out: int = 1
    activation: str = "relu"
    out_scale: float = 1.0

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        """Applies the network.

        Args:
            x: ``(..., in)`` input.

        Returns:
            ``(..., out)`` output.
        """
        if self.activation not in _ACTIVATIONS:
            raise ValueError(
                f"unknown activation {self.activation!r}; choose from {sorted(_ACTIVATIONS)}"
            )
        act = _ACTIVATIONS[self.activation]
        for i, width in enumerate(self.hidden):
            x = nn.Dense(
                width,
                kernel_init=nn.initializers.orthogonal(math.sqrt(2.0)),
                bias_init=nn.initializers.zeros,
                name=f"hidden_{i}",
            )(x)
            x = act(x)
        return nn.Dense(
            self.out,
            kernel_init=nn.initializers.orthogonal(self.out_scale),
            bias_init=nn.initializers.zeros,
            name="head",
        )(x)


class Actor(nn.Module):
    """Policy network: observation -> action logits.

    Attributes:
        num_actions: number of discrete actions.
        hidden: hidden-layer widths.
        activation: hidden activation, ``"relu"`` or ``"tanh"``.
    """

    num_actions: int
    hidden: Sequence[int] = (100, 100, 100)
    activation: str = "relu"

    @nn.compact
    def __call__(self, obs: jax.Array, mask: jax.Array | None = None) -> jax.Array:
        """Computes the logits.

        Args:
            obs: ``(..., obs_dim)`` flat observation.
            mask: optional ``(..., num_actions)`` bool, ``True`` = valid; applied with
                :func:`masked_logits`.

        Returns:
            ``(..., num_actions)`` logits.
        """
        logits = MLP(
            out=self.num_actions,
            hidden=self.hidden,
            activation=self.activation,
            out_scale=0.01,
            name="mlp",
        )(obs)
        return logits if mask is None else masked_logits(logits, mask)


class Critic(nn.Module):
    """Value network: observation -> scalar state value.

    Attributes:
        hidden: hidden-layer widths.
        activation: hidden activation, ``"relu"`` or ``"tanh"``.
    """

    hidden: Sequence[int] = (100, 100, 100)
    activation: str = "relu"

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        """Computes the value.

        Args:
            obs: ``(..., obs_dim)`` flat observation.

        Returns:
            ``(...,)`` value estimate.
        """
        v = MLP(out=1, hidden=self.hidden, activation=self.activation, out_scale=1.0, name="mlp")(
            obs
        )
        return v[..., 0]


def _mask_value(dtype: jnp.dtype) -> float:
    """Large finite negative logit for ``dtype``: -1e9, or half the most negative if smaller."""
    return max(float(jnp.finfo(dtype).min) / 2.0, -1e9)


def masked_logits(logits: jax.Array, mask: jax.Array) -> jax.Array:
    """Gives invalid actions a large negative (finite) logit.

    Args:
        logits: ``(..., A)`` floating logits.
        mask: bool broadcastable to ``logits``, ``True`` = valid action.

    Returns:
        ``(..., A)`` logits; invalid entries are ``-1e9`` (float16: ``finfo.min / 2``), so their
        probability underflows to 0 while everything stays finite.
    """
    return jnp.where(mask, logits, jnp.asarray(_mask_value(logits.dtype), logits.dtype))


def explore_floor(logits: jax.Array, mask: jax.Array, eps: float) -> jax.Array:
    """Logits of the mixture ``(1 - eps) softmax(logits) + eps uniform(valid actions)``.

    An exploration floor that learning cannot remove: every valid action keeps a probability of
    at least ``eps / n_valid``, and the policy gradient flows through the mixture's
    log-probability. The mixture is increasing in each probability, so the greedy action is the
    same as that of ``logits``. Invalid actions keep the masked logit.

    Args:
        logits: ``(..., A)`` logits, already masked with ``mask``.
        mask: bool broadcastable to ``logits``, ``True`` = valid action.
        eps: the floor's total mass, in ``[0, 1)``.
    """
    mask = jnp.broadcast_to(mask, logits.shape)
    p = jax.nn.softmax(logits, axis=-1)
    n = jnp.maximum(jnp.sum(mask, axis=-1, keepdims=True), 1).astype(p.dtype)
    mix = (1.0 - eps) * p + eps * mask.astype(p.dtype) / n
    return masked_logits(jnp.log(jnp.maximum(mix, jnp.finfo(p.dtype).tiny)), mask)


def log_prob(logits: jax.Array, action: jax.Array) -> jax.Array:
    """Log-probability of ``action`` under the categorical distribution ``softmax(logits)``.

    Args:
        logits: ``(..., A)`` logits (already masked if needed).
        action: ``(...)`` integer actions in ``[0, A)``.

    Returns:
        ``(...)`` log-probabilities [nats].
    """
    logp = jax.nn.log_softmax(logits, axis=-1)
    action = jnp.asarray(action, jnp.int32)
    return jnp.take_along_axis(logp, action[..., None], axis=-1)[..., 0]


def entropy(logits: jax.Array) -> jax.Array:
    """Entropy of ``softmax(logits)``; masked / ``-inf`` actions contribute exactly 0.

    Args:
        logits: ``(..., A)`` logits.

    Returns:
        ``(...)`` entropy [nats], finite with finite gradients.
    """
    logp = jax.nn.log_softmax(logits, axis=-1)
    p = jnp.exp(logp)
    safe_logp = jnp.where(p > 0, logp, 0.0)
    return -jnp.sum(p * safe_logp, axis=-1)


def sample(key: jax.Array, logits: jax.Array) -> jax.Array:
    """Samples actions from ``softmax(logits)``.

    Args:
        key: PRNG key.
        logits: ``(..., A)`` logits.

    Returns:
        ``(...)`` int32 actions.
    """
    return jax.random.categorical(key, logits, axis=-1).astype(jnp.int32)


def greedy(logits: jax.Array) -> jax.Array:
    """Most likely action.

    Args:
        logits: ``(..., A)`` logits.

    Returns:
        ``(...)`` int32 actions (lowest index on ties).
    """
    return jnp.argmax(logits, axis=-1).astype(jnp.int32)

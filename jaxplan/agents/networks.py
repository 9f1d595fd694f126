"""Actor and critic networks (flax.linen), the modular policy's four of them, and
categorical-policy helpers.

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

from jaxplan.sim.env import TrafficEnv
from jaxplan.sim.features import Observation

__all__ = [
    "HEADS",
    "MLP",
    "NET_NAMES",
    "Actor",
    "Critic",
    "Networks",
    "entropy",
    "greedy",
    "lk_input",
    "log_prob",
    "masked_logits",
    "sample",
    "speed_mask",
]

NET_NAMES = ("lc_actor", "lc_critic", "lk_actor", "lk_critic")
HEADS = ("lc", "lk")  # action order: path (lane-change network), speed (lane-keep network)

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


class Networks:
    """The modular policy's four flax modules (Fig. 5) and their initialisation.

    The lane-change network (``lc``) picks the path candidate ``i`` from the lane-change input,
    the lane-keep network (``lk``) the speed candidate ``j`` from the lane-keep input of that
    path; each has a critic of the same shape. Params are a dict by :data:`NET_NAMES`.
    """

    def __init__(self, env: TrafficEnv, hidden: Sequence[int]):
        cp, cs = env.num_actions
        self.keep_idx = (cp - 1) // 2  # the keep-lane path with relative lane actions
        self.num_actions = (cp, cs)
        self.lc_actor = Actor(num_actions=cp, hidden=tuple(hidden))
        self.lk_actor = Actor(num_actions=cs, hidden=tuple(hidden))
        self.critic = Critic(hidden=tuple(hidden))
        self.lc_dim, self.lk_dim = env.obs_dims

    def init(self, key: jax.Array) -> dict:
        """Fresh params of the four networks, ``{name: variables}`` by :data:`NET_NAMES`."""
        k1, k2, k3, k4 = jax.random.split(key, 4)
        lc = jnp.zeros((1, self.lc_dim))
        lk = jnp.zeros((1, self.lk_dim))
        return {
            "lc_actor": self.lc_actor.init(k1, lc),
            "lc_critic": self.critic.init(k2, lc),
            "lk_actor": self.lk_actor.init(k3, lk),
            "lk_critic": self.critic.init(k4, lk),
        }

    def lc_logits(self, params: dict, obs: Observation) -> jax.Array:
        """Lane-change logits ``(..., C_p)``, invalid paths masked."""
        return masked_logits(self.lc_actor.apply(params["lc_actor"], obs.lc), obs.path_mask)

    def lk_logits(self, params: dict, obs: Observation, path: jax.Array | None = None):
        """Lane-keep logits ``(..., C_s)`` given the chosen path (None: the lane-keeping path),
        the speeds masked by :func:`speed_mask` for it."""
        x = obs.lk if path is None else lk_input(obs, path)
        path = self.keep_idx if path is None else path
        return masked_logits(self.lk_actor.apply(params["lk_actor"], x), speed_mask(obs, path))

    def logits(self, params: dict, obs: Observation, head: str, path=None) -> jax.Array:
        """The logits of ``head`` (``"lc"`` or ``"lk"``; the latter for ``path``)."""
        return self.lc_logits(params, obs) if head == "lc" else self.lk_logits(params, obs, path)

    def value(self, params: dict, obs: Observation, head: str) -> jax.Array:
        """The head's critic: a state value (the lane-keep critic sees the lane-keeping input)."""
        x = obs.lc if head == "lc" else obs.lk
        return self.critic.apply(params[f"{head}_critic"], x)

    def greedy_action(self, params: dict, obs: Observation) -> jax.Array:
        """The decided behaviour (section 3.3.1): argmax of each network, (..., 2) int32.

        The lane-change network decides the path first; the lane-keep network then decides the
        speed from its input for that path (``Observation.lk_paths``).
        """
        path = greedy(self.lc_logits(params, obs))
        return jnp.stack([path, greedy(self.lk_logits(params, obs, path))], axis=-1)


def speed_mask(obs: Observation, path: jax.Array | int) -> jax.Array:
    """``(..., C_s)`` bool: the speeds allowed on path candidate ``path`` (``(...)``): feasible
    (``obs.speed_mask``) and clear of the walkers on that path (``obs.walker_clear``)."""
    idx = jnp.broadcast_to(jnp.asarray(path, jnp.int32), obs.path_mask.shape[:-1])
    row = jnp.take_along_axis(obs.walker_clear, idx[..., None, None], axis=-2)[..., 0, :]
    return obs.speed_mask & row


def lk_input(obs: Observation, path: jax.Array) -> jax.Array:
    """The lane-keep input for the chosen path candidate: ``obs.lk_paths[..., path, :]``."""
    idx = jnp.asarray(path, jnp.int32)[..., None, None]
    return jnp.take_along_axis(obs.lk_paths, idx, axis=-2)[..., 0, :]

"""The metrics of one update and of a chunk of updates (what ``metrics.jsonl`` logs).

Every update rule (:mod:`jaxplan.agents.policy_gradient`, :mod:`jaxplan.agents.branch`) hands
:func:`update_metrics` the decisions its batch drove (a :class:`Transition`) and one
:class:`HeadFit` per trained head; :func:`chunk_summary` reduces a chunk's stacked metrics.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxplan.agents import losses
from jaxplan.agents.networks import HEADS, speed_mask
from jaxplan.agents.rollout import Transition


class HeadFit(NamedTuple):
    """What one update fitted for one head (means over its epochs and minibatches)."""

    target: jax.Array  # (T, B) the critic's regression targets (returns) [return]
    value: jax.Array  # (T, B) the critic's values of the decisions' states [return]
    adv_rms: jax.Array  # () RMS of the advantages before any normalisation [return]
    actor_loss: jax.Array  # the policy loss [-]
    critic_loss: jax.Array  # the value loss [return^2]
    stats: losses.PolicyStats  # approx. KL and clip fraction
    actor_grad_norm: jax.Array  # global norm of the actor's gradient [-]
    critic_grad_norm: jax.Array  # global norm of the critic's gradient [-]


def action_hist(actions: jax.Array, n: int) -> jax.Array:
    """``(n,)`` fraction of each action index in ``actions``."""
    return (actions.reshape(-1)[:, None] == jnp.arange(n)).astype(jnp.float32).mean(0)


def entropy_norm(entropy: jax.Array, mask: jax.Array) -> jax.Array:
    """Mean of ``H / log(valid actions)`` over the decisions with more than one valid action."""
    n_valid = mask.sum(-1)
    ok = n_valid > 1
    ratio = entropy / jnp.log(jnp.maximum(n_valid, 2).astype(jnp.float32))
    return jnp.where(ok, ratio, 0.0).sum() / jnp.maximum(ok.sum(), 1)


def _episode_metrics(traj: Transition) -> dict:
    info = traj.info
    done = info.done.astype(jnp.float32)
    n_done = done.sum()
    return {
        "episodes": n_done,
        "episode_return_sum": (info.ep_return * done).sum(),
        "episode_total_sum": (info.ep_total * done).sum(),
        "episode_len_sum": (info.ep_len * done).sum(),
        "episode_crash_sum": info.crashed.astype(jnp.float32).sum(),
        "mean_episode_return": (info.ep_return * done).sum() / jnp.maximum(n_done, 1.0),
        "total_reward": info.total.mean(),
        "safety": info.safety.mean(),
        "efficiency": info.efficiency.mean(),
        "comfort": info.comfort.mean(),
        "collision_rate": info.crashed.astype(jnp.float32).mean(),
        "lane_change_rate": info.lane_change.astype(jnp.float32).mean(),
        "speed": info.speed.mean(),
    }


def _head_metrics(h: str, fit: HeadFit, traj: Transition) -> dict:
    i = HEADS.index(h)
    return {
        f"{h}_reward": traj.reward[..., i].mean(),
        f"{h}_explained_var": losses.explained_variance(fit.value, fit.target),
        f"{h}_adv_rms": fit.adv_rms,
        f"{h}_actor_loss": fit.actor_loss,
        f"{h}_critic_loss": fit.critic_loss,
        f"{h}_actor_grad_norm": fit.actor_grad_norm,
        f"{h}_critic_grad_norm": fit.critic_grad_norm,
        f"{h}_approx_kl": fit.stats.approx_kl.mean(),
        f"{h}_clip_frac": fit.stats.clip_frac.mean(),
    }


def update_metrics(
    phase: str,
    num_actions: tuple[int, int],
    traj: Transition,
    fits: dict[str, HeadFit],
    ent_coef: jax.Array,
) -> dict:
    """The scalar metrics of one update.

    Args:
        phase: the training phase (its heads are ``fits``' keys).
        num_actions: ``(C_p, C_s)``.
        traj: ``(T, B)`` the decisions the batch drove in this update.
        fits: what the update fitted, by trained head.
        ent_coef: the entropy bonus of this update.
    """
    m = _episode_metrics(traj)
    m["entropy_coef"] = ent_coef
    heads = tuple(fits)
    # The phase's reward: its network's, eq. 21 in the joint phase.
    own = traj.reward[..., HEADS.index(heads[0])].mean()
    m["reward"] = traj.info.total.mean() if phase == "joint" else own
    for h, n in zip(HEADS, num_actions, strict=True):
        i = HEADS.index(h)
        frac = action_hist(traj.action[..., i], n)
        m.update({f"{h}_hist_{a}": frac[a] for a in range(n)})
        if h == "lc" and phase == "lane_keep":
            continue  # the path is the keep-lane rule, not a policy
        mask = traj.obs.path_mask if h == "lc" else speed_mask(traj.obs, traj.action[..., 0])
        m[f"{h}_entropy"] = traj.entropy[..., i].mean()
        m[f"{h}_entropy_norm"] = entropy_norm(traj.entropy[..., i], mask)
        if h in fits:
            m.update(_head_metrics(h, fits[h], traj))
    k = len(heads)
    m["actor_loss"] = sum(fits[h].actor_loss / k for h in heads)
    m["critic_loss"] = sum(fits[h].critic_loss / k for h in heads)
    m["entropy"] = sum(traj.entropy[..., HEADS.index(h)].mean() / k for h in heads)
    m["mean_return_target"] = sum(fits[h].target.mean() / k for h in heads)
    return m


def chunk_summary(m: dict) -> dict:
    """The means over a chunk's updates of ``m`` (stacked ``(updates,)``), with the episode
    statistics over the whole chunk (episodes end at different updates; NaN if none ended)."""
    episodes = m["episodes"].sum()
    n = jnp.where(episodes > 0, episodes, jnp.nan)
    summary = {k: v.mean(axis=0) for k, v in m.items() if not k.startswith("episode")}
    summary.pop("mean_episode_return")
    summary.update(
        episodes=episodes,
        mean_episode_return=m["episode_return_sum"].sum() / n,
        mean_episode_total=m["episode_total_sum"].sum() / n,
        mean_episode_len=m["episode_len_sum"].sum() / n,
        crash_per_episode=m["episode_crash_sum"].sum() / n,
    )
    return summary


__all__ = ["HeadFit", "action_hist", "chunk_summary", "entropy_norm", "update_metrics"]

"""The branch estimator: the lane-change head fitted to the simulated return of every path.

The paper's sampled policy gradient collapsed the lane-change network onto "keep lane"
(docs/experiments/). Here every update copies each of the batch's scenes once per path
candidate ``p``, drives copy ``p`` with path ``p`` at the first decision and the lane-change
policy after it (the frozen lane-keep network's greedy speeds throughout), every copy of a
scene with the same random numbers, and reads ``Q(s0, p)`` off copy ``p``'s ``N_d``-decision
return, bootstrapped from the lane-change critic (:func:`branch_values`). The actor then moves
towards ``softmax(Q(s0, .) / train.lc_temperature)`` by cross-entropy
(:func:`jaxplan.agents.losses.boltzmann_policy_loss`: soft policy iteration), the critic
regresses ``sum_p pi Q`` at ``s0`` and the returns at every copy's later states, and the batch
goes on along the copy of a path sampled from ``pi(. | s0)`` (:func:`make_update`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from jaxplan.agents import losses
from jaxplan.agents import networks as nets
from jaxplan.agents.metrics import HeadFit, update_metrics
from jaxplan.agents.networks import HEADS, Networks
from jaxplan.agents.returns import n_step_returns
from jaxplan.agents.rollout import RolloutCarry, collect, map_scenes
from jaxplan.agents.sgd import grad_step, minibatch_epochs
from jaxplan.agents.state import PhaseSpec, Runner
from jaxplan.sim.env import TrafficEnv
from jaxplan.sim.types import EnvParams

BRANCH_POLICIES = ("sample", "greedy")


def branch_values(
    env: TrafficEnv,
    networks: Networks,
    params: dict,
    carry: RolloutCarry,
    env_params: EnvParams,
    num_steps: int,
    gamma: float,
    reward_of: Callable[[Any], jax.Array],
    mesh=None,
    later: str = "sample",
):
    """``Q(s0, p)`` of every path candidate from the batch's states, by simulation.

    Each scene is copied once per path candidate ``p`` (copy-major, ``C_p * B`` scenes); copy
    ``p`` takes path ``p`` at the first decision and the lane-change policy after it
    (``later``: ``"sample"``, one Gumbel draw per scene shared by its copies, or ``"greedy"``),
    the lane-keep network's greedy speed for the chosen path throughout, every copy of a scene
    with the same random numbers (:func:`collect` with ``branches``). ``Q(s0, p)`` is copy
    ``p``'s ``num_steps``-decision return of the lane-change reward, bootstrapped from the
    lane-change critic.

    Returns:
        ``(q, returns, values, traj, carry)``: ``q`` ``(B, C_p)``; the returns and critic values
        ``(num_steps, C_p * B)`` of every copy's decisions; the copies' :class:`Transition`
        ``(num_steps, C_p * B)`` and their carry after the last decision.
    """
    if later not in BRANCH_POLICIES:
        raise ValueError(f"later={later!r} is invalid: must be one of {BRANCH_POLICIES}")
    nb = networks.num_actions[0]
    b = carry.ep_len.shape[0]
    tile = lambda x: jnp.concatenate([x] * nb, axis=0)  # noqa: E731
    carry = map_scenes(tile, carry)
    ep = jax.tree.map(tile, env_params)
    forced = jnp.repeat(jnp.arange(nb, dtype=jnp.int32), b)

    def decide(path, obs):
        """Path ``path`` with the lane-keep network's greedy speed for it."""
        lc = networks.lc_logits(params, obs)
        speed = nets.greedy(networks.lk_logits(params, obs, path))
        zero = jnp.zeros(path.shape, jnp.float32)
        logp = jnp.stack([nets.log_prob(lc, path), zero], -1)
        return jnp.stack([path, speed], -1), logp, jnp.stack([nets.entropy(lc), zero], -1)

    def act_first(key, obs, env_state, env_params):
        return decide(forced, obs)

    def act_later(key, obs, env_state, env_params):
        lc = networks.lc_logits(params, obs)
        if later == "greedy":
            return decide(nets.greedy(lc), obs)
        g = jax.random.gumbel(key, (b, nb))  # one draw per scene, shared by its copies
        return decide(jnp.argmax(lc + tile(g), -1).astype(jnp.int32), obs)

    # One scan: the forced path at the first decision, the policy after it (one env step traced).
    carry, traj = collect(
        env, act_later, carry, ep, num_steps, reward_of, mesh, branches=nb, first_act=act_first
    )
    i = HEADS.index("lc")
    v = networks.value(params, traj.obs, "lc")
    v_boot = networks.value(params, traj.final_obs, "lc")
    v_last = networks.value(params, carry.obs, "lc")
    ret = n_step_returns(traj.reward[..., i], v_boot, traj.term, traj.trunc, v_last, gamma)
    return ret[0].reshape(nb, b).T, ret, v, traj, carry


def branch_loss(spec: PhaseSpec, networks: Networks, frozen: dict) -> Callable:
    """``loss(train_params, first, later) -> (loss, (pl, vl, stats))``.

    ``first`` is ``(obs0, q, mask, v_target)`` of the batch's states: the Boltzmann policy's
    cross-entropy and the critic's error at ``sum_p pi Q``; ``later`` ``(obs, ret)`` of every
    copy's later decisions, or ``None`` (``N_d = 1``): the critic's error at their returns.
    """

    def loss(train_params: dict, first: tuple, later: tuple | None):
        obs0, q0, mask0, vt0 = first
        full = dict(frozen, **train_params)
        logits = networks.lc_logits(full, obs0)
        pl, stats = losses.boltzmann_policy_loss(logits, q0, mask0, temperature=spec.lc_temperature)
        err = jnp.sum((networks.value(full, obs0, "lc") - vt0) ** 2)
        n_rows = vt0.shape[0]
        if later is not None:
            obs_l, ret_l = later
            err = err + jnp.sum((networks.value(full, obs_l, "lc") - ret_l) ** 2)
            n_rows = n_rows + ret_l.shape[0]
        vl = err / n_rows
        return pl + vl, (pl, vl, stats)

    return loss


def _branch_metrics(m: dict, networks: Networks, relative: bool, q, mask, logits0, v_pi) -> dict:
    """How much the best path beats keeping the lane, and whether the greedy path is the best."""
    keep = mask[:, networks.keep_idx] if relative else mask.any(-1)
    q_keep = q[:, networks.keep_idx] if relative else v_pi
    q_valid = jnp.where(mask, q, -jnp.inf)
    m["lc_branch_gain"] = jnp.where(keep, q_valid.max(-1) - q_keep, 0.0).mean()
    m["lc_branch_agree"] = (nets.greedy(logits0) == q_valid.argmax(-1)).mean()
    return m


def make_update(
    spec: PhaseSpec, env: TrafficEnv, networks: Networks, reward_of: Callable, mesh=None
) -> Callable:
    """``update(runner, _) -> (runner, metrics)``: one branch-estimator update of the
    lane-change head (see the module docstring)."""
    b = spec.num_envs

    def update(runner: Runner, _):
        params, c0 = runner.params, runner.carry
        q, ret, v, traj, carry = branch_values(
            env,
            networks,
            params,
            c0,
            runner.env_params,
            spec.num_steps,
            spec.gammas["lc"],
            reward_of,
            mesh,
            later=spec.lc_branch_policy,
        )
        mask = c0.obs.path_mask
        logits0 = networks.lc_logits(params, c0.obs)
        v_pi = jnp.where(mask, jax.nn.softmax(logits0, -1) * q, 0.0).sum(-1)
        adv = jnp.where(mask, q - v_pi[:, None], 0.0)
        raw_rms = jnp.sqrt((adv**2).sum() / jnp.maximum(mask.sum(), 1))
        first = (c0.obs, jax.lax.stop_gradient(q), mask, jax.lax.stop_gradient(v_pi))
        later = None
        if spec.num_steps > 1:
            obs_l = jax.tree.map(lambda x: x[1:].reshape((-1,) + x.shape[2:]), traj.obs)
            later = (obs_l, jax.lax.stop_gradient(ret[1:].reshape(-1)))
        k_ep, k_next = jax.random.split(carry.key)
        step = grad_step(branch_loss(spec, networks, runner.frozen))
        states, (aux, norms) = minibatch_epochs(
            step, runner.states, (first, later), k_ep, spec.epochs, spec.minibatches
        )
        pl, vl, stats = jax.tree.map(lambda x: x.mean(), aux)
        norms = jax.tree.map(lambda x: x.mean(), norms)

        # The batch goes on along the copy of a sampled path.
        key, k_pick = jax.random.split(k_next)
        rows = nets.sample(k_pick, logits0) * b + jnp.arange(b)
        carry = map_scenes(lambda x: x[rows], carry).replace(key=key)
        chosen = jax.tree.map(lambda x: x[:, rows], traj)
        fit = HeadFit(
            ret[:, rows], v[:, rows], raw_rms, pl, vl, stats, norms["lc_actor"], norms["lc_critic"]
        )
        ent_coef = spec.ent_coef(runner.update)
        m = update_metrics(spec.phase, networks.num_actions, chosen, {"lc": fit}, ent_coef)
        m = _branch_metrics(m, networks, env.relative, q, mask, logits0, v_pi)
        runner = runner.replace(states=states, carry=carry, update=runner.update + 1)
        return runner, m

    return update


__all__ = ["BRANCH_POLICIES", "branch_loss", "branch_values", "make_update"]

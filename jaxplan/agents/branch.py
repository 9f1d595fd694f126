"""The branch estimator: a head fitted to the simulated return of every one of its candidates.

The paper's sampled policy gradient collapsed the lane-change network onto "keep lane"
(docs/experiments/). Here every update copies each of the batch's scenes once per candidate
``a`` of the trained head, drives copy ``a`` with ``a`` at the first decision and the policy
after it, every copy of a scene with the same random numbers, and reads ``Q(s0, a)`` off copy
``a``'s ``N_d``-decision return, bootstrapped from the head's critic (:func:`branch_values`).
The actor then moves towards ``softmax(Q(s0, .) / temperature)`` by cross-entropy
(:func:`jaxplan.agents.losses.boltzmann_policy_loss`: soft policy iteration), the critic
regresses ``sum_a pi Q`` at ``s0`` and the returns at every copy's later states, and the batch
goes on along the copy of a candidate sampled from ``pi(. | s0)`` (:func:`make_update`).

* ``lc`` (``train.lc_estimator = "branch"``, the lane-change phase): the candidates are the
  paths, the frozen lane-keep network picks each copy's speeds; the return is the lane-change
  reward's.
* ``lk`` (``train.lk_estimator = "branch"``, the lane-keep phase): the candidates are the
  speeds on the keep-lane path; the return is eq. 21's (safety, efficiency and comfort, in the
  scene's style), so that the style reaches the speed.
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


def _objective(head: str, traj) -> jax.Array:
    """The reward whose return a head's branches compare: the lane-change network's own, or
    eq. 21's for the speed (all three terms in the scene's style)."""
    return traj.reward[..., HEADS.index("lc")] if head == "lc" else traj.info.total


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
    head: str = "lc",
):
    """``Q(s0, a)`` of every candidate of ``head`` from the batch's states, by simulation.

    Each scene is copied once per candidate ``a`` (copy-major, ``n * B`` scenes); copy ``a``
    takes ``a`` at the first decision and the head's policy after it (``later``: ``"sample"``,
    one Gumbel draw per scene shared by its copies, or ``"greedy"``), every copy of a scene with
    the same random numbers (:func:`collect` with ``branches``). ``head`` ``"lc"``: the paths,
    with the lane-keep network's greedy speed for the chosen path throughout; ``"lk"``: the
    speeds, on the keep-lane path throughout. ``Q(s0, a)`` is copy ``a``'s
    ``num_steps``-decision return of the head's objective (:func:`_objective`), bootstrapped
    from the head's critic.

    Returns:
        ``(q, returns, values, traj, carry)``: ``q`` ``(B, n)``; the returns and critic values
        ``(num_steps, n * B)`` of every copy's decisions; the copies' :class:`Transition`
        ``(num_steps, n * B)`` and their carry after the last decision.
    """
    if later not in BRANCH_POLICIES:
        raise ValueError(f"later={later!r} is invalid: must be one of {BRANCH_POLICIES}")
    nb = networks.num_actions[HEADS.index(head)]
    b = carry.ep_len.shape[0]
    tile = lambda x: jnp.concatenate([x] * nb, axis=0)  # noqa: E731
    carry = map_scenes(tile, carry)
    ep = jax.tree.map(tile, env_params)
    forced = jnp.repeat(jnp.arange(nb, dtype=jnp.int32), b)
    keep_lane = jax.vmap(env.keep_lane_action)

    def decide(a, obs, env_state, env_params):
        """The head's candidate ``a``; the other head: the greedy speed for the path ``a``, or
        the keep-lane path under the speed ``a``."""
        zero = jnp.zeros(a.shape, jnp.float32)
        if head == "lc":
            lc = networks.lc_logits(params, obs)
            speed = nets.greedy(networks.lk_logits(params, obs, a))
            logp = jnp.stack([nets.log_prob(lc, a), zero], -1)
            return jnp.stack([a, speed], -1), logp, jnp.stack([nets.entropy(lc), zero], -1)
        lk = networks.lk_logits(params, obs)
        path = keep_lane(env_state, env_params)
        logp = jnp.stack([zero, nets.log_prob(lk, a)], -1)
        return jnp.stack([path, a], -1), logp, jnp.stack([zero, nets.entropy(lk)], -1)

    def act_first(key, obs, env_state, env_params):
        return decide(forced, obs, env_state, env_params)

    def act_later(key, obs, env_state, env_params):
        logits = networks.logits(params, obs, head)
        if later == "greedy":
            return decide(nets.greedy(logits), obs, env_state, env_params)
        g = jax.random.gumbel(key, (b, nb))  # one draw per scene, shared by its copies
        a = jnp.argmax(logits + tile(g), -1).astype(jnp.int32)
        return decide(a, obs, env_state, env_params)

    # One scan: the forced candidate first, the policy after it (one env step traced).
    carry, traj = collect(
        env, act_later, carry, ep, num_steps, reward_of, mesh, branches=nb, first_act=act_first
    )
    v = networks.value(params, traj.obs, head)
    v_boot = networks.value(params, traj.final_obs, head)
    v_last = networks.value(params, carry.obs, head)
    r = _objective(head, traj)
    ret = n_step_returns(r, v_boot, traj.term, traj.trunc, v_last, gamma)
    return ret[0].reshape(nb, b).T, ret, v, traj, carry


def branch_loss(spec: PhaseSpec, networks: Networks, frozen: dict, head: str) -> Callable:
    """``loss(train_params, first, later) -> (loss, (pl, vl, stats))`` of ``head``.

    ``first`` is ``(obs0, q, mask, v_target)`` of the batch's states: the Boltzmann policy's
    cross-entropy and the critic's error at ``sum_a pi Q``; ``later`` ``(obs, ret)`` of every
    copy's later decisions, or ``None`` (``N_d = 1``): the critic's error at their returns.
    """
    tau = spec.temperatures[head]

    def loss(train_params: dict, first: tuple, later: tuple | None):
        obs0, q0, mask0, vt0 = first
        full = dict(frozen, **train_params)
        logits = networks.logits(full, obs0, head)
        pl, stats = losses.boltzmann_policy_loss(logits, q0, mask0, temperature=tau)
        err = jnp.sum((networks.value(full, obs0, head) - vt0) ** 2)
        n_rows = vt0.shape[0]
        if later is not None:
            obs_l, ret_l = later
            err = err + jnp.sum((networks.value(full, obs_l, head) - ret_l) ** 2)
            n_rows = n_rows + ret_l.shape[0]
        vl = err / n_rows
        return pl + vl, (pl, vl, stats)

    return loss


def _branch_metrics(m: dict, head: str, networks: Networks, relative: bool, q, mask, logits0, v_pi):
    """Whether the greedy candidate is the best simulated one; for the path, how much the best
    path beats keeping the lane."""
    q_valid = jnp.where(mask, q, -jnp.inf)
    m[f"{head}_branch_agree"] = (nets.greedy(logits0) == q_valid.argmax(-1)).mean()
    if head == "lc":
        keep = mask[:, networks.keep_idx] if relative else mask.any(-1)
        q_keep = q[:, networks.keep_idx] if relative else v_pi
        m["lc_branch_gain"] = jnp.where(keep, q_valid.max(-1) - q_keep, 0.0).mean()
    return m


def make_update(
    spec: PhaseSpec, env: TrafficEnv, networks: Networks, reward_of: Callable, mesh=None
) -> Callable:
    """``update(runner, _) -> (runner, metrics)``: one branch-estimator update of the phase's
    head ``spec.branch`` (see the module docstring)."""
    b, head = spec.num_envs, spec.branch

    def update(runner: Runner, _):
        params, c0 = runner.params, runner.carry
        q, ret, v, traj, carry = branch_values(
            env,
            networks,
            params,
            c0,
            runner.env_params,
            spec.num_steps,
            spec.gammas[head],
            reward_of,
            mesh,
            later=spec.branch_policy,
            head=head,
        )
        mask = c0.obs.path_mask if head == "lc" else c0.obs.speed_mask
        logits0 = networks.logits(params, c0.obs, head)
        v_pi = jnp.where(mask, jax.nn.softmax(logits0, -1) * q, 0.0).sum(-1)
        adv = jnp.where(mask, q - v_pi[:, None], 0.0)
        raw_rms = jnp.sqrt((adv**2).sum() / jnp.maximum(mask.sum(), 1))
        first = (c0.obs, jax.lax.stop_gradient(q), mask, jax.lax.stop_gradient(v_pi))
        later = None
        if spec.num_steps > 1:
            obs_l = jax.tree.map(lambda x: x[1:].reshape((-1,) + x.shape[2:]), traj.obs)
            later = (obs_l, jax.lax.stop_gradient(ret[1:].reshape(-1)))
        k_ep, k_next = jax.random.split(carry.key)
        step = grad_step(branch_loss(spec, networks, runner.frozen, head))
        states, (aux, norms) = minibatch_epochs(
            step, runner.states, (first, later), k_ep, spec.epochs, spec.minibatches
        )
        pl, vl, stats = jax.tree.map(lambda x: x.mean(), aux)
        norms = jax.tree.map(lambda x: x.mean(), norms)

        # The batch goes on along the copy of a sampled candidate.
        key, k_pick = jax.random.split(k_next)
        rows = nets.sample(k_pick, logits0) * b + jnp.arange(b)
        carry = map_scenes(lambda x: x[rows], carry).replace(key=key)
        chosen = jax.tree.map(lambda x: x[:, rows], traj)
        fit = HeadFit(
            ret[:, rows],
            v[:, rows],
            raw_rms,
            pl,
            vl,
            stats,
            norms[f"{head}_actor"],
            norms[f"{head}_critic"],
        )
        ent_coef = spec.ent_coef(runner.update)
        m = update_metrics(spec.phase, networks.num_actions, chosen, {head: fit}, ent_coef)
        if head == "lk":  # the phase's reward is the objective the branches compare: eq. 21
            m["reward"] = _objective(head, chosen).mean()
        m = _branch_metrics(m, head, networks, env.relative, q, mask, logits0, v_pi)
        runner = runner.replace(states=states, carry=carry, update=runner.update + 1)
        return runner, m

    return update


__all__ = ["BRANCH_POLICIES", "branch_loss", "branch_values", "make_update"]

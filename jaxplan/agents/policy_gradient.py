"""The policy-gradient update: A2C (Algorithm 1) or PPO, one rule for the phase's heads.

One update drives the batch ``N_d`` decisions with the phase's heads sampling
(:func:`jaxplan.agents.rollout.collect`), then fits each trained head on its own reward with its
own critic:

* ``"a2c"`` (Algorithm 1): ``N_d``-step returns bootstrapped from the critic (at the end of the
  rollout and at truncation, never at termination), ``A = R - V``, one gradient step;
* ``"ppo"``: GAE(lambda) and the clipped surrogate over ``num_epochs`` x ``num_minibatches``.

Both can normalise the advantages; the entropy bonus follows :meth:`PhaseSpec.ent_coef`. The
epochs and minibatches are the scan every update rule shares (:mod:`jaxplan.agents.sgd`).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from jaxplan.agents import losses
from jaxplan.agents import networks as nets
from jaxplan.agents.metrics import HeadFit, update_metrics
from jaxplan.agents.networks import HEADS, Networks
from jaxplan.agents.returns import gae, n_step_returns
from jaxplan.agents.rollout import Transition, behaviour, collect
from jaxplan.agents.sgd import grad_step, minibatch_epochs
from jaxplan.agents.state import PhaseSpec, Runner
from jaxplan.sim.env import TrafficEnv
from jaxplan.sim.features import Observation


def head_targets(
    spec: PhaseSpec, networks: Networks, params: dict, traj: Transition, last_obs: Observation
) -> dict:
    """Each trained head's advantages (normalised if configured), value targets and values.

    Returns:
        ``{head: (adv, ret, v, raw_rms)}``, each ``(T, B)`` but ``raw_rms`` (the advantages'
        RMS before normalisation); ``adv`` and ``ret`` carry no gradient.
    """
    out = {}
    for h in spec.heads:
        r = traj.reward[..., HEADS.index(h)]
        v = networks.value(params, traj.obs, h)
        v_boot = networks.value(params, traj.final_obs, h)
        v_last = networks.value(params, last_obs, h)
        g = spec.gammas[h]
        if spec.algo == "a2c":
            ret = n_step_returns(r, v_boot, traj.term, traj.trunc, v_last, g)
            adv = ret - v
        else:
            adv, ret = gae(r, v, v_boot, traj.term, traj.trunc, v_last, g, spec.gae_lambda)
        raw_rms = jnp.sqrt(jnp.mean(adv**2))
        if spec.normalize_advantages:
            adv = losses.normalize(adv)
        out[h] = (jax.lax.stop_gradient(adv), jax.lax.stop_gradient(ret), v, raw_rms)
    return out


def pg_loss(spec: PhaseSpec, networks: Networks, frozen: dict, ent_coef: jax.Array) -> Callable:
    """``loss(train_params, batch) -> (loss, aux)``: every trained head's policy loss (A2C's or
    PPO's clipped surrogate, with the entropy bonus) plus its critic's squared error.

    ``batch`` is ``(obs, action, logp_old, {head: adv}, {head: ret})``; ``aux`` is
    ``{head: (policy_loss, value_loss, stats)}``.
    """

    def loss(train_params: dict, batch: tuple):
        full = dict(frozen, **train_params)
        obs, action, logp_old, adv, ret = batch
        total = 0.0
        aux = {}
        for h in spec.heads:
            i = HEADS.index(h)
            logits = networks.logits(full, obs, h, path=action[..., 0])
            logp = nets.log_prob(logits, action[..., i])
            pl, stats = losses.policy_loss(
                logp,
                logp_old[..., i],
                adv[h],
                nets.entropy(logits),
                algo=spec.algo,
                clip_eps=spec.clip_eps,
                entropy_coef=ent_coef,
            )
            vl = losses.value_loss(networks.value(full, obs, h), ret[h])
            total = total + pl + vl
            aux[h] = (pl, vl, stats)
        return total, aux

    return loss


def make_update(
    spec: PhaseSpec, env: TrafficEnv, networks: Networks, reward_of: Callable, mesh=None
) -> Callable:
    """``update(runner, _) -> (runner, metrics)``: one policy-gradient update of the phase."""
    n = spec.steps_per_update

    def update(runner: Runner, _):
        params = runner.params
        act = behaviour(env, networks, params, spec.phase, "sample")
        carry, traj = collect(
            env, act, runner.carry, runner.env_params, spec.num_steps, reward_of, mesh
        )
        tg = head_targets(spec, networks, params, traj, carry.obs)
        ent_coef = spec.ent_coef(runner.update)
        flat = lambda x: x.reshape((n,) + x.shape[2:])  # noqa: E731
        data = (
            jax.tree.map(flat, traj.obs),
            flat(traj.action),
            flat(traj.logp),
            {h: flat(tg[h][0]) for h in spec.heads},
            {h: flat(tg[h][1]) for h in spec.heads},
        )
        step = grad_step(pg_loss(spec, networks, runner.frozen, ent_coef))
        key, k_epochs = jax.random.split(carry.key)
        states, (aux, norms) = minibatch_epochs(
            step, runner.states, (data,), k_epochs, spec.epochs, spec.minibatches
        )
        runner = runner.replace(
            states=states, carry=carry.replace(key=key), update=runner.update + 1
        )
        fits = {
            h: HeadFit(
                target=tg[h][1],
                value=tg[h][2],
                adv_rms=tg[h][3],
                actor_loss=aux[h][0].mean(),
                critic_loss=aux[h][1].mean(),
                stats=aux[h][2],
                actor_grad_norm=norms[f"{h}_actor"].mean(),
                critic_grad_norm=norms[f"{h}_critic"].mean(),
            )
            for h in spec.heads
        }
        return runner, update_metrics(spec.phase, networks.num_actions, traj, fits, ent_coef)

    return update


__all__ = ["head_targets", "make_update", "pg_loss"]

"""The trainer of the modular policy (Algorithm 1; sections 3.1, 3.3; Table 1).

Two networks decide the coupled end-point: the lane-change network (``lc``) picks the path
candidate, the lane-keep network (``lk``) the speed candidate (Fig. 5); each has its own critic.
Training runs the phases of ``config.train.phases``:

* ``lane_keep``: the lane-keep actor and critic learn on the lane-keep reward while the path is
  the ego's current lane (:mod:`jaxplan.agents.policy_gradient`, A2C or PPO);
* ``lane_change``: the lane-change actor and critic learn on the lane-change reward while the
  trained lane-keep network decides the speed (its argmax), by the branch estimator
  (:mod:`jaxplan.agents.branch`, the default) or the sampled policy gradient (Algorithm 1);
* ``joint`` (optional fine-tuning): both actors sample and learn, each on its own reward.

PureJaxRL's shape: :func:`make_train` closes over the config and returns a frozen
:class:`Trainer` of pure functions: ``init(key, params=None)`` builds the :class:`Runner`,
``update_chunk(runner)`` runs ``chunk`` updates as one ``lax.scan`` (the host loop,
:mod:`jaxplan.experiment`, calls it between logs and checkpoints), ``train(key)`` is the whole
phase as one pure function (``jax.vmap`` over keys trains several seeds at once).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import ml_collections
import optax
from flax.training.train_state import TrainState

from jaxplan import config as cfglib
from jaxplan.agents import branch, policy_gradient
from jaxplan.agents.metrics import chunk_summary
from jaxplan.agents.networks import Networks
from jaxplan.agents.rollout import RolloutCarry, phase_reward
from jaxplan.agents.state import PhaseSpec, Runner
from jaxplan.sim.distribution import env_from_config, sample_training_params
from jaxplan.sim.env import TrafficEnv


@dataclasses.dataclass(frozen=True)
class Trainer:
    """The pure functions of one training phase and what the host loop needs to know of it."""

    phase: str
    init: Callable  # (key, params=None) -> Runner
    update_chunk: Callable  # Runner -> (Runner, metrics of the chunk)
    train: Callable  # (key, params=None) -> (Runner, metrics of every chunk)
    num_updates: int  # updates of the phase
    num_chunks: int  # chunks of the phase
    chunk_env_steps: int  # decisions of one chunk (one seed)
    networks: Networks
    env: TrafficEnv
    heads: tuple[str, ...]  # the heads this phase trains


def optimizer(lr: float, max_grad_norm: float, schedule: str, total_steps: int):
    """Adam at ``lr`` (constant, or linear to 0 over ``total_steps``), after a global-norm clip
    (``max_grad_norm`` > 0)."""
    rate = lr if schedule == "constant" else optax.linear_schedule(lr, 0.0, max(total_steps, 1))
    chain = [optax.clip_by_global_norm(max_grad_norm)] if max_grad_norm > 0 else []
    return optax.chain(*chain, optax.adam(rate))


def make_train(config: ml_collections.ConfigDict, phase: str, mesh=None) -> Trainer:
    """Builds the pure functions of one training phase.

    Args:
        config: the run config (``train``, ``env``, ``reward``, ``candidates``); validated here.
        phase: one of :data:`jaxplan.agents.rollout.PHASES`.
        mesh: shard the scenario batch over this mesh's ``batch`` axis (None: no constraint).

    Returns:
        The phase's :class:`Trainer`.
    """
    cfglib.validate(config)
    spec = PhaseSpec.of(config, phase)
    tc = config.train
    env, base_params = env_from_config(config)
    networks = Networks(env, tc.hidden)
    opt_steps = spec.num_updates * spec.epochs * spec.minibatches
    txs = {}
    for h in spec.heads:
        txs[f"{h}_actor"] = optimizer(tc.actor_lr, tc.max_grad_norm, tc.lr_schedule, opt_steps)
        txs[f"{h}_critic"] = optimizer(tc.critic_lr, tc.max_grad_norm, tc.lr_schedule, opt_steps)
    v_reset = jax.vmap(env.reset, in_axes=(0, 0))
    rule = branch if spec.branch else policy_gradient
    update = rule.make_update(spec, env, networks, phase_reward(phase), mesh)

    def init(key: jax.Array, params: dict | None = None) -> Runner:
        k_net, k_scenes, k_env, key = jax.random.split(key, 4)
        if params is None:
            params = networks.init(k_net)
        env_params = sample_training_params(k_scenes, config, spec.num_envs, base_params)
        obs, env_state = v_reset(jax.random.split(k_env, spec.num_envs), env_params)
        z = jnp.zeros((spec.num_envs,), jnp.float32)
        states = {
            name: TrainState.create(apply_fn=None, params=params[name], tx=tx)
            for name, tx in txs.items()
        }
        return Runner(
            states=states,
            frozen={k: v for k, v in params.items() if k not in states},
            carry=RolloutCarry(env_state, obs, key, z, z, z),
            env_params=env_params,
            update=jnp.zeros((), jnp.int32),
        )

    def update_chunk(runner: Runner):
        runner, m = jax.lax.scan(update, runner, None, length=spec.chunk)
        return runner, chunk_summary(m)

    def train(key: jax.Array, params: dict | None = None):
        runner = init(key, params)
        return jax.lax.scan(lambda r, _: update_chunk(r), runner, None, length=spec.num_chunks)

    return Trainer(
        phase=phase,
        init=init,
        update_chunk=update_chunk,
        train=train,
        num_updates=spec.num_updates,
        num_chunks=spec.num_chunks,
        chunk_env_steps=spec.chunk * spec.steps_per_update,
        networks=networks,
        env=env,
        heads=spec.heads,
    )


__all__ = ["Trainer", "make_train", "optimizer"]

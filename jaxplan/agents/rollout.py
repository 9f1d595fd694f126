"""The rollout that training, its diagnostics and the probes share.

:func:`collect` drives ``B`` auto-resetting scenarios for ``num_steps`` decisions as one
``lax.scan`` with a behaviour policy (:func:`behaviour`: a phase's heads sample, the others act
greedily) and returns the time-major :class:`Transition` (PureJaxRL's shape). The batch steps
with :meth:`TrafficEnv.step_batch` (:func:`batched_step`), sharded over a mesh's ``batch`` axis
where one is given.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct
from jax.sharding import Mesh, PartitionSpec

from jaxplan.agents import networks as nets
from jaxplan.agents.networks import HEADS, Networks
from jaxplan.runtime import constrain
from jaxplan.sim.env import EnvState, TrafficEnv
from jaxplan.sim.features import Observation
from jaxplan.sim.types import EnvParams

PHASES = ("lane_keep", "lane_change", "joint")
# The heads each phase trains.
PHASE_HEADS = {"lane_keep": ("lk",), "lane_change": ("lc",), "joint": ("lc", "lk")}


class StepInfo(NamedTuple):
    """What one decision reports besides the learning signal, ``(B,)`` each."""

    total: jax.Array  # eq. 21 reward (minus the collision penalty) [-]
    safety: jax.Array  # F [-]
    efficiency: jax.Array  # E [-]
    comfort: jax.Array  # C [-]
    crashed: jax.Array  # bool
    lane_change: jax.Array  # bool: the decision changed the target lane
    speed: jax.Array  # ego speed after the decision [m/s]
    done: jax.Array  # bool: the episode ended (terminated or truncated)
    ep_return: jax.Array  # phase-reward return of the episode so far (at its end: the return)
    ep_total: jax.Array  # eq. 21 return of the episode so far
    ep_len: jax.Array  # decisions of the episode so far


class Transition(NamedTuple):
    """One decision of ``B`` scenarios (time-major stacks of it come out of :func:`collect`)."""

    obs: Observation  # the observation the action was taken in
    action: jax.Array  # (B, 2) int32: path, speed candidate
    logp: jax.Array  # (B, 2) log-probability of each head's action under the acting policy
    entropy: jax.Array  # (B, 2) entropy of each head's distribution [nats]
    reward: jax.Array  # (B, 2) each head's reward (lane-change, lane-keep; reward.split)
    term: jax.Array  # (B,) bool: true terminal state (collision, off road)
    trunc: jax.Array  # (B,) bool: time limit
    final_obs: Observation  # pre-reset observation after the step (bootstrapping at trunc)
    info: StepInfo


@struct.dataclass
class RolloutCarry:
    """The part of :class:`Runner` a rollout advances."""

    env_state: EnvState
    obs: Observation
    key: jax.Array
    ep_return: jax.Array
    ep_total: jax.Array
    ep_len: jax.Array


# act(key, obs, env_state, env_params) -> (action (B, 2) int32, logp (B, 2), entropy (B, 2))
ActFn = Callable[[jax.Array, Observation, EnvState, EnvParams], tuple]
ROLLOUT_STEPS = ("batch", "vmap")


def batched_step(env: TrafficEnv, mesh: Mesh | None = None, how: str = "batch") -> Callable:
    """The env step of ``B`` scenarios with per-scenario params: ``(keys, state, action, params)``.

    Args:
        env: the environment.
        mesh: the batch is sharded over this mesh's ``batch`` axis (None: one device).
        how: ``"batch"``: :meth:`TrafficEnv.step_batch` (the reset drawn only for the scenes
            that ended; per device under ``jax.shard_map`` when the mesh has several, so each
            device gathers its own ended scenes); ``"vmap"``: ``jax.vmap(env.step)`` (a full
            reset every step). The same outputs (``tests/test_trainer.py``). Under ``jax.vmap``
            (``train.num_seeds > 1``) ``step_batch``'s refill loop runs as many rounds as the
            seed with the most ended scenes needs: still the same outputs.
    """
    if how not in ROLLOUT_STEPS:
        raise ValueError(f"how={how!r} is invalid: must be one of {ROLLOUT_STEPS}")
    if how == "vmap":
        return jax.vmap(env.step, in_axes=(0, 0, 0, 0))
    step = functools.partial(env.step_batch, params_axis=0)
    if mesh is None or mesh.size == 1:
        return step
    spec = PartitionSpec("batch")
    return jax.shard_map(step, mesh=mesh, in_specs=(spec,) * 4, out_specs=spec, check_vma=False)


def collect(
    env: TrafficEnv,
    act: ActFn,
    carry: RolloutCarry,
    env_params: EnvParams,
    num_steps: int,
    reward_of: Callable[[Any], jax.Array],
    mesh: Mesh | None = None,
    step: str = "batch",
    branches: int = 1,
    first_act: ActFn | None = None,
) -> tuple[RolloutCarry, Transition]:
    """``num_steps`` decisions of ``B`` auto-resetting scenarios as one ``lax.scan``.

    Args:
        env: the environment.
        act: the behaviour policy (see :data:`ActFn`).
        carry: scenarios, observations, key and running episode statistics.
        env_params: ``(B,)`` per-scenario parameters.
        num_steps: decisions to take.
        reward_of: maps the env's ``RewardTerms`` (batched) to the ``(B,)`` reward whose
            episode return is tracked (``ep_return``).
        mesh: shard the batch over this mesh (None: no constraint).
        step: ``"batch"`` (default) or ``"vmap"``, see :func:`batched_step`.
        branches: the batch is ``branches`` copies of ``B / branches`` scenarios (copy-major):
            every copy steps with the same per-scenario keys (common random numbers), so copies
            that took different actions differ by those actions alone (the branch estimator).
        first_act: the policy of the first decision only (default: ``act``), chosen by a
            ``lax.cond`` inside the one scan, so the env step is traced and compiled once.

    Returns:
        The advanced carry and the time-major ``(num_steps, B, ...)`` :class:`Transition`.
    """
    v_step = batched_step(env, mesh, step)
    n = carry.ep_len.shape[0]

    def one(c: RolloutCarry, t):
        key, k_act, k_step = jax.random.split(c.key, 3)
        if first_act is None:
            action, logp, ent = act(k_act, c.obs, c.env_state, env_params)
        else:
            action, logp, ent = jax.lax.cond(
                t == 0, first_act, act, k_act, c.obs, c.env_state, env_params
            )
        keys = jax.random.split(k_step, n // branches)
        if branches > 1:
            keys = jnp.concatenate([keys] * branches, axis=0)
        obs, env_state, _, term, trunc, info = v_step(keys, c.env_state, action, env_params)
        obs, env_state = constrain((obs, env_state), mesh)
        terms = info["reward"]
        done = term | trunc
        ep_return = c.ep_return + reward_of(terms)
        ep_total = c.ep_total + terms.total
        ep_len = c.ep_len + 1.0
        tr = Transition(
            obs=c.obs,
            action=action,
            logp=logp,
            entropy=ent,
            reward=jnp.stack([terms.lane_change, terms.lane_keep], axis=-1),
            term=term,
            trunc=trunc,
            final_obs=info["final_obs"],
            info=StepInfo(
                total=terms.total,
                safety=terms.safety,
                efficiency=terms.efficiency,
                comfort=terms.comfort,
                crashed=info["crashed"],
                lane_change=info["lane_change"],
                speed=info["speed"],
                done=done,
                ep_return=ep_return,
                ep_total=ep_total,
                ep_len=ep_len,
            ),
        )
        keep = 1.0 - done.astype(jnp.float32)
        c = c.replace(
            env_state=env_state,
            obs=obs,
            key=key,
            ep_return=ep_return * keep,
            ep_total=ep_total * keep,
            ep_len=ep_len * keep,
        )
        return c, tr

    # The decision index only where the first decision has its own policy (the other programs
    # stay the same, compiled ones found in the persistent cache).
    xs = None if first_act is None else jnp.arange(num_steps, dtype=jnp.int32)
    return jax.lax.scan(one, carry, xs, length=num_steps)


def map_scenes(f: Callable, carry: RolloutCarry) -> RolloutCarry:
    """``carry`` with ``f`` applied to every per-scenario leaf (all but the PRNG key)."""
    scenes = (carry.env_state, carry.obs, carry.ep_return, carry.ep_total, carry.ep_len)
    env_state, obs, ep_return, ep_total, ep_len = jax.tree.map(f, scenes)
    return RolloutCarry(env_state, obs, carry.key, ep_return, ep_total, ep_len)


def behaviour(env: TrafficEnv, networks: Networks, params: dict, phase: str, mode: str) -> ActFn:
    """The acting policy of a phase.

    Args:
        phase: ``"lane_keep"`` (path: keep lane), ``"lane_change"`` or ``"joint"``/``"both"``.
        mode: ``"sample"`` (the phase's trained heads sample, the others act greedily),
            ``"greedy"`` (argmax of both) or ``"random"`` (the phase's heads uniform over the
            valid candidates, the others greedy).
    """
    trained = PHASE_HEADS.get(phase, ("lc", "lk"))
    v_keep = jax.vmap(env.keep_lane_action)

    def act(key, obs, env_state, env_params):
        keys = jax.random.split(key, 2)
        actions, logps, ents = [], [], []
        for i, head in enumerate(HEADS):  # the path first: the speed is decided for it
            if head == "lc" and phase == "lane_keep":
                a = v_keep(env_state, env_params)
                z = jnp.zeros(a.shape, jnp.float32)
                actions.append(a)
                logps.append(z)
                ents.append(z)
                continue
            logits = networks.logits(params, obs, head, path=actions[0] if i else None)
            if mode == "random" and head in trained:
                mask = obs.path_mask if head == "lc" else nets.speed_mask(obs, actions[0])
                logits = nets.masked_logits(jnp.zeros(mask.shape, jnp.float32), mask)
            if mode in ("sample", "random") and head in trained:
                a = nets.sample(keys[i], logits)
            else:
                a = nets.greedy(logits)
            actions.append(a)
            logps.append(nets.log_prob(logits, a))
            ents.append(nets.entropy(logits))
        return jnp.stack(actions, -1), jnp.stack(logps, -1), jnp.stack(ents, -1)

    return act


def phase_reward(phase: str) -> Callable[[Any], jax.Array]:
    """The reward a phase reports as ``reward``: its network's, eq. 21 for ``joint``."""
    return {
        "lane_keep": lambda t: t.lane_keep,
        "lane_change": lambda t: t.lane_change,
    }.get(phase, lambda t: t.total)


def policy_rollout(
    env: TrafficEnv,
    networks: Networks,
    params: dict | None,
    env_params: EnvParams,
    key: jax.Array,
    num_steps: int,
    mode: str = "greedy",
    phase: str = "both",
) -> dict:
    """Runs ``B`` scenarios (batched ``env_params``) for ``num_steps`` decisions.

    Uses the training rollout (:func:`collect`) with the policy of :func:`behaviour`.

    Args:
        mode: ``"greedy"`` (argmax of the networks), ``"random"`` (uniform over valid
            candidates for the phase's heads, the others greedy).
        phase: which decisions the networks make: ``"lane_keep"`` (path: keep lane),
            ``"lane_change"`` (in random mode only the path is random), ``"both"`` (both).

    Returns:
        Per-decision means over the batch, time-major ``(num_steps,)``: rewards of eq. 21 and
        per network, collision flags.
    """
    n = env_params.lambda_e.shape[0]
    k0, key = jax.random.split(key)
    obs, state = jax.vmap(env.reset, in_axes=(0, 0))(jax.random.split(k0, n), env_params)
    z = jnp.zeros((n,), jnp.float32)
    carry = RolloutCarry(state, obs, key, z, z, z)
    act = behaviour(env, networks, params, phase, mode)
    _, tr = collect(env, act, carry, env_params, num_steps, lambda t: t.total)
    out = {
        "total": tr.info.total,
        "lane_keep": tr.reward[..., 1],
        "lane_change": tr.reward[..., 0],
        "crashed": tr.info.crashed.astype(jnp.float32),
    }
    return jax.tree.map(lambda x: x.mean(axis=1), out)


__all__ = [
    "PHASES",
    "PHASE_HEADS",
    "ActFn",
    "RolloutCarry",
    "StepInfo",
    "Transition",
    "batched_step",
    "behaviour",
    "collect",
    "map_scenes",
    "phase_reward",
    "policy_rollout",
]

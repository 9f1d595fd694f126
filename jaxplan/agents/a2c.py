"""The learner of the modular policy: A2C (Algorithm 1; sections 3.1, 3.3; Table 1) or PPO.

Two networks decide the coupled end-point: the lane-change network (``lc``) picks the path
candidate ``i`` from the lane-change input, the lane-keep network (``lk``) picks the speed
candidate ``j`` from the lane-keep input (Fig. 5); each has its own critic of the same shape.
Everything per network is stacked on a last axis of size 2 in action order (0: ``lc``, 1:
``lk``). Training runs the phases of ``config.train.phases``:

* ``lane_keep``: the lane-keep actor and critic learn on the lane-keep reward while the path is
  fixed to the ego's current lane (lane changes off);
* ``lane_change``: the lane-change actor and critic learn on the lane-change reward while the
  trained lane-keep network decides the speed (its argmax);
* ``joint`` (optional fine-tuning after the modular phases): both actors sample and both learn
  together, each on its own reward with its own critic.

``train.algo``: ``"a2c"`` is Algorithm 1: N_d-step returns bootstrapped from the critic (at the
end of the rollout and at truncation, never at termination), ``A = R - V``, one gradient step per
rollout. ``"ppo"`` uses GAE(lambda) and the clipped surrogate over ``num_epochs`` x
``num_minibatches``. Both can normalise the advantages, anneal the entropy bonus from
``entropy_coef`` to ``entropy_coef_end`` and the learning rates linearly to 0
(``lr_schedule``). Each trained network has its own ``TrainState`` (Adam at its own rate).

``train.lc_estimator = "branch"`` (the default's lane-change phase) replaces the sampled
path's gradient by simulation: :func:`branch_values` drives every path candidate from the
batch's states with the same random numbers, and the lane-change policy is fitted to the
softmax of those returns (``losses.boltzmann_policy_loss``) over ``num_epochs`` x
``num_minibatches`` Adam steps per update, with either algo.

PureJaxRL shape: :func:`make_train` closes over the config and returns a frozen
:class:`Trainer` of pure functions: ``init(key, params=None)`` builds the :class:`Runner`,
``update_chunk(runner)`` runs ``updates_per_chunk`` updates as one ``lax.scan`` (the host loop
calls it between logs and checkpoints), ``train(key)`` is the whole phase as one pure function
(``jax.vmap`` over keys trains several seeds at once). :func:`collect` is the one rollout that
training, its diagnostics (:func:`policy_rollout`) and the probes share; it steps the batch with
``TrafficEnv.step_batch`` (:func:`batched_step`).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import ml_collections
import optax
from flax import struct
from flax.training.train_state import TrainState
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxplan.agents import losses
from jaxplan.agents import networks as nets
from jaxplan.agents.returns import gae, n_step_returns
from jaxplan.sim.distribution import env_from_config, sample_training_params
from jaxplan.sim.env import EnvState, TrafficEnv
from jaxplan.sim.features import Observation
from jaxplan.sim.types import EnvParams

PHASES = ("lane_keep", "lane_change", "joint")
NET_NAMES = ("lc_actor", "lc_critic", "lk_actor", "lk_critic")
HEADS = ("lc", "lk")  # action order: path (lane-change network), speed (lane-keep network)
# The heads each phase trains.
PHASE_HEADS = {"lane_keep": ("lk",), "lane_change": ("lc",), "joint": ("lc", "lk")}
LR_SCHEDULES = ("constant", "linear")
# train.lc_estimator: the lane-change phase's policy gradient from the sampled path ("sampled",
# Algorithm 1) or from every path candidate simulated from the same state ("branch").
LC_ESTIMATORS = ("sampled", "branch")


# ---------------------------------------------------------------------------------------------
# Data carried through training
# ---------------------------------------------------------------------------------------------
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


@struct.dataclass
class Runner:
    """Everything one phase of training carries from update to update (a pytree)."""

    states: dict  # TrainState of each network trained in this phase, by name ("lk_actor", ...)
    frozen: dict  # params of the networks not trained in this phase
    carry: RolloutCarry  # (B,) scenarios, observations, PRNG key, running episode statistics
    env_params: EnvParams  # (B,) per-scenario params (style weights differ)
    update: jax.Array  # int32 updates done in this phase

    @property
    def params(self) -> dict:
        """All four networks' params (trained and frozen)."""
        return dict(self.frozen, **{k: s.params for k, s in self.states.items()})


def batch_sharding(mesh: Mesh | None):
    """Sharding of arrays whose leading axis is the scenario batch (None: no constraint)."""
    return None if mesh is None else NamedSharding(mesh, PartitionSpec("batch"))


def make_mesh(devices=None) -> Mesh:
    """A 1-D mesh named ``batch`` over ``devices`` (default all of ``jax.devices()``)."""
    import numpy as np

    devices = jax.devices() if devices is None else devices
    return Mesh(np.asarray(devices), ("batch",))


def shard_runner(runner: Runner, mesh: Mesh | None) -> Runner:
    """Places batch-leading leaves sharded over the mesh and everything else replicated."""
    if mesh is None:
        return runner
    batch = NamedSharding(mesh, PartitionSpec("batch"))
    repl = NamedSharding(mesh, PartitionSpec())
    b = runner.carry.ep_len.shape[0]

    def put(x):
        x = jnp.asarray(x)
        return _place(x, batch if (x.ndim >= 1 and x.shape[0] == b) else repl)

    return runner.replace(
        carry=jax.tree.map(put, runner.carry).replace(key=_place(runner.carry.key, repl)),
        env_params=jax.tree.map(put, runner.env_params),
        states=jax.tree.map(lambda x: _place(x, repl), runner.states),
        frozen=jax.tree.map(lambda x: _place(x, repl), runner.frozen),
        update=_place(runner.update, repl),
    )


def _place(x, sharding: NamedSharding) -> jax.Array:
    """``jax.device_put(x, sharding)``; with several processes (``jax.distributed``) the global
    array is assembled from this process's copy of ``x`` (every process holds the same value)."""
    x = jnp.asarray(x)
    if jax.process_count() == 1:
        return jax.device_put(x, sharding)
    import numpy as np

    if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key):
        data = _place(jax.random.key_data(x), sharding)
        return jax.random.wrap_key_data(data, impl=jax.random.key_impl(x))
    host = np.asarray(jax.device_get(x))
    return jax.make_array_from_callback(host.shape, sharding, lambda idx: host[idx])


def _constrain(tree, mesh: Mesh | None):
    if mesh is None:
        return tree
    s = batch_sharding(mesh)
    return jax.tree.map(lambda x: jax.lax.with_sharding_constraint(x, s), tree)


class Networks:
    """The four flax modules and their initialisation."""

    def __init__(
        self,
        env: TrafficEnv,
        hidden: tuple[int, ...],
        keep_init: float = 0.0,
        lc_explore: float = 0.0,
    ):
        """``keep_init`` in ``[0, 1)``: with relative lane actions, the initial lane-change
        policy keeps the lane with this probability when every path is allowed (the head's
        bias on the keep action; 0: the usual near-uniform start). ``lc_explore`` in
        ``[0, 1)``: the lane-change policy is the mixture with this much uniform mass
        (:func:`jaxplan.agents.networks.explore_floor`), so it never stops trying lane
        changes; the greedy decision is unchanged."""
        cp, cs = env.num_actions
        self.keep_bias = 0.0
        if keep_init > 0 and env.relative and cp > 1:
            self.keep_bias = math.log(max(keep_init, 1.0 / cp) * (cp - 1) / (1.0 - keep_init))
        self.keep_idx = (cp - 1) // 2
        self.lc_explore = float(lc_explore)
        self.num_actions = (cp, cs)
        self.lc_actor = nets.Actor(num_actions=cp, hidden=tuple(hidden))
        self.lk_actor = nets.Actor(num_actions=cs, hidden=tuple(hidden))
        self.critic = nets.Critic(hidden=tuple(hidden))
        self.lc_dim, self.lk_dim = env.obs_dims

    def init(self, key: jax.Array) -> dict:
        k1, k2, k3, k4 = jax.random.split(key, 4)
        lc = jnp.zeros((1, self.lc_dim))
        lk = jnp.zeros((1, self.lk_dim))
        lc_actor = self.lc_actor.init(k1, lc)
        if self.keep_bias:
            bias = lc_actor["params"]["mlp"]["head"]["bias"]
            lc_actor = jax.tree.map(lambda x: x, lc_actor)  # a copy to write into
            lc_actor["params"]["mlp"]["head"]["bias"] = bias.at[self.keep_idx].set(self.keep_bias)
        return {
            "lc_actor": lc_actor,
            "lc_critic": self.critic.init(k2, lc),
            "lk_actor": self.lk_actor.init(k3, lk),
            "lk_critic": self.critic.init(k4, lk),
        }

    def lc_logits(self, params: dict, obs: Observation) -> jax.Array:
        """Lane-change logits; with ``lc_explore > 0`` those of the exploration-floor mixture
        (:func:`jaxplan.agents.networks.explore_floor`: the same greedy action)."""
        logits = nets.masked_logits(self.lc_actor.apply(params["lc_actor"], obs.lc), obs.path_mask)
        if self.lc_explore > 0.0:
            logits = nets.explore_floor(logits, obs.path_mask, self.lc_explore)
        return logits

    def lk_logits(self, params: dict, obs: Observation, path: jax.Array | None = None):
        """Lane-keep logits given the chosen path (None: the lane-keeping path)."""
        x = obs.lk if path is None else lk_input(obs, path)
        return nets.masked_logits(self.lk_actor.apply(params["lk_actor"], x), obs.speed_mask)

    def logits(self, params: dict, obs: Observation, head: str, path=None) -> jax.Array:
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
        path = nets.greedy(self.lc_logits(params, obs))
        return jnp.stack([path, nets.greedy(self.lk_logits(params, obs, path))], axis=-1)


def lk_input(obs: Observation, path: jax.Array) -> jax.Array:
    """The lane-keep input for the chosen path candidate: ``obs.lk_paths[..., path, :]``."""
    idx = jnp.asarray(path, jnp.int32)[..., None, None]
    return jnp.take_along_axis(obs.lk_paths, idx, axis=-2)[..., 0, :]


# ---------------------------------------------------------------------------------------------
# The rollout (shared by training, its diagnostics and the probes)
# ---------------------------------------------------------------------------------------------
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
        obs, env_state = _constrain((obs, env_state), mesh)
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


def _map_scenes(f: Callable, carry: RolloutCarry) -> RolloutCarry:
    """``carry`` with ``f`` applied to every per-scenario leaf (all but the PRNG key)."""
    scenes = (carry.env_state, carry.obs, carry.ep_return, carry.ep_total, carry.ep_len)
    env_state, obs, ep_return, ep_total, ep_len = jax.tree.map(f, scenes)
    return RolloutCarry(env_state, obs, carry.key, ep_return, ep_total, ep_len)


def branch_values(
    env: TrafficEnv,
    networks: Networks,
    params: dict,
    carry: RolloutCarry,
    env_params: EnvParams,
    num_steps: int,
    gamma: float,
    reward_of: Callable[[Any], jax.Array],
    mesh: Mesh | None = None,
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
    if later not in ("sample", "greedy"):
        raise ValueError(f"later={later!r} is invalid: must be 'sample' or 'greedy'")
    nb = networks.num_actions[0]
    b = carry.ep_len.shape[0]
    tile = lambda x: jnp.concatenate([x] * nb, axis=0)  # noqa: E731
    carry = _map_scenes(tile, carry)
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


def head_gamma(tc, head: str) -> float:
    """The discount of a head's returns: ``train.lc_gamma`` for the lane-change head where it is
    set (>= 0), else ``train.gamma`` (the lane-keep head always; Table 1's one discount)."""
    lc = float(tc.get("lc_gamma", -1.0))
    return lc if head == "lc" and lc >= 0 else float(tc.gamma)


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
                mask = obs.path_mask if head == "lc" else obs.speed_mask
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


# ---------------------------------------------------------------------------------------------
# The trainer
# ---------------------------------------------------------------------------------------------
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


def _optimizer(lr: float, max_grad_norm: float, schedule: str, total_steps: int):
    if schedule not in LR_SCHEDULES:
        raise ValueError(f"lr_schedule={schedule!r} is invalid: must be one of {LR_SCHEDULES}")
    rate = lr if schedule == "constant" else optax.linear_schedule(lr, 0.0, max(total_steps, 1))
    chain = [optax.clip_by_global_norm(max_grad_norm)] if max_grad_norm > 0 else []
    return optax.chain(*chain, optax.adam(rate))


def _hist(actions: jax.Array, n: int) -> jax.Array:
    """Fraction of each action index in ``actions``."""
    return (actions.reshape(-1)[:, None] == jnp.arange(n)).astype(jnp.float32).mean(0)


def _entropy_norm(entropy: jax.Array, mask: jax.Array) -> jax.Array:
    """Mean of ``H / log(valid actions)`` over the decisions with more than one valid action."""
    n_valid = mask.sum(-1)
    ok = n_valid > 1
    ratio = entropy / jnp.log(jnp.maximum(n_valid, 2).astype(jnp.float32))
    return jnp.where(ok, ratio, 0.0).sum() / jnp.maximum(ok.sum(), 1)


def make_train(config: ml_collections.ConfigDict, phase: str, mesh: Mesh | None = None) -> Trainer:
    """Builds the pure functions of one training phase.

    Args:
        config: the validated run config (``train``, ``env``, ``reward``, ``candidates``).
        phase: one of :data:`PHASES`.
        mesh: shard the scenario batch over this mesh's ``batch`` axis (None: no constraint).

    Returns:
        The phase's :class:`Trainer`.
    """
    if phase not in PHASES:
        raise ValueError(f"phase={phase!r} is invalid: must be one of {PHASES}")
    tc = config.train
    algo = tc.algo
    if algo not in losses.ALGOS:
        raise ValueError(f"train.algo={algo!r} is invalid: must be one of {losses.ALGOS}")
    env, base_params = env_from_config(config)
    networks = Networks(env, tc.hidden, tc.lc_keep_init, tc.get("lc_explore", 0.0))
    heads = PHASE_HEADS[phase]
    n_envs, n_steps = tc.num_envs, tc.num_steps
    steps_per_update = n_envs * n_steps
    estimator = tc.get("lc_estimator", "sampled")
    if estimator not in LC_ESTIMATORS:
        raise ValueError(
            f"train.lc_estimator={estimator!r} is invalid: must be one of {LC_ESTIMATORS}"
        )
    branch = estimator == "branch" and phase == "lane_change"
    # The branch estimator fits its targets with num_epochs x num_minibatches Adam steps per
    # update, with either algo (one step per update fits a classifier too slowly).
    branch_epochs, branch_mbs = tc.num_epochs, tc.num_minibatches
    if branch and n_envs % branch_mbs:
        raise ValueError(
            f"train.num_minibatches={branch_mbs} must divide train.num_envs={n_envs} "
            "(train.lc_estimator='branch' splits the batch's states into minibatches)"
        )
    # total_env_steps counts the decisions the policy drives; the branch estimator simulates
    # C_p times as many (every path candidate's copy).
    total = tc.total_env_steps
    if phase == "lane_change" and tc.get("lc_env_steps", 0) > 0:
        total = tc.lc_env_steps  # the lane-change phase's own length
    num_updates = max(total // steps_per_update, 1)
    chunk = min(tc.updates_per_chunk, num_updates)
    num_chunks = -(-num_updates // chunk)
    epochs, minibatches = (1, 1) if algo == "a2c" else (tc.num_epochs, tc.num_minibatches)
    if steps_per_update % minibatches:
        raise ValueError(
            f"train.num_minibatches={minibatches} must divide train.num_envs * train.num_steps "
            f"= {steps_per_update}"
        )
    opt_steps = num_updates * epochs * minibatches
    txs = {}
    for h in heads:
        txs[f"{h}_actor"] = _optimizer(tc.actor_lr, tc.max_grad_norm, tc.lr_schedule, opt_steps)
        txs[f"{h}_critic"] = _optimizer(tc.critic_lr, tc.max_grad_norm, tc.lr_schedule, opt_steps)
    v_reset = jax.vmap(env.reset, in_axes=(0, 0))
    reward_of = phase_reward(phase)
    head_idx = {h: HEADS.index(h) for h in heads}
    n_act = dict(zip(HEADS, networks.num_actions, strict=True))

    def init(key: jax.Array, params: dict | None = None) -> Runner:
        k_net, k_scenes, k_env, key = jax.random.split(key, 4)
        if params is None:
            params = networks.init(k_net)
        env_params = sample_training_params(k_scenes, config, n_envs, base_params)
        obs, env_state = v_reset(jax.random.split(k_env, n_envs), env_params)
        z = jnp.zeros((n_envs,), jnp.float32)
        states = {
            name: TrainState.create(apply_fn=None, params=params[name], tx=tx)
            for name, tx in txs.items()
        }
        frozen = {k: v for k, v in params.items() if k not in states}
        return Runner(
            states=states,
            frozen=frozen,
            carry=RolloutCarry(env_state, obs, key, z, z, z),
            env_params=env_params,
            update=jnp.zeros((), jnp.int32),
        )

    ramp_start, ramp_full = (float(f) for f in tc.get("lk_comfort_ramp", (0.0, 0.0)))
    ramped = "lk" in heads and ramp_full > 0.0

    def comfort_share(update: jax.Array) -> jax.Array:
        """The share of ``reward.lk_comfort_weight`` charged at ``update`` of a lane-keep phase:
        0 before ``ramp_start`` of the phase, rising linearly to 1 at ``ramp_full``."""
        frac = update.astype(jnp.float32) / max(num_updates, 1)
        if ramp_full == ramp_start:
            return (frac >= ramp_start).astype(jnp.float32)
        return jnp.clip((frac - ramp_start) / (ramp_full - ramp_start), 0.0, 1.0)

    def entropy_coef(update: jax.Array) -> jax.Array:
        frac = jnp.minimum(update.astype(jnp.float32) / max(num_updates - 1, 1), 1.0)
        return tc.entropy_coef + (tc.entropy_coef_end - tc.entropy_coef) * frac

    def targets_of(params, traj: Transition, last_obs: Observation):
        """Advantages (normalised if configured) and value targets of each trained head."""
        out = {}
        for h in heads:
            i = head_idx[h]
            v = networks.value(params, traj.obs, h)
            v_boot = networks.value(params, traj.final_obs, h)
            v_last = networks.value(params, last_obs, h)
            r = traj.reward[..., i]
            g = head_gamma(tc, h)
            if algo == "a2c":
                ret = n_step_returns(r, v_boot, traj.term, traj.trunc, v_last, g)
                adv = ret - v
            else:
                adv, ret = gae(r, v, v_boot, traj.term, traj.trunc, v_last, g, tc.gae_lambda)
            raw_rms = jnp.sqrt(jnp.mean(adv**2))
            if tc.normalize_advantages:
                adv = losses.normalize(adv)
            out[h] = (jax.lax.stop_gradient(adv), jax.lax.stop_gradient(ret), v, raw_rms)
        return out

    def loss_fn(train_params, frozen, batch, ent_coef):
        full = dict(frozen, **train_params)
        obs, action, logp_old, adv, ret = batch
        total = 0.0
        aux = {}
        for h in heads:
            i = head_idx[h]
            logits = networks.logits(full, obs, h, path=action[..., 0])
            logp = nets.log_prob(logits, action[..., i])
            ent = nets.entropy(logits)
            pl, stats = losses.policy_loss(
                logp,
                logp_old[..., i],
                adv[h],
                ent,
                algo=algo,
                clip_eps=tc.clip_eps,
                entropy_coef=ent_coef,
            )
            vl = losses.value_loss(networks.value(full, obs, h), ret[h])
            total = total + pl + vl
            aux[h] = (pl, vl, stats)
        return total, aux

    def update(runner: Runner, _):
        params = runner.params
        act = behaviour(env, networks, params, phase, "sample")
        ep = runner.env_params
        if ramped:  # the lane-keep comfort charge ramped in over the phase
            share = comfort_share(runner.update)  # (reward.lk_comfort_weight is deleted)
        carry, traj = collect(env, act, runner.carry, ep, n_steps, reward_of, mesh)
        tg = targets_of(params, traj, carry.obs)
        ent_coef = entropy_coef(runner.update)
        flat = lambda x: x.reshape((steps_per_update,) + x.shape[2:])  # noqa: E731
        data = (
            jax.tree.map(flat, traj.obs),
            flat(traj.action),
            flat(traj.logp),
            {h: flat(tg[h][0]) for h in heads},
            {h: flat(tg[h][1]) for h in heads},
        )
        grad_fn = jax.grad(loss_fn, has_aux=True)

        def minibatch_step(states, batch):
            train_params = {k: s.params for k, s in states.items()}
            grads, aux = grad_fn(train_params, runner.frozen, batch, ent_coef)
            new = {k: states[k].apply_gradients(grads=grads[k]) for k in states}
            norms = {k: optax.tree.norm(g) for k, g in grads.items()}
            return new, (aux, norms)

        def epoch(states, key):
            if minibatches == 1:
                mbs = jax.tree.map(lambda x: x[None], data)
            else:
                perm = jax.random.permutation(key, steps_per_update)
                mbs = jax.tree.map(lambda x: x[perm].reshape((minibatches, -1) + x.shape[1:]), data)
            return jax.lax.scan(minibatch_step, states, mbs)

        key, k_epochs = jax.random.split(carry.key)
        states, (aux, norms) = jax.lax.scan(
            epoch, runner.states, jax.random.split(k_epochs, epochs)
        )
        runner = runner.replace(
            states=states, carry=carry.replace(key=key), update=runner.update + 1
        )
        m = _update_metrics(traj, tg, aux, norms, ent_coef)
        if ramped:
            m["lk_comfort_share"] = share
        return runner, m

    def _update_metrics(traj: Transition, tg, aux, norms, ent_coef) -> dict:
        info = traj.info
        done = info.done.astype(jnp.float32)
        n_done = done.sum()
        safe = jnp.maximum(n_done, 1.0)
        m = {
            "episodes": n_done,
            "episode_return_sum": (info.ep_return * done).sum(),
            "episode_total_sum": (info.ep_total * done).sum(),
            "episode_len_sum": (info.ep_len * done).sum(),
            "episode_crash_sum": info.crashed.astype(jnp.float32).sum(),
            "mean_episode_return": (info.ep_return * done).sum() / safe,
            "total_reward": info.total.mean(),
            "safety": info.safety.mean(),
            "efficiency": info.efficiency.mean(),
            "comfort": info.comfort.mean(),
            "collision_rate": info.crashed.astype(jnp.float32).mean(),
            "lane_change_rate": info.lane_change.astype(jnp.float32).mean(),
            "speed": info.speed.mean(),
            "entropy_coef": ent_coef,
        }
        # The phase's reward: its network's, eq. 21 in the joint phase.
        m["reward"] = (
            info.total.mean()
            if phase == "joint"
            else traj.reward[..., HEADS.index(heads[0])].mean()
        )
        a_loss = c_loss = ent = ret = 0.0
        for h in HEADS:
            i = HEADS.index(h)
            frac = _hist(traj.action[..., i], n_act[h])
            for a in range(n_act[h]):
                m[f"{h}_hist_{a}"] = frac[a]
            if h == "lc" and phase == "lane_keep":
                continue  # the path is the keep-lane rule, not a policy
            mask = traj.obs.path_mask if h == "lc" else traj.obs.speed_mask
            m[f"{h}_entropy"] = traj.entropy[..., i].mean()
            m[f"{h}_entropy_norm"] = _entropy_norm(traj.entropy[..., i], mask)
            if h not in heads:
                continue
            adv, target, v, raw_rms = tg[h]
            pl, vl, stats = aux[h]
            m[f"{h}_reward"] = traj.reward[..., i].mean()
            m[f"{h}_explained_var"] = losses.explained_variance(v, target)
            m[f"{h}_adv_rms"] = raw_rms
            m[f"{h}_actor_loss"] = pl.mean()
            m[f"{h}_critic_loss"] = vl.mean()
            m[f"{h}_actor_grad_norm"] = norms[f"{h}_actor"].mean()
            m[f"{h}_critic_grad_norm"] = norms[f"{h}_critic"].mean()
            m[f"{h}_approx_kl"] = stats.approx_kl.mean()
            m[f"{h}_clip_frac"] = stats.clip_frac.mean()
            a_loss = a_loss + pl.mean() / len(heads)
            c_loss = c_loss + vl.mean() / len(heads)
            ent = ent + traj.entropy[..., i].mean() / len(heads)
            ret = ret + target.mean() / len(heads)
        m.update(actor_loss=a_loss, critic_loss=c_loss, entropy=ent, mean_return_target=ret)
        return m

    def branch_update(runner: Runner, _):
        """One update of the lane-change network by the branch estimator.

        From the batch's current states ``s0`` every path candidate ``p`` is driven for
        ``N_d`` decisions (``p`` at the first, the lane-change policy after it, sampled or
        greedy by ``train.lc_branch_policy``, the frozen lane-keep
        network's speeds), all copies of a scene with the same random numbers. The N_d-step
        return of copy ``p``, bootstrapped from the critic, is ``Q(s0, p)``; the actor moves
        towards the Boltzmann policy ``softmax(Q(s0, .) / train.lc_temperature)`` by
        cross-entropy (:func:`losses.boltzmann_policy_loss`: soft policy iteration; the policy
        gradient's step vanishes on a path the policy has stopped taking), the critic regresses
        ``sum_p pi Q`` at ``s0`` and the N_d-step returns at the later states of every copy
        (:func:`branch_values`). The batch goes on along the copy of a path sampled from
        ``pi(. | s0)``.
        """
        tau = tc.get("lc_temperature", 0.1)
        params = runner.params
        c0 = runner.carry
        b = n_envs
        q, ret, v, traj, carry = branch_values(
            env,
            networks,
            params,
            c0,
            runner.env_params,
            n_steps,
            head_gamma(tc, "lc"),
            reward_of,
            mesh,
            later=tc.get("lc_branch_policy", "sample"),
        )
        mask = c0.obs.path_mask
        logits0 = networks.lc_logits(params, c0.obs)
        pi_old = jax.nn.softmax(logits0, -1)
        v_pi = (jnp.where(mask, pi_old * q, 0.0)).sum(-1)
        adv = jnp.where(mask, q - v_pi[:, None], 0.0)
        n_valid = jnp.maximum(mask.sum(), 1)
        raw_rms = jnp.sqrt((adv**2).sum() / n_valid)
        q_sg = jax.lax.stop_gradient(q)
        later_obs = jax.tree.map(lambda x: x[1:].reshape((-1,) + x.shape[2:]), traj.obs)
        later_ret = jax.lax.stop_gradient(ret[1:].reshape(-1))
        v_target0 = jax.lax.stop_gradient(v_pi)
        ent_coef = entropy_coef(runner.update)

        def loss(train_params, mb):
            obs0, q0, mask0, vt0, obs_l, ret_l = mb
            full = dict(runner.frozen, **train_params)
            logits = networks.lc_logits(full, obs0)
            pl, stats = losses.boltzmann_policy_loss(logits, q0, mask0, temperature=tau)
            err = jnp.sum((networks.value(full, obs0, "lc") - vt0) ** 2)
            n_rows = vt0.shape[0]
            if n_steps > 1:
                err = err + jnp.sum((networks.value(full, obs_l, "lc") - ret_l) ** 2)
                n_rows = n_rows + ret_l.shape[0]
            vl = err / n_rows
            return pl + vl, (pl, vl, stats)

        data0 = (c0.obs, q_sg, mask, v_target0)
        data_l = (later_obs, later_ret)
        n_later = later_ret.shape[0]

        def step(states, mb):
            train_params = {k: st.params for k, st in states.items()}
            grads, aux = jax.grad(loss, has_aux=True)(train_params, mb)
            new = {k: states[k].apply_gradients(grads=grads[k]) for k in states}
            return new, (aux, {k: optax.tree.norm(g) for k, g in grads.items()})

        def epoch(states, key):
            k0, k1 = jax.random.split(key)
            split = lambda x, perm: x[perm].reshape((branch_mbs, -1) + x.shape[1:])  # noqa: E731
            p0, p1 = jax.random.permutation(k0, b), jax.random.permutation(k1, max(n_later, 1))
            mb0 = jax.tree.map(lambda x: split(x, p0), data0)
            mbl = jax.tree.map(lambda x: split(x, p1), data_l) if n_later else (None, None)
            return jax.lax.scan(step, states, (*mb0, *mbl))

        k_ep, k_next = jax.random.split(carry.key)
        carry = carry.replace(key=k_next)
        states, (aux_all, norms_all) = jax.lax.scan(
            epoch, runner.states, jax.random.split(k_ep, branch_epochs)
        )
        pl, vl, stats = jax.tree.map(lambda x: x.mean(), aux_all)
        norms = jax.tree.map(lambda x: x.mean(), norms_all)

        # The batch goes on along the copy of a sampled path.
        key, k_pick = jax.random.split(carry.key)
        pick = nets.sample(k_pick, logits0)
        rows = pick * b + jnp.arange(b)
        carry = _map_scenes(lambda x: x[rows], carry).replace(key=key)
        chosen = jax.tree.map(lambda x: x[:, rows], traj)
        tg = {"lc": (None, ret[:, rows], v[:, rows], raw_rms)}
        aux = {"lc": (pl, vl, stats)}
        m = _update_metrics(chosen, tg, aux, norms, ent_coef)
        keep = mask[:, networks.keep_idx] if env.relative else mask.any(-1)
        q_keep = q[:, networks.keep_idx] if env.relative else v_pi
        q_valid = jnp.where(mask, q, -jnp.inf)
        m["lc_branch_gain"] = jnp.where(keep, q_valid.max(-1) - q_keep, 0.0).mean()
        m["lc_branch_agree"] = (nets.greedy(logits0) == q_valid.argmax(-1)).mean()
        runner = runner.replace(states=states, carry=carry, update=runner.update + 1)
        return runner, m

    def update_chunk(runner: Runner):
        runner, m = jax.lax.scan(branch_update if branch else update, runner, None, length=chunk)
        # Episode statistics over the whole chunk (episodes end at different updates).
        episodes = m["episodes"].sum()
        n = jnp.where(episodes > 0, episodes, jnp.nan)  # no episode ended: NaN, not 0
        summary = {k: v.mean(axis=0) for k, v in m.items() if not k.startswith("episode")}
        summary.pop("mean_episode_return")
        summary.update(
            episodes=episodes,
            mean_episode_return=m["episode_return_sum"].sum() / n,
            mean_episode_total=m["episode_total_sum"].sum() / n,
            mean_episode_len=m["episode_len_sum"].sum() / n,
            crash_per_episode=m["episode_crash_sum"].sum() / n,
        )
        return runner, summary

    def train(key: jax.Array, params: dict | None = None):
        runner = init(key, params)
        return jax.lax.scan(lambda r, _: update_chunk(r), runner, None, length=num_chunks)

    return Trainer(
        phase=phase,
        init=init,
        update_chunk=update_chunk,
        train=train,
        num_updates=num_updates,
        num_chunks=num_chunks,
        chunk_env_steps=chunk * steps_per_update,
        networks=networks,
        env=env,
        heads=heads,
    )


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
    "HEADS",
    "NET_NAMES",
    "PHASES",
    "PHASE_HEADS",
    "Networks",
    "Runner",
    "StepInfo",
    "Trainer",
    "Transition",
    "batched_step",
    "behaviour",
    "branch_values",
    "collect",
    "lk_input",
    "make_train",
    "policy_rollout",
]

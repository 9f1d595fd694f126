"""Advantage actor-critic for the modular policy (Algorithm 1; sections 3.1 and 3.3; Table 1).

Two networks decide the coupled end-point: the lane-change network picks the path candidate
``i`` from the lane-change input, the lane-keep network picks the speed candidate ``j`` from the
lane-keep input (Fig. 5); each has its own critic of the same shape. They are trained one at a
time (section 3.3.1), in the phases of ``config.train.phases``:

* ``lane_keep``: the lane-keep actor and critic learn on the lane-keep reward while the path is
  fixed to the ego's current lane (lane changes off);
* ``lane_change``: the lane-change actor and critic learn on the lane-change reward while the
  trained lane-keep network decides the speed (its argmax).

PureJaxRL shape: :func:`make_train` closes over the config and returns pure functions;
``init(key)`` builds the runner state, ``update_chunk(runner)`` runs
``updates_per_chunk`` updates as one ``lax.scan`` (the host loop calls it between logs and
checkpoints), and ``train(key)`` is the whole phase as one pure function (``jax.vmap`` over keys
trains several seeds at once). Each update samples ``num_steps`` (N_d) decisions from every one
of ``num_envs`` scenarios, computes N_d-step returns bootstrapped from the critic (at the end of
the rollout and at truncation, never at termination), the advantage ``A = R - V``, the actor loss
``-mean(log p(a) A) - c_H H`` and the critic loss ``mean((V - R)^2)``, and takes one Adam step on
each with its own learning rate (alpha, beta).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import optax
from flax import struct
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxplan.agents import networks as nets
from jaxplan.agents.returns import n_step_returns
from jaxplan.sim.env import EnvState, TrafficEnv
from jaxplan.sim.features import Observation
from jaxplan.sim.scenarios import env_from_config, sample_training_params
from jaxplan.sim.types import EnvParams

PHASES = ("lane_keep", "lane_change")
NET_NAMES = ("lc_actor", "lc_critic", "lk_actor", "lk_critic")


@struct.dataclass
class Runner:
    """Everything one phase of training carries from update to update (a pytree)."""

    params: dict  # {"lc_actor", "lc_critic", "lk_actor", "lk_critic"} flax params
    actor_opt: Any  # optax state of the phase's actor
    critic_opt: Any  # optax state of the phase's critic
    env_state: EnvState  # (B,) scenarios
    obs: Observation  # (B,) current observations
    env_params: EnvParams  # (B,) per-scenario params (style weights differ)
    key: jax.Array  # PRNG key
    update: jax.Array  # int32 updates done in this phase
    ep_return: jax.Array  # (B,) return of the running episodes (phase reward)
    ep_total: jax.Array  # (B,) eq. 21 return of the running episodes
    ep_len: jax.Array  # (B,) decisions in the running episodes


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
    b = runner.ep_len.shape[0]

    def put(x):
        x = jnp.asarray(x)
        return jax.device_put(x, batch if (x.ndim >= 1 and x.shape[0] == b) else repl)

    sharded = runner.replace(
        env_state=jax.tree.map(put, runner.env_state),
        obs=jax.tree.map(put, runner.obs),
        env_params=jax.tree.map(put, runner.env_params),
        ep_return=put(runner.ep_return),
        ep_total=put(runner.ep_total),
        ep_len=put(runner.ep_len),
    )
    return sharded.replace(
        params=jax.device_put(runner.params, repl),
        actor_opt=jax.device_put(runner.actor_opt, repl),
        critic_opt=jax.device_put(runner.critic_opt, repl),
        key=jax.device_put(runner.key, repl),
        update=jax.device_put(runner.update, repl),
    )


def _constrain(tree, mesh: Mesh | None):
    if mesh is None:
        return tree
    s = batch_sharding(mesh)
    return jax.tree.map(lambda x: jax.lax.with_sharding_constraint(x, s), tree)


class Networks:
    """The four flax modules and their initialisation."""

    def __init__(self, env: TrafficEnv, hidden: tuple[int, ...]):
        cp, cs = env.num_actions
        self.lc_actor = nets.Actor(num_actions=cp, hidden=tuple(hidden))
        self.lk_actor = nets.Actor(num_actions=cs, hidden=tuple(hidden))
        self.critic = nets.Critic(hidden=tuple(hidden))
        self.lc_dim, self.lk_dim = env.obs_dims

    def init(self, key: jax.Array) -> dict:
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
        return nets.masked_logits(self.lc_actor.apply(params["lc_actor"], obs.lc), obs.path_mask)

    def lk_logits(self, params: dict, obs: Observation) -> jax.Array:
        return nets.masked_logits(self.lk_actor.apply(params["lk_actor"], obs.lk), obs.speed_mask)

    def greedy_action(self, params: dict, obs: Observation) -> jax.Array:
        """The decided behaviour (section 3.3.1): argmax of each network, (..., 2) int32."""
        return jnp.stack(
            [nets.greedy(self.lc_logits(params, obs)), nets.greedy(self.lk_logits(params, obs))],
            axis=-1,
        )


def _optimizer(lr: float, max_grad_norm: float) -> optax.GradientTransformation:
    chain = [optax.clip_by_global_norm(max_grad_norm)] if max_grad_norm > 0 else []
    return optax.chain(*chain, optax.adam(lr))


def make_train(
    config: ml_collections.ConfigDict, phase: str, mesh: Mesh | None = None
) -> tuple[Callable, Callable, Callable]:
    """Builds the pure functions of one training phase.

    Args:
        config: the validated run config (``train``, ``env``, ``reward``, ``candidates``).
        phase: ``"lane_keep"`` or ``"lane_change"``.
        mesh: shard the scenario batch over this mesh's ``batch`` axis (None: no constraint).

    Returns:
        ``(init, update_chunk, train)``: ``init(key, params=None) -> Runner`` (``params``
        carries the networks over from an earlier phase), ``update_chunk(runner) -> (runner,
        metrics)`` runs ``updates_per_chunk`` updates, ``train(key, params=None) -> (runner,
        metrics)`` runs the whole phase.
    """
    if phase not in PHASES:
        raise ValueError(f"phase={phase!r} is invalid: must be one of {PHASES}")
    tc = config.train
    env, base_params = env_from_config(config)
    networks = Networks(env, tc.hidden)
    n_envs, n_steps = tc.num_envs, tc.num_steps
    steps_per_update = n_envs * n_steps
    num_updates = max(tc.total_env_steps // steps_per_update, 1)
    chunk = min(tc.updates_per_chunk, num_updates)
    num_chunks = -(-num_updates // chunk)
    actor_tx = _optimizer(tc.actor_lr, tc.max_grad_norm)
    critic_tx = _optimizer(tc.critic_lr, tc.max_grad_norm)
    lane_keep = phase == "lane_keep"
    actor_name, critic_name = ("lk_actor", "lk_critic") if lane_keep else ("lc_actor", "lc_critic")

    def inputs(obs: Observation) -> jax.Array:
        return obs.lk if lane_keep else obs.lc

    def actor_logits(params, obs):
        return networks.lk_logits(params, obs) if lane_keep else networks.lc_logits(params, obs)

    def value(params, obs):
        return networks.critic.apply(params[critic_name], inputs(obs))

    v_reset = jax.vmap(env.reset, in_axes=(0, 0))
    v_step = jax.vmap(env.step, in_axes=(0, 0, 0, 0))
    v_keep = jax.vmap(env.keep_lane_action)

    def init(key: jax.Array, params: dict | None = None) -> Runner:
        k_net, k_scenes, k_env, key = jax.random.split(key, 4)
        if params is None:
            params = networks.init(k_net)
        env_params = sample_training_params(k_scenes, config, n_envs, base_params)
        obs, env_state = v_reset(jax.random.split(k_env, n_envs), env_params)
        z = jnp.zeros((n_envs,), jnp.float32)
        return Runner(
            params=params,
            actor_opt=actor_tx.init(params[actor_name]),
            critic_opt=critic_tx.init(params[critic_name]),
            env_state=env_state,
            obs=obs,
            env_params=env_params,
            key=key,
            update=jnp.zeros((), jnp.int32),
            ep_return=z,
            ep_total=z,
            ep_len=z,
        )

    def rollout(runner: Runner):
        def one(carry, _):
            r = carry
            key, k_act, k_step = jax.random.split(r.key, 3)
            logits = actor_logits(r.params, r.obs)
            a_learn = nets.sample(k_act, logits)
            if lane_keep:
                action = jnp.stack([v_keep(r.env_state, r.env_params), a_learn], axis=-1)
            else:
                a_lk = nets.greedy(networks.lk_logits(r.params, r.obs))
                action = jnp.stack([a_learn, a_lk], axis=-1)
            obs, env_state, _, term, trunc, info = v_step(
                jax.random.split(k_step, n_envs), r.env_state, action, r.env_params
            )
            obs, env_state = _constrain((obs, env_state), mesh)
            terms = info["reward"]
            rew = terms.lane_keep if lane_keep else terms.lane_change
            done = term | trunc
            ep_return = r.ep_return + rew
            ep_total = r.ep_total + terms.total
            ep_len = r.ep_len + 1.0
            transition = {
                "obs": r.obs,
                "action": a_learn,
                "reward": rew,
                "term": term,
                "trunc": trunc,
                "final_obs": info["final_obs"],
                "done": done,
                "ep_return": ep_return,
                "ep_total": ep_total,
                "ep_len": ep_len,
                "crashed": info["crashed"],
                "safety": terms.safety,
                "efficiency": terms.efficiency,
                "comfort": terms.comfort,
                "lane_change": info["lane_change"],
                "speed": info["speed"],
            }
            keep = 1.0 - done.astype(jnp.float32)
            r = r.replace(
                env_state=env_state,
                obs=obs,
                key=key,
                ep_return=ep_return * keep,
                ep_total=ep_total * keep,
                ep_len=ep_len * keep,
            )
            return r, transition

        return jax.lax.scan(one, runner, None, length=n_steps)

    def loss_fn(train_params, params, traj, last_obs):
        full = dict(params, **train_params)
        v = value(full, traj["obs"])  # (T, B)
        v_final = jax.lax.stop_gradient(value(full, traj["final_obs"]))
        v_last = jax.lax.stop_gradient(value(full, last_obs))
        returns = jax.lax.stop_gradient(
            n_step_returns(traj["reward"], v_final, traj["term"], traj["trunc"], v_last, tc.gamma)
        )
        adv = returns - jax.lax.stop_gradient(v)
        logits = actor_logits(full, traj["obs"])
        logp = nets.log_prob(logits, traj["action"])
        ent = nets.entropy(logits).mean()
        actor_loss = -(logp * adv).mean() - tc.entropy_coef * ent
        critic_loss = jnp.mean((v - returns) ** 2)
        return actor_loss + critic_loss, (actor_loss, critic_loss, ent, returns.mean())

    def update(runner: Runner, _):
        runner, traj = rollout(runner)
        train_params = {
            actor_name: runner.params[actor_name],
            critic_name: runner.params[critic_name],
        }
        grads, (a_loss, c_loss, ent, ret) = jax.grad(loss_fn, has_aux=True)(
            train_params, runner.params, traj, runner.obs
        )
        a_upd, actor_opt = actor_tx.update(
            grads[actor_name], runner.actor_opt, train_params[actor_name]
        )
        c_upd, critic_opt = critic_tx.update(
            grads[critic_name], runner.critic_opt, train_params[critic_name]
        )
        params = dict(runner.params)
        params[actor_name] = optax.apply_updates(train_params[actor_name], a_upd)
        params[critic_name] = optax.apply_updates(train_params[critic_name], c_upd)
        runner = runner.replace(
            params=params, actor_opt=actor_opt, critic_opt=critic_opt, update=runner.update + 1
        )
        done = traj["done"].astype(jnp.float32)
        n_done = done.sum()
        safe = jnp.maximum(n_done, 1.0)
        metrics = {
            "episodes": n_done,
            "episode_return_sum": (traj["ep_return"] * done).sum(),
            "episode_total_sum": (traj["ep_total"] * done).sum(),
            "episode_len_sum": (traj["ep_len"] * done).sum(),
            "episode_crash_sum": (traj["crashed"].astype(jnp.float32)).sum(),
            "mean_episode_return": (traj["ep_return"] * done).sum() / safe,
            "reward": traj["reward"].mean(),
            "safety": traj["safety"].mean(),
            "efficiency": traj["efficiency"].mean(),
            "comfort": traj["comfort"].mean(),
            "collision_rate": traj["crashed"].astype(jnp.float32).mean(),
            "lane_change_rate": traj["lane_change"].astype(jnp.float32).mean(),
            "speed": traj["speed"].mean(),
            "actor_loss": a_loss,
            "critic_loss": c_loss,
            "entropy": ent,
            "mean_return_target": ret,
        }
        return runner, metrics

    def update_chunk(runner: Runner):
        runner, m = jax.lax.scan(update, runner, None, length=chunk)
        # Episode statistics over the whole chunk (episodes end at different updates).
        episodes = m["episodes"].sum()
        n = jnp.where(episodes > 0, episodes, jnp.nan)  # no episode ended: NaN, not 0
        summary = {k: v.mean() for k, v in m.items() if not k.startswith("episode")}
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

    init.num_chunks = num_chunks  # type: ignore[attr-defined]
    init.chunk_env_steps = chunk * steps_per_update  # type: ignore[attr-defined]
    init.networks = networks  # type: ignore[attr-defined]
    init.env = env  # type: ignore[attr-defined]
    return init, update_chunk, train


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

    Args:
        mode: ``"greedy"`` (argmax of the networks), ``"random"`` (uniform over valid
            candidates for the learned part).
        phase: which decisions the networks make: ``"lane_keep"`` (path: keep lane),
            ``"lane_change"``/``"both"`` (lane-change network decides the path, lane-keep the
            speed; in ``"lane_change"`` random mode only the path is random).

    Returns:
        Per-decision means over the batch, time-major ``(num_steps,)``: rewards of eq. 21 and
        per network, collision flags.
    """
    n = env_params.lambda_e.shape[0]
    v_reset = jax.vmap(env.reset, in_axes=(0, 0))
    v_step = jax.vmap(env.step, in_axes=(0, 0, 0, 0))
    v_keep = jax.vmap(env.keep_lane_action)
    k0, key = jax.random.split(key)
    obs, state = v_reset(jax.random.split(k0, n), env_params)

    def one(carry, k):
        obs, state = carry
        k_a, k_b, k_s = jax.random.split(k, 3)
        if mode == "greedy":
            act = networks.greedy_action(params, obs)
        else:
            path = nets.sample(
                k_a, nets.masked_logits(jnp.zeros(obs.path_mask.shape), obs.path_mask)
            )
            speed = nets.sample(k_b, jnp.zeros(obs.speed_mask.shape))
            if phase == "lane_change":
                speed = networks.greedy_action(params, obs)[..., 1]
            act = jnp.stack([path, speed], axis=-1)
        if phase == "lane_keep":
            act = act.at[..., 0].set(v_keep(state, env_params))
        obs, state, r, term, trunc, info = v_step(jax.random.split(k_s, n), state, act, env_params)
        t = info["reward"]
        out = {
            "total": t.total,
            "lane_keep": t.lane_keep,
            "lane_change": t.lane_change,
            "crashed": info["crashed"].astype(jnp.float32),
        }
        return (obs, state), jax.tree.map(jnp.mean, out)

    _, out = jax.lax.scan(one, (obs, state), jax.random.split(key, num_steps))
    return out

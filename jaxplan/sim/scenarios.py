"""Scenarios as data: the environment and its parameters built from a config.

The paper's evaluation scenarios (section 4) live in :mod:`jaxplan.evaluation.scenarios`; this
module holds what training needs: the random dense-traffic ring of the config.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import ml_collections

from jaxplan.planning.candidates import CandidateSpec
from jaxplan.sim.env import EnvConfig, TrafficEnv
from jaxplan.sim.types import EnvParams


def env_from_config(cfg: ml_collections.ConfigDict) -> tuple[TrafficEnv, EnvParams]:
    """The training environment (static part) and its default parameters from a config."""
    c, e, r = cfg.candidates, cfg.env, cfg.reward
    spec = CandidateSpec(
        num_path=c.num_path, num_speed=c.num_speed, horizon_steps=c.horizon_steps, dt=c.dt
    )
    horizon = int(round(e.horizon / (e.decision_steps * c.dt)))
    env_cfg = EnvConfig(
        spec=spec,
        decision_steps=e.decision_steps,
        horizon=max(horizon, 1),
        max_lanes=e.num_lanes,
        max_vehicles=max(e.num_vehicles, 1),
        reward_split=r.split,
    )
    params = EnvParams(
        lambda_e=r.lambda_e,
        lambda_c=r.lambda_c,
        v_ref=e.v_ref,
        num_lanes=e.num_lanes,
        lane_width=e.lane_width,
        ring_length=e.ring_length,
        accel=c.accel,
        decel=c.decel,
        min_path_length=c.min_path_length,
        reaction_time=r.reaction_time,
        max_decel=r.max_decel,
        stop_gap=r.stop_gap,
        safety_floor=r.safety_floor,
        collision_penalty=r.collision_penalty,
        num_active=e.num_vehicles,
        v_des_lo=e.v_des_lo,
        v_des_hi=e.v_des_hi,
        ego_v_lo=e.ego_v_lo,
        ego_v_hi=e.ego_v_hi,
        parked_prob=e.parked_prob,
        ped_prob=e.ped_prob,
    )
    params = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), params)
    return TrafficEnv(env_cfg), params


def with_styles(params: EnvParams, lambda_e: jax.Array, lambda_c: jax.Array) -> EnvParams:
    """``params`` broadcast to the shape of the style weights, one scenario per weight pair."""
    shape = jnp.shape(lambda_e)
    batched = jax.tree.map(lambda x: jnp.broadcast_to(x, shape), params)
    return batched.replace(
        lambda_e=jnp.asarray(lambda_e, jnp.float32), lambda_c=jnp.asarray(lambda_c, jnp.float32)
    )


def sample_styles(key: jax.Array, params: EnvParams, n: int, lo: float, hi: float) -> EnvParams:
    """``n`` scenarios' params with lambda_e, lambda_c drawn independently from U[lo, hi]."""
    ke, kc = jax.random.split(key)
    lam_e = jax.random.uniform(ke, (n,), jnp.float32, lo, hi)
    lam_c = jax.random.uniform(kc, (n,), jnp.float32, lo, hi)
    return with_styles(params, lam_e, lam_c)


def sample_v_ref(key: jax.Array, params: EnvParams, lo: float, hi: float) -> EnvParams:
    """Batched ``params`` with each scenario's reference speed drawn from U[lo, hi] [m/s]."""
    n = params.lambda_e.shape[0]
    return params.replace(v_ref=jax.random.uniform(key, (n,), jnp.float32, lo, hi))


def sample_lanes(key: jax.Array, params: EnvParams, lo: int, hi: int) -> EnvParams:
    """Batched ``params`` with each scenario's lane count drawn uniformly from [lo, hi]."""
    n = params.lambda_e.shape[0]
    lanes = jax.random.randint(key, (n,), lo, hi + 1).astype(jnp.float32)
    return params.replace(num_lanes=lanes)

"""Scenarios as data: the environment, its parameters and the training distribution.

The paper's evaluation scenarios (section 4) live in :mod:`jaxplan.evaluation.scenarios`; this
module holds what training needs: the random dense-traffic ring of the config
(:func:`env_from_config`) and the distribution of scenes the networks are trained on
(:func:`sample_training_params`: styles, lane counts, reference speeds and roads with bends).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import ml_collections

from jaxplan import params as table
from jaxplan.planning.candidates import CandidateSpec
from jaxplan.sim.env import EnvConfig, TrafficEnv
from jaxplan.sim.types import ROAD_SAMPLES, EnvParams
from jaxplan.sim.validate import check_params

__all__ = [
    "env_from_config",
    "sample_density",
    "sample_lanes",
    "sample_roads",
    "sample_styles",
    "sample_training_params",
    "sample_v_ref",
    "with_styles",
]


def env_from_config(cfg: ml_collections.ConfigDict) -> tuple[TrafficEnv, EnvParams]:
    """The training environment (static part) and its default parameters from a config.

    The params are every field of :data:`jaxplan.params.TABLE` that has a config key, read by
    that key (a key missing from an older ``config.json`` is the table's default), then checked
    with :func:`check_params`. Raises ``ValueError`` naming a bad field.
    """
    c, e, r = cfg.candidates, cfg.env, cfg.reward
    spec = CandidateSpec(
        num_path=c.num_path,
        num_speed=c.num_speed,
        horizon_steps=c.horizon_steps,
        dt=c.dt,
        speed_profile=c.speed_profile,
        speed_grid=c.speed_grid,
        emergency=bool(c.emergency),
    )
    horizon = int(round(e.horizon / (e.decision_steps * c.dt)))
    env_cfg = EnvConfig(
        spec=spec,
        decision_steps=e.decision_steps,
        horizon=max(horizon, 1),
        max_lanes=e.num_lanes,
        max_vehicles=max(e.num_vehicles, 1),
        reward_split=r.split,
        lane_actions=c.lane_actions,
        lane_change_check=bool(e.lane_change_check),
        walker_shield=bool(e.walker_shield),
    )
    # Every settable EnvParams field by its config key (jaxplan/params.py); the curvature table
    # of the (straight) ring is the one internal field that depends on the config.
    values = table.values_from_config(cfg)
    params = EnvParams(**values, road_ds=values["ring_length"] / ROAD_SAMPLES)
    params = check_params(jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), params))
    return TrafficEnv(env_cfg), params


def sample_training_params(
    key: jax.Array, cfg: ml_collections.ConfigDict, n: int, base: EnvParams | None = None
) -> EnvParams:
    """The ``n`` scenes' params that training draws (one per parallel scenario, ``(n, ...)``).

    From the config's base params: the style weights from ``U[style_lo, style_hi]`` each (or the
    config's fixed pair with ``reward.sample_styles = False``), the lane count from
    ``[env.min_lanes, env.num_lanes]``, ``v_ref`` from ``U[v_ref_lo, v_ref_hi]`` and a road with
    bends with probability ``env.curve_prob`` (:func:`sample_roads`), and with
    ``env.density_lo < 1`` a vehicle count per scene (:func:`sample_density`).
    """
    if base is None:
        _, base = env_from_config(cfg)
    k_style, k_lanes, k_vref, k_road = jax.random.split(key, 4)
    r, e = cfg.reward, cfg.env
    if r.sample_styles:
        params = sample_styles(k_style, base, n, r.style_lo, r.style_hi)
    else:
        params = with_styles(base, jnp.full((n,), r.lambda_e), jnp.full((n,), r.lambda_c))
    params = sample_lanes(k_lanes, params, e.min_lanes, e.num_lanes)
    params = sample_v_ref(k_vref, params, e.v_ref_lo, e.v_ref_hi)
    params = sample_roads(k_road, params, e.curve_prob, e.min_radius)
    density_lo = e.density_lo
    if density_lo < 1.0:
        params = sample_density(jax.random.fold_in(k_road, 1), params, density_lo)
    return params


def sample_density(key: jax.Array, params: EnvParams, lo: float) -> EnvParams:
    """Batched ``params`` with each scene's vehicle count ``round(u num_active)``, u ~ U[lo, 1].

    Sparse scenes are where an overtaking manoeuvre has room: with parked cars, the
    neighbouring lane then often has the gap that a lane change needs.
    """
    n = params.lambda_e.shape[0]
    frac = jax.random.uniform(key, (n,), jnp.float32, lo, 1.0)
    return params.replace(num_active=jnp.round(frac * params.num_active).astype(jnp.float32))


def with_styles(params: EnvParams, lambda_e: jax.Array, lambda_c: jax.Array) -> EnvParams:
    """``params`` broadcast to the shape of the style weights, one scenario per weight pair."""
    shape = jnp.shape(lambda_e)
    batched = jax.tree.map(lambda x: jnp.broadcast_to(x, shape + jnp.shape(x)), params)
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


def sample_roads(key: jax.Array, params: EnvParams, curve_prob: float, min_radius: float):
    """Batched ``params`` with a random road curvature profile per scenario.

    With probability ``curve_prob`` the ring has bends: ``kappa(s) = A sin(2 pi n s / ring +
    phi)`` with ``A ~ U[0, 1 / min_radius]``, ``n`` in {1, ..., 4} and a random phase, so the
    sharpest bend has radius ``min_radius``; else it is straight. The table covers the ring
    (``road_ds = ring / K``), so it is periodic.
    """
    n = params.lambda_e.shape[0]
    k_on, k_amp, k_n, k_phi = jax.random.split(key, 4)
    k = params.road_kappa.shape[-1]
    on = jax.random.uniform(k_on, (n,)) < curve_prob
    amp = jnp.where(on, jax.random.uniform(k_amp, (n,)) / min_radius, 0.0)
    waves = jax.random.randint(k_n, (n,), 1, 5).astype(jnp.float32)
    phase = jax.random.uniform(k_phi, (n,), maxval=2.0 * jnp.pi)
    ring = jnp.broadcast_to(params.ring_length, (n,))
    ds = ring / k
    s = jnp.arange(k, dtype=jnp.float32)[None, :] * ds[:, None]
    kappa = amp[:, None] * jnp.sin(
        2.0 * jnp.pi * waves[:, None] * s / ring[:, None] + phase[:, None]
    )
    return params.replace(road_kappa=kappa.astype(jnp.float32), road_ds=ds)

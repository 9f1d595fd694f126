"""Reward of eqs. 21-25: safety from the safe-distance model, efficiency, comfort.

``r = F + lambda_e E + lambda_c C`` (eq. 21), with

* F (eqs. 22-23): 1 when the bumper gap to the nearest front object (and from the nearest rear
  vehicle) in the ego's lanes is at least the safe distance, else ``2 - (d_sf / d_es)^2``, which
  goes to minus infinity as the gap closes; it is floored at ``params.safety_floor``. The worse
  of front and rear counts;
* E (eq. 24): ``1 - |v - v_ref| / v_ref``;
* C (eq. 25): ``-sqrt(((S_t - S_r) / s_scale)^2 + ((L_t - L_r) / l_scale)^2)``, where ``(S_t,
  L_t)`` is the chosen end-point and ``(S_r, L_r)`` the end-point of uniform motion in the ego's
  current lane. The paper mixes metres into a reward whose other terms are dimensionless and
  near 1, so by default each axis is divided by its natural span (the spread of the speed
  candidates' end stations and the lane width); ``comfort_normalise = 0`` restores metres.

Per-network rewards (section 3.3.1): the paper gives the lane-keep network "safety and
efficiency" and the lane-change network "safety and comfort" (``split = "paper"``); ``"full"``
gives both eq. 21 whole; ``"lc_full"`` keeps the paper's lane-keep reward and gives the
lane-change network eq. 21 whole (without efficiency it has no reason to leave a slow lane);
``"modular"`` keeps the paper's lane-keep reward and gives the lane-change network F + lambda_e E
+ lambda_c C_lat, the lateral part of C that its own choice decides (not the lane-keep
network's accelerations, which eq. 25's station part charges).
A collision or leaving the road subtracts ``collision_penalty`` from all.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxplan.planning.candidates import Trajectories, min_span
from jaxplan.sim.fastmath import sin_cos
from jaxplan.sim.features import FrontRear, safe_distance
from jaxplan.sim.types import Ego, lane_centres


@struct.dataclass
class RewardTerms:
    """The components of one decision's reward (scalars)."""

    safety: jax.Array  # F, eq. 23 [-]
    efficiency: jax.Array  # E, eq. 24 [-]
    comfort: jax.Array  # C, eq. 25 [-] (or [m] when not normalised)
    total: jax.Array  # eq. 21 minus the collision penalty [-]
    lane_keep: jax.Array  # the lane-keep network's reward [-]
    lane_change: jax.Array  # the lane-change network's reward [-]
    crashed: jax.Array  # bool: collision or off road


def safety_score(gap: jax.Array, d_safe: jax.Array, floor: jax.Array) -> jax.Array:
    """Eq. 23: 1 if ``gap >= d_safe`` else ``2 - (d_safe / gap)^2``, floored at ``floor``."""
    ratio = d_safe / jnp.maximum(gap, 1e-3)
    return jnp.where(gap >= d_safe, 1.0, jnp.maximum(2.0 - ratio**2, floor))


def safety(fr: FrontRear, v_ego: jax.Array, params) -> jax.Array:
    """F of the ego against its front object and rear vehicle (the worse of the two)."""
    f_front = safety_score(fr.gap_f, safe_distance(v_ego, fr.v_f, params), params.safety_floor)
    f_rear = safety_score(fr.gap_r, safe_distance(fr.v_r, v_ego, params), params.safety_floor)
    f_front = jnp.where(fr.has_f, f_front, 1.0)
    f_rear = jnp.where(fr.has_r, f_rear, 1.0)
    return jnp.minimum(f_front, f_rear)


def efficiency(v: jax.Array, v_ref: jax.Array) -> jax.Array:
    """Eq. 24."""
    return 1.0 - jnp.abs(v - v_ref) / v_ref


def comfort(
    end_s: jax.Array,
    end_l: jax.Array,
    ref_s: jax.Array,
    ref_l: jax.Array,
    s_scale: jax.Array,
    l_scale: jax.Array,
) -> jax.Array:
    """Eq. 25 with each axis divided by its scale (1 for the paper's metres)."""
    return -jnp.sqrt(((end_s - ref_s) / s_scale) ** 2 + ((end_l - ref_l) / l_scale) ** 2)


def comfort_scales(ego: Ego, params, horizon: float) -> tuple[jax.Array, jax.Array]:
    """Station and lateral scales of eq. 25 [m] (1 m each when not normalised).

    The station scale is the spread of the speed candidates' end stations over the planning
    horizon ``T = horizon`` [s]. With ``comfort_fixed_scale`` (default) it is the spread at
    speed, ``(a_e - d_e) T^2 / 2``, at every speed, so one acceleration costs the same comfort at
    standstill as at speed; without it, the spread at the ego's speed, which shrinks to
    ``a_e T^2 / 2`` at standstill (where the braking candidates cannot brake) and so makes moving
    off 2.5x as uncomfortable as the same acceleration at speed (docs/paper_notes.md, eq. 25).
    """
    t = horizon
    vs = ego.v * sin_cos(ego.yaw)[1]
    s_max = vs * t + 0.5 * params.accel * t**2
    s_min = min_span(vs, t, params.decel)
    at_speed = 0.5 * (params.accel - params.decel) * t**2
    spread = jnp.where(params.comfort_fixed_scale > 0.5, at_speed, s_max - s_min)
    on = params.comfort_normalise > 0.5
    s_scale = jnp.where(on, jnp.maximum(spread, 1e-3), 1.0)
    l_scale = jnp.where(on, params.lane_width, 1.0)
    return s_scale, l_scale


def comfort_parts(
    ego: Ego,
    end_s: jax.Array,
    end_l: jax.Array,
    params,
    horizon: float,
    max_lanes: int,
    a_n_peak: jax.Array | float = 0.0,
) -> tuple[jax.Array, jax.Array]:
    """``(C, C_lat)`` of a decided end-point ``(end_s, end_l)`` (any shape) from state ``ego``.

    C is eq. 25 (:func:`comfort`). The reference ``(S_r, L_r)`` is the end-point of uniform
    motion over the horizon ``T = horizon`` [s], ``s + v cos(yaw) T``, while keeping the lane
    the ego is in: the lane its last decision ended in (``ego.target_lane``; ``max_lanes`` lane
    slots). Continuing a lane change therefore costs no comfort; starting, reversing or aborting
    one does (docs/paper_notes.md, eq. 25). With ``comfort_lat_accel > 0`` the bend's peak normal
    acceleration over the executed part, ``a_n_peak`` [m/s^2] (:func:`bend_accel`), costs
    ``max(0, a_n_peak - a_c) / a_c`` on top. ``C_lat = -|L_t - L_r| / l_scale`` is what the path
    choice costs on its own (``reward.split = "modular"``, :func:`combine`).
    """
    ref_s = ego.s + ego.v * sin_cos(ego.yaw)[1] * horizon
    ref_l = lane_centres(params.num_lanes, params.lane_width, max_lanes)[
        jnp.clip(ego.target_lane, 0, params.num_lanes - 1).astype(jnp.int32)
    ]
    s_scale, l_scale = comfort_scales(ego, params, horizon)
    c = comfort(end_s, end_l, ref_s, ref_l, s_scale, l_scale)
    a_c = params.comfort_lat_accel
    lateral = jnp.maximum(jnp.abs(a_n_peak) - a_c, 0.0) / jnp.maximum(a_c, 1e-3)
    c_lat = -jnp.abs(end_l - ref_l) / l_scale
    return c - jnp.where(a_c > 0.0, lateral, 0.0), c_lat


def bend_accel(traj: Trajectories, decision_steps: int) -> jax.Array:
    """Peak normal acceleration from the road's curvature over the executed part [m/s^2].

    ``v^2 |kappa_r| / (1 - kappa_r l)`` over the first ``decision_steps`` planning periods of
    ``traj`` (``(..., K)`` samples, result ``(...)``): what driving this speed through the bend
    costs, without the lane change's own lateral acceleration (eq. 25 charges the lane change).
    """
    d = decision_steps + 1
    k = traj.kappa_road[..., :d]
    q = jnp.maximum(1.0 - k * traj.l[..., :d], 1e-3)
    return jnp.max(traj.v[..., :d] ** 2 * jnp.abs(k) / q, axis=-1)


SPLITS = ("paper", "full", "lc_full", "modular")


def combine(
    f: jax.Array,
    e: jax.Array,
    c: jax.Array,
    crashed: jax.Array,
    params,
    split: str,
    c_lat: jax.Array | None = None,
    jump: jax.Array | None = None,
) -> RewardTerms:
    """Eq. 21 and the per-network rewards of section 3.3.1.

    ``"modular"`` needs ``c_lat``, the part of C that the path choice costs on its own
    (:func:`comfort_parts`): lane keeping gets the paper's F + lambda_e E, lane changing
    F + lambda_e E + lambda_c C_lat.

    ``jump`` (``(a_e - d_e)``-normalised ``|a_tau_new(0) - a_tau_old(T_d)|``, the step of the
    commanded acceleration at the decision boundary) costs the lane-keep reward
    ``params.jump_weight`` per unit in every split (its speed choice decides it; eq. 21's total
    is unchanged).
    """
    penalty = jnp.where(crashed, params.collision_penalty, 0.0)
    total = f + params.lambda_e * e + params.lambda_c * c - penalty
    if split == "paper":
        lk = f + params.lambda_e * e - penalty
        lc = f + params.lambda_c * c - penalty
    elif split == "full":
        lk = lc = total
    elif split == "lc_full":
        lk = f + params.lambda_e * e - penalty
        lc = total
    elif split == "modular":
        if c_lat is None:
            raise ValueError('reward split "modular" needs the lateral comfort part c_lat')
        lk = f + params.lambda_e * e - penalty
        lc = f + params.lambda_e * e + params.lambda_c * c_lat - penalty
    else:
        raise ValueError(f"reward split {split!r} is invalid: must be one of {SPLITS}")
    if jump is not None:
        lk = lk - params.jump_weight * jump
    return RewardTerms(f, e, c, total, lk, lc, crashed)

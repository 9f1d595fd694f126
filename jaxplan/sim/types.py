"""Data types of the traffic simulator: one scenario, everything a pytree.

All positions are in the road's Frenet frame: ``s`` is the station along the centreline [m]
and ``l`` the lateral offset, positive to the left [m]. Lanes are numbered from the left as in
the paper's Fig. 4 and Table 3: lane index 0 (the paper's "lane 1") is the leftmost, with the
largest ``l``. Lane ``k`` of ``n`` lanes of width ``L`` has its centre at
``l = ((n - 1) / 2 - k) * L`` (3 lanes: +3.5, 0, -3.5 m).

The ring road: station is periodic with period ``EnvParams.ring_length`` so that the traffic
density stays constant over a 50 s episode (docs/paper_notes.md). Relative stations are always
taken with :func:`wrap_ds`.

Batched versions of these types carry extra leading axes; the simulator itself is written for
one scenario and ``jax.vmap``-ed at the call site.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

ROAD_SAMPLES = 64  # default length of the road-curvature table of EnvParams [-]


@struct.dataclass
class Vehicles:
    """Other traffic participants (cars, parked cars). Shapes ``(N,)``."""

    s: jax.Array  # (N,) station [m], in [0, ring_length)
    l: jax.Array  # (N,) lateral offset of the CG [m], +left
    v: jax.Array  # (N,) speed along the heading [m/s], >= 0
    yaw: jax.Array  # (N,) heading relative to the road tangent [rad]
    v_des: jax.Array  # (N,) IDM desired speed [m/s]
    lane: jax.Array  # (N,) int32 lane the CG is nearest to
    target_lane: jax.Array  # (N,) int32 lane being changed to (== lane when keeping)
    length: jax.Array  # (N,) body length [m]
    half_width: jax.Array  # (N,) half body width, the paper's b [m]
    coop: jax.Array  # (N,) cooperativeness in [0, 1]: how much it yields to a merging ego [-]
    active: jax.Array  # (N,) bool: takes part in the scene
    parked: jax.Array  # (N,) bool: static obstacle (never moves)


@struct.dataclass
class Pedestrians:
    """Pedestrians, modelled as discs. Shapes ``(M,)``.

    A pedestrian either walks freely at ``(vs, vl)``, bouncing laterally between ``l_lo`` and
    ``l_hi`` (``crossing`` False: footway walkers, the scripted pedestrians of section 4.1), or
    is a *crossing* pedestrian (``crossing`` True): it waits on the kerb (``l_lo`` or ``l_hi``,
    off the road), steps onto the road when its wait is over and the approaching traffic can
    stop for it (``sim/traffic.py: crossing_clear``), walks across at ``vl``, and waits on the
    other kerb before crossing back.
    """

    s: jax.Array  # (M,) station [m]
    l: jax.Array  # (M,) lateral offset [m]
    vs: jax.Array  # (M,) velocity along the road [m/s]
    vl: jax.Array  # (M,) velocity across the road while walking [m/s]
    l_lo: jax.Array  # (M,) lower lateral turn-around point (kerb of a crossing) [m]
    l_hi: jax.Array  # (M,) upper lateral turn-around point [m]
    radius: jax.Array  # (M,) body radius [m]
    active: jax.Array  # (M,) bool
    crossing: jax.Array  # (M,) bool: waits on the kerbs and crosses (see above)
    walking: jax.Array  # (M,) bool: moving now (always True unless crossing)
    wait: jax.Array  # (M,) seconds left to wait on the kerb before crossing [s]

    @classmethod
    def free(cls, s, l, vs, vl, l_lo, l_hi, radius, active) -> Pedestrians:
        """Free walkers (no kerb waits): constant velocity, lateral bounces at ``l_lo, l_hi``."""
        s = jnp.asarray(s, jnp.float32)
        return cls(
            s=s,
            l=jnp.asarray(l, jnp.float32),
            vs=jnp.asarray(vs, jnp.float32),
            vl=jnp.asarray(vl, jnp.float32),
            l_lo=jnp.asarray(l_lo, jnp.float32),
            l_hi=jnp.asarray(l_hi, jnp.float32),
            radius=jnp.asarray(radius, jnp.float32),
            active=jnp.asarray(active, bool),
            crossing=jnp.zeros(s.shape, bool),
            walking=jnp.ones(s.shape, bool),
            wait=jnp.zeros(s.shape, jnp.float32),
        )


@struct.dataclass
class Ego:
    """The autonomous vehicle. Scalars (shape ``()``)."""

    s: jax.Array  # station [m]
    l: jax.Array  # lateral offset [m]
    v: jax.Array  # speed [m/s]
    yaw: jax.Array  # heading relative to the road tangent [rad]
    a_tau: jax.Array  # tangential acceleration at the end of the last decision [m/s^2]
    a_n: jax.Array  # normal acceleration at the end of the last decision [m/s^2]
    target_lane: jax.Array  # int32 lane the chosen path candidate ends in (intention)
    path_idx: jax.Array  # int32 last chosen path candidate i
    speed_idx: jax.Array  # int32 last chosen speed candidate j


def lateral_velocity(peds: Pedestrians) -> jax.Array:
    """Lateral velocity of each pedestrian now (0 while a crossing pedestrian waits) [m/s]."""
    return jnp.where(peds.walking, peds.vl, 0.0)


def wrap_ds(ds: jax.Array, ring_length: jax.Array) -> jax.Array:
    """Signed station difference on the ring, in [-ring_length / 2, ring_length / 2) [m]."""
    return jnp.mod(ds + 0.5 * ring_length, ring_length) - 0.5 * ring_length


def lane_centres(num_lanes: jax.Array, lane_width: jax.Array, max_lanes: int) -> jax.Array:
    """Centre offsets of lanes 0..max_lanes-1 [m], shape ``(max_lanes,)``.

    Lanes at index >= ``num_lanes`` do not exist; their centres continue the pattern to the right
    and callers mask them with :func:`lane_valid`.
    """
    k = jnp.arange(max_lanes, dtype=jnp.float32)
    return (0.5 * (num_lanes - 1.0) - k) * lane_width


def lane_valid(num_lanes: jax.Array, max_lanes: int) -> jax.Array:
    """Which of the ``max_lanes`` lane slots exist, shape ``(max_lanes,)`` bool."""
    return jnp.arange(max_lanes) < num_lanes


def nearest_lane(l: jax.Array, num_lanes: jax.Array, lane_width: jax.Array) -> jax.Array:
    """Index of the lane whose centre is nearest to ``l`` (clipped to the road), int32."""
    k = jnp.round(0.5 * (num_lanes - 1.0) - l / lane_width)
    return jnp.clip(k, 0, num_lanes - 1).astype(jnp.int32)


@struct.dataclass
class EnvParams:
    """Everything a sweep may vary, as (traced) scalars: a sweep is a ``vmap`` over params.

    Defaults are the paper's values where it gives one (Tables 1-3, eqs. 8 and 22) and are
    documented in ``configs/default.py`` and ``docs/paper_notes.md`` otherwise.
    """

    # Driving style and reference (eqs. 21, 24).
    lambda_e: jax.Array = 0.5  # weight on efficiency [-]
    lambda_c: jax.Array = 0.5  # weight on comfort [-]
    v_ref: jax.Array = 13.0  # reference speed of the road [m/s]
    # Road.
    num_lanes: jax.Array = 3  # lanes in use (<= EnvConfig.max_lanes) [-]
    lane_width: jax.Array = 3.5  # lane width L [m]
    ring_length: jax.Array = 400.0  # period of the ring road [m]
    # Candidates (eq. 8).
    accel: jax.Array = 2.0  # a_e, acceleration of common driving [m/s^2]
    decel: jax.Array = -3.0  # d_e, deceleration of common driving [m/s^2]
    min_path_length: jax.Array = 15.0  # shortest station span of a path candidate [m]
    # Safety (eqs. 22-23).
    reaction_time: jax.Array = 1.0  # t_r [s]
    max_decel: jax.Array = 5.0  # d_m [m/s^2]
    stop_gap: jax.Array = 0.5  # G [m]
    safety_floor: jax.Array = -3.0  # lower bound of F [-]
    collision_penalty: jax.Array = 10.0  # subtracted from the reward on a collision [-]
    offroad_margin: jax.Array = 0.0  # body may overhang the outer lane edge by this [m]
    comfort_normalise: jax.Array = 1.0  # 1: eq. 25 per candidate span and lane width; 0: metres
    comfort_lat_accel: jax.Array = 2.0  # C also drops per |a_n| above this (0: off) [m/s^2]
    max_lat_accel: jax.Array = 4.0  # speed candidates above this |a_n| are masked [m/s^2]
    # Road curvature: kappa(s) sampled every road_ds metres from s = 0 (periodic when the table
    # covers the ring, else held at its last value); zeros: the straight ring of training.
    road_kappa: jax.Array = struct.field(
        default_factory=lambda: jnp.zeros((ROAD_SAMPLES,), jnp.float32)
    )  # (K,) [1/m]
    road_ds: jax.Array = 400.0 / ROAD_SAMPLES  # spacing of road_kappa [m]
    road_curvature: jax.Array = 1.0  # 1: a_n, masks and inputs see the road's curvature; 0: off
    hard: jax.Array = 0.0  # 1: stress-test scenes (cut-ins, jaywalkers, tight spawns) [-]
    # Other traffic (IDM, MOBIL).
    num_active: jax.Array = 12  # vehicles in use (<= EnvConfig.max_vehicles) [-]
    v_des_lo: jax.Array = 8.0  # desired speed, lower bound of the uniform draw [m/s]
    v_des_hi: jax.Array = 16.0  # desired speed, upper bound [m/s]
    idm_a: jax.Array = 1.5  # IDM maximum acceleration [m/s^2]
    idm_b: jax.Array = 2.0  # IDM comfortable deceleration [m/s^2]
    idm_T: jax.Array = 1.2  # IDM safe time headway [s]
    idm_s0: jax.Array = 2.0  # IDM jam distance [m]
    idm_b_max: jax.Array = 8.0  # hard braking limit of the others [m/s^2]
    mobil_politeness: jax.Array = 0.3  # MOBIL p [-]
    mobil_threshold: jax.Array = 0.2  # MOBIL a_th [m/s^2]
    mobil_b_safe: jax.Array = 3.0  # MOBIL safe braking of the new follower [m/s^2]
    mobil_rate: jax.Array = 0.2  # probability per second that a driver considers a change [1/s]
    lane_change_time: jax.Array = 4.0  # duration of a lateral lane change of the others [s]
    coop_lo: jax.Array = 0.0  # cooperativeness, lower bound of the uniform draw [-]
    coop_hi: jax.Array = 1.0  # cooperativeness, upper bound [-]
    others_lat_accel: jax.Array = 2.0  # the others slow for bends to this |a_n| [m/s^2]
    # Ego at reset (random generator).
    ego_v_lo: jax.Array = 5.0  # initial ego speed, lower bound [m/s]
    ego_v_hi: jax.Array = 15.0  # initial ego speed, upper bound [m/s]
    min_spawn_gap: jax.Array = 12.0  # minimum centre distance between vehicles at reset [m]
    parked_prob: jax.Array = 0.0  # random reset: chance that a vehicle is parked [-]
    ped_prob: jax.Array = 0.0  # random reset: chance that a pedestrian slot is used [-]
    ped_speed: jax.Array = 1.2  # walking speed of pedestrians (section 4.1) [m/s]
    ped_cross_prob: jax.Array = 0.5  # random reset: chance that a used slot crosses the road [-]
    ped_dwell: jax.Array = 6.0  # a crossing pedestrian waits up to this long on a kerb [s]
    ego_length: jax.Array = 4.5  # ego body length [m]
    ego_half_width: jax.Array = 0.95  # ego half width, the paper's b (Table 2) [m]


def road_curvature(params: EnvParams, s: jax.Array) -> jax.Array:
    """Curvature of the road centreline at stations ``s`` [1/m] (linear in the table).

    The table ``params.road_kappa`` (K samples every ``road_ds`` metres) is periodic when it
    covers the ring (``K road_ds >= ring_length``), else held at its ends.
    """
    table = params.road_kappa
    k = table.shape[-1]
    u = jnp.asarray(s, jnp.float32) / params.road_ds
    periodic = k * params.road_ds >= params.ring_length * (1.0 - 1e-4)
    u = jnp.where(periodic, u - k * jnp.floor(u / k), jnp.clip(u, 0.0, k - 1.0))
    i0 = jnp.clip(jnp.floor(u).astype(jnp.int32), 0, k - 1)
    i1 = jnp.where(periodic, jnp.where(i0 + 1 >= k, 0, i0 + 1), jnp.minimum(i0 + 1, k - 1))
    f = u - i0
    kappa = table[i0] * (1.0 - f) + table[i1] * f
    return kappa * params.road_curvature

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

from jaxplan import params as table
from jaxplan.params import ROAD_SAMPLES

__all__ = [
    "Ego",
    "EnvParams",
    "HumanInput",
    "Pedestrians",
    "Vehicles",
    "lane_centres",
    "lane_valid",
    "lateral_velocity",
    "nearest_lane",
    "road_curvature",
    "wrap_ds",
]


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


# --- human in the loop (jaxplan.play, issue 37) ------------------------------------------------
@struct.dataclass
class HumanInput:
    """A person driving one of the other vehicles (:mod:`jaxplan.play`). Scalars (shape ``()``).

    A traced switch: with ``on`` False (:meth:`off`, every state's default) the step is the
    step without a person, bit for bit; with ``on`` True vehicle ``index`` takes ``accel`` and
    ``target_lane`` instead of its IDM acceleration and MOBIL decision
    (:func:`jaxplan.sim.traffic.human_override`); its lateral motion and integration are the
    others' (the cosine lane change, no rolling backwards). Planners never read it.
    """

    on: jax.Array  # bool: a person drives vehicle ``index``
    index: jax.Array  # int32 slot in ``Vehicles`` of the human car
    accel: jax.Array  # commanded acceleration over the next traffic update [m/s^2]
    target_lane: jax.Array  # int32 lane the person steers to (== its lane when keeping)

    @classmethod
    def off(cls) -> HumanInput:
        """No person: every vehicle on IDM + MOBIL."""
        return cls(
            on=jnp.zeros((), bool),
            index=jnp.zeros((), jnp.int32),
            accel=jnp.zeros((), jnp.float32),
            target_lane=jnp.zeros((), jnp.int32),
        )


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


def _param(name: str):
    """The dataclass field of ``name``: its default and row from :data:`jaxplan.params.TABLE`."""
    row = table.BY_NAME[name]
    if name == "road_kappa":  # a straight road: zero curvature everywhere
        return struct.field(
            default_factory=lambda: jnp.zeros((ROAD_SAMPLES,), jnp.float32),
            metadata={"param": row},
        )
    return struct.field(default=table.default(name), metadata={"param": row})


@struct.dataclass
class EnvParams:
    """Everything a sweep may vary, as (traced) scalars: a sweep is a ``vmap`` over params.

    Every field's default, unit, rule and config key is a row of :data:`jaxplan.params.TABLE`
    (the only place; ``dataclasses.fields(EnvParams)[k].metadata["param"]`` is the row). The
    defaults are the paper's values where it gives one (Tables 1-3, eqs. 8 and 22);
    ``docs/paper_notes.md`` says why the others are what they are. Fields, with units:
    """

    # Driving style and reference (eqs. 21, 24).
    lambda_e: jax.Array = _param("lambda_e")
    lambda_c: jax.Array = _param("lambda_c")
    v_ref: jax.Array = _param("v_ref")
    # Road.
    num_lanes: jax.Array = _param("num_lanes")  # lanes in use (<= EnvConfig.max_lanes)
    lane_width: jax.Array = _param("lane_width")
    ring_length: jax.Array = _param("ring_length")
    # Candidates (eq. 8).
    accel: jax.Array = _param("accel")
    decel: jax.Array = _param("decel")
    min_path_length: jax.Array = _param("min_path_length")
    # Safety and comfort (eqs. 22-25).
    reaction_time: jax.Array = _param("reaction_time")
    max_decel: jax.Array = _param("max_decel")
    stop_gap: jax.Array = _param("stop_gap")
    safety_floor: jax.Array = _param("safety_floor")
    collision_penalty: jax.Array = _param("collision_penalty")
    offroad_margin: jax.Array = _param("offroad_margin")
    comfort_normalise: jax.Array = _param("comfort_normalise")
    comfort_fixed_scale: jax.Array = _param("comfort_fixed_scale")
    comfort_lat_accel: jax.Array = _param("comfort_lat_accel")
    jump_weight: jax.Array = _param("jump_weight")
    max_lat_accel: jax.Array = _param("max_lat_accel")
    # Road curvature: kappa(s) sampled every road_ds metres from s = 0 (periodic when the table
    # covers the ring, else held at its last value); zeros: the straight ring of training.
    road_kappa: jax.Array = _param("road_kappa")  # (K,) [1/m]
    road_ds: jax.Array = _param("road_ds")
    road_curvature: jax.Array = _param("road_curvature")
    hard: jax.Array = _param("hard")
    # Other traffic (IDM, MOBIL).
    num_active: jax.Array = _param("num_active")  # vehicles in use (<= EnvConfig.max_vehicles)
    v_des_lo: jax.Array = _param("v_des_lo")
    v_des_hi: jax.Array = _param("v_des_hi")
    idm_a: jax.Array = _param("idm_a")
    idm_b: jax.Array = _param("idm_b")
    idm_T: jax.Array = _param("idm_T")
    idm_s0: jax.Array = _param("idm_s0")
    idm_b_max: jax.Array = _param("idm_b_max")
    mobil_politeness: jax.Array = _param("mobil_politeness")
    mobil_threshold: jax.Array = _param("mobil_threshold")
    mobil_b_safe: jax.Array = _param("mobil_b_safe")
    mobil_rate: jax.Array = _param("mobil_rate")
    lane_change_time: jax.Array = _param("lane_change_time")
    coop_lo: jax.Array = _param("coop_lo")
    coop_hi: jax.Array = _param("coop_hi")
    others_lat_accel: jax.Array = _param("others_lat_accel")
    # Ego and scene at reset (random generator).
    ego_v_lo: jax.Array = _param("ego_v_lo")
    ego_v_hi: jax.Array = _param("ego_v_hi")
    min_spawn_gap: jax.Array = _param("min_spawn_gap")
    parked_prob: jax.Array = _param("parked_prob")
    obstacle_prob: jax.Array = _param("obstacle_prob")
    ped_prob: jax.Array = _param("ped_prob")
    ped_speed: jax.Array = _param("ped_speed")
    ped_cross_prob: jax.Array = _param("ped_cross_prob")
    ped_dwell: jax.Array = _param("ped_dwell")
    walker_lane_prob: jax.Array = _param("walker_lane_prob")
    # Vehicle size: the ego's, and every other car's at a random reset.
    ego_length: jax.Array = _param("ego_length")
    ego_half_width: jax.Array = _param("ego_half_width")


EnvParams.__doc__ += "".join(f"\n    ``{p.name}``: {p.doc} [{p.unit}]" for p in table.TABLE)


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

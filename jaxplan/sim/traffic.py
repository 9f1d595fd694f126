"""Other traffic participants: IDM car following, MOBIL lane changes, pedestrians.

Everything here is written for one scenario (vehicle arrays of shape ``(N,)``) and is
``jax.vmap``-ed at the call site. Positions are in the road's Frenet frame (station ``s`` on a
ring of period ``EnvParams.ring_length``, lateral ``l`` positive to the left, lane 0 leftmost).

Modelling choices the paper leaves open (also listed in ``docs/paper_notes.md``):

* Lane occupancy is the paper's eq. 20 straddling rule: a body at lateral offset ``l`` with half
  width ``b`` occupies lane ``j`` iff ``|l - centre_j| < L / 2 + b``. A vehicle in the middle of a
  lane change therefore occupies two lanes: it follows leaders in both and is a leader in both.
* Ahead / behind on the ring is decided by :func:`~jaxplan.sim.types.wrap_ds`: an object more
  than half a ring ahead counts as behind. Objects level with a vehicle (wrapped difference 0)
  count as behind it (they are possible new followers, never leaders).
* The ego takes part as a leader (when it occupies one of a vehicle's lanes) and as a MOBIL new
  or old follower; its braking is judged with the IDM at desired speed ``params.v_ref``.
* Cooperative yielding blends towards ``min(a_without_ego, a_ego_as_leader)`` so that yielding
  never brakes less than the real leader requires.
* MOBIL uses the full politeness term (new and old follower). Lane changes are never aborted.
  A vehicle does not change into a lane the ego occupies or is changing into unless the gap
  stays at least the safe distance of eq. 22 (the ego, braking at d_m after t_r, can then
  always avoid it): the traffic respects the braking the ego can actually do. With
  ``params.hard = 1`` this rule is off (cut-ins for stress tests).
* Pedestrians are obstacles for the IDM like any other body: a pedestrian on the road occupies
  its lanes by eq. 20, and a crossing pedestrian also claims the lanes still ahead of it on its
  way to the far kerb, so traffic yields to it before it reaches their lane (off with ``hard``).
* In a bend the others' desired speed is capped at ``sqrt(others_lat_accel / |kappa|)`` over
  the next 40 m of road.
* The lateral motion of a lane change follows the cosine (half-sine lateral speed) profile of
  duration ``params.lane_change_time``, written as an autonomous law of the remaining offset so
  that no extra state is needed; the lateral speed is capped at ``v * tan(0.3 rad)`` so that a
  slow or standing vehicle does not slide sideways.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxplan import params as table
from jaxplan.sim.fastmath import atan2, materialise, ring_mod, rng_uniform, wrap_ds
from jaxplan.sim.types import (
    Ego,
    EnvParams,
    HumanInput,
    Pedestrians,
    Vehicles,
    lateral_velocity,
    nearest_lane,
    road_curvature,
)

_MIN_GAP = 0.1  # IDM gap floor [m]
_MIN_V_DES = 1e-3  # IDM desired-speed floor, guards v / v_des [m/s]
_YIELD_RANGE = 60.0  # a vehicle yields to a merging ego at most this far ahead of it [m]
_SNAP_TOL = 0.05  # a lane change ends when the CG is this close to the target centre [m]
_MAX_LAT_YAW = 0.3  # largest heading used for the lateral motion of a lane change [rad]
_LAT_KICK = 0.01  # progress floor of the lateral profile: makes a change start [-]
_NO_LANE = 2**20  # lower lane bound of a body that occupies no lane [-]


def idm(
    v: jax.Array,
    v_des: jax.Array,
    gap: jax.Array,
    v_lead: jax.Array,
    a_max: jax.Array,
    b: jax.Array,
    t_h: jax.Array,
    s0: jax.Array,
) -> jax.Array:
    """Intelligent Driver Model acceleration, elementwise, unclipped [m/s^2].

    ``a = a_max (1 - (v / v_des)^4 - (s* / gap)^2)`` with
    ``s* = s0 + max(0, v t_h + v (v - v_lead) / (2 sqrt(a_max b)))``; ``gap`` floored at 0.1 m,
    ``v_des`` at 1e-3 m/s. :func:`idm_accel` is the others' (the ``idm_*`` parameters).
    """
    v = jnp.asarray(v, jnp.float32)
    gap = jnp.maximum(jnp.asarray(gap, jnp.float32), _MIN_GAP)
    dyn = v * t_h + v * (v - v_lead) / (2.0 * jnp.sqrt(a_max * b))
    s_star = s0 + jnp.maximum(0.0, dyn)
    free = (v / jnp.maximum(v_des, _MIN_V_DES)) ** 4
    return a_max * (1.0 - free - (s_star / gap) ** 2)


def idm_accel(
    v: jax.Array, v_des: jax.Array, gap: jax.Array, v_lead: jax.Array, params: EnvParams
) -> jax.Array:
    """The others' Intelligent Driver Model acceleration (:func:`idm`), elementwise.

    Args:
        v: own speed [m/s], any shape.
        v_des: desired speed [m/s], broadcasts with ``v`` (floored at 1e-3).
        gap: bumper-to-bumper distance to the leader [m]; ``+inf`` (or a large number) when
            there is no leader. Floored at 0.1 m so that nothing divides by zero.
        v_lead: speed of the leader [m/s]; irrelevant when ``gap`` is infinite.
        params: ``idm_a``, ``idm_b``, ``idm_T``, ``idm_s0``, ``idm_b_max`` are used.

    Returns:
        Acceleration [m/s^2], the broadcast shape, clipped to ``[-idm_b_max, idm_a]``.
    """
    a = idm(v, v_des, gap, v_lead, params.idm_a, params.idm_b, params.idm_T, params.idm_s0)
    return jnp.clip(a, -params.idm_b_max, params.idm_a).astype(jnp.float32)


def safe_distance(v_follow: jax.Array, v_lead: jax.Array, params: EnvParams) -> jax.Array:
    """Eq. 22: ``v_f t_r + v_f^2 / (2 d_m) - v_l^2 / (2 d_m) + G``, at least ``G`` [m]."""
    d = (
        v_follow * params.reaction_time
        + (v_follow**2 - v_lead**2) / (2.0 * params.max_decel)
        + params.stop_gap
    )
    return jnp.maximum(d, params.stop_gap)


def safe_speed(gap: jax.Array, v_lead: jax.Array, params: EnvParams) -> jax.Array:
    """The largest follower speed whose safe distance (eq. 22) behind ``v_lead`` is <= ``gap``."""
    d_m, t_r = params.max_decel, params.reaction_time
    room = jnp.maximum(gap - params.stop_gap, 0.0) + v_lead**2 / (2.0 * d_m)
    return d_m * (jnp.sqrt(t_r**2 + 2.0 * room / d_m) - t_r)


def bend_speed(s: jax.Array, v_des: jax.Array, params: EnvParams) -> jax.Array:
    """Desired speed capped for the bend over the next 40 m: ``sqrt(a_lat / |kappa|)`` [m/s].

    ``a_lat``: the others' ``others_lat_accel``.
    """
    k = jnp.maximum(
        jnp.maximum(jnp.abs(road_curvature(params, s)), jnp.abs(road_curvature(params, s + 20.0))),
        jnp.abs(road_curvature(params, s + 40.0)),
    )
    cap = jnp.sqrt(params.others_lat_accel / jnp.maximum(k, 1e-6))
    return jnp.minimum(v_des, cap)


PED_CLAIM_AHEAD = 3.0  # a free walker crossing the road claims the lanes it reaches in this [s]


def _walker_unfolded(peds: Pedestrians, t) -> tuple[jax.Array, jax.Array, jax.Array]:
    """A free walker's lateral motion unfolded: ``(u_now, u_then, width)``.

    Between its turn-around points a free walker's ``l`` is a triangle wave of period
    ``2 (l_hi - l_lo)`` (:func:`pedestrians_step` reflects it at each bound); ``u`` is the
    distance walked from ``l_lo`` without the reflections, ``u_then = u_now + |vl| t``. The
    walker must start within its bounds (``validate.check_state`` refuses one outside them):
    :func:`pedestrians_step` walks one outside in a straight line.
    """
    width = jnp.maximum(peds.l_hi - peds.l_lo, 1e-6)
    vl = lateral_velocity(peds)
    # Walking towards l_lo is the second half of the period: unfold it there.
    u0 = jnp.where(vl < 0.0, 2.0 * width - (peds.l - peds.l_lo), peds.l - peds.l_lo)
    return u0, u0 + jnp.abs(vl) * t, width


def _fold(u: jax.Array, lo: jax.Array, width: jax.Array) -> jax.Array:
    m = jnp.mod(u, 2.0 * width)
    return lo + width - jnp.abs(m - width)


def walker_lateral_at(peds: Pedestrians, t) -> jax.Array:
    """Each pedestrian's lateral offset ``t`` seconds ahead at its present velocity [m].

    A free walker is reflected at ``l_lo`` / ``l_hi`` as :func:`pedestrians_step` moves it (a
    triangle wave, however many turns ``t`` holds); a crossing pedestrian stops at the far kerb;
    a waiting one stays.
    """
    u0, u1, width = _walker_unfolded(peds, t)
    # (One not walking across stays where it is, inside its bounds or not.)
    free = jnp.where(lateral_velocity(peds) == 0.0, peds.l, _fold(u1, peds.l_lo, width))
    ahead = jnp.clip(peds.l + lateral_velocity(peds) * t, peds.l_lo, peds.l_hi)
    return jnp.where(peds.crossing, ahead, free)


def walker_swept(peds: Pedestrians, t) -> tuple[jax.Array, jax.Array]:
    """``(lo, hi)``: the lateral interval each pedestrian's centre sweeps over the next ``t`` s.

    The end points now and after ``t``, widened to a turn-around point wherever the walk
    reaches it (a free walker turned back at ``l_lo`` has swept down to ``l_lo`` and back up).
    """
    u0, u1, width = _walker_unfolded(peds, t)
    l0, l1 = peds.l, walker_lateral_at(peds, t)
    lo, hi = jnp.minimum(l0, l1), jnp.maximum(l0, l1)
    # Fold points at u = k W: even k is l_lo, odd k is l_hi. Crossed: k in (k0, k1].
    k0, k1 = jnp.floor(u0 / width), jnp.floor(u1 / width)
    crossed = (k1 > k0) & ~peds.crossing
    both = (k1 - k0) >= 2.0
    k1_even = jnp.mod(k1, 2.0) == 0.0
    lo = jnp.where(crossed & (both | k1_even), peds.l_lo, lo)
    hi = jnp.where(crossed & (both | ~k1_even), peds.l_hi, hi)
    return lo, hi


CLEAR_MARGIN_S = 1.0  # a committed ego has cleared a walker this far beyond its disc [m]
CLEAR_MARGIN_T = 0.5  # ... and this long before the walker's claim reaches the ego's lanes [s]


def claim_horizon(peds: Pedestrians, ego: Ego, params: EnvParams) -> jax.Array:
    """How far ahead [s] each free walker's claim reaches as ``ego`` sees it, ``(M,)``.

    ``PED_CLAIM_AHEAD``, except for an ego that is *committed*: one that can no longer stop
    before the walker's disc (its bumper gap to the disc is below the stopping distance
    ``v t_r + v^2 / (2 d_m)`` of eq. 22, without the standstill gap) but that, at its present
    speed, has passed the disc by ``CLEAR_MARGIN_S`` within ``t_clear``. For it the claim
    reaches only ``t_clear + CLEAR_MARGIN_T`` ahead: the lanes the walker reaches after the ego
    has gone by are not in its way. Braking for them is what stops a committed ego inside the
    crossing, where the walker (who does not yield) walks into its side
    (docs/experiments/crossing_claim.md, "the
    crossing"). An ego that can still stop sees the whole claim and yields; one that cannot
    clear in time sees it too and brakes (the least bad choice left).

    Approximations, each inside the margins: ``t_clear`` uses the ego's speed, not its
    along-road part ``v cos(yaw)`` (-4.5% at the largest yaw, 0.3 rad), and a free walker has
    no along-road speed. ``t_clear`` divides by at least 0.1 m/s, so an ego standing still
    counts as committed only where the walker is already more than 6.1 m behind its bumper,
    behind its centre, where no front search looks.
    """
    half = 0.5 * params.ego_length
    gap = wrap_ds(peds.s - ego.s, params.ring_length) - half - peds.radius  # bumper to disc
    v = jnp.maximum(ego.v, 0.0)
    stop = v * params.reaction_time + v**2 / (2.0 * params.max_decel)
    t_clear = (gap + params.ego_length + 2.0 * peds.radius + CLEAR_MARGIN_S) / jnp.maximum(v, 0.1)
    committed = (gap < stop) & (t_clear > 0.0)
    return jnp.where(
        committed, jnp.minimum(PED_CLAIM_AHEAD, t_clear + CLEAR_MARGIN_T), PED_CLAIM_AHEAD
    )


def ped_lane_range(
    peds: Pedestrians, params: EnvParams, horizon: jax.Array | float = PED_CLAIM_AHEAD
) -> tuple[jax.Array, jax.Array]:
    """Lanes each pedestrian claims, ``(lo, hi)`` int32 (``lo > hi``: none).

    The lanes its disc occupies by eq. 20; a crossing pedestrian on its way also claims every
    lane between it and the far kerb (outside hard mode), so traffic yields before it arrives.
    A free walker moving across the road (no kerb waits: the curved scenario's scripted one)
    claims the lanes its disc sweeps over the next ``horizon`` seconds (``PED_CLAIM_AHEAD`` =
    3 s, 3.6 m at 1.2 m/s, turned back at ``l_lo`` / ``l_hi`` as it walks:
    :func:`walker_swept`), so the ego sees it coming rather than when it is already in the
    lane, and sees it coming back. ``horizon`` broadcasts against the pedestrians; the ego's
    view passes :func:`claim_horizon`.
    """
    vl = lateral_velocity(peds)
    sw_lo, sw_hi = walker_swept(peds, horizon)
    sweeping = ~peds.crossing & (vl != 0.0)
    mid = jnp.where(sweeping, 0.5 * (sw_lo + sw_hi), peds.l)
    half = jnp.where(sweeping, 0.5 * (sw_hi - sw_lo), 0.0) + peds.radius
    lo, hi = occupied_lane_range(mid, half, params)
    last = jnp.asarray(params.num_lanes - 1.0, jnp.float32).astype(jnp.int32)
    ahead = peds.crossing & peds.walking & (params.hard < 0.5)
    on_road = lo <= hi
    to_left = lateral_velocity(peds) > 0.0  # towards lane 0
    # A pedestrian still on the kerb side of the road edge claims from the first lane it meets.
    first = jnp.where(to_left, last, 0)
    lo_c = jnp.where(to_left, 0, jnp.where(on_road, lo, first))
    hi_c = jnp.where(to_left, jnp.where(on_road, hi, first), last)
    return jnp.where(ahead, lo_c, lo), jnp.where(ahead, hi_c, hi)


def crossing_clear(peds: Pedestrians, others: Vehicles, ego: Ego, params: EnvParams) -> jax.Array:
    """Whether each pedestrian may step off the kerb now (gap acceptance), ``(M,)`` bool.

    Every moving vehicle and the ego that has not passed the crossing must be able to stop
    before it comfortably: its bumper distance to the crossing is at least
    ``v t_r + v^2 / (2 b) + 2 m`` with ``b = idm_b`` (so IDM traffic and an ego braking at
    ``d_e`` stop in time). In hard mode the pedestrians jaywalk: always True.
    """
    s = jnp.concatenate([others.s, jnp.reshape(ego.s, (1,))])
    v = jnp.concatenate([jnp.where(others.parked, 0.0, others.v), jnp.reshape(ego.v, (1,))])
    half = 0.5 * jnp.concatenate([others.length, jnp.reshape(params.ego_length, (1,))])
    moving = jnp.concatenate([others.active & ~others.parked, jnp.ones((1,), bool)])
    d = wrap_ds(peds.s[:, None] - s[None, :], params.ring_length) - half[None, :]
    d = d - peds.radius[:, None]
    need = v * params.reaction_time + v**2 / (2.0 * params.idm_b) + 2.0
    passed = d < -2.0 * half[None, :] - 1.0
    ok = ~moving[None, :] | passed | (d >= need[None, :])
    return jnp.all(ok, axis=1) | (params.hard > 0.5)


def occupied_lanes(
    l: jax.Array, half_width: jax.Array, params: EnvParams, max_lanes: int
) -> jax.Array:
    """Lanes a body occupies by the paper's eq. 20 straddling rule.

    A body with lateral offset ``l`` and half width ``b`` occupies lane ``j`` iff
    ``|l - centre_j| < L / 2 + b`` (``L`` the lane width) and lane ``j`` exists.

    Args:
        l: lateral offset of the body's CG [m], shape ``(...)``.
        half_width: half body width ``b`` [m], broadcasts with ``l``.
        params: ``num_lanes`` and ``lane_width`` are used.
        max_lanes: static number of lane slots.

    Returns:
        ``(..., max_lanes)`` bool; slots ``>= params.num_lanes`` are always False.
    """
    l = jnp.asarray(l, jnp.float32)
    half_width = jnp.asarray(half_width, jnp.float32)
    k = jnp.arange(max_lanes, dtype=jnp.float32)
    return _occupies(l[..., None], half_width[..., None], k, params)


def occupied_lane_range(
    l: jax.Array, half_width: jax.Array, params: EnvParams
) -> tuple[jax.Array, jax.Array]:
    """The occupied lanes of :func:`occupied_lanes` as an index interval, without ``max_lanes``.

    Occupied lanes are always contiguous, so they are ``lo, lo + 1, ..., hi``. Valid for bodies
    narrower than three lane widths (``b < 1.5 L``).

    Args:
        l: lateral offset of the CG [m], shape ``(...)``.
        half_width: half body width [m], broadcasts with ``l``.
        params: ``num_lanes`` and ``lane_width`` are used.

    Returns:
        ``(lo, hi)`` int32 of the broadcast shape; ``lo > hi`` when the body occupies no lane.
    """
    l = jnp.asarray(l, jnp.float32)
    half_width = jnp.asarray(half_width, jnp.float32)
    j0 = jnp.round(0.5 * (params.num_lanes - 1.0) - l / params.lane_width)
    k = j0[..., None] + jnp.arange(-2.0, 3.0, dtype=jnp.float32)  # candidates around nearest
    occ = _occupies(l[..., None], half_width[..., None], k, params)
    lo = jnp.min(jnp.where(occ, k, _NO_LANE), axis=-1)
    hi = jnp.max(jnp.where(occ, k, -1.0), axis=-1)
    return lo.astype(jnp.int32), hi.astype(jnp.int32)


def _occupies(l: jax.Array, b: jax.Array, k: jax.Array, params: EnvParams) -> jax.Array:
    """Eq. 20 for lane indices ``k`` (float, integer valued); shared by both public forms."""
    centre = (0.5 * (params.num_lanes - 1.0) - k) * params.lane_width  # as lane_centres
    exists = (k >= 0) & (k < params.num_lanes)
    return (jnp.abs(l - centre) < 0.5 * params.lane_width + b) & exists


def _lane_centre(lane: jax.Array, params: EnvParams) -> jax.Array:
    """Centre offset of integer lane indices [m] (same formula as ``lane_centres``)."""
    return (0.5 * (params.num_lanes - 1.0) - lane.astype(jnp.float32)) * params.lane_width


class _Bodies(NamedTuple):
    """Other vehicles, the ego (index N) and the pedestrians (N + 1 ...), ``(N + 1 + M,)``."""

    s: jax.Array  # station [m]
    v: jax.Array  # speed it is followed with [m/s] (0 for parked vehicles)
    v_des: jax.Array  # IDM desired speed [m/s] (params.v_ref for the ego)
    length: jax.Array  # body length [m]
    lo: jax.Array  # int32 lowest occupied lane
    hi: jax.Array  # int32 highest occupied lane
    present: jax.Array  # bool: can be a leader / follower
    reacts: jax.Array  # bool: accelerates (False for parked vehicles and pedestrians)
    is_ego: jax.Array  # bool: the ego


class _Nearest(NamedTuple):
    """Nearest body of one search for each of the N vehicles and its properties, ``(N,)``.

    When there is none, ``d`` is inf and the properties are body 0's (as after an ``argmin``
    over all-inf distances); with an infinite gap they do not affect the IDM.
    """

    d: jax.Array  # centre distance ahead (> 0) or behind (>= 0) [m], inf when none
    v: jax.Array  # its _Bodies.v [m/s]
    v_des: jax.Array  # its IDM desired speed [m/s]
    length: jax.Array  # its length [m]
    reacts: jax.Array  # bool: it accelerates
    is_ego: jax.Array  # bool: it is the ego


def _nearest_bodies(s: jax.Array, bodies: _Bodies, ring_length: jax.Array, searches: dict) -> dict:
    """Nearest leader / follower of every vehicle for several lane queries at once.

    Search ``name: (q_lo, q_hi, ahead)`` finds, for each vehicle ``k`` (body ``k``), the nearest
    other present body occupying any lane in ``[q_lo[k], q_hi[k]]`` that is ahead of it
    (``wrap_ds > 0``) or, with ``ahead=False``, behind or level with it (``wrap_ds <= 0``). Ties
    go to the lower body index, as ``argmin`` would.

    Written for XLA's CPU backend, where the ``(N, N + 1)`` argmin reductions and gathers this
    replaces were most of the cost of a decision: the N + 1 bodies are visited in unrolled
    loops, so that everything is elementwise on ``(N,)`` arrays, and each result is a chain
    with one running value (XLA fuses such a chain into one vectorised loop; a chain carrying
    several values is recomputed once per value). The wrapped station differences are
    computed once for all searches; then per search the smallest distance, the first body
    index attaining it and that body's properties.

    Args:
        s: stations of the N querying vehicles [m], ``(N,)``.
        bodies: all bodies, ``(N + 1,)``.
        ring_length: ring period [m].
        searches: ``name -> (q_lo, q_hi, ahead)`` with int32 ``(N,)`` lane bounds and a static
            bool.

    Returns:
        ``name -> _Nearest``.
    """
    n, n_bodies = s.shape[0], bodies.s.shape[0]
    me = jnp.arange(n)
    cols = materialise(
        [
            (wrap_ds(bodies.s[j] - s, ring_length), bodies.present[j] & (me != j))
            for j in range(n_bodies)
        ]
    )

    def dist(j, q_lo, q_hi, ahead):
        ds, ok = cols[j]
        ok = ok & (ds > 0.0 if ahead else ds <= 0.0) & (bodies.lo[j] <= q_hi)
        ok = ok & (q_lo <= bodies.hi[j])
        return jnp.where(ok, ds if ahead else -ds, jnp.inf)

    d_min = {}
    for name, (q_lo, q_hi, ahead) in searches.items():
        d = dist(0, q_lo, q_hi, ahead)
        for j in range(1, n_bodies):
            d = jnp.minimum(d, dist(j, q_lo, q_hi, ahead))
        d_min[name] = d
    d_min = materialise(d_min)
    idx = {}
    for name, (q_lo, q_hi, ahead) in searches.items():
        i = jnp.zeros((n,), jnp.int32)  # also when there is none (all distances inf)
        for j in range(n_bodies - 1, -1, -1):
            i = jnp.where(dist(j, q_lo, q_hi, ahead) == d_min[name], j, i)
        idx[name] = i
    idx = materialise(idx)

    def pick(i, field):
        return field[i]

    return {
        name: _Nearest(
            d=d_min[name],
            v=pick(idx[name], bodies.v),
            v_des=pick(idx[name], bodies.v_des),
            length=pick(idx[name], bodies.length),
            reacts=pick(idx[name], bodies.reacts),
            is_ego=pick(idx[name], bodies.is_ego),
        )
        for name in searches
    }


def _idm_behind(v, v_des, length, d, lead_v, lead_length, params):
    """IDM acceleration at centre distance ``d`` (inf: free road) behind a body."""
    return idm_accel(v, v_des, d - 0.5 * (length + lead_length), lead_v, params)


class Occupancy(NamedTuple):
    """Lanes the other vehicles and the ego occupy by eq. 20, as index intervals (int32)."""

    lo: jax.Array  # (N,) lowest lane each vehicle occupies
    hi: jax.Array  # (N,) highest (lo > hi: none)
    ego_lo: jax.Array  # () lowest lane the ego occupies
    ego_hi: jax.Array  # () highest


def occupancy(others: Vehicles, ego: Ego, params: EnvParams) -> Occupancy:
    """The eq. 20 lane intervals of the others and of the ego (:func:`occupied_lane_range`)."""
    lo, hi = occupied_lane_range(others.l, others.half_width, params)
    ego_lo, ego_hi = occupied_lane_range(ego.l, params.ego_half_width, params)
    return Occupancy(lo, hi, ego_lo, ego_hi)


def traffic_bodies(
    others: Vehicles,
    ego: Ego,
    occ: Occupancy,
    params: EnvParams,
    peds: Pedestrians | None = None,
) -> _Bodies:
    """Everything a vehicle may follow or be followed by: the others (parked ones at speed 0),
    the ego (index N, IDM desired speed ``v_ref``) and the pedestrians (N + 1 ...), each in the
    lanes it occupies or claims (eq. 20; a pedestrian's claim is :func:`ped_lane_range`), with
    lengths along the road (a pedestrian is a disc, ``2 r`` long). ``(N + 1 + M,)``."""
    f32 = jnp.float32
    n = others.s.shape[0]
    if peds is None:
        peds = Pedestrians.free(*(jnp.zeros((0,), f32) for _ in range(7)), jnp.zeros((0,), bool))
    p_lo, p_hi = ped_lane_range(peds, params)

    def cat(x, x_ego, x_ped):
        parts = [
            jnp.asarray(x),
            jnp.reshape(jnp.asarray(x_ego, x.dtype), (1,)),
            jnp.asarray(x_ped, x.dtype),
        ]
        return jnp.concatenate(parts)

    m = peds.s.shape[0]
    v = others.v.astype(f32)
    return _Bodies(
        s=cat(others.s.astype(f32), ego.s, ring_mod(peds.s, params.ring_length)),
        v=cat(jnp.where(others.parked, 0.0, v), ego.v, peds.vs),
        v_des=cat(others.v_des.astype(f32), params.v_ref, jnp.zeros((m,), f32)),
        length=cat(others.length.astype(f32), params.ego_length, 2.0 * peds.radius),
        lo=cat(occ.lo, occ.ego_lo, p_lo),
        hi=cat(occ.hi, occ.ego_hi, p_hi),
        present=cat(others.active, True, peds.active & (p_lo <= p_hi)),
        reacts=cat(~others.parked, True, jnp.zeros((m,), bool)),
        is_ego=cat(jnp.zeros((n,), bool), True, jnp.zeros((m,), bool)),
    )


def leaders(others: Vehicles, bodies: _Bodies, occ: Occupancy, params: EnvParams) -> dict:
    """The nearest bodies each vehicle's IDM and MOBIL read (:func:`_nearest_bodies`).

    ``"own"``: the leader over every lane the vehicle occupies (its IDM); ``"cur_lead"`` /
    ``"cur_foll"``: leader and follower in the lane its CG is in; ``"left_*"`` / ``"right_*"``:
    the same in the lane to its left (index - 1) and right (+ 1), MOBIL's candidates.

    Returns:
        ``name -> _Nearest``, each field ``(N,)``.
    """
    lane = others.lane
    return _nearest_bodies(
        others.s,
        bodies,
        params.ring_length,
        {
            "own": (occ.lo, occ.hi, True),  # longitudinal: leader over all occupied lanes
            "cur_lead": (lane, lane, True),  # MOBIL: the lane the CG is in and its neighbours
            "cur_foll": (lane, lane, False),
            "left_lead": (lane - 1, lane - 1, True),
            "left_foll": (lane - 1, lane - 1, False),
            "right_lead": (lane + 1, lane + 1, True),
            "right_foll": (lane + 1, lane + 1, False),
        },
    )


def _desired_speed(others: Vehicles, params: EnvParams) -> jax.Array:
    """The others' IDM desired speed, capped for the bend ahead (:func:`bend_speed`) [m/s]."""
    return bend_speed(others.s, others.v_des.astype(jnp.float32), params)


def _behind(others: Vehicles, lead: _Nearest, params: EnvParams) -> jax.Array:
    """Each vehicle's IDM acceleration behind ``lead`` (free road where there is none)."""
    v = others.v.astype(jnp.float32)
    v_des = _desired_speed(others, params)
    return _idm_behind(v, v_des, others.length, lead.d, lead.v, lead.length, params)


def idm_step(
    others: Vehicles, ego: Ego, own: _Nearest, occ: Occupancy, params: EnvParams
) -> jax.Array:
    """The others' longitudinal accelerations, ``(N,)`` [m/s^2]: IDM and cooperative yielding.

    IDM (:func:`idm_accel`) behind ``own``, the nearest body ahead in any lane the vehicle
    occupies (:func:`leaders`), towards its desired speed capped for the bend ahead.
    Cooperative yielding: when ``ego.target_lane`` is a lane vehicle ``k`` occupies, the ego does
    not occupy that lane yet and is ahead of ``k`` by at most 60 m (centre distance), ``k`` uses
    ``a = (1 - coop_k) a_without_ego + coop_k min(a_without_ego, a_ego_as_leader)``.
    """
    v = others.v.astype(jnp.float32)
    v_des = _desired_speed(others, params)
    a_own = _behind(others, own, params)
    ego_ahead = wrap_ds(ego.s - others.s, params.ring_length)
    tgt = ego.target_lane
    yields = (
        (occ.lo <= tgt)
        & (tgt <= occ.hi)
        & (ego_ahead > 0.0)
        & (ego_ahead <= _YIELD_RANGE)
        & ~((occ.ego_lo <= tgt) & (tgt <= occ.ego_hi))
    )
    a_ego = idm_accel(
        v, v_des, ego_ahead - 0.5 * (others.length + params.ego_length), ego.v, params
    )
    a_yield = (1.0 - others.coop) * a_own + others.coop * jnp.minimum(a_own, a_ego)
    return jnp.where(yields, a_yield, a_own)


def _respects_ego(others: Vehicles, ego: Ego, occ: Occupancy, params: EnvParams):
    """``lane -> (N,) bool``: a change into ``lane`` leaves the ego the safe distance of eq. 22.

    A lane the ego occupies or is changing into is allowed only where the bumper gap between
    the vehicle and the ego is at least eq. 22's safe distance for whichever follows (always in
    hard mode).
    """
    v = others.v.astype(jnp.float32)
    ego_d = wrap_ds(others.s - ego.s, params.ring_length)  # > 0: the vehicle is ahead of the ego
    ego_gap = jnp.abs(ego_d) - 0.5 * (others.length + params.ego_length)
    need = jnp.where(
        ego_d > 0.0,
        safe_distance(ego.v, v, params),  # the ego would follow the vehicle
        safe_distance(v, ego.v, params),  # the vehicle would follow the ego
    )
    ego_far = (ego_gap >= need) | (params.hard > 0.5)

    def respects(t):
        in_ego_lane = ((occ.ego_lo <= t) & (t <= occ.ego_hi)) | (t == ego.target_lane)
        return ~in_ego_lane | ego_far

    return respects


def mobil_step(
    key: jax.Array,
    others: Vehicles,
    ego: Ego,
    near: dict,
    bodies: _Bodies,
    occ: Occupancy,
    params: EnvParams,
    dt: float,
) -> jax.Array:
    """The others' target lanes after MOBIL's lane-change decisions, ``(N,)`` int32.

    A vehicle that is not changing lanes (its target is its lane and it is centred in it)
    considers a change with probability ``mobil_rate * dt``. MOBIL: a neighbour lane qualifies
    if ``a_new_self - a_old_self + p (a_nf' - a_nf + a_of' - a_of) > a_th`` (nf: new follower,
    of: old follower, primes after the change, ``p = mobil_politeness``, ``a_th =
    mobil_threshold``), the new follower brakes no harder than ``mobil_b_safe`` (``a_nf' >=
    -b_safe``), both new bumper gaps are positive and the change respects the ego
    (:func:`_respects_ego`). Parked followers do not count in the incentive (they never
    accelerate); the ego counts as a follower with IDM desired speed ``v_ref``. If both
    neighbours qualify, the larger incentive wins (left on a tie).

    Args:
        key: PRNG key of the considerations.
        near: :func:`leaders`; bodies: :func:`traffic_bodies`; occ: :func:`occupancy`.
        dt: the update's time step [s].
    """
    n = others.s.shape[0]
    lane = others.lane
    moves = others.active & ~others.parked
    centred = jnp.abs(others.l - _lane_centre(others.target_lane, params)) < _SNAP_TOL
    keeping = (others.target_lane == lane) & centred
    consider = rng_uniform(key, (n,)) < params.mobil_rate * dt
    can_change = moves & keeping & consider

    # A follower's IDM behind the vehicle itself and behind the vehicle's leader.
    v_self = bodies.v[:n]

    def follower_change(foll: _Nearest, lead: _Nearest):
        behind_self = _idm_behind(
            foll.v, foll.v_des, foll.length, foll.d, v_self, others.length, params
        )
        behind_lead = _idm_behind(
            foll.v, foll.v_des, foll.length, foll.d + lead.d, lead.v, lead.length, params
        )
        return behind_self, behind_lead

    cur_lead, cur_foll = near["cur_lead"], near["cur_foll"]
    a_old_self = _behind(others, cur_lead, params)
    o_reacts = jnp.isfinite(cur_foll.d) & cur_foll.reacts
    a_of, a_of_new = follower_change(cur_foll, cur_lead)
    d_old_follower = jnp.where(o_reacts, a_of_new - a_of, 0.0)
    respects_ego = _respects_ego(others, ego, occ, params)

    def mobil(t, new_lead: _Nearest, new_foll: _Nearest):
        a_new_self = _behind(others, new_lead, params)
        f_reacts = jnp.isfinite(new_foll.d) & new_foll.reacts
        a_nf_new, a_nf = follower_change(new_foll, new_lead)
        d_new_follower = jnp.where(f_reacts, a_nf_new - a_nf, 0.0)
        # Hard mode cuts in front of the ego whatever braking it would need.
        cut_in = new_foll.is_ego & (params.hard > 0.5)
        safe = ~f_reacts | (a_nf_new >= -params.mobil_b_safe) | cut_in
        gap_lead = new_lead.d - 0.5 * (others.length + new_lead.length)
        gap_foll = new_foll.d - 0.5 * (others.length + new_foll.length)
        clear = (gap_lead > 0.0) & (gap_foll > 0.0)
        incentive = (
            a_new_self - a_old_self + params.mobil_politeness * (d_new_follower + d_old_follower)
        )
        exists = (t >= 0) & (t < params.num_lanes)
        ok = exists & safe & clear & (incentive > params.mobil_threshold) & respects_ego(t)
        return ok, incentive

    ok_left, inc_left = mobil(lane - 1, near["left_lead"], near["left_foll"])
    ok_right, inc_right = mobil(lane + 1, near["right_lead"], near["right_foll"])
    go_left = can_change & ok_left & (~ok_right | (inc_left >= inc_right))
    go_right = can_change & ok_right & ~go_left
    target = jnp.where(go_left, lane - 1, jnp.where(go_right, lane + 1, others.target_lane))
    return target.astype(jnp.int32)


def integrate(
    others: Vehicles, accel: jax.Array, target: jax.Array, params: EnvParams, dt: float
) -> Vehicles:
    """The vehicles after ``dt`` seconds at accelerations ``accel`` towards lanes ``target``.

    Lateral: ``l`` moves towards the target centre with the cosine profile of duration
    ``T = lane_change_time``: lateral speed ``(pi L / T) sqrt(x (1 - x))`` at progress
    ``x = 1 - |l_target - l| / L`` (floored at 0.01 so it starts; this autonomous law traces
    ``l(t) = L (1 - cos(pi t / T)) / 2``), capped at ``v tan(0.3)``; ``yaw = atan2(l_dot, v)``.
    Within 0.05 m of the target centre ``l`` snaps to it, ``yaw = 0`` and the change ends.
    Longitudinal, without rolling backwards: ``v' = max(v + a dt, 0)``, ``s' = mod(s + max(0,
    v dt + a dt^2 / 2) cos(yaw'), ring_length)``. Parked and inactive vehicles do not move.

    Args:
        others: the vehicles, ``(N,)``; accel: ``(N,)`` [m/s^2]; target: ``(N,)`` int32 lanes.
        params: ``lane_width``, ``lane_change_time``, ``num_lanes``, ``ring_length``.
        dt: time step [s].
    """
    f32 = jnp.float32
    moves = others.active & ~others.parked
    v = others.v.astype(f32)
    c_tgt = _lane_centre(target, params)
    err = c_tgt - others.l
    progress = jnp.clip(1.0 - jnp.abs(err) / params.lane_width, _LAT_KICK, 1.0)
    lat_speed = (
        jnp.pi * params.lane_width / params.lane_change_time * jnp.sqrt(progress * (1.0 - progress))
    )
    lat_speed = jnp.minimum(lat_speed, v * jnp.tan(_MAX_LAT_YAW))
    step_l = jnp.sign(err) * jnp.minimum(lat_speed * dt, jnp.abs(err))
    l_new = others.l + step_l
    lat_v = step_l / dt
    yaw_new = atan2(lat_v, v)
    # cos(atan2(lat_v, v)) for v >= 0, without the trigonometry.
    hyp = jnp.sqrt(v * v + lat_v * lat_v)
    cos_new = jnp.where(hyp > 0.0, v / jnp.where(hyp > 0.0, hyp, 1.0), 1.0)
    done = jnp.abs(c_tgt - l_new) < _SNAP_TOL
    l_new = jnp.where(done, c_tgt, l_new)
    yaw_new = jnp.where(done, 0.0, yaw_new)
    cos_new = jnp.where(done, 1.0, cos_new)

    v_new = jnp.maximum(v + accel * dt, 0.0)
    ds = jnp.maximum(0.0, v * dt + 0.5 * accel * dt**2) * cos_new
    s_new = ring_mod(others.s + ds, params.ring_length)

    return others.replace(
        s=jnp.where(moves, s_new, others.s).astype(f32),
        l=jnp.where(moves, l_new, others.l).astype(f32),
        v=jnp.where(moves, v_new, others.v).astype(f32),
        yaw=jnp.where(moves, yaw_new, others.yaw).astype(f32),
        lane=jnp.where(
            moves, nearest_lane(l_new, params.num_lanes, params.lane_width), others.lane
        ).astype(jnp.int32),
        target_lane=jnp.where(moves, target, others.target_lane).astype(jnp.int32),
    )


def traffic_step(
    key: jax.Array,
    others: Vehicles,
    ego: Ego,
    params: EnvParams,
    dt: float,
    peds: Pedestrians | None = None,
    human: HumanInput | None = None,
) -> Vehicles:
    """Advances the other vehicles by ``dt`` seconds: IDM + MOBIL + cooperative yielding.

    In named steps: the bodies in the lanes they occupy (:func:`occupancy`,
    :func:`traffic_bodies`; the pedestrians are obstacles in the lanes they claim), the nearest
    of them (:func:`leaders`), the accelerations (:func:`idm_step`), the lane changes
    (:func:`mobil_step`) and the motion (:func:`integrate`). A vehicle driven from outside
    (a human car) replaces its acceleration and target lane between the last two.

    Args:
        key: PRNG key for the lane-change considerations.
        others: the other vehicles, shapes ``(N,)``.
        ego: the ego (scalars); it is not moved here.
        params: scenario parameters.
        dt: time step [s].
        peds: pedestrians (obstacles in the lanes they claim, :func:`ped_lane_range`).
        human: a person driving one vehicle (:func:`human_override`); None or off: nobody.

    Returns:
        The vehicles after ``dt``.
    """
    occ = occupancy(others, ego, params)
    bodies = traffic_bodies(others, ego, occ, params, peds)
    near = leaders(others, bodies, occ, params)
    accel = idm_step(others, ego, near["own"], occ, params)
    target = mobil_step(key, others, ego, near, bodies, occ, params, dt)
    # Stored once: every field of the result depends on the target lane or the acceleration,
    # and XLA's CPU fusion would otherwise evaluate the IDM and MOBIL chains behind them once
    # per field (docs/experiments/perf_history.md, "Issue 10, 2026-12-17 morning").
    target, accel = materialise((target, accel))
    # --- human in the loop (jaxplan.play, issue 37): the human car's input replaces its IDM
    # acceleration and MOBIL decision; lateral motion and integration are everyone's.
    if human is not None:
        accel, target = human_override(accel, target, human, params)
    return integrate(others, accel, target, params, dt)


def human_override(
    accel: jax.Array, target: jax.Array, human: HumanInput, params: EnvParams
) -> tuple[jax.Array, jax.Array]:
    """``(accel, target_lane)`` with the human car's replaced by the person's input.

    Args:
        accel: the others' accelerations from IDM and yielding, ``(N,)`` [m/s^2].
        target: their target lanes after MOBIL, ``(N,)`` int32.
        human: the person's input (``human.on`` False: both returned unchanged, bit for bit).
        params: ``num_lanes`` (the commanded lane is clipped to the road).

    Returns:
        ``(accel, target)``, shapes ``(N,)``.
    """
    me = human.on & (jnp.arange(accel.shape[0]) == human.index)
    lane = jnp.clip(human.target_lane, 0, params.num_lanes - 1).astype(jnp.int32)
    return jnp.where(me, human.accel, accel), jnp.where(me, lane, target)


def pedestrians_step(
    peds: Pedestrians, dt: float, clear: jax.Array | None = None, params: EnvParams | None = None
) -> Pedestrians:
    """Moves the pedestrians by ``dt`` seconds.

    Free walkers (``crossing`` False) move at constant velocity: ``s += vs dt``, ``l += vl dt``;
    one that would pass ``l_hi`` moving left (or ``l_lo`` moving right) is reflected at that bound
    and its lateral velocity reverses. A crossing pedestrian waiting on a kerb counts its wait
    down and steps off when the wait is over and ``clear`` (:func:`crossing_clear`) says so; on
    the road it walks at ``vl`` until it reaches the far kerb, where it stops, turns round and
    waits ``params.ped_dwell`` seconds. The station is not wrapped; consumers take station
    differences with ``wrap_ds``. Inactive pedestrians do not move.

    Args:
        peds: pedestrians, shapes ``(M,)``.
        dt: time step [s].
        clear: ``(M,)`` bool gap acceptance (None: always clear).
        params: for ``ped_dwell`` (None: its default).

    Returns:
        The pedestrians after ``dt``.
    """
    dwell = table.default("ped_dwell") if params is None else params.ped_dwell
    clear = jnp.ones(peds.s.shape, bool) if clear is None else clear
    start = peds.crossing & ~peds.walking & (peds.wait <= dt) & clear
    walking = peds.walking | start
    vl = jnp.where(walking, peds.vl, 0.0)
    s_new = peds.s + peds.vs * dt
    l_new = peds.l + vl * dt
    over = (l_new > peds.l_hi) & (vl > 0.0)
    under = (l_new < peds.l_lo) & (vl < 0.0)
    arrive = peds.crossing & (over | under)
    bounce_hi = over & (peds.l <= peds.l_hi) & ~peds.crossing
    bounce_lo = under & (peds.l >= peds.l_lo) & ~peds.crossing
    l_new = jnp.where(bounce_hi, 2.0 * peds.l_hi - l_new, l_new)
    l_new = jnp.where(bounce_lo, 2.0 * peds.l_lo - l_new, l_new)
    l_new = jnp.where(arrive, jnp.where(over, peds.l_hi, peds.l_lo), l_new)
    vl_new = jnp.where(over | under, -peds.vl, peds.vl)
    wait = jnp.where(arrive, dwell, jnp.maximum(peds.wait - dt, 0.0))
    walking = walking & ~arrive
    act = peds.active
    return peds.replace(
        s=jnp.where(act, s_new, peds.s),
        l=jnp.where(act, l_new, peds.l),
        vl=jnp.where(act, vl_new, peds.vl),
        walking=jnp.where(act, walking, peds.walking),
        wait=jnp.where(act, wait, peds.wait),
    )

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
* The lateral motion of a lane change follows the cosine (half-sine lateral speed) profile of
  duration ``params.lane_change_time``, written as an autonomous law of the remaining offset so
  that no extra state is needed; the lateral speed is capped at ``v * tan(0.3 rad)`` so that a
  slow or standing vehicle does not slide sideways.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from jaxplan.sim.types import Ego, EnvParams, Pedestrians, Vehicles, nearest_lane, wrap_ds

_MIN_GAP = 0.1  # IDM gap floor [m]
_MIN_V_DES = 1e-3  # IDM desired-speed floor, guards v / v_des [m/s]
_YIELD_RANGE = 60.0  # a vehicle yields to a merging ego at most this far ahead of it [m]
_SNAP_TOL = 0.05  # a lane change ends when the CG is this close to the target centre [m]
_MAX_LAT_YAW = 0.3  # largest heading used for the lateral motion of a lane change [rad]
_LAT_KICK = 0.01  # progress floor of the lateral profile: makes a change start [-]
_NO_LANE = 2**20  # lower lane bound of a body that occupies no lane [-]


def idm_accel(
    v: jax.Array, v_des: jax.Array, gap: jax.Array, v_lead: jax.Array, params: EnvParams
) -> jax.Array:
    """Intelligent Driver Model acceleration, elementwise.

    ``a = a_max (1 - (v / v_des)^4 - (s* / gap)^2)`` with
    ``s* = s0 + max(0, v T + v (v - v_lead) / (2 sqrt(a_max b)))``.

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
    v = jnp.asarray(v, jnp.float32)
    gap = jnp.maximum(jnp.asarray(gap, jnp.float32), _MIN_GAP)
    dyn = v * params.idm_T + v * (v - v_lead) / (2.0 * jnp.sqrt(params.idm_a * params.idm_b))
    s_star = params.idm_s0 + jnp.maximum(0.0, dyn)
    free = (v / jnp.maximum(v_des, _MIN_V_DES)) ** 4
    a = params.idm_a * (1.0 - free - (s_star / gap) ** 2)
    return jnp.clip(a, -params.idm_b_max, params.idm_a).astype(jnp.float32)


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
    """Other vehicles plus the ego (last index), shapes ``(N + 1,)``."""

    s: jax.Array  # station [m]
    v: jax.Array  # speed it is followed with [m/s] (0 for parked vehicles)
    v_des: jax.Array  # IDM desired speed [m/s] (params.v_ref for the ego)
    length: jax.Array  # body length [m]
    lo: jax.Array  # int32 lowest occupied lane
    hi: jax.Array  # int32 highest occupied lane
    present: jax.Array  # bool: can be a leader / follower
    reacts: jax.Array  # bool: accelerates (False for parked vehicles)


class _Neighbours(NamedTuple):
    """Nearest leader and follower of each queried vehicle, shapes ``(N,)``."""

    lead: jax.Array  # int32 index into _Bodies (meaningless when d_lead is inf)
    d_lead: jax.Array  # centre distance ahead [m], > 0, inf when none
    foll: jax.Array  # int32 index into _Bodies
    d_foll: jax.Array  # centre distance behind [m], >= 0, inf when none


def _neighbours(
    s: jax.Array, q_lo: jax.Array, q_hi: jax.Array, bodies: _Bodies, ring_length: jax.Array
) -> _Neighbours:
    """Nearest leader / follower of vehicles ``k`` among bodies occupying any lane in [q_lo, q_hi].

    Args:
        s: stations of the N querying vehicles [m], ``(N,)``; vehicle ``k`` is body ``k``.
        q_lo: int32 lowest lane of the query interval, ``(N,)``.
        q_hi: int32 highest lane of the query interval, ``(N,)``.
        bodies: all bodies, ``(N + 1,)``.
        ring_length: ring period [m].
    """
    n = s.shape[0]
    ds = wrap_ds(bodies.s[None, :] - s[:, None], ring_length)  # (N, N + 1)
    shares = (bodies.lo[None, :] <= q_hi[:, None]) & (q_lo[:, None] <= bodies.hi[None, :])
    not_self = jnp.arange(n + 1)[None, :] != jnp.arange(n)[:, None]
    cand = shares & bodies.present[None, :] & not_self
    d_ahead = jnp.where(cand & (ds > 0.0), ds, jnp.inf)
    d_behind = jnp.where(cand & (ds <= 0.0), -ds, jnp.inf)
    return _Neighbours(
        lead=jnp.argmin(d_ahead, axis=1).astype(jnp.int32),
        d_lead=jnp.min(d_ahead, axis=1),
        foll=jnp.argmin(d_behind, axis=1).astype(jnp.int32),
        d_foll=jnp.min(d_behind, axis=1),
    )


def _follow_accel(
    v: jax.Array, v_des: jax.Array, length: jax.Array, d: jax.Array, lead: jax.Array,
    bodies: _Bodies, params: EnvParams,
) -> jax.Array:
    """IDM acceleration behind body ``lead`` at centre distance ``d`` (inf: free road)."""
    gap = d - 0.5 * (length + bodies.length[lead])
    return idm_accel(v, v_des, gap, bodies.v[lead], params)


def traffic_step(
    key: jax.Array, others: Vehicles, ego: Ego, params: EnvParams, dt: float
) -> Vehicles:
    """Advances the other vehicles by ``dt`` seconds (IDM + MOBIL + cooperative yielding).

    Longitudinal: IDM behind the nearest object ahead (other active vehicles, parked ones at
    speed 0, and the ego) that occupies one of the lanes the vehicle occupies (eq. 20).

    Cooperative yielding: when ``ego.target_lane`` is a lane vehicle ``k`` occupies, the ego does
    not occupy that lane yet and is ahead of ``k`` by at most 60 m (centre distance), ``k`` uses
    ``a = (1 - coop_k) a_without_ego + coop_k min(a_without_ego, a_ego_as_leader)``.

    Lateral: a vehicle that is not changing lanes considers a change with probability
    ``mobil_rate * dt``. MOBIL: a neighbour lane qualifies if
    ``a_new_self - a_old_self + p (a_nf' - a_nf + a_of' - a_of) > a_th`` (nf: new follower, of: old
    follower, primes after the change, ``p = mobil_politeness``, ``a_th = mobil_threshold``), the
    new follower brakes no harder than ``mobil_b_safe`` (``a_nf' >= -b_safe``) and both new bumper
    gaps are positive. Parked followers do not count in the incentive (they never accelerate).
    The ego counts as a follower with IDM desired speed ``v_ref``. If both neighbours qualify,
    the larger incentive wins (left on a tie).

    A change moves ``l`` towards the target centre with the cosine profile of duration
    ``T = lane_change_time``: lateral speed ``(pi L / T) sqrt(x (1 - x))`` at progress
    ``x = 1 - |l_target - l| / L`` (floored at 0.01 so it starts; this autonomous law traces
    ``l(t) = L (1 - cos(pi t / T)) / 2``), capped at ``v tan(0.3)``; ``yaw = atan2(l_dot, v)``.
    Within 0.05 m of the target centre ``l`` snaps to it, ``yaw = 0`` and the change ends.

    Integration: ``v' = max(v + a dt, 0)``, ``s' = mod(s + max(0, v dt + a dt^2 / 2) cos(yaw'),
    ring_length)``. Parked and inactive vehicles do not move.

    Args:
        key: PRNG key for the lane-change considerations.
        others: the other vehicles, shapes ``(N,)``.
        ego: the ego (scalars); it is not moved here.
        params: scenario parameters.
        dt: time step [s].

    Returns:
        The vehicles after ``dt``.
    """
    f32 = jnp.float32
    n = others.s.shape[0]
    ring = params.ring_length
    moves = others.active & ~others.parked
    v = others.v.astype(f32)
    lo, hi = occupied_lane_range(others.l, others.half_width, params)
    ego_lo, ego_hi = occupied_lane_range(ego.l, params.ego_half_width, params)

    def cat(x, x_ego):
        return jnp.concatenate([jnp.asarray(x), jnp.reshape(jnp.asarray(x_ego, x.dtype), (1,))])

    bodies = _Bodies(
        s=cat(others.s.astype(f32), ego.s),
        v=cat(jnp.where(others.parked, 0.0, v), ego.v),
        v_des=cat(others.v_des.astype(f32), params.v_ref),
        length=cat(others.length.astype(f32), params.ego_length),
        lo=cat(lo, ego_lo),
        hi=cat(hi, ego_hi),
        present=cat(others.active, True),
        reacts=cat(~others.parked, True),
    )

    def follow(d, lead):
        return _follow_accel(v, others.v_des, others.length, d, lead, bodies, params)

    # Longitudinal: leader over all occupied lanes.
    own = _neighbours(others.s, lo, hi, bodies, ring)
    a_own = follow(own.d_lead, own.lead)

    # Cooperative yielding to an ego that signals a change into k's lane.
    ego_ahead = wrap_ds(ego.s - others.s, ring)
    tgt = ego.target_lane
    yields = (
        (lo <= tgt) & (tgt <= hi) & (ego_ahead > 0.0) & (ego_ahead <= _YIELD_RANGE)
        & ~((ego_lo <= tgt) & (tgt <= ego_hi))
    )
    a_ego = idm_accel(v, others.v_des, ego_ahead - 0.5 * (others.length + params.ego_length),
                      ego.v, params)
    a_yield = (1.0 - others.coop) * a_own + others.coop * jnp.minimum(a_own, a_ego)
    accel = jnp.where(yields, a_yield, a_own)

    # MOBIL lane-change decisions.
    lane = others.lane
    centred = jnp.abs(others.l - _lane_centre(others.target_lane, params)) < _SNAP_TOL
    keeping = (others.target_lane == lane) & centred
    consider = jax.random.uniform(key, (n,)) < params.mobil_rate * dt
    can_change = moves & keeping & consider

    cur = _neighbours(others.s, lane, lane, bodies, ring)
    a_old_self = follow(cur.d_lead, cur.lead)
    o = cur.foll
    o_reacts = jnp.isfinite(cur.d_foll) & bodies.reacts[o]
    a_of = _follow_accel(bodies.v[o], bodies.v_des[o], bodies.length[o], cur.d_foll,
                         jnp.arange(n), bodies, params)
    a_of_new = _follow_accel(bodies.v[o], bodies.v_des[o], bodies.length[o],
                             cur.d_foll + cur.d_lead, cur.lead, bodies, params)
    d_old_follower = jnp.where(o_reacts, a_of_new - a_of, 0.0)

    def mobil(t):
        new = _neighbours(others.s, t, t, bodies, ring)
        a_new_self = follow(new.d_lead, new.lead)
        f = new.foll
        f_reacts = jnp.isfinite(new.d_foll) & bodies.reacts[f]
        a_nf = _follow_accel(bodies.v[f], bodies.v_des[f], bodies.length[f],
                             new.d_foll + new.d_lead, new.lead, bodies, params)
        a_nf_new = _follow_accel(bodies.v[f], bodies.v_des[f], bodies.length[f], new.d_foll,
                                 jnp.arange(n), bodies, params)
        d_new_follower = jnp.where(f_reacts, a_nf_new - a_nf, 0.0)
        safe = ~f_reacts | (a_nf_new >= -params.mobil_b_safe)
        gap_lead = new.d_lead - 0.5 * (others.length + bodies.length[new.lead])
        gap_foll = new.d_foll - 0.5 * (others.length + bodies.length[f])
        clear = (gap_lead > 0.0) & (gap_foll > 0.0)
        incentive = a_new_self - a_old_self + params.mobil_politeness * (
            d_new_follower + d_old_follower
        )
        exists = (t >= 0) & (t < params.num_lanes)
        ok = exists & safe & clear & (incentive > params.mobil_threshold)
        return ok, incentive

    ok_left, inc_left = mobil(lane - 1)
    ok_right, inc_right = mobil(lane + 1)
    go_left = can_change & ok_left & (~ok_right | (inc_left >= inc_right))
    go_right = can_change & ok_right & ~go_left
    target = jnp.where(go_left, lane - 1, jnp.where(go_right, lane + 1, others.target_lane))
    target = target.astype(jnp.int32)

    # Lateral motion towards the target centre.
    c_tgt = _lane_centre(target, params)
    err = c_tgt - others.l
    progress = jnp.clip(1.0 - jnp.abs(err) / params.lane_width, _LAT_KICK, 1.0)
    lat_speed = jnp.pi * params.lane_width / params.lane_change_time * jnp.sqrt(
        progress * (1.0 - progress)
    )
    lat_speed = jnp.minimum(lat_speed, v * jnp.tan(_MAX_LAT_YAW))
    step_l = jnp.sign(err) * jnp.minimum(lat_speed * dt, jnp.abs(err))
    l_new = others.l + step_l
    yaw_new = jnp.arctan2(step_l / dt, v)
    done = jnp.abs(c_tgt - l_new) < _SNAP_TOL
    l_new = jnp.where(done, c_tgt, l_new)
    yaw_new = jnp.where(done, 0.0, yaw_new)

    # Longitudinal integration without rolling backwards.
    v_new = jnp.maximum(v + accel * dt, 0.0)
    ds = jnp.maximum(0.0, v * dt + 0.5 * accel * dt**2) * jnp.cos(yaw_new)
    s_new = jnp.mod(others.s + ds, ring)

    return others.replace(
        s=jnp.where(moves, s_new, others.s).astype(f32),
        l=jnp.where(moves, l_new, others.l).astype(f32),
        v=jnp.where(moves, v_new, others.v).astype(f32),
        yaw=jnp.where(moves, yaw_new, others.yaw).astype(f32),
        lane=jnp.where(moves, nearest_lane(l_new, params.num_lanes, params.lane_width),
                       others.lane).astype(jnp.int32),
        target_lane=jnp.where(moves, target, others.target_lane).astype(jnp.int32),
    )


def pedestrians_step(peds: Pedestrians, dt: float) -> Pedestrians:
    """Moves pedestrians at constant velocity, bouncing laterally between ``l_lo`` and ``l_hi``.

    ``s += vs dt`` and ``l += vl dt``. A pedestrian that would pass ``l_hi`` moving left (or
    ``l_lo`` moving right) during the step is reflected at that bound (``l' = 2 l_hi - l'``) and
    its lateral velocity reverses. The station is not wrapped (the ring length is not known
    here); consumers take station differences with ``wrap_ds``. Inactive pedestrians do not move.

    Args:
        peds: pedestrians, shapes ``(M,)``.
        dt: time step [s].

    Returns:
        The pedestrians after ``dt``.
    """
    s_new = peds.s + peds.vs * dt
    l_new = peds.l + peds.vl * dt
    over = (l_new > peds.l_hi) & (peds.vl > 0.0)
    under = (l_new < peds.l_lo) & (peds.vl < 0.0)
    l_new = jnp.where(over & (peds.l <= peds.l_hi), 2.0 * peds.l_hi - l_new, l_new)
    l_new = jnp.where(under & (peds.l >= peds.l_lo), 2.0 * peds.l_lo - l_new, l_new)
    vl_new = jnp.where(over | under, -peds.vl, peds.vl)
    act = peds.active
    return peds.replace(
        s=jnp.where(act, s_new, peds.s),
        l=jnp.where(act, l_new, peds.l),
        vl=jnp.where(act, vl_new, peds.vl),
    )

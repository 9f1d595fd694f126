"""The traffic state of section 3.2: time-headway grid (eq. 19), lane occupancy (eq. 20), speeds.

Everything the two networks see is derived here, in one place, from one :class:`Surroundings`
view of the scene relative to the ego:

* the lane-change input: per lane the Fig. 4 row (9 time-headway bins and the rear / own / front
  speeds), whether the ego occupies the lane and whether the lane exists, the nearest object
  ahead at any distance, plus the ego's speed, offset from its lane centre, yaw, the style
  weights and the road's curvature ahead. With relative lane actions the rows are the lanes
  the path candidates lead to, ordered like them (right, own, left for C_p = 3), so one network
  drives on any number of lanes; with absolute ones they are lanes 0 .. max_lanes - 1;
* the lane-keep input: gap, time headway, relative speed and safe-distance margin (eq. 22) of the
  nearest front and rear object in the ego's lanes, the ego's speed against ``v_ref``, its
  acceleration, the style weights and the road's curvature ahead.

Pedestrians and parked cars are objects like any other (a pedestrian is a disc of half length
and half width equal to its radius, moving at its along-road speed); a crossing pedestrian
occupies the lanes it still has to cross (``traffic.ped_lane_range``).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from jaxplan.planning import quartic
from jaxplan.sim.fastmath import sin_cos, wrap_ds
from jaxplan.sim.traffic import claim_horizon, occupied_lanes, ped_lane_range, safe_distance
from jaxplan.sim.types import (
    Ego,
    EnvParams,
    Pedestrians,
    Vehicles,
    lane_centres,
    lane_valid,
    nearest_lane,
    road_curvature,
)

__all__ = ["safe_distance"]  # re-exported: eq. 22 lives in sim/traffic.py

TH_BINS = (-1.0, -0.5, -0.2, 0.0, 0.2, 0.5, 1.0, 1.8, 3.0)  # xi of eq. 19 [s]
TH_WINDOW = (-1.25, 3.6)  # observed TH range: half a bin gap beyond the outer bins [s]
V_FLOOR = 5.0  # speed floor of the TH denominator: at standstill the window is 5 m/s x TH [m/s]
V_SCALE = 30.0  # speeds are divided by this in the network inputs [m/s]
GAP_SCALE = 50.0  # gaps are divided by this (and clipped to 2) [m]
FAR = 1e4  # stand-in distance for "no object" [m]
CURVE_AHEAD = (0.0, 15.0, 30.0, 50.0)  # stations ahead at which the inputs see the road [m]
CURVE_SCALE = 40.0  # curvatures are multiplied by this (a 40 m radius reads 1) [m]
CORRIDOR_MARGIN = 0.2  # lateral clearance an object must leave to a path's swept corridor [m]
ROW_DIM = 17  # per-lane row of the lane-change input
EXTRA_LC = 6 + len(CURVE_AHEAD) + 1  # ego features, style, curvature ahead, lateral ratio


@struct.dataclass
class Observation:
    """Inputs of the two networks and their action masks."""

    lc: jax.Array  # (rows * 17 + 11,) lane-change network input
    lk: jax.Array  # (LK_DIM,) lane-keep network input for the lane-keeping path
    lk_paths: jax.Array  # (C_p, LK_DIM) lane-keep input for each path candidate (lk_for_paths)
    path_mask: jax.Array  # (C_p,) bool: path candidates that end in an existing lane
    speed_mask: jax.Array  # (C_s,) bool: feasible speed candidates (lateral acceleration)
    # (C_p, C_s) bool: candidates clear of the walkers (env.walker_shield; all True when off)
    walker_clear: jax.Array


LK_DIM = 16 + len(CURVE_AHEAD) + 1


def lc_dim(rows: int) -> int:
    """Size of the lane-change input with ``rows`` lane rows."""
    return rows * ROW_DIM + EXTRA_LC


# Physical bounds of the entries that observe() does not clip (the layouts' low / high): no
# body in a scene is faster than V_MAX, accelerates harder than A_MAX or has a reference speed
# below V_REF_MIN, and no style weight exceeds LAMBDA_MAX. The gym wrapper clips to them.
V_MAX = 60.0  # [m/s]
A_MAX = 15.0  # [m/s^2]
V_REF_MIN = 5.0  # [m/s]
LAMBDA_MAX = 10.0  # [-]


class Feature(NamedTuple):
    """One entry of a network input: its name and the range :func:`observe` returns."""

    name: str
    low: float  # exact where observe() clips or the entry is a flag, else a physical bound
    high: float


def _curve_features() -> tuple[Feature, ...]:
    curv = tuple(Feature(f"curv{d:g}m", -2.0, 2.0) for d in CURVE_AHEAD)
    return curv + (Feature("lat_ratio", 0.0, 3.0),)


def lc_layout(rows: int) -> tuple[Feature, ...]:
    """Names and ranges of the lane-change input with ``rows`` lane rows, in :func:`observe` order.

    Row ``r`` (``row{r}.*``) is the lane of path candidate ``r`` with relative lane actions (for
    C_p = 3: right, own, left) or lane ``r`` with absolute ones: ``th{k}`` is 1 where an object's
    time headway snaps to ``TH_BINS[k]`` (eq. 19), ``v_rear`` / ``v_own`` / ``v_front`` the Fig. 4
    speeds over ``V_SCALE``, ``ego_in`` / ``exists`` flags, ``ahead`` / ``ahead_gap`` /
    ``ahead_v`` the nearest object ahead at any distance (flag, bumper gap over ``GAP_SCALE``,
    speed over ``V_SCALE``). Rows of lanes the road lacks are zeros. Then the ego's speed, its
    offset from its lane centre over the lane width, its yaw [rad], ``v_ref``, the style
    weights, the road's curvature ``CURVE_SCALE kappa`` at ``CURVE_AHEAD`` and the lateral ratio
    (:func:`curvature_ahead`).
    """
    v = V_MAX / V_SCALE
    row = (
        tuple((f"th{k}", 0.0, 1.0) for k in range(len(TH_BINS)))
        + (("v_rear", -v, v), ("v_own", 0.0, v), ("v_front", -v, v))
        + (("ego_in", 0.0, 1.0), ("exists", 0.0, 1.0), ("ahead", 0.0, 1.0))
        + (("ahead_gap", -1.0, 2.0), ("ahead_v", -v, v))
    )
    lanes = tuple(Feature(f"row{r}.{n}", lo, hi) for r in range(rows) for n, lo, hi in row)
    ego = (
        Feature("ego.v", 0.0, v),
        Feature("ego.offset", -2.0, 2.0),
        Feature("ego.yaw", -math.pi, math.pi),
        Feature("v_ref", 0.0, v),
        Feature("lambda_e", 0.0, LAMBDA_MAX),
        Feature("lambda_c", 0.0, LAMBDA_MAX),
    )
    return lanes + ego + _curve_features()


def _lk_layout() -> tuple[Feature, ...]:
    v, dv = V_MAX / V_SCALE, 2.0 * V_MAX / V_SCALE
    return (
        Feature("front", 0.0, 1.0),  # an object ahead in the ego's lanes
        Feature("front.gap", -1.0, 2.0),  # its bumper gap / GAP_SCALE
        Feature("front.th", -0.2, 1.0),  # time headway of the gap, clipped to [-1, 5] s, / 5
        Feature("front.dv", -dv, dv),  # its speed minus the ego's / V_SCALE (0 if none)
        Feature("front.margin", -2.0, 2.0),  # gap minus eq. 22's safe distance, / 20 m
        Feature("rear", 0.0, 1.0),  # a moving vehicle behind in the ego's lanes
        Feature("rear.gap", -1.0, 2.0),
        Feature("rear.dv", -dv, dv),
        Feature("rear.margin", -2.0, 2.0),
        Feature("ego.v", 0.0, v),  # / V_SCALE
        Feature("ego.v_err", -1.0, V_MAX / V_REF_MIN - 1.0),  # (v - v_ref) / v_ref
        Feature("v_ref", 0.0, v),  # / V_SCALE
        Feature("ego.a_tau", -A_MAX / 3.0, A_MAX / 3.0),  # tangential acceleration / 3 m/s^2
        Feature("ego.straddling", 0.0, 1.0),  # occupies a lane other than its target lane
        Feature("lambda_e", 0.0, LAMBDA_MAX),
        Feature("lambda_c", 0.0, LAMBDA_MAX),
    ) + _curve_features()


LK_LAYOUT = _lk_layout()  # names and ranges of the lane-keep input, in observe() order


def named(vector, layout: tuple[Feature, ...]) -> dict:
    """``{name: value}`` of one network input (``(..., D)``) under its layout."""
    if vector.shape[-1] != len(layout):
        raise ValueError(
            f"an input of {vector.shape[-1]} entries does not fit a layout of {len(layout)}"
        )
    return {f.name: vector[..., k] for k, f in enumerate(layout)}


@struct.dataclass
class Surroundings:
    """All other objects (vehicles then pedestrians) relative to the ego. Shapes ``(K,)``."""

    ds: jax.Array  # (K,) wrapped station of the object minus the ego's [m]
    v: jax.Array  # (K,) along-road speed [m/s]
    half_len: jax.Array  # (K,) half length [m]
    occ: jax.Array  # (K, max_lanes) bool: lanes it occupies (eq. 20)
    l: jax.Array  # (K,) lateral offset [m]
    half_wid: jax.Array  # (K,) half width [m]
    vehicle: jax.Array  # (K,) bool: a vehicle (else a pedestrian)
    present: jax.Array  # (K,) bool
    moving: jax.Array  # (K,) bool: a vehicle that drives (a possible rear threat)


def surroundings(
    ego: Ego, others: Vehicles, peds: Pedestrians, params: EnvParams, max_lanes: int
) -> Surroundings:
    """Gathers vehicles and pedestrians into one relative view."""
    ring = params.ring_length
    ds_v = wrap_ds(others.s - ego.s, ring)
    ds_p = wrap_ds(peds.s - ego.s, ring)
    v_along = jnp.where(others.parked, 0.0, others.v * sin_cos(others.yaw)[1])
    return Surroundings(
        ds=jnp.concatenate([ds_v, ds_p]),
        v=jnp.concatenate([v_along, peds.vs]),
        half_len=jnp.concatenate([0.5 * others.length, peds.radius]),
        occ=jnp.concatenate(
            [
                occupied_lanes(others.l, others.half_width, params, max_lanes),
                claimed_lanes(peds, params, max_lanes, ego),
            ]
        ),
        l=jnp.concatenate([others.l, peds.l]),
        half_wid=jnp.concatenate([others.half_width, peds.radius]),
        vehicle=jnp.concatenate([jnp.ones(others.s.shape, bool), jnp.zeros(peds.s.shape, bool)]),
        present=jnp.concatenate([others.active, peds.active]),
        moving=jnp.concatenate([others.active & ~others.parked, jnp.zeros_like(peds.active)]),
    )


def claimed_lanes(peds: Pedestrians, params: EnvParams, max_lanes: int, ego: Ego) -> jax.Array:
    """(M, max_lanes) bool: the lanes each pedestrian occupies or claims (ped_lane_range).

    As the ego sees them: a free walker's claim ends once the ego has cleared it, for an ego
    that can no longer stop before it (``traffic.claim_horizon``).
    """
    lo, hi = ped_lane_range(peds, params, claim_horizon(peds, ego, params))
    k = jnp.arange(max_lanes)
    return (k >= lo[:, None]) & (k <= hi[:, None])


def curvature_ahead(ego: Ego, params: EnvParams) -> jax.Array:
    """Road curvature at ``CURVE_AHEAD`` stations ahead of the ego and the lateral ratio.

    Returns ``(len(CURVE_AHEAD) + 1,)``: ``CURVE_SCALE kappa(s + d)`` clipped to [-2, 2], and
    ``v^2 max |kappa| / max_lat_accel`` clipped to [0, 3] (above 1 the ego is too fast for the
    bend ahead).
    """
    k = road_curvature(params, ego.s + jnp.asarray(CURVE_AHEAD, jnp.float32))
    ratio = ego.v**2 * jnp.max(jnp.abs(k)) / jnp.maximum(params.max_lat_accel, 1e-3)
    return jnp.concatenate([jnp.clip(CURVE_SCALE * k, -2.0, 2.0), jnp.clip(ratio, 0.0, 3.0)[None]])


def time_headway(sur: Surroundings, ego_v: jax.Array) -> jax.Array:
    """TH of every object: centre distance over the ego speed (floored at V_FLOOR) [s], (K,)."""
    return sur.ds / jnp.maximum(ego_v, V_FLOOR)


def time_headway_grid(sur: Surroundings, ego_v: jax.Array) -> jax.Array:
    """Eq. 19 with eq. 20: ``(max_lanes, 9)`` occupancy of the TH bins, 1 where an object is.

    Each object's TH snaps to the nearest bin of xi; objects outside ``TH_WINDOW`` are not seen.
    An object straddling two lanes (eq. 20) marks both rows.
    """
    th = time_headway(sur, ego_v)
    bins = jnp.asarray(TH_BINS, jnp.float32)
    idx = jnp.argmin(jnp.abs(th[:, None] - bins[None, :]), axis=-1)  # (K,)
    seen = sur.present & (th >= TH_WINDOW[0]) & (th <= TH_WINDOW[1])
    onehot = jax.nn.one_hot(idx, bins.shape[0], dtype=jnp.float32) * seen[:, None]  # (K, 9)
    cells = sur.occ[:, :, None].astype(jnp.float32) * onehot[:, None, :]  # (K, lanes, 9)
    return jnp.max(cells, axis=0) if cells.shape[0] else jnp.zeros(cells.shape[1:])


def _nearest(sur: Surroundings, lanes: jax.Array, ahead: bool, extra: jax.Array | None = None):
    """Nearest object ahead (``ds > 0``) or behind (``ds <= 0``) occupying one of ``lanes``.

    Args:
        lanes: (..., max_lanes) bool lanes to search (broadcast against the objects).

    Returns:
        (index, centre distance |ds| [m] or FAR, exists) with the leading shape of ``lanes``.
    """
    in_lane = jnp.any(sur.occ & lanes[..., None, :], axis=-1)  # (..., K)
    side = sur.ds > 0 if ahead else sur.ds <= 0
    ok = in_lane & side & sur.present
    if extra is not None:
        ok = ok & extra
    dist = jnp.where(ok, jnp.abs(sur.ds), FAR)
    idx = jnp.argmin(dist, axis=-1)
    return idx, jnp.min(dist, axis=-1), jnp.any(ok, axis=-1)


def lane_speeds(sur: Surroundings, ego: Ego, ego_occ: jax.Array, max_lanes: int) -> jax.Array:
    """Rear / own / front speed per lane (Fig. 4), ``(max_lanes, 3)`` [m/s], 0 where none.

    Rear and front: the nearest object behind / ahead in the lane within the TH window. Own: the
    ego's speed in the lanes the ego occupies (eq. 20), 0 elsewhere.
    """
    lanes = jnp.eye(max_lanes, dtype=bool)  # one row per lane
    th = time_headway(sur, ego.v)
    seen = (th >= TH_WINDOW[0]) & (th <= TH_WINDOW[1])
    i_f, _, has_f = _nearest(sur, lanes, ahead=True, extra=seen)
    i_r, _, has_r = _nearest(sur, lanes, ahead=False, extra=seen)
    v_f = jnp.where(has_f, sur.v[i_f], 0.0)
    v_r = jnp.where(has_r, sur.v[i_r], 0.0)
    v_o = jnp.where(ego_occ, ego.v, 0.0)
    return jnp.stack([v_r, v_o, v_f], axis=-1)


@struct.dataclass
class FrontRear:
    """Nearest front and rear object in the ego's lanes (bumper gaps)."""

    gap_f: jax.Array  # bumper gap to the front object [m] (FAR if none)
    v_f: jax.Array  # its along-road speed [m/s]
    has_f: jax.Array  # bool
    gap_r: jax.Array  # bumper gap to the rear object [m] (FAR if none)
    v_r: jax.Array  # its speed [m/s]
    has_r: jax.Array  # bool: a moving vehicle behind


def front_rear(
    sur: Surroundings, lanes: jax.Array, ego_len: jax.Array, front_in: jax.Array | None = None
) -> FrontRear:
    """Front (any object) and rear (moving vehicles only) neighbours in ``lanes``.

    ``front_in`` (``(K,)`` bool), if given, replaces the lane test for the front object: the
    nearest object ahead among those marked (a path's swept corridor, :func:`path_corridor`).
    """
    if front_in is None:
        i_f, d_f, has_f = _nearest(sur, lanes, ahead=True)
    else:
        all_lanes = jnp.ones(sur.occ.shape[-1], bool)
        i_f, d_f, has_f = _nearest(sur, all_lanes, ahead=True, extra=front_in)
    i_r, d_r, has_r = _nearest(sur, lanes, ahead=False, extra=sur.moving)
    gap_f = jnp.where(has_f, d_f - 0.5 * ego_len - sur.half_len[i_f], FAR)
    gap_r = jnp.where(has_r, d_r - 0.5 * ego_len - sur.half_len[i_r], FAR)
    return FrontRear(
        gap_f,
        jnp.where(has_f, sur.v[i_f], 0.0),
        has_f,
        gap_r,
        jnp.where(has_r, sur.v[i_r], 0.0),
        has_r,
    )


LANE_CHANGE_LOOKAHEAD = 1.0  # the gap check looks this far ahead, at constant speeds [s]


def lane_change_gaps(
    sur: Surroundings, ego: Ego, params: EnvParams, occ: jax.Array, claims: jax.Array
) -> jax.Array:
    """(max_lanes,) bool: a change into the lane leaves eq. 22's gaps (the gap check).

    A lane the ego already occupies (eq. 20; both lanes while it straddles them) always passes.
    Any other lane is judged where everything will be ``LANE_CHANGE_LOOKAHEAD`` = 1 s ahead,
    every object and the ego at its present along-road speed (about when a change's body
    crosses the lane line: 0.8 m of a 3.5 m quartic, a fifth of its length). It passes when
    then no object in it overlaps the ego along the road (parked cars and pedestrians
    included), the nearest object ahead in it is at least eq. 22's safe distance ahead of the
    ego (``safe_distance(v_ego, v_front)``) and the nearest moving vehicle behind at least its
    own safe distance behind (``safe_distance(v_rear, v_ego)``): the check IDM+MOBIL makes
    before a change, with the reward's safety model. A car beside at the ego's speed stays
    beside and fails it; a pedestrian the ego is passing at 7 m/s is behind by then and passes.
    A vehicle also counts in the lane it is changing into (``claims``: its turn signal), so the
    ego and a car from the far lane do not merge into the same lane at once. A vehicle that
    overlaps the ego along the road *now* fails it too, whatever its speed: the lateral motion
    starts at once, and the hard-braking candidate's path is only ~15 m long, so a faster car
    "ahead in 1 s" or a parked car "behind in 1 s" is swiped first (the collisions left with the
    look-ahead alone). A pedestrian walking at the lane's edge is only reached after ~3.4 m of
    the 3.5 m lateral move, so for pedestrians the look-ahead alone counts.

    Args:
        occ: (max_lanes,) bool lanes the ego occupies.
        claims: (K, max_lanes) bool lanes each object claims besides those it occupies.
    """
    lanes = sur.occ.shape[-1]
    ahead = sur.replace(
        ds=sur.ds + (sur.v - ego.v) * LANE_CHANGE_LOOKAHEAD,
        occ=sur.occ | claims,
    )
    far = jax.vmap(lambda m: front_rear(ahead, m, params.ego_length))(jnp.eye(lanes, dtype=bool))
    in_lane = ahead.occ.T & ahead.present[None, :]  # (lanes, K)
    reach = ahead.half_len + 0.5 * params.ego_length
    # Beside 1 s ahead (any object), or beside now (vehicles): a change's lateral motion starts at
    # once and, on the hard-braking candidate's short path, reaches a car beside within 0.5 s.
    overlap = (jnp.abs(ahead.ds) < reach) | (sur.vehicle & (jnp.abs(sur.ds) < reach))  # (K,)
    beside = jnp.any(in_lane & overlap[None, :], axis=-1)
    safe_f = ~far.has_f | (far.gap_f >= safe_distance(ego.v, far.v_f, params))
    safe_r = ~far.has_r | (far.gap_r >= safe_distance(far.v_r, ego.v, params))
    return occ | (~beside & safe_f & safe_r)


def ego_lanes(ego: Ego, params: EnvParams, max_lanes: int) -> tuple[jax.Array, jax.Array]:
    """(lanes the ego occupies by eq. 20, those plus its target lane), each (max_lanes,) bool."""
    occ = occupied_lanes(ego.l, params.ego_half_width, params, max_lanes)
    own = occ | (jnp.arange(max_lanes) == ego.target_lane)
    return occ, own & lane_valid(params.num_lanes, max_lanes)


def observe(
    ego: Ego,
    others: Vehicles,
    peds: Pedestrians,
    params: EnvParams,
    max_lanes: int,
    row_lanes: jax.Array,
    row_valid: jax.Array,
    path_mask: jax.Array,
    speed_mask: jax.Array,
    path_ends: jax.Array,
    path_targets: jax.Array,
    keep_idx: jax.Array,
    path_length: jax.Array,
    gap_check: bool = False,
    sur: Surroundings | None = None,
) -> Observation:
    """Both network inputs from one scene.

    Args:
        max_lanes: lane slots of the scene (static).
        row_lanes: (R,) int32 lanes of the lane-change input's rows (any order).
        row_valid: (R,) bool: which rows are lanes of the road (others are zeros).
        path_mask, speed_mask: the action masks to pass on.
        path_ends: (C_p,) end lateral offsets of the path candidates [m].
        path_targets: (C_p,) int32 lane each path candidate leads to (clipped to the road).
        keep_idx: the lane-keeping path candidate (its row of ``lk_paths`` is ``lk``).
        path_length: station span of the paths' lateral quartic (eq. 4) [m].
        gap_check: also mask the paths into a lane that fails :func:`lane_change_gaps`
            (static; ``env.lane_change_check``). The lane-keeping path never fails it.
        sur: :func:`surroundings` of this scene if the caller has them, else computed here.
    """
    if sur is None:
        sur = surroundings(ego, others, peds, params, max_lanes)
    occ, own = ego_lanes(ego, params, max_lanes)
    valid = lane_valid(params.num_lanes, max_lanes)
    grid = time_headway_grid(sur, ego.v)  # (lanes, 9)
    speeds = lane_speeds(sur, ego, occ, max_lanes) / V_SCALE  # (lanes, 3)
    # Beyond the TH window: per lane, the nearest object ahead at any distance (its bumper gap,
    # whether there is one, its speed). At low ego speed the window is only a few metres long
    # (eq. 19 divides by the ego speed), and a stopped car 20 m ahead must still be seen.
    lanes_eye = jnp.eye(max_lanes, dtype=bool)
    far = jax.vmap(lambda m: front_rear(sur, m, params.ego_length))(lanes_eye)
    ahead = jnp.stack(
        [
            far.has_f.astype(jnp.float32),
            jnp.clip(far.gap_f / GAP_SCALE, -1.0, 2.0),
            jnp.where(far.has_f, far.v_f / V_SCALE, 0.0),
        ],
        axis=-1,
    )
    if gap_check:
        signal = jnp.arange(max_lanes)[None, :] == others.target_lane[:, None]  # (N, lanes)
        claims = jnp.concatenate([signal, jnp.zeros((peds.s.shape[0], max_lanes), bool)])
        ok = lane_change_gaps(sur, ego, params, occ, claims)
        path_mask = path_mask & ok[jnp.clip(path_targets, 0, max_lanes - 1)]
    rows = jnp.concatenate(
        [grid, speeds, occ[:, None].astype(jnp.float32), valid[:, None].astype(jnp.float32), ahead],
        axis=-1,
    )  # (max_lanes, ROW_DIM)
    picked = rows[jnp.clip(row_lanes, 0, max_lanes - 1)]
    picked = jnp.where(row_valid[:, None], picked, 0.0)
    centre = lane_centres(params.num_lanes, params.lane_width, max_lanes)[
        nearest_lane(ego.l, params.num_lanes, params.lane_width)
    ]
    style = jnp.stack([params.lambda_e, params.lambda_c]).astype(jnp.float32)
    curve = curvature_ahead(ego, params)
    ego_feat = jnp.stack(
        [
            ego.v / V_SCALE,
            (ego.l - centre) / params.lane_width,
            ego.yaw,
            params.v_ref / V_SCALE,
        ]
    ).astype(jnp.float32)
    lc = jnp.concatenate([picked.reshape(-1), ego_feat, style, curve]).astype(jnp.float32)

    corridor = path_corridor(sur, ego, params, path_ends, path_length)  # (C_p, K)
    target = jnp.arange(max_lanes)[None, :] == path_targets[:, None]  # (C_p, lanes)
    lanes_i = (occ[None, :] | target) & valid[None, :]
    # Vehicles: in the path's corridor or in the lane it leads to. Pedestrians: in (or claiming)
    # the lanes the ego occupies or the path leads to, as for eq. 22's safety.
    in_target = jnp.any(sur.occ[None] & target[:, None, :], axis=-1)
    in_lanes = jnp.any(sur.occ[None] & lanes_i[:, None, :], axis=-1)
    in_path = jnp.where(sur.vehicle[None, :], corridor | in_target, in_lanes)
    lk_paths = jax.vmap(
        lambda lanes, front_in, tgt: _lk_input(sur, ego, params, occ, lanes, front_in, tgt, curve)
    )(lanes_i, in_path, path_targets)
    lk = lk_paths[keep_idx]
    clear = jnp.ones(path_mask.shape + speed_mask.shape, bool)
    return Observation(
        lc=lc,
        lk=lk,
        lk_paths=lk_paths,
        path_mask=path_mask,
        speed_mask=speed_mask,
        walker_clear=clear,
    )


def path_corridor(
    sur: Surroundings, ego: Ego, params: EnvParams, path_ends: jax.Array, path_length: jax.Array
) -> jax.Array:
    """``(C_p, K)`` bool: objects ahead that the ego's body would sweep along each path.

    Vehicles only count through this (pedestrians through their claimed lanes). The path's
    lateral offset is eq. 4's quartic from the ego's ``(l, yaw)`` to the path's end
    offset over ``path_length`` of station (then constant), evaluated where the ego's front
    bumper reaches the object's rear; an object is in the corridor if its lateral extent comes
    within ``CORRIDOR_MARGIN`` of the ego's there. A parked car the path clears in time is not
    in it; one it cannot clear is.
    """
    s_path = jnp.maximum(path_length, 1e-3)
    meet = jnp.maximum(sur.ds - sur.half_len - 0.5 * params.ego_length, 0.0)  # (K,)
    sigma = jnp.clip(meet / s_path, 0.0, 1.0)
    c = quartic.coeffs(ego.l, s_path * jnp.tan(ego.yaw), path_ends, 0.0)  # each (C_p,)
    l_at, _, _ = quartic.evaluate(tuple(x[:, None] for x in c), sigma[None, :])  # (C_p, K)
    reach = sur.half_wid[None, :] + params.ego_half_width + CORRIDOR_MARGIN
    return (jnp.abs(sur.l[None, :] - l_at) < reach) & (sur.ds[None, :] > 0) & sur.present


def _lk_input(sur, ego, params, occ, lanes, front_in, target_lane, curve) -> jax.Array:
    """The lane-keep input for one path candidate (``LK_LAYOUT``).

    Front: the nearest object in the path's corridor or in the lane it leads to; rear: the
    nearest moving vehicle behind in the lanes the ego occupies or the path leads to.
    """
    fr = front_rear(sur, lanes, params.ego_length, front_in)
    v_e = ego.v
    th_f = fr.gap_f / jnp.maximum(v_e, V_FLOOR)
    margin_f = fr.gap_f - safe_distance(v_e, fr.v_f, params)
    margin_r = fr.gap_r - safe_distance(fr.v_r, v_e, params)
    clipg = lambda g: jnp.clip(g / GAP_SCALE, -1.0, 2.0)  # noqa: E731
    return jnp.concatenate(
        [
            jnp.stack(
                [
                    fr.has_f.astype(jnp.float32),
                    clipg(fr.gap_f),
                    jnp.clip(th_f, -1.0, 5.0) / 5.0,
                    jnp.where(fr.has_f, (fr.v_f - v_e) / V_SCALE, 0.0),
                    jnp.clip(margin_f / 20.0, -2.0, 2.0),
                    fr.has_r.astype(jnp.float32),
                    clipg(fr.gap_r),
                    jnp.where(fr.has_r, (fr.v_r - v_e) / V_SCALE, 0.0),
                    jnp.clip(margin_r / 20.0, -2.0, 2.0),
                    v_e / V_SCALE,
                    (v_e - params.v_ref) / params.v_ref,
                    params.v_ref / V_SCALE,
                    ego.a_tau / 3.0,
                    jnp.any(occ & ~(jnp.arange(occ.shape[0]) == target_lane)).astype(jnp.float32),
                    params.lambda_e,
                    params.lambda_c,
                ]
            ),
            curve,
        ]
    ).astype(jnp.float32)

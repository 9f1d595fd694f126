"""Tests of jaxplan.sim.traffic: IDM, MOBIL, eq. 20 occupancy, yielding, pedestrians.

Expected numbers are worked out by hand in the comments. Shapes are kept small and the jitted
functions are shared between tests so that the file compiles only a few programs.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan.sim.traffic import (
    idm_accel,
    idm_step,
    integrate,
    leaders,
    mobil_step,
    occupancy,
    occupied_lane_range,
    occupied_lanes,
    pedestrians_step,
    traffic_bodies,
    traffic_step,
)
from jaxplan.sim.types import Ego, EnvParams, Pedestrians, Vehicles

F32 = jnp.float32
DT = 0.1


def make_vehicles(s, l, v, v_des, lane, coop=None, parked=None, active=None):
    n = len(s)
    lane = jnp.asarray(lane, jnp.int32)
    return Vehicles(
        s=jnp.asarray(s, F32),
        l=jnp.asarray(l, F32),
        v=jnp.asarray(v, F32),
        yaw=jnp.zeros(n, F32),
        v_des=jnp.asarray(v_des, F32),
        lane=lane,
        target_lane=lane,
        length=jnp.full(n, 4.5, F32),
        half_width=jnp.full(n, 0.95, F32),
        coop=jnp.asarray(coop if coop is not None else [0.0] * n, F32),
        active=jnp.asarray(active if active is not None else [True] * n),
        parked=jnp.asarray(parked if parked is not None else [False] * n),
    )


def make_ego(s=0.0, l=100.0, v=0.0, target_lane=-1):
    """Default: far off the road (occupies no lane) and signalling no lane."""
    return Ego(
        s=jnp.asarray(s, F32),
        l=jnp.asarray(l, F32),
        v=jnp.asarray(v, F32),
        yaw=jnp.zeros((), F32),
        a_tau=jnp.zeros((), F32),
        a_n=jnp.zeros((), F32),
        target_lane=jnp.asarray(target_lane, jnp.int32),
        path_idx=jnp.zeros((), jnp.int32),
        speed_idx=jnp.zeros((), jnp.int32),
    )


# One compiled single step (N = 3) and one compiled 80-step rollout shared by the tests below.
step = jax.jit(traffic_step, static_argnames="dt")


@jax.jit
def rollout80(key, others, ego, params):
    def body(o, k):
        return traffic_step(k, o, ego, params, DT), None

    others, _ = jax.lax.scan(body, others, jax.random.split(key, 80))
    return others


# ----------------------------------------------------------------------------------- IDM


def test_idm_free_road():
    p = EnvParams()
    # a_max (1 - (v / v_des)^4) = 1.5 (1 - (10 / 15)^4) = 1.5 (1 - 16 / 81) = 1.2037037
    a = idm_accel(10.0, 15.0, jnp.inf, 0.0, p)
    np.testing.assert_allclose(a, 1.5 * (1.0 - 16.0 / 81.0), rtol=1e-6)
    # At the desired speed and far from anything: zero.
    np.testing.assert_allclose(idm_accel(15.0, 15.0, 1e9, 15.0, p), 0.0, atol=1e-6)


def test_idm_standing_leader():
    p = EnvParams()
    # v = 10, v_lead = 0, gap 40 m: s* = 2 + 10 * 1.2 + 10 * 10 / (2 sqrt(1.5 * 2))
    #   = 14 + 50 / sqrt(3) = 42.867513; a = 1.5 (1 - (10/15)^4 - (42.867513/40)^2)
    #   = 1.5 (1 - 0.19753086 - 1.14851) = -0.51906
    s_star = 14.0 + 50.0 / np.sqrt(3.0)
    expected = 1.5 * (1.0 - (10.0 / 15.0) ** 4 - (s_star / 40.0) ** 2)
    np.testing.assert_allclose(idm_accel(10.0, 15.0, 40.0, 0.0, p), expected, rtol=1e-5)
    # Standing still behind a standing leader at the jam distance: 1.5 (1 - (2/2)^2) = 0.
    np.testing.assert_allclose(idm_accel(0.0, 15.0, 2.0, 0.0, p), 0.0, atol=1e-6)
    # Very close: clipped at -b_max; zero / negative gaps give no NaN.
    a = idm_accel(jnp.array([10.0, 10.0, 10.0]), 15.0, jnp.array([1.0, 0.0, -3.0]), 0.0, p)
    np.testing.assert_allclose(a, -8.0)


def test_idm_no_leader_is_finite():
    p = EnvParams()
    v = jnp.array([0.0, 5.0, 20.0, 30.0])
    a = idm_accel(v, 13.0, jnp.full(4, jnp.inf), jnp.full(4, 0.0), p)
    chex.assert_tree_all_finite(a)
    np.testing.assert_allclose(
        a, np.clip(1.5 * (1.0 - (np.array(v) / 13.0) ** 4), -8.0, 1.5), rtol=1e-6
    )
    # A parked car (v_des = 0) standing still: no 0 / 0.
    chex.assert_tree_all_finite(idm_accel(0.0, 0.0, jnp.inf, 0.0, p))


# ------------------------------------------------------------------------ IDM on the ring

N_RING, B_RING, T_RING = 6, 1024, 500
RING_PARAMS = EnvParams(num_lanes=1, mobil_rate=0.0)


def _ring_scenario(key):
    """N_RING cars in one lane; bumper gaps >= 8 m.

    Speeds and gaps are independent except that a gap also holds the difference of the two
    braking distances at the 8 m/s^2 braking limit, (v_k^2 - v_lead^2)^+ / 16: without it a car
    at 20 m/s 8 m behind a standing one cannot stop, whatever the model (about 6 % of such
    draws collide).
    """
    kv, kd, kg = jax.random.split(key, 3)
    v = jax.random.uniform(kv, (N_RING,), F32, 0.0, 20.0)
    v_des = jax.random.uniform(kd, (N_RING,), F32, 8.0, 16.0)
    v_lead = jnp.roll(v, -1)
    gap = 8.0 + jax.random.uniform(kg, (N_RING,), F32, 0.0, 30.0)
    gap = gap + jnp.maximum(v**2 - v_lead**2, 0.0) / 16.0
    spacing = gap + 4.5
    s = jnp.concatenate([jnp.zeros(1, F32), jnp.cumsum(spacing)[:-1]])
    ring_length = jnp.sum(spacing)
    others = make_vehicles(s, jnp.zeros(N_RING), v, v_des, jnp.zeros(N_RING, jnp.int32))
    return others, ring_length


@jax.jit
@jax.vmap
def _ring_run(key):
    others, ring_length = _ring_scenario(key)
    params = RING_PARAMS.replace(ring_length=ring_length)
    ego = make_ego()

    def body(carry, k):
        o, min_gap, min_v = carry
        o = traffic_step(k, o, ego, params, DT)
        gap = jnp.mod(jnp.roll(o.s, -1) - o.s, ring_length) - o.length  # car k+1 leads car k
        return (o, jnp.minimum(min_gap, jnp.min(gap)), jnp.minimum(min_v, jnp.min(o.v))), None

    init = (others, jnp.inf, jnp.inf)
    (others, min_gap, min_v), _ = jax.lax.scan(body, init, jax.random.split(key, T_RING))
    return others, min_gap, min_v


def test_idm_ring_no_collisions():
    keys = jax.random.split(jax.random.PRNGKey(0), B_RING)
    others, min_gap, min_v = _ring_run(keys)
    chex.assert_tree_all_finite((others.s, others.l, others.v, others.yaw, min_gap, min_v))
    assert float(jnp.min(min_v)) >= 0.0
    # Order is preserved in one lane, so every bumper gap stayed positive for 50 s.
    assert float(jnp.min(min_gap)) > 0.0
    assert bool(jnp.all(others.lane == 0)) and bool(jnp.all(others.l == 0.0))
    # The traffic did move (no degenerate all-stopped solution).
    assert float(jnp.mean(others.v)) > 1.0


# --------------------------------------------------------------------------- Occupancy


def test_occupied_lanes_straddling():
    p = EnvParams(num_lanes=3, lane_width=3.5)  # centres +3.5, 0, -3.5; threshold 1.75 + 0.95
    l = jnp.array([0.0, 1.75, 0.85, 0.75, -2.69, -2.71, 3.5, 6.0])
    occ = occupied_lanes(l, 0.95, p, 4)
    expected = np.array(
        [
            [False, True, False, False],  # centred in lane 1: |0 - 3.5| = 3.5 > 2.7
            [True, True, False, False],  # halfway: 1.75 < 2.7 from lanes 0 and 1
            [True, True, False, False],  # 3.5 - 0.85 = 2.65 < 2.7
            [False, True, False, False],  # 3.5 - 0.75 = 2.75 > 2.7
            [False, True, True, False],  # |-2.69 - 0| = 2.69 < 2.7
            [False, False, True, False],  # 2.71 > 2.7
            [True, False, False, False],  # centred in lane 0
            [True, False, False, False],  # off the road to the left, still overlaps lane 0
        ]
    )
    np.testing.assert_array_equal(occ, expected)
    lo, hi = occupied_lane_range(l, 0.95, p)
    np.testing.assert_array_equal(lo, [1, 0, 0, 1, 1, 2, 0, 0])
    np.testing.assert_array_equal(hi, [1, 1, 1, 1, 2, 2, 0, 0])


def test_occupied_lanes_masked_and_broadcast():
    p = EnvParams(num_lanes=2, lane_width=3.5)  # centres +1.75, -1.75 (slot 2 would be -5.25)
    occ = occupied_lanes(jnp.array([[-3.5], [-1.75]]), jnp.array([0.95, 0.5]), p, 4)
    assert occ.shape == (2, 2, 4)
    # l = -3.5 would overlap slot 2 (|-3.5 + 5.25| = 1.75) but only 2 lanes exist.
    np.testing.assert_array_equal(occ[0, 0], [False, True, False, False])
    lo, hi = occupied_lane_range(jnp.array([-3.5, 20.0]), 0.95, p)
    np.testing.assert_array_equal(lo[:1], [1])
    np.testing.assert_array_equal(hi, [1, -1])  # the second occupies nothing
    assert int(lo[1]) > int(hi[1])


def test_occupied_lane_range_matches_mask():
    p = EnvParams(num_lanes=3, lane_width=3.5)
    l = jnp.linspace(-8.0, 8.0, 401)
    b = jnp.linspace(0.5, 1.3, 401)[::-1]
    occ = occupied_lanes(l, b, p, 5)
    lo, hi = occupied_lane_range(l, b, p)
    k = jnp.arange(5)
    np.testing.assert_array_equal(occ, (k >= lo[:, None]) & (k <= hi[:, None]))


# ------------------------------------------------------------------------------ MOBIL

# Two lanes: lane 0 centre +1.75, lane 1 centre -1.75. Politeness 0 so that only the follower's
# own advantage counts (the slow leader then has no reason to move), every driver considers a
# change every step (mobil_rate dt >= 1).
MOBIL_PARAMS = EnvParams(num_lanes=2, mobil_rate=20.0, mobil_politeness=0.0)


def _mobil_scene(blocker_l):
    # Car 0: s = 100, lane 1, 12 m/s, wants 15. Car 1: slow leader 50 m ahead in lane 1, 5 m/s.
    # Car 2: at s = 100 beside car 0 (blocker_l = +1.75, lane 0) or far away (s = 300).
    s2 = 100.0 if blocker_l is not None else 300.0
    return make_vehicles(
        [100.0, 150.0, s2], [-1.75, -1.75, 1.75], [12.0, 5.0, 12.0], [15.0, 5.0, 12.0], [1, 1, 0]
    )


def test_mobil_changes_to_free_lane():
    # By hand, car 0 in lane 1: gap 50 - 4.5 = 45.5, s* = 2 + 14.4 + 12 * 7 / (2 sqrt 3) = 40.649
    # a_old = 1.5 (1 - 0.4096 - (40.649 / 45.5)^2) = -0.3116. Lane 0 has no leader (car 2, half
    # a ring away, counts as behind): a_new = 1.5 (1 - 0.4096) = 0.8856. Incentive 1.197 > 0.2;
    # the new follower car 2 is 200 m behind and unaffected. So the change starts at once.
    others = _mobil_scene(None)
    ego = make_ego()
    out = step(jax.random.PRNGKey(0), others, ego, MOBIL_PARAMS, dt=DT)
    np.testing.assert_array_equal(out.target_lane, [0, 1, 0])
    assert float(out.l[0]) > -1.75 and float(out.yaw[0]) > 0.0  # moving left, heading left
    # After 8 s the change is complete: centred in lane 0, straight.
    out = rollout80(jax.random.PRNGKey(1), others, ego, MOBIL_PARAMS)
    assert int(out.lane[0]) == 0 and int(out.target_lane[0]) == 0
    np.testing.assert_allclose(out.l[0], 1.75)
    np.testing.assert_allclose(out.yaw[0], 0.0)
    np.testing.assert_array_equal(out.lane[1:], [1, 0])
    np.testing.assert_allclose(out.l[1], -1.75)


def test_mobil_lane_change_duration():
    others = _mobil_scene(None)
    params = MOBIL_PARAMS.replace(lane_change_time=4.0)
    ego = make_ego()
    o, t_done = others, None
    for i in range(60):
        o = step(jax.random.PRNGKey(i), o, ego, params, dt=DT)
        if t_done is None and float(o.l[0]) == 1.75:
            t_done = (i + 1) * DT
    # The cosine profile of 4 s, started with the 1 % progress kick: done in about 4 s.
    assert t_done is not None and 3.0 <= t_done <= 4.5, t_done


def test_mobil_blocked_by_car_beside():
    # Car 2 right beside car 0 in lane 0: the new bumper gap is negative -> no change.
    others = _mobil_scene(1.75)
    out = step(jax.random.PRNGKey(0), others, make_ego(), MOBIL_PARAMS, dt=DT)
    np.testing.assert_array_equal(out.target_lane, [1, 1, 0])
    np.testing.assert_allclose(out.l, [-1.75, -1.75, 1.75])


def test_mobil_blocked_by_unsafe_new_follower():
    # Car 2 in lane 0, 8 m behind car 0 (bumper gap 3.5 m) at 15 m/s: after the change it would
    # brake with s* = 2 + 18 + 15 * 3 / (2 sqrt 3) = 32.99, a = 1.5 (1 - 1 - (32.99 / 3.5)^2)
    # -> -8 < -3 = -b_safe. Unsafe: no change.
    others = make_vehicles(
        [100.0, 150.0, 92.0], [-1.75, -1.75, 1.75], [12.0, 5.0, 15.0], [15.0, 5.0, 15.0], [1, 1, 0]
    )
    out = step(jax.random.PRNGKey(0), others, make_ego(), MOBIL_PARAMS, dt=DT)
    np.testing.assert_array_equal(out.target_lane, [1, 1, 0])


def test_mobil_ego_is_a_follower():
    # Same, with the ego as the fast car 8 m behind in lane 0 (IDM at v_ref judges it).
    others = _mobil_scene(None)
    ego = make_ego(s=92.0, l=1.75, v=15.0, target_lane=0)
    out = step(jax.random.PRNGKey(0), others, ego, MOBIL_PARAMS, dt=DT)
    np.testing.assert_array_equal(out.target_lane, [1, 1, 0])


def test_mobil_rate_zero_never_changes():
    others = _mobil_scene(None)
    out = step(
        jax.random.PRNGKey(0), others, make_ego(), MOBIL_PARAMS.replace(mobil_rate=0.0), dt=DT
    )
    np.testing.assert_array_equal(out.target_lane, [1, 1, 0])


# ----------------------------------------------------------------- Leaders and straddling


def test_straddling_vehicle_is_a_leader_in_both_lanes():
    # Car 1 halfway between the lanes (l = 0) 20 m ahead of car 0 (lane 1) and of car 2 (lane 0):
    # both brake for it; with it centred in lane 0, car 0 (lane 1) does not.
    p = MOBIL_PARAMS.replace(mobil_rate=0.0)
    ego = make_ego()
    lead = make_vehicles(
        [100.0, 120.0, 100.0],
        [-1.75, 0.0, 1.75],
        [10.0, 0.0, 10.0],
        [10.0, 0.0, 10.0],
        [1, 0, 0],
        parked=[False, True, False],
    )
    out = step(jax.random.PRNGKey(0), lead, ego, p, dt=DT)
    # Standing leader, gap 15.5: s* = 2 + 12 + 50 / sqrt 3 = 42.87 -> clipped at -8.
    np.testing.assert_allclose(out.v, [10.0 - 0.8, 0.0, 10.0 - 0.8], rtol=1e-6)
    np.testing.assert_allclose(out.s[1], 120.0)  # parked: does not move
    centred = lead.replace(l=jnp.array([-1.75, 1.75, 1.75], F32))
    out = step(jax.random.PRNGKey(0), centred, ego, p, dt=DT)
    np.testing.assert_allclose(out.v, [10.0, 0.0, 10.0 - 0.8], rtol=1e-6)  # free: a = 0


def test_ego_is_a_leader_across_the_seam():
    # Ego at s = 2 in lane 1, car 0 at s = 390 on a 400 m ring: centre distance 12 m, gap 7.5 m.
    p = MOBIL_PARAMS.replace(mobil_rate=0.0)
    others = make_vehicles(
        [390.0, 200.0, 300.0],
        [-1.75, 1.75, 1.75],
        [10.0, 10.0, 10.0],
        [10.0, 10.0, 10.0],
        [1, 0, 0],
    )
    ego = make_ego(s=2.0, l=-1.75, v=10.0, target_lane=1)
    out = step(jax.random.PRNGKey(0), others, ego, p, dt=DT)
    # s* = 2 + 12 = 14, a = 1.5 (1 - 1 - (14 / 7.5)^2) = -5.2267; v' = 10 - 0.52267
    np.testing.assert_allclose(out.v[0], 10.0 - 0.1 * 1.5 * (14.0 / 7.5) ** 2, rtol=1e-5)
    # s' = 390 + 10 * 0.1 - 0.5 * 5.2267 * 0.01 = 390.97387 (no wrap needed)
    np.testing.assert_allclose(
        out.s[0], 390.0 + 1.0 - 0.5 * 1.5 * (14.0 / 7.5) ** 2 * 0.01, rtol=1e-6
    )
    # Car 1 follows car 2 100 m ahead: a = -1.5 (14 / 95.5)^2 = -0.032236; car 2 is free.
    np.testing.assert_allclose(out.v[1:], [10.0 - 0.15 * (14.0 / 95.5) ** 2, 10.0], rtol=1e-6)


def test_station_wraps_and_no_backward_roll():
    p = MOBIL_PARAMS.replace(mobil_rate=0.0)
    # Car 0 crosses the seam; car 1 at 0.5 m/s brakes hard behind a parked car 3.5 m ahead.
    others = make_vehicles(
        [399.5, 100.0, 105.0],
        [1.75, -1.75, -1.75],
        [10.0, 0.5, 0.0],
        [10.0, 10.0, 0.0],
        [0, 1, 1],
        parked=[False, False, True],
    )
    out = step(jax.random.PRNGKey(0), others, make_ego(), p, dt=DT)
    np.testing.assert_allclose(out.s[0], 0.5, atol=1e-4)  # 399.5 + 1 - 400
    # Gap 0.5 m -> a = -8: v' = max(0.5 - 0.8, 0) = 0, advance max(0, 0.05 - 0.04) = 0.01 m.
    np.testing.assert_allclose(out.v[1], 0.0)
    np.testing.assert_allclose(out.s[1], 100.01, rtol=1e-6)
    out2 = step(jax.random.PRNGKey(1), out, make_ego(), p, dt=DT)
    np.testing.assert_allclose(out2.s[1], out.s[1])  # stopped: stays


def test_parked_and_inactive_do_not_move():
    p = MOBIL_PARAMS
    others = make_vehicles(
        [100.0, 150.0, 200.0],
        [-1.75, 0.3, 1.75],
        [10.0, 3.0, 10.0],
        [10.0, 5.0, 10.0],
        [1, 1, 0],
        parked=[False, True, False],
        active=[True, True, False],
    )
    out = step(jax.random.PRNGKey(0), others, make_ego(), p, dt=DT)
    for name in ("s", "l", "v", "yaw", "lane", "target_lane"):
        np.testing.assert_array_equal(getattr(out, name)[1:], getattr(others, name)[1:], name)


# ------------------------------------------------------------------------ Yielding to ego


def test_cooperative_yielding():
    # Car 0 in lane 1 at its desired speed (free a = 0). The ego 15 m ahead in lane 0 signals a
    # change into lane 1. Ego as leader: gap 15 - 4.5 = 10.5, s* = 2 + 12 + 10 * 2 / (2 sqrt 3)
    # = 19.7735, a = 1.5 (0 - (19.7735 / 10.5)^2) = -5.3196.
    p = MOBIL_PARAMS.replace(mobil_rate=0.0)
    a_ego = -1.5 * ((14.0 + 10.0 / np.sqrt(3.0)) / 10.5) ** 2
    ego = make_ego(s=115.0, l=1.75, v=8.0, target_lane=1)
    v_new = []
    for coop in (0.0, 0.5, 1.0):
        others = make_vehicles(
            [100.0, 300.0, 200.0],
            [-1.75, 1.75, 1.75],
            [10.0, 10.0, 10.0],
            [10.0, 10.0, 10.0],
            [1, 0, 0],
            coop=[coop, 1.0, 1.0],
        )
        v_new.append(float(step(jax.random.PRNGKey(0), others, ego, p, dt=DT).v[0]))
    np.testing.assert_allclose(v_new, [10.0, 10.0 + 0.05 * a_ego, 10.0 + 0.1 * a_ego], rtol=1e-5)
    # Not signalling (target lane 0 = its own lane), or more than 60 m ahead: nobody yields.
    for e in (
        make_ego(s=115.0, l=1.75, v=8.0, target_lane=0),
        make_ego(s=170.0, l=1.75, v=8.0, target_lane=1),
    ):
        others = make_vehicles(
            [100.0, 300.0, 200.0],
            [-1.75, 1.75, 1.75],
            [10.0, 10.0, 10.0],
            [10.0, 10.0, 10.0],
            [1, 0, 0],
            coop=[1.0, 1.0, 1.0],
        )
        np.testing.assert_allclose(step(jax.random.PRNGKey(0), others, e, p, dt=DT).v[0], 10.0)


# ------------------------------------------------------------------------- Pedestrians


def test_pedestrians_step():
    peds = Pedestrians.free(
        s=jnp.array([10.0, 20.0, 30.0], F32),
        l=jnp.array([5.0, 5.9, 5.0], F32),
        vs=jnp.array([1.0, 0.0, 1.0], F32),
        vl=jnp.array([-0.5, 2.0, 1.0], F32),
        l_lo=jnp.array([4.0, 4.0, 4.0], F32),
        l_hi=jnp.array([6.0, 6.0, 6.0], F32),
        radius=jnp.full(3, 0.3, F32),
        active=jnp.array([True, True, False]),
    )
    out = pedestrians_step(peds, 0.1)
    np.testing.assert_allclose(out.s, [10.1, 20.0, 30.0], rtol=1e-6)
    # Ped 1: 5.9 + 0.2 = 6.1 passes l_hi = 6 -> reflected to 5.9, walking back.
    np.testing.assert_allclose(out.l, [4.95, 5.9, 5.0], rtol=1e-6)
    np.testing.assert_allclose(out.vl, [-0.5, -2.0, 1.0])
    # Back and forth: stays within [l_lo, l_hi] for a long walk.
    walk = jax.jit(lambda p: jax.lax.fori_loop(0, 200, lambda i, q: pedestrians_step(q, 0.1), p))
    out = walk(peds)
    assert bool(jnp.all((out.l >= 4.0) & (out.l <= 6.0)))
    np.testing.assert_allclose(out.s[0], 10.0 + 20.0, rtol=1e-5)


# --------------------------------------------------------------------------- the named steps
# Two lanes of 3.5 m: lane 0 (left) centred at l = +1.75, lane 1 at -1.75; a body of half width
# 0.95 occupies a lane when its centre is within 1.75 + 0.95 = 2.7 m of the lane's centre.
TWO = EnvParams(num_lanes=2)
L0, L1 = 1.75, -1.75


def _idm_np(v, v_des, gap, v_lead, a=1.5, b=2.0, t_h=1.2, s0=2.0):
    """The others' IDM (defaults idm_a, idm_b, idm_T, idm_s0) written out in float64."""
    s_star = s0 + max(0.0, v * t_h + v * (v - v_lead) / (2.0 * np.sqrt(a * b)))
    return a * (1.0 - (v / v_des) ** 4 - (s_star / gap) ** 2)


def _steps(others, ego, params):
    occ = occupancy(others, ego, params)
    bodies = traffic_bodies(others, ego, occ, params)
    return occ, bodies, leaders(others, bodies, occ, params)


def test_leaders_by_hand():
    """A (s = 10) and B (s = 40) in lane 1, C (s = 25) in lane 0, the ego off the road: A's
    leader is B 30 m ahead, B and C have none (A is behind B; nothing ahead in lane 0); B's
    follower is A 30 m back, A has none; A's left leader is C 15 m ahead, B's left follower C
    15 m back; C's right leader is B and its right follower A, both 15 m away."""
    others = make_vehicles([10.0, 40.0, 25.0], [L1, L1, L0], [10, 8, 9], [15] * 3, [1, 1, 0])
    _, _, near = _steps(others, make_ego(), TWO)
    inf = np.inf
    np.testing.assert_allclose(near["own"].d, [30.0, inf, inf])
    np.testing.assert_allclose(near["own"].v[0], 8.0)  # B's speed
    np.testing.assert_allclose(near["cur_foll"].d, [inf, 30.0, inf])
    np.testing.assert_allclose(near["left_lead"].d[0], 15.0)
    np.testing.assert_allclose(near["left_foll"].d[1], 15.0)
    np.testing.assert_allclose([near["right_lead"].d[2], near["right_foll"].d[2]], [15.0, 15.0])
    np.testing.assert_allclose(near["right_lead"].v[2], 8.0)  # B
    np.testing.assert_allclose(near["right_foll"].v[2], 10.0)  # A
    # The ego in lane 1 at s = 20 (between A and B) is A's leader instead, 10 m ahead.
    ego = make_ego(s=20.0, l=L1, v=5.0)
    _, _, near = _steps(others, ego, TWO)
    assert bool(near["own"].is_ego[0])
    np.testing.assert_allclose([near["own"].d[0], near["own"].v[0]], [10.0, 5.0])


def test_idm_step_by_hand():
    """A (lane 1, 10 m/s, wants 15) 30 m behind B (8 m/s): bumper gap 25.5 m, the numpy IDM.
    C (lane 0, 10 m/s, free road, coop 0.5) with the ego 20 m ahead in lane 1 signalling lane
    0: a = 0.5 a_free + 0.5 min(a_free, a_behind_ego); without the signal a = a_free."""
    others = make_vehicles(
        [0.0, 30.0, 100.0], [L1, L1, L0], [10, 8, 10], [15, 8, 15], [1, 1, 0], coop=[0, 0, 0.5]
    )
    want_a = _idm_np(10.0, 15.0, 25.5, 8.0)
    a_free = 1.5 * (1.0 - (10.0 / 15.0) ** 4)
    a_ego = _idm_np(10.0, 15.0, 20.0 - 4.5, 8.0)
    assert a_ego < a_free  # so the min is the ego's
    for target, want_c in ((0, 0.5 * a_free + 0.5 * a_ego), (1, a_free)):
        ego = make_ego(s=120.0, l=L1, v=8.0, target_lane=target)
        occ, _, near = _steps(others, ego, TWO)
        got = idm_step(others, ego, near["own"], occ, TWO)
        np.testing.assert_allclose([got[0], got[2]], [want_a, want_c], rtol=1e-5, atol=1e-6)


def test_mobil_step_changes_when_the_incentive_beats_the_threshold():
    """Car 0 (lane 1, 12 m/s, wants 15) 50 m behind a 5 m/s leader, lane 0 free (car 2 half a
    ring away counts as behind): incentive a_new - a_old = IDM on a free road minus IDM at the
    45.5 m bumper gap (politeness 0). With the threshold just below it car 0 targets lane 0, just
    above it keeps lane 1; a vehicle that does not consider a change (mobil_rate 0) keeps."""
    others = _mobil_scene(None)
    ego = make_ego()
    incentive = 1.5 * (1.0 - (12.0 / 15.0) ** 4) - _idm_np(12.0, 15.0, 45.5, 5.0)
    np.testing.assert_allclose(incentive, 1.1972, atol=1e-4)  # the test above, by hand
    key = jax.random.PRNGKey(0)
    for a_th, rate, want in ((incentive - 0.01, 20.0, 0), (incentive + 0.01, 20.0, 1),
                             (incentive - 0.01, 0.0, 1)):  # fmt: skip
        params = MOBIL_PARAMS.replace(mobil_threshold=F32(a_th), mobil_rate=F32(rate))
        occ, bodies, near = _steps(others, ego, params)
        target = mobil_step(key, others, ego, near, bodies, occ, params, DT)
        assert int(target[0]) == want, (a_th, rate)
        np.testing.assert_array_equal(target[1:], [1, 0])


def test_integrate_by_hand():
    """dt = 0.5 s. Car 0 keeps its lane at 10 m/s with a = 1: v = 10.5, s += 10 x 0.5 + 0.5 x
    0.25 = 5.125. Car 1 starts a change from lane 1 to lane 0: progress floor 0.01, lateral
    speed (pi 3.5 / 4) sqrt(0.01 x 0.99), l += 0.5 of it, yaw = atan2(l_dot, 10), the station
    step shortened by cos(yaw). Car 2 at 1 m/s brakes at -4: stops without rolling back (v = 0,
    s += max(0, 0.5 - 0.5) = 0). Car 3 is parked: nothing moves."""
    others = make_vehicles(
        [10.0, 50.0, 90.0, 130.0], [L1] * 4, [10, 10, 1, 0], [15] * 4, [1] * 4,
        parked=[False, False, False, True],
    )  # fmt: skip
    accel = jnp.asarray([1.0, 1.0, -4.0, 1.0], F32)
    target = jnp.asarray([1, 0, 1, 0], jnp.int32)
    out = integrate(others, accel, target, TWO, 0.5)
    lat = np.pi * 3.5 / 4.0 * np.sqrt(0.01 * 0.99)
    yaw = np.arctan2(lat, 10.0)
    np.testing.assert_allclose(out.v, [10.5, 10.5, 0.0, 0.0], rtol=1e-6)
    np.testing.assert_allclose(out.s, [15.125, 50.0 + 5.125 * np.cos(yaw), 90.0, 130.0], rtol=1e-6)
    np.testing.assert_allclose(out.l, [L1, L1 + 0.5 * lat, L1, L1], rtol=1e-5)
    np.testing.assert_allclose(out.yaw, [0.0, yaw, 0.0, 0.0], atol=1e-6)
    np.testing.assert_array_equal(out.target_lane, [1, 0, 1, 1])  # the parked car keeps its own
    np.testing.assert_array_equal(out.lane, [1, 1, 1, 1])


def test_traffic_step_is_its_named_steps():
    """traffic_step == integrate(idm_step, mobil_step) on the MOBIL scene, field by field."""
    others, ego, key = _mobil_scene(1.75), make_ego(), jax.random.PRNGKey(3)
    occ, bodies, near = _steps(others, ego, MOBIL_PARAMS)
    accel = idm_step(others, ego, near["own"], occ, MOBIL_PARAMS)
    target = mobil_step(key, others, ego, near, bodies, occ, MOBIL_PARAMS, DT)
    want = integrate(others, accel, target, MOBIL_PARAMS, DT)
    got = traffic_step(key, others, ego, MOBIL_PARAMS, DT)
    chex.assert_trees_all_close(got, want, rtol=1e-6, atol=1e-6)


if __name__ == "__main__":
    raise SystemExit(pytest.main([__file__, "-q"]))

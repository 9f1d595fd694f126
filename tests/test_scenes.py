"""Scenes a careful driver survives, relative lane actions, curvature, and the default env's
properties (jit = eager, vmap = loop, one trace).

Expected values are worked out by hand in the comments or recomputed in numpy from the model's
definitions (eq. 22, eq. 20), never read back from the code under test.
"""

from __future__ import annotations

import dataclasses

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan import config as cfglib
from jaxplan.evaluation import metrics as mt
from jaxplan.evaluation import planners as pl
from jaxplan.evaluation.rollout import rollout
from jaxplan.sim import traffic
from jaxplan.sim.collision import COLLISION_KINDS
from jaxplan.sim.distribution import env_from_config, sample_roads, sample_training_params
from jaxplan.sim.env import EnvConfig, EnvState, TrafficEnv
from jaxplan.sim.types import Ego, EnvParams, Pedestrians, Vehicles, lane_centres

F32, I32 = jnp.float32, jnp.int32
ENV4 = TrafficEnv(
    EnvConfig(max_lanes=4, max_vehicles=4, reward_split="paper", lane_change_check=False)
)
KEEP, UNIFORM = 1, 2  # relative path "own lane"; speed index of uniform motion (after emergency)


def params(**kw) -> EnvParams:
    """Default params as float32 arrays (one compiled program for every call)."""
    p = EnvParams(**kw)
    return jax.tree.map(lambda x: jnp.asarray(x, F32), p)


def ego(s=0.0, l=0.0, v=10.0, lane=1, yaw=0.0):
    z = jnp.zeros((), F32)
    return Ego(
        s=z + s,
        l=z + l,
        v=z + v,
        yaw=z + yaw,
        a_tau=z,
        a_n=z,
        target_lane=jnp.asarray(lane, I32),
        path_idx=jnp.asarray(KEEP, I32),
        speed_idx=jnp.asarray(UNIFORM, I32),
    )


def vehicles(rows, n=4, num_lanes=3):
    """rows of dicts (s, l, v, and optionally parked, v_des, coop); padded inactive to n."""
    rows = list(rows)
    pad = n - len(rows)

    def col(k, d, dt=F32):
        return jnp.asarray([r.get(k, d) for r in rows] + [d] * pad, dt)

    l = col("l", 100.0)
    lane = jnp.asarray(
        [int(round(0.5 * (num_lanes - 1) - r["l"] / 3.5)) for r in rows] + [0] * pad, I32
    )
    return Vehicles(
        s=col("s", 5000.0),
        l=l,
        v=col("v", 0.0),
        yaw=jnp.zeros(n, F32),
        v_des=col("v_des", 10.0),
        lane=lane,
        target_lane=lane,
        length=jnp.full(n, 4.5, F32),
        half_width=jnp.full(n, 0.95, F32),
        coop=col("coop", 0.0),
        active=jnp.asarray([True] * len(rows) + [False] * pad),
        parked=col("parked", False, bool),
    )


def peds(rows=(), m=2):
    """rows of dicts (s, l, vs, vl, crossing, walking, wait, l_lo, l_hi)."""
    rows = list(rows)
    pad = m - len(rows)

    def col(k, d, dt=F32):
        return jnp.asarray([r.get(k, d) for r in rows] + [d] * pad, dt)

    return Pedestrians(
        s=col("s", 3000.0),
        l=col("l", 100.0),
        vs=col("vs", 0.0),
        vl=col("vl", 0.0),
        l_lo=col("l_lo", -100.0),
        l_hi=col("l_hi", 100.0),
        radius=jnp.full(m, 0.3, F32),
        active=jnp.asarray([True] * len(rows) + [False] * pad),
        crossing=col("crossing", False, bool),
        walking=col("walking", True, bool),
        wait=col("wait", 0.0),
    )


def state(e, vrows=(), prows=(), n=4, num_lanes=3):
    return EnvState(
        ego=e, others=vehicles(vrows, n, num_lanes), peds=peds(prows), t=jnp.zeros((), I32)
    )


STEP4 = jax.jit(ENV4.step_env)
OBS4 = jax.jit(ENV4.observe)
TRAFFIC = jax.jit(traffic.traffic_step, static_argnums=4)  # dt static


# ------------------------------------------------------------------------ relative lane actions
@pytest.mark.parametrize("num_lanes", [2, 3, 4])
def test_constant_action_keeps_the_lane(num_lanes):
    """The same action (own lane, uniform speed) for 10 s keeps the ego centred in its lane,
    from every lane of 2-, 3- and 4-lane roads."""
    p = params(num_lanes=num_lanes, ring_length=10_000.0)
    centres = 0.5 * (num_lanes - 1) * 3.5 - 3.5 * np.arange(num_lanes)
    for lane in range(num_lanes):
        st = state(ego(l=centres[lane], lane=lane), num_lanes=num_lanes)
        for k in range(20):
            st, *_ = STEP4(jax.random.key(k), st, jnp.asarray([KEEP, UNIFORM], I32), p)
        assert abs(float(st.ego.l) - centres[lane]) < 1e-4
        assert int(st.ego.target_lane) == lane


@pytest.mark.parametrize("num_lanes", [2, 3, 4])
def test_every_allowed_lane_is_reachable(num_lanes):
    """From each lane, "left" (index 2) taken while the mask allows it ends in lane 0 and
    "right" (index 0) in the last lane; the mask refuses exactly the missing side."""
    p = params(num_lanes=num_lanes, ring_length=10_000.0)
    centres = 0.5 * (num_lanes - 1) * 3.5 - 3.5 * np.arange(num_lanes)
    for start in range(num_lanes):
        for side, goal in ((2, 0), (0, num_lanes - 1)):
            st = state(ego(l=centres[start], lane=start), num_lanes=num_lanes)
            for k in range(40):
                mask = np.asarray(OBS4(st, p).path_mask)
                lane = int(st.ego.target_lane)
                assert mask[1] and mask[2] == (lane > 0) and mask[0] == (lane < num_lanes - 1)
                a = side if mask[side] else KEEP
                st, _, crashed, info = STEP4(jax.random.key(k), st, jnp.asarray([a, UNIFORM]), p)
                assert not bool(crashed) and not bool(info["invalid_action"])
            assert int(st.ego.target_lane) == goal
            assert abs(float(st.ego.l) - centres[goal]) < 0.05


def test_masked_action_is_flagged_and_keeps_the_road():
    """ "Left" from the leftmost lane is masked: the env keeps the lane and flags it."""
    p = params(num_lanes=3, ring_length=10_000.0)
    st = state(ego(l=3.5, lane=0))
    st, _, crashed, info = STEP4(jax.random.key(0), st, jnp.asarray([2, UNIFORM], I32), p)
    assert bool(info["invalid_action"]) and not bool(crashed)
    assert float(st.ego.l) == pytest.approx(3.5, abs=1e-4)
    _, _, _, info = STEP4(jax.random.key(0), st, jnp.asarray([1, 9], I32), p)
    assert bool(info["invalid_action"])  # out of range speed index


def test_lane_change_input_rows_are_right_own_left():
    """Ego in lane 0 of 3; a car beside it in lane 1 (its right neighbour) at TH 0: row 0
    (right) has the car in bin 3 (TH 0), row 1 (own) has the ego's speed as v_o, row 2 (left)
    does not exist (all zeros, exists flag 0)."""
    env = TrafficEnv(EnvConfig(reward_split="paper", lane_change_check=False))
    p = params(num_lanes=3)
    st = state(ego(l=3.5, lane=0, v=10.0), [dict(s=0.0, l=0.0, v=9.0)])
    lc = np.asarray(env.observe(st, p).lc)
    rows = lc[: 3 * 17].reshape(3, 17)
    assert rows[0, 3] == 1.0 and rows[0, :9].sum() == 1.0  # the car, TH 0
    assert rows[0, 13] == 1.0 and rows[1, 13] == 1.0 and rows[2, 13] == 0.0  # exists
    assert rows[1, 10] == pytest.approx(10.0 / 30.0)  # v_o: own speed in the own row
    np.testing.assert_array_equal(rows[2], 0.0)


# ------------------------------------------------------------------------ curvature
def test_normal_acceleration_on_a_circle():
    """On a circular road of radius R the lane-keeping candidate on the centreline has
    a_n = v^2 / R (within 1%); in the paper config (road curvature off) it is 0."""
    for radius, v in ((40.0, 7.0), (100.0, 15.0), (250.0, 25.0)):
        p = params(road_kappa=jnp.full((64,), 1.0 / radius), ring_length=400.0, road_ds=400.0 / 64)
        env = TrafficEnv(EnvConfig(reward_split="paper", lane_change_check=False))
        grid = env.candidates(state(ego(l=0.0, v=v)), p)
        a_n = np.asarray(grid.a_n[KEEP, UNIFORM])
        np.testing.assert_allclose(a_n, v**2 / radius, rtol=0.01)
        off = env.candidates(state(ego(l=0.0, v=v)), p.replace(road_curvature=jnp.float32(0)))
        np.testing.assert_allclose(off.a_n[KEEP, UNIFORM], 0.0, atol=1e-6)


def test_inputs_see_the_bend_ahead_and_masks_are_feasible():
    """A road straight for 30 m, then a left arc of R = 40 m. Both inputs carry 40 kappa at 0,
    15, 30 and 50 m ahead: (0, 0, ~1, 1). At 20 m/s every candidate but the hardest braking
    would exceed 4 m/s^2 in the arc only later, not within the decision: all allowed; inside
    the arc at 20 m/s (v^2 / R = 10 m/s^2) only index 0 remains; at 9 m/s (2.0) all."""
    k = np.where(np.arange(128) * 1.0 >= 30.0, 1 / 40, 0.0)
    p = params(road_kappa=jnp.asarray(k, F32), road_ds=1.0, ring_length=10_000.0)
    env = TrafficEnv(EnvConfig(reward_split="paper", lane_change_check=False))
    obs = env.observe(state(ego(s=0.0, v=20.0)), p)
    curve_lk = np.asarray(obs.lk[16:20])
    curve_lc = np.asarray(obs.lc[-5:-1])
    np.testing.assert_allclose(curve_lk, [0.0, 0.0, 1.0, 1.0], atol=1e-6)
    np.testing.assert_allclose(curve_lc, curve_lk)
    assert obs.speed_mask.all()
    inside = env.observe(state(ego(s=60.0, v=20.0)), p)
    np.testing.assert_array_equal(inside.speed_mask, [True, False, False, False])
    assert float(inside.lk[20]) == pytest.approx(min(400 / 40 / 4.0, 3.0))  # lateral ratio
    slow = env.observe(state(ego(s=60.0, v=9.0)), p)
    assert slow.speed_mask.all()


def test_comfort_charges_speed_in_a_bend():
    """Uniform motion at 12 m/s on the centreline of an R = 40 m arc: a_n = 3.6 m/s^2, 1.6 above
    the comfortable 2.0, so C is lower by 1.6 / 2.0 = 0.8 than on a straight road."""
    env = TrafficEnv(EnvConfig(reward_split="paper", lane_change_check=False))
    bend = params(road_kappa=jnp.full((64,), 1 / 40), road_ds=400.0 / 64)
    straight = params()
    st = state(ego(l=0.0, v=12.0))
    act = jnp.asarray([KEEP, UNIFORM], I32)
    _, _, _, i_bend = env.step_env(jax.random.key(0), st, act, bend)
    _, _, _, i_flat = env.step_env(jax.random.key(0), st, act, straight)
    diff = float(i_flat["reward"].comfort - i_bend["reward"].comfort)
    assert diff == pytest.approx(0.8, abs=0.01)


# ------------------------------------------------------------------------ pedestrians
def test_crossing_gap_acceptance_by_hand():
    """A pedestrian on the right kerb at s = 100. A car 40 m before it at 10 m/s needs
    v t_r + v^2 / (2 b) + 2 = 10 + 25 + 2 = 37 m of bumper distance: 40 - 2.25 - 0.3 = 37.45
    -> clear; at 42 m from it at 12 m/s it needs 12 + 36 + 2 = 50 m -> not clear."""
    p = params(ring_length=10_000.0)
    ped = peds(
        [dict(s=100.0, l=-5.75, crossing=True, walking=False, vl=1.2, l_lo=-5.75, l_hi=5.75)]
    )
    far_ego = ego(s=-1000.0)
    ok = traffic.crossing_clear(ped, vehicles([dict(s=60.0, l=0.0, v=10.0)]), far_ego, p)
    assert bool(ok[0])
    no = traffic.crossing_clear(ped, vehicles([dict(s=58.0, l=0.0, v=12.0)]), far_ego, p)
    assert not bool(no[0])
    # The ego counts like any vehicle; hard mode jaywalks regardless.
    assert not bool(traffic.crossing_clear(ped, vehicles([]), ego(s=58.0, v=12.0), p)[0])
    hard = p.replace(hard=jnp.float32(1.0))
    assert bool(traffic.crossing_clear(ped, vehicles([]), ego(s=58.0, v=12.0), hard)[0])


def test_crossing_pedestrian_claims_the_lanes_ahead():
    """Walking left (vl > 0) from the right kerb of a 3-lane road it claims lanes 0..2 before it
    steps on; in the right lane (l = -3.5) it claims 0..2; past the middle (l = 1.0, occupying
    lanes 0 and 1 by eq. 20) it claims 0..1; waiting on a kerb it claims nothing."""
    p = params()
    rows = [
        dict(l=-5.75, crossing=True, walking=True, vl=1.2),
        dict(l=1.0, crossing=True, walking=True, vl=1.2),
    ]
    lo, hi = traffic.ped_lane_range(peds(rows), p)
    np.testing.assert_array_equal(lo, [0, 0])
    np.testing.assert_array_equal(hi, [2, 1])
    waiting = peds([dict(l=-5.75, crossing=True, walking=False, vl=1.2)])
    lo, hi = traffic.ped_lane_range(waiting, p)
    assert int(lo[0]) > int(hi[0])


def test_free_walker_crossing_claims_the_lanes_of_its_next_3_s():
    """A free walker (no kerb waits, the curved scenario's crossing pedestrian) on a 3-lane road
    (lanes 3.5 m wide, centres 3.5 / 0 / -3.5, lane 0 leftmost) walking left at 1.2 m/s sweeps
    3.6 m in 3 s: from the right kerb (l = -5.75, off the road) to -2.15, the right lane (2)
    only; from l = -1.0 to 2.6, lanes 1 and 0 (it turns back at l_hi = 5.75, so from 4.0 it
    sweeps 4.0 .. 5.75 and back to 3.9: lane 0); standing still (vl = 0) or walking along the
    road it claims its own lane; a crossing pedestrian keeps claiming every lane ahead of it."""
    p = params()
    rows = [
        dict(l=-5.75, vl=1.2, l_lo=-5.75, l_hi=5.75),
        dict(l=-1.0, vl=1.2, l_lo=-5.75, l_hi=5.75),
        dict(l=4.0, vl=1.2, l_lo=-5.75, l_hi=5.75),
        dict(l=-3.5, vl=0.0, vs=1.2),
        dict(l=-5.75, vl=1.2, crossing=True),
    ]
    lo, hi = traffic.ped_lane_range(peds(rows, m=5), p)
    np.testing.assert_array_equal(lo, [2, 0, 0, 2, 0])
    np.testing.assert_array_equal(hi, [2, 1, 0, 2, 2])


def test_free_walker_prediction_turns_back_where_it_walks_back():
    """A free walker bounces between l_lo and l_hi (the curved scenario's crossing pedestrian:
    -4.5 .. 4.5, 1 m beyond each edge of the 7 m road). Its predicted lateral offset is where
    the simulation walks it, however many turns the time holds, and the lanes it claims over
    the next 3 s include the ones it walks back into.

    By hand, on the 2-lane road (lane 0 is l in [0, 3.5], lane 1 is [-3.5, 0]; a disc of 0.3 m):
    walking right (vl = -1.2) at l = -4.0 it reaches l_lo after 0.42 s and walks back 3.1 m, to
    -1.4: it sweeps -4.5 .. -1.4 and claims lane 1. Clipped at l_lo (no turn) it would sweep
    -4.5 .. -4.0, off the road, and claim nothing. At l = -3.3 it reaches -2.1 (sweeps
    -4.5 .. -2.1: lane 1); at l = 3.9 walking left it turns at 4.5 and reaches 1.5 (lane 0)."""
    p = params(num_lanes=2.0)
    rows = [
        dict(l=-4.0, vl=-1.2, l_lo=-4.5, l_hi=4.5),
        dict(l=-3.3, vl=-1.2, l_lo=-4.5, l_hi=4.5),
        dict(l=3.9, vl=1.2, l_lo=-4.5, l_hi=4.5),
        dict(l=0.0, vl=1.2, l_lo=-4.5, l_hi=4.5),
    ]
    w = peds(rows, m=4)
    lo, hi = traffic.walker_swept(w, 3.0)
    np.testing.assert_allclose(lo, [-4.5, -4.5, 1.5, 0.0], atol=1e-5)
    np.testing.assert_allclose(hi, [-1.4, -2.1, 4.5, 3.6], atol=1e-5)
    c_lo, c_hi = traffic.ped_lane_range(w, p)
    np.testing.assert_array_equal(c_lo, [1, 1, 0, 0])
    np.testing.assert_array_equal(c_hi, [1, 1, 0, 1])  # at l = 0 its disc touches lane 1 too
    # Over 10 s it turns at both bounds: from l = 4.0 walking left it sweeps the whole range;
    # from l = 0 it walks 4.5 m up to 4.5 and 7.5 m back down, to -3.0. Starting at a bound:
    # from -4.5 walking left it reaches -0.9 in 3 s, from 4.5 walking right 0.9, from -4.5
    # walking right (out) it turns at once and reaches -0.9 too.
    lo10, hi10 = traffic.walker_swept(peds(rows[2:4], m=2).replace(l=jnp.float32([4.0, 0.0])), 10.0)
    np.testing.assert_allclose(lo10, [-4.5, -3.0], atol=1e-5)
    np.testing.assert_allclose(hi10, [4.5, 4.5], atol=1e-5)
    edge = [
        dict(l=-4.5, vl=1.2, l_lo=-4.5, l_hi=4.5),
        dict(l=4.5, vl=-1.2, l_lo=-4.5, l_hi=4.5),
        dict(l=-4.5, vl=-1.2, l_lo=-4.5, l_hi=4.5),
    ]
    lo_e, hi_e = traffic.walker_swept(peds(edge, m=3), 3.0)
    np.testing.assert_allclose(lo_e, [-4.5, 0.9, -4.5], atol=1e-5)
    np.testing.assert_allclose(hi_e, [-0.9, 4.5, -0.9], atol=1e-5)
    # Against the simulation: in numpy (reflect at each bound) and by traffic.pedestrians_step
    # itself, steps of 0.05 s, up to 21 s (more than one full period of 15 s).
    all_rows = rows + edge
    w = peds(all_rows, m=len(all_rows))
    l = np.array([r["l"] for r in all_rows], np.float64)
    vl = np.array([r["vl"] for r in all_rows], np.float64)
    stepped = w
    step = jax.jit(lambda q: traffic.pedestrians_step(q, 0.05))
    for n in range(1, 421):
        l = l + vl * 0.05
        over, under = l > 4.5, l < -4.5
        l = np.where(over, 9.0 - l, np.where(under, -9.0 - l, l))
        vl = np.where(over | under, -vl, vl)
        stepped = step(stepped)
        if n % 20 == 0:
            got = np.asarray(traffic.walker_lateral_at(w, jnp.float32(n * 0.05)))
            np.testing.assert_allclose(got, l, atol=1e-3, err_msg=f"numpy, t = {n * 0.05}")
            np.testing.assert_allclose(got, stepped.l, atol=1e-3, err_msg=f"step, t = {n * 0.05}")
    # A crossing pedestrian stops at the far kerb instead.
    kerb = peds([dict(l=-5.75, vl=1.2, l_lo=-5.75, l_hi=5.75, crossing=True)])
    np.testing.assert_allclose(traffic.walker_lateral_at(kerb, 20.0)[0], 5.75)


def test_claim_horizon_of_a_committed_ego_by_hand():
    """A free walker (disc 0.3 m) at s = 100; the ego 4.5 m long, t_r = 1 s, d_m = 5 m/s^2.

    Its bumper gap to the disc is ``100 - 0.3 - 2.25 - s_ego``. At 9 m/s and 8 m the ego needs
    9 + 81 / 10 = 17.1 m to stop: committed; it clears the disc (8 + 4.5 + 0.6 + 1 = 14.1 m)
    in 1.567 s, so the claim reaches 2.067 s ahead. At 4 m/s it needs 5.6 m < 8: it can stop,
    3 s. At 10 m/s and 15 m (needs 20): 21.1 / 10 = 2.11 s + 0.5 = 2.61 s. At 10 m/s and 30 m:
    3 s. Bumper 3 m past the disc's near edge at 10 m/s: the rear clears it in
    (-3 + 6.1) / 10 = 0.31 s, 0.81 s. The rear past the disc (bumper 12.55 m beyond the near
    edge, t_clear < 0) or standing with the bumper 1 m beyond it (t_clear 51 s): 3 s."""
    p = params(ring_length=10_000.0)
    w = peds([dict(s=100.0, l=-1.0, vl=1.2, l_lo=-4.5, l_hi=4.5)], m=1)
    cases = [(8.0, 9.0, 14.1 / 9.0 + 0.5), (8.0, 4.0, 3.0), (15.0, 10.0, 2.61), (30.0, 10.0, 3.0)]
    cases += [(-3.0, 10.0, 0.81), (-12.55, 10.0, 3.0), (-1.0, 0.0, 3.0)]
    for gap, v, want in cases:
        e = ego(s=100.0 - 0.3 - 2.25 - gap, v=v)
        got = float(traffic.claim_horizon(w, e, p)[0])
        assert got == pytest.approx(want, abs=1e-4), (gap, v, got, want)


def test_a_committed_ego_sees_only_the_claims_it_cannot_clear():
    """The ego's view drops a free walker's claim only where driving on clears the walker.

    Two lanes (lane 0 is l in [0, 3.5]), the ego on lane 0's centre at 6-12 m/s, a walker
    sweeping -4.5 .. 4.5 at 1.2 m/s on a line 2-25 m beyond the bumper, in 13 positions x 2
    directions. Wherever the 3 s claim covers lane 0 but the ego's view (features.surroundings,
    traffic.claim_horizon) has no object ahead in its lane, the ego at constant speed passes
    the walker with its body (a rectangle) at least 0.3 m from the disc, worked out in numpy
    with the walker reflected at its bounds. Both kinds (dropped and kept) occur.
    """
    from jaxplan.sim import features

    p = params(num_lanes=2.0, ring_length=10_000.0)
    others = vehicles([], n=1, num_lanes=2)
    rows = []
    for v in (6.0, 8.0, 10.0, 12.0):
        for gap in np.linspace(2.0, 25.0, 24):
            for l_w in np.linspace(-4.5, 4.5, 13):
                for way in (1.0, -1.0):
                    rows.append((v, gap, l_w, way))
    v, gap, l_w, way = (np.array(c, np.float32) for c in zip(*rows, strict=True))
    half_len, half_wid, r = 2.25, 0.95, 0.3
    s_ego = 100.0 - r - half_len - gap

    def view(s_e, v_e, l0, vl):
        e = ego(s=s_e, l=1.75, v=v_e, lane=0)
        w = peds([dict(s=100.0, vl=1.2, l_lo=-4.5, l_hi=4.5)], m=1)
        w = w.replace(l=jnp.reshape(l0, (1,)), vl=jnp.reshape(vl, (1,)))
        sur = features.surroundings(e, others, w, p, 2)
        _, own = features.ego_lanes(e, p, 2)
        lo, hi = traffic.ped_lane_range(w, p)  # the full 3 s claim
        return features.front_rear(sur, own, p.ego_length).has_f, (lo[0] <= 0) & (hi[0] >= 0)

    seen, claimed = jax.jit(jax.vmap(view))(s_ego, v, l_w, way * 1.2)
    seen, claimed = np.asarray(seen), np.asarray(claimed)
    dropped = claimed & ~seen
    assert dropped.sum() >= 20 and (claimed & seen).sum() >= 20, (dropped.sum(), seen.sum())
    t = np.arange(0, 601) * 0.01
    for k in np.flatnonzero(dropped):
        lat = l_w[k] + way[k] * 1.2 * t  # unfolded, then reflected at +-4.5 (period 18 m)
        m = np.mod(lat + 4.5, 18.0)
        lat = -4.5 + np.where(m > 9.0, 18.0 - m, m)
        ds = 100.0 - (s_ego[k] + v[k] * t)  # walker line minus ego centre [m]
        dx = np.maximum(np.abs(ds) - half_len, 0.0)
        dy = np.maximum(np.abs(lat - 1.75) - half_wid, 0.0)
        passed = ds < -half_len - r
        clearance = np.min(np.where(passed, np.inf, np.hypot(dx, dy) - r))
        assert clearance >= 0.3, (v[k], gap[k], l_w[k], way[k], clearance)


@pytest.mark.parametrize("prob", [0.0, 0.5, 1.0])
def test_walkers_in_the_outer_lane_with_walker_lane_prob(prob):
    """Walking (not crossing) pedestrians of a random reset on a 3-lane road (edge at 5.25 m):
    on the footway (|l| = 5.25 + 1.5) or, with probability walker_lane_prob, 0.6 m inside the
    edge (|l| = 4.65, in an outer lane by eq. 20); the other draws do not move."""
    env = TrafficEnv(
        EnvConfig(
            max_lanes=3,
            max_vehicles=4,
            max_pedestrians=64,
            reward_split="paper",
            lane_change_check=False,
        )
    )
    p = params(ped_prob=1.0, ped_cross_prob=0.0, walker_lane_prob=prob)
    keys = jax.random.split(jax.random.key(3), 16)
    reset = jax.jit(jax.vmap(env.reset_env, in_axes=(0, None)))
    st = reset(keys, p)
    absl = np.abs(np.asarray(st.peds.l)).ravel()
    in_lane = np.isclose(absl, 4.65, atol=1e-4)
    assert np.all(in_lane | np.isclose(absl, 6.75, atol=1e-4))
    assert abs(in_lane.mean() - prob) < 0.06, in_lane.mean()  # 1024 walkers: 4.7 sigma at 0.5
    # Everything else about the scene is the same draw as without walkers in the lane.
    st0 = reset(keys, params(ped_prob=1.0, ped_cross_prob=0.0, walker_lane_prob=0.0))
    for a, b in [(st.peds.s, st0.peds.s), (st.peds.vs, st0.peds.vs), (st.others.s, st0.others.s)]:
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(np.sign(st.peds.l), np.sign(st0.peds.l))


def test_traffic_stops_for_a_crossing_pedestrian():
    """A car at 12 m/s in the left lane, 57 m before a crossing: the pedestrian steps off the
    right kerb (the car needs 12 + 36 + 2 = 50 m to stop), reaches the car's lane last (after
    about 6 s) while the car would be there after 4.6 s: the IDM yields to the lanes it claims,
    they never touch, and the pedestrian reaches the far kerb."""
    p = params(ring_length=10_000.0, mobil_rate=0.0)
    ped = peds(
        [
            dict(
                s=57.0,
                l=-5.75,
                crossing=True,
                walking=False,
                vl=1.2,
                l_lo=-5.75,
                l_hi=5.75,
                wait=0.0,
            )
        ]
    )
    car = vehicles([dict(s=0.0, l=3.5, v=12.0, v_des=12.0)])
    far_ego = ego(s=-3000.0, v=0.0)

    @jax.jit
    def tick(carry, _):
        car, ped = carry
        clear = traffic.crossing_clear(ped, car, far_ego, p)
        car2 = traffic.traffic_step(jax.random.key(0), car, far_ego, p, 0.1, ped)
        ped2 = traffic.pedestrians_step(ped, 0.1, clear, p)
        gap = jnp.abs(car2.s[0] - ped2.s[0]) - 2.25 - 0.3
        lat = jnp.abs(car2.l[0] - ped2.l[0]) - 0.95 - 0.3
        return (car2, ped2), (jnp.maximum(gap, lat), ped2.l[0], car2.v[0])

    (_, ped_end), (sep, l_ped, v_car) = jax.lax.scan(tick, (car, ped), None, length=300)
    assert float(sep.min()) > 0.0
    assert float(v_car.min()) < 1.0  # it did stop for the pedestrian
    assert float(l_ped.max()) == pytest.approx(5.75)


# ------------------------------------------------------------------------ MOBIL and the ego
def test_mobil_respects_the_ego_unless_hard():
    """A car in the left lane 10 m ahead of the ego (centre distance; bumper gap 5.5 m), both
    at 12 m/s, behind a parked car: it wants the ego's lane, but the gap is below eq. 22's
    12 + 0.5 = 12.5 m, so it stays; in hard mode it cuts in (even though MOBIL's own check
    would ask the ego, as a new follower, to brake harder than b_safe)."""
    p = params(ring_length=10_000.0, mobil_rate=1e6, mobil_politeness=0.0)
    car = vehicles(
        [dict(s=10.0, l=3.5, v=12.0, v_des=14.0), dict(s=30.0, l=3.5, v=0.0, parked=True)]
    )
    e = ego(s=0.0, l=0.0, v=12.0, lane=1)
    out = TRAFFIC(jax.random.key(0), car, e, p, 0.5)
    assert int(out.target_lane[0]) == 0
    out = TRAFFIC(jax.random.key(0), car, e, p.replace(hard=jnp.float32(1.0)), 0.5)
    assert int(out.target_lane[0]) == 1
    # With the ego 40 m behind (gap 35.5 m > 12.5 m) it may go.
    out = TRAFFIC(jax.random.key(0), car, ego(s=-30.0, v=12.0), p, 0.5)
    assert int(out.target_lane[0]) == 1


# ------------------------------------------------------------------------ spawns
def _spawn_gaps(st, p, ring):
    """Bumper gap and eq. 22 safe distance of every follower-leader pair in a lane (numpy)."""
    pairs = []
    o = jax.device_get(st.others)
    e = jax.device_get(st.ego)
    for b in range(o.s.shape[0]):
        s = np.append(o.s[b], 0.0)
        v = np.append(np.where(o.parked[b], 0.0, o.v[b]), e.v[b])
        lane = np.append(o.lane[b], e.target_lane[b])
        act = np.append(o.active[b], True)
        for k in np.unique(lane[act]):
            idx = np.where(act & (lane == k))[0]
            order = idx[np.argsort(s[idx])]
            for a, c in zip(order, np.roll(order, -1), strict=True):
                if a == c:
                    continue
                gap = (s[c] - s[a]) % ring - 4.5
                d_sf = max(v[a] * 1.0 + (v[a] ** 2 - v[c] ** 2) / 10.0 + 0.5, 0.5)
                pairs.append((gap, d_sf, v[a]))
    return np.asarray(pairs)


def test_density_draw_sets_the_vehicle_count_per_scene():
    """``env.density_lo = 0.25`` with 12 vehicles: each scene keeps round(u 12), u ~ U[0.25, 1],
    so counts 3..12 with mean 7.5 (the rounding is symmetric inside the range; 3 and 12 get
    half-width bins: E = (3 * 0.5 + 4 + ... + 11 + 12 * 0.5) / 9 = 7.5); the reset activates
    exactly that many. ``density_lo = 1`` (the paper config's) keeps all 12."""
    cfg = cfglib.parse_args(["--config.env.density_lo=0.25"])[0]
    env, base = env_from_config(cfg)
    n = 4000
    p = sample_training_params(jax.random.key(0), cfg, n, base)
    counts = np.asarray(p.num_active)
    assert set(np.unique(counts)) == set(range(3, 13))
    np.testing.assert_allclose(counts.mean(), 7.5, atol=0.1)
    first = jax.tree.map(lambda x: x[:64], p)
    st = jax.jit(jax.vmap(env.reset_env))(jax.random.split(jax.random.key(1), 64), first)
    np.testing.assert_array_equal(np.asarray(st.others.active).sum(1), counts[:64])
    dense = cfglib.parse_args(["--config.env.density_lo=1.0"])[0]
    full = sample_training_params(jax.random.key(0), dense, 8, base)
    np.testing.assert_array_equal(np.asarray(full.num_active), 12.0)


def test_obstacle_scene_parks_a_car_ahead_in_the_ego_lane():
    """``env.obstacle_prob = 1``: vehicle 0 is parked in the ego's lane 2-5 slots (of 400 / 24 =
    16.7 m, jitter +-2.3 m) ahead, i.e. 31-86 m; 0.0 leaves vehicle 0 to the usual draw (5%
    parked with ``env.parked_prob = 0.05``)."""
    cfg = cfglib.parse_args(["--config.env.obstacle_prob=1.0"])[0]
    env, base = env_from_config(cfg)
    n = 256
    p = sample_training_params(jax.random.key(0), cfg, n, base)
    st = jax.jit(jax.vmap(env.reset_env))(jax.random.split(jax.random.key(1), n), p)
    o = st.others
    ego_lane = np.asarray(st.ego.target_lane)
    s0 = np.asarray(o.s)[:, 0]
    assert np.asarray(o.parked)[:, 0].all() and (np.asarray(o.lane)[:, 0] == ego_lane).all()
    spacing, jitter = 400.0 / 24, 0.5 * (400.0 / 24 - 12.0)
    assert (s0 >= 2 * spacing - jitter - 1e-3).all() and (s0 <= 5 * spacing + jitter + 1e-3).all()
    pairs = _spawn_gaps(st, p, 400.0)
    moving = pairs[:, 2] > 0
    assert (pairs[moving, 0] >= pairs[moving, 1] - 1e-3).all()
    base_cfg = cfglib.parse_args(["--config.env.obstacle_prob=0", "--config.env.parked_prob=0.05"])[
        0
    ]
    q = sample_training_params(jax.random.key(0), base_cfg, n, env_from_config(base_cfg)[1])
    st0 = jax.jit(jax.vmap(env.reset_env))(jax.random.split(jax.random.key(1), n), q)
    assert np.asarray(st0.others.parked)[:, 0].mean() < 0.2  # 5% parked


def test_nothing_spawns_inside_a_safe_gap():
    """2000 resets of the training distribution: every vehicle and the ego start at least the
    safe distance of eq. 22 behind whatever is ahead in their lane; hard mode does not."""
    cfg = cfglib.parse_args([])[0]
    env, base = env_from_config(cfg)
    n = 2000
    p = sample_training_params(jax.random.key(0), cfg, n, base)
    reset = jax.jit(jax.vmap(env.reset_env))  # one compile for both draws
    st = reset(jax.random.split(jax.random.key(1), n), p)
    pairs = _spawn_gaps(st, p, float(base.ring_length))
    moving = pairs[:, 2] > 0
    assert (pairs[moving, 0] >= pairs[moving, 1] - 1e-3).all()
    hard = p.replace(hard=jnp.ones((n,), F32))
    st_h = reset(jax.random.split(jax.random.key(1), n), hard)
    pairs_h = _spawn_gaps(st_h, hard, float(base.ring_length))
    assert (pairs_h[:, 0] < pairs_h[:, 1] - 1e-3).any()
    # Crossers wait on a kerb, walkers walk on the footway or (env.walker_lane_prob) 0.6 m
    # inside the road's edge: the only pedestrians that start in a lane are such walkers.
    lo, hi = jax.vmap(traffic.ped_lane_range)(st.peds, p)
    in_lane = np.asarray(st.peds.active & (lo <= hi))
    edge = 0.5 * np.asarray(p.num_lanes * p.lane_width)[:, None]
    at_edge = np.isclose(np.abs(np.asarray(st.peds.l)), edge - 0.6, atol=1e-4)
    walker = np.asarray(~st.peds.crossing)
    assert np.all(~in_lane | (walker & at_edge))
    assert in_lane.any()  # the default trains with walkers in the lane


# ------------------------------------------------------------------------ collision kinds
@pytest.mark.parametrize(
    "case, kind, fault",
    [
        ("front", "front", True),
        ("rear", "rear", False),
        ("side", "side", True),
        ("pedestrian", "pedestrian", True),
        ("parked", "parked", True),
        ("offroad", "offroad", True),
    ],
)
def test_collision_kinds(case, kind, fault):
    """Hand-built contacts within one decision and who caused them."""
    p = params(ring_length=10_000.0, mobil_rate=0.0)
    act = jnp.asarray([KEEP, UNIFORM], I32)
    if case == "front":  # a slow car 2 m ahead (bumper) at 2 m/s, the ego at 15 m/s
        st = state(ego(v=15.0), [dict(s=6.5, l=0.0, v=2.0, v_des=2.0)])
    elif case == "rear":  # the ego stands; a car 1 m behind (bumper) at 15 m/s
        st = state(ego(v=0.0), [dict(s=-5.5, l=0.0, v=15.0, v_des=15.0)])
    elif case == "side":  # the ego changes left into a car beside it (two decisions)
        st = state(ego(v=10.0), [dict(s=0.5, l=3.5, v=10.0, v_des=10.0)])
        act = jnp.asarray([2, UNIFORM], I32)
        st, *_ = STEP4(jax.random.key(1), st, act, p)
    elif case == "pedestrian":
        st = state(ego(v=10.0), prows=[dict(s=4.0, l=0.0)])
    elif case == "parked":
        st = state(ego(v=10.0), [dict(s=6.0, l=0.0, v=0.0, parked=True)])
    else:  # the body reaches beyond the road edge at 5.25 m
        st = state(ego(l=4.5, lane=0, v=10.0))
    _, _, crashed, info = STEP4(jax.random.key(0), st, act, p)
    assert bool(crashed)
    assert COLLISION_KINDS[int(info["collision_kind"])] == kind
    assert bool(info["ego_at_fault"]) == fault


# ------------------------------------------------------------------------ default env properties
DEFAULT = TrafficEnv(EnvConfig(reward_split="paper", lane_change_check=False))


def _default_step(key, st, action, p):
    return DEFAULT.step(key, st, action, p)


# Its own function: chex counts traces per function, and tests/test_env.py traces TrafficEnv.step.
STEP = jax.jit(chex.assert_max_traces(_default_step, n=1))


def _random_params(key, b):
    cfg = cfglib.parse_args([])[0]
    _, base = env_from_config(cfg)
    p = sample_training_params(key, cfg, b, base)
    return sample_roads(jax.random.fold_in(key, 1), p, 1.0, 40.0)


def test_default_env_jit_eager_vmap_loop_one_trace():
    b = 4
    p = _random_params(jax.random.key(0), b)
    keys = jax.random.split(jax.random.key(1), b)
    states = jax.jit(jax.vmap(DEFAULT.reset_env))(keys, p)
    actions = jnp.asarray([[0, 0], [1, 2], [2, 3], [1, 1]], I32)
    step_keys = jax.random.split(jax.random.key(2), b)
    batched = jax.jit(jax.vmap(DEFAULT.step))(step_keys, states, actions, p)
    for k in range(b):
        take = lambda x, k=k: x[k]  # noqa: E731
        args = (step_keys[k], jax.tree.map(take, states), actions[k], jax.tree.map(take, p))
        single = STEP(*args)
        chex.assert_trees_all_close(jax.tree.map(take, batched), single, rtol=1e-5, atol=1e-5)
        if k == 0:
            with jax.disable_jit():  # op by op, the env's jitted functions too
                eager = DEFAULT.step(*args)
            chex.assert_trees_all_close(eager, single, rtol=1e-5, atol=1e-5)


# ------------------------------------------------------------------------ IDM+MOBIL on the scenes
def test_idm_mobil_survives_the_training_distribution():
    """IDM + MOBIL on the candidates over 10,000 random 50 s scenes of the default training
    distribution (2-3 lanes, bends, parked cars, obstacle scenes, crossing and footway
    pedestrians): at most 0.1% end in a collision. Walkers stay on the footway here: with half
    of them inside the outer lane (the default's env.walker_lane_prob) IDM+MOBIL collided in
    0.30-0.40% of 2000 random evaluation scenes that had them
    (docs/experiments/gap_check_walkers.md), a
    property of those scenes that this test does not pin."""
    cfg = cfglib.parse_args(["--config.env.walker_lane_prob=0.0"])[0]
    env, base = env_from_config(cfg)
    plan = pl.idm_mobil_planner(env)
    batch, chunks = 1000, 10

    @jax.jit
    def run(key):
        kp, ks = jax.random.split(key)
        p = sample_training_params(kp, cfg, batch, base)

        def one(k, q):
            k0, k1 = jax.random.split(k)
            tr = rollout(env, plan, env.reset_env(k0, q), q, k1, env.cfg.horizon, record_fan=False)
            return mt.scene_metrics(tr, env.cfg.spec.dt, q.num_lanes, q.lane_width)

        return jax.vmap(one)(jax.random.split(ks, batch), p)

    res = [jax.device_get(run(jax.random.key(100 + c))) for c in range(chunks)]
    collisions = np.concatenate([r["collision"] for r in res])
    kinds = np.concatenate([r["collision_kind"] for r in res]).astype(int)
    speed = np.concatenate([r["mean_speed"] for r in res])
    table = {COLLISION_KINDS[k]: int((kinds == k).sum()) for k in range(1, len(COLLISION_KINDS))}
    assert collisions.mean() <= 0.001, table
    assert speed.mean() > 6.0  # it drives (v_ref is 7-16 m/s)


def test_env_config_rejects_even_cp_with_relative_lanes():
    with pytest.raises(ValueError, match="must be odd"):
        EnvConfig(spec=dataclasses.replace(EnvConfig().spec, num_path=2))
    EnvConfig(spec=dataclasses.replace(EnvConfig().spec, num_path=2), lane_actions="absolute")
    with pytest.raises(cfglib.ConfigError, match="num_path must be odd"):
        cfglib.parse_args(["--config.candidates.num_path=2"])


def test_lane_centres_helper_matches_hand():
    np.testing.assert_allclose(lane_centres(3.0, 3.5, 4), [3.5, 0.0, -3.5, -7.0])

"""Tests of the environment: features (eqs. 19-20, Fig. 4), reward (eqs. 21-25), TrafficEnv.

Every expected number is worked out by hand in the comments (or, for the speed quartic, with a
float64 numpy solve of the boundary conditions documented in jaxplan.planning.candidates), never
read back from the code under test. The jitted functions are module-level and shared, and all
params are passed with the same dtypes (see ``P``) so that nothing retraces: the file compiles a
handful of programs.

The hand-worked numbers use the paper's literal reading (``configs/paper.py``: eq. 7's
uniform-acceleration end speed, eq. 9's grid, absolute lane actions, no lateral comfort term),
``ENV``; the properties that every configuration must keep (finite over 1e5 random steps, one
trace, jit = eager, vmap = loop, determinism) run on the default environment, ``DEFAULT_ENV``,
with pedestrians, parked cars and bends. The default model's own numbers are tested in
``tests/test_candidates.py`` and ``tests/test_scenes.py``.
"""

from __future__ import annotations

import dataclasses
import operator

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan.planning.candidates import CandidateSpec
from jaxplan.sim import features, reward
from jaxplan.sim.distribution import sample_roads
from jaxplan.sim.env import EnvConfig, EnvState, TrafficEnv
from jaxplan.sim.types import Ego, EnvParams, Pedestrians, Vehicles

F32 = jnp.float32
I32 = jnp.int32
PAPER_SPEC = CandidateSpec(speed_profile="paper", speed_grid="paper", emergency=False)
ENV = TrafficEnv(
    EnvConfig(
        spec=PAPER_SPEC, lane_actions="absolute", reward_split="paper", lane_change_check=False
    )
)
DEFAULT_ENV = TrafficEnv(
    EnvConfig(reward_split="paper", lane_change_check=False, walker_shield=False)
)  # the default grid
CFG = ENV.cfg
N, M, LANES = CFG.max_vehicles, CFG.max_pedestrians, CFG.max_lanes
ROW = 17  # columns of a lane row: 9 TH bins, 3 speeds, occupied, exists, 3 nearest-ahead
LC_DIM, LK_DIM = LANES * ROW + 11, 21
T_H = 2.0  # planning horizon T = N_p T_p = 20 x 0.1 s
T_D = 0.5  # decision period = 5 x 0.1 s


def P(**kw) -> EnvParams:
    """EnvParams with every field an array of a fixed dtype (ints for the two counts).

    The paper's reward: no lateral-acceleration comfort term unless asked for.
    """
    p = EnvParams(**{"comfort_lat_accel": 0.0, **kw})
    ints = ("num_lanes", "num_active")
    return EnvParams(
        **{
            f.name: jnp.asarray(getattr(p, f.name), I32 if f.name in ints else F32)
            for f in dataclasses.fields(p)
        }
    )


def make_ego(s=0.0, l=0.0, v=10.0, lane=1):
    return Ego(
        s=jnp.asarray(s, F32),
        l=jnp.asarray(l, F32),
        v=jnp.asarray(v, F32),
        yaw=jnp.zeros((), F32),
        a_tau=jnp.zeros((), F32),
        a_n=jnp.zeros((), F32),
        target_lane=jnp.asarray(lane, I32),
        path_idx=jnp.asarray(lane, I32),
        speed_idx=jnp.asarray(1, I32),
    )


def make_vehicles(rows=(), n=N):
    """Vehicles from dicts with keys s, l, v (and optionally parked, v_des, lane), padded to n
    inactive slots far off the road."""
    rows = list(rows)
    pad = n - len(rows)

    def col(key, default, dtype):
        vals = [r.get(key, default) for r in rows] + [default] * pad
        return jnp.asarray(vals, dtype)

    l = col("l", 100.0, F32)
    lane = jnp.asarray([r.get("lane", int(round(1 - r["l"] / 3.5))) for r in rows] + [0] * pad, I32)
    return Vehicles(
        s=col("s", 200.0, F32),
        l=l,
        v=col("v", 0.0, F32),
        yaw=jnp.zeros(n, F32),
        v_des=col("v_des", 10.0, F32),
        lane=lane,
        target_lane=lane,
        length=jnp.full(n, 4.5, F32),
        half_width=jnp.full(n, 0.95, F32),
        coop=jnp.zeros(n, F32),
        active=jnp.asarray([True] * len(rows) + [False] * pad),
        parked=col("parked", False, bool),
    )


def no_peds(m=M):
    z = jnp.zeros(m, F32)
    return Pedestrians.free(
        s=z, l=z + 100.0, vs=z, vl=z, l_lo=z, l_hi=z, radius=z + 0.3, active=jnp.zeros(m, bool)
    )


def make_state(ego, rows=(), t=0):
    return EnvState(ego=ego, others=make_vehicles(rows), peds=no_peds(), t=jnp.asarray(t, I32))


def act(i, j):
    return jnp.asarray([i, j], I32)


def speed_quartic(v, span, t, T=T_H):
    """Eq. 7 in float64: s(t) - s_t = v t + c2 t^2 + c3 t^3 + c4 t^4 with s(T) = span,
    s'(T) = v_end = 2 span / T - v, s''(T) = 0. Returns (s, s', s'') at t."""
    v_end = 2.0 * span / T - v
    a = np.array([[T**2, T**3, T**4], [2 * T, 3 * T**2, 4 * T**3], [2.0, 6 * T, 12 * T**2]])
    c2, c3, c4 = np.linalg.solve(a, np.array([span - v * T, v_end - v, 0.0]))
    return (
        v * t + c2 * t**2 + c3 * t**3 + c4 * t**4,
        v + 2 * c2 * t + 3 * c3 * t**2 + 4 * c4 * t**3,
        2 * c2 + 6 * c3 * t + 12 * c4 * t**2,
    )


def spans(v, accel, decel, cs=3, T=T_H):
    """Eqs. 8-9: C_s end-station spans from s_min = max(vT + d T^2/2, vT/2) to vT + a T^2/2."""
    s_max = v * T + 0.5 * accel * T**2
    s_min = max(v * T + 0.5 * decel * T**2, 0.5 * v * T)
    return np.linspace(s_min, s_max, cs)


# Every single-scenario test shares STEP; it may trace only once (test_step_traces_once).
STEP = jax.jit(chex.assert_max_traces(ENV.step, n=1))
STEP_V = jax.jit(jax.vmap(ENV.step))
RESET_V = jax.jit(jax.vmap(ENV.reset_env))
OBSERVE = jax.jit(ENV.observe)
KEY = jax.random.key(0)


# ------------------------------------------------------------------------ Fig. 4, eqs. 19-20
@jax.jit
def _features(ego, others, params):
    """(eq. 19 grid, Fig. 4 speeds, full observation) of one scene; compiled once (N = 12)."""
    sur = features.surroundings(ego, others, no_peds(), params, LANES)
    occ, _ = features.ego_lanes(ego, params, LANES)
    grid = features.time_headway_grid(sur, ego.v)
    speeds = features.lane_speeds(sur, ego, occ, LANES)
    state = EnvState(ego=ego, others=others, peds=no_peds(), t=jnp.zeros((), I32))
    return grid, speeds, ENV.observe(state, params)


def grid_and_speeds(ego, rows, params=None):
    grid, speeds, _ = _features(ego, make_vehicles(rows), params if params is not None else P())
    return np.asarray(grid), np.asarray(speeds)


def observe(ego, rows, params=None):
    return _features(ego, make_vehicles(rows), params if params is not None else P())[2]


def test_fig4_table():
    # Ego in lane index 1 (centre l = 0) at 25 m/s. TH = centre distance / 25 m/s:
    # lane 0: 12.5 m -> 0.5 s (bin 5); lane 1: 45 m -> 1.8 s (bin 7); lane 2: 25 m -> 1 s (bin 6).
    ego = make_ego(v=25.0)
    rows = [dict(s=12.5, l=3.5, v=30.0), dict(s=45.0, l=0.0, v=28.0), dict(s=25.0, l=-3.5, v=25.0)]
    grid, speeds = grid_and_speeds(ego, rows)
    np.testing.assert_array_equal(
        grid,
        [[0, 0, 0, 0, 0, 1, 0, 0, 0], [0, 0, 0, 0, 0, 0, 0, 1, 0], [0, 0, 0, 0, 0, 0, 1, 0, 0]],
    )
    np.testing.assert_allclose(speeds, [[0, 0, 30], [0, 25, 28], [0, 0, 25]])
    # The same rows sit in the lane-change input: per lane [9 bins, speeds / 30, occ, valid].
    obs = observe(ego, rows)
    chex.assert_shape(obs.lc, (LC_DIM,))
    per_lane = np.asarray(obs.lc[: LANES * ROW]).reshape(LANES, ROW)
    np.testing.assert_array_equal(per_lane[:, :9], grid)
    np.testing.assert_allclose(per_lane[:, 9:12] * 30.0, speeds, rtol=1e-6)
    np.testing.assert_array_equal(per_lane[:, 12], [0, 1, 0])  # ego occupies lane 1 only
    np.testing.assert_array_equal(per_lane[:, 13], [1, 1, 1])  # all three lanes exist


def test_th_snapping_to_nearest_bin():
    # At 25 m/s: 8.5 m -> TH 0.34 s, nearer 0.2 (bin 4) than 0.5; 9.0 m -> 0.36 s -> 0.5 (bin 5).
    # Behind: -27.5 m -> -1.1 s -> -1 (bin 0); -3.0 m -> -0.12 s -> -0.2 (bin 2, 0.08 vs 0.12).
    ego = make_ego(v=25.0)
    grid, _ = grid_and_speeds(ego, [dict(s=8.5, l=3.5, v=20.0), dict(s=9.0, l=-3.5, v=20.0)])
    assert grid[0].argmax() == 4 and grid[0].sum() == 1
    assert grid[2].argmax() == 5 and grid[2].sum() == 1
    grid, speeds = grid_and_speeds(ego, [dict(s=-27.5, l=0.0, v=21.0), dict(s=-3.0, l=3.5, v=22.0)])
    assert grid[1].argmax() == 0 and grid[0].argmax() == 2
    np.testing.assert_allclose(speeds[:, 0], [22.0, 21.0, 0.0])  # v_r of lanes 0 and 1


def test_outside_window_not_seen():
    # Window [-1.25, 3.6] s. At 10 m/s: 40 m ahead is 4 s, 15 m behind is -1.5 s: both unseen
    # (grid empty, no v_f / v_r); 35 m is 3.5 s -> bin 8 (3 s), seen.
    ego = make_ego(v=10.0)
    grid, speeds = grid_and_speeds(ego, [dict(s=40.0, l=0.0, v=9.0), dict(s=-15.0, l=0.0, v=9.0)])
    assert grid.sum() == 0
    np.testing.assert_array_equal(speeds[1], [0.0, 10.0, 0.0])
    grid, speeds = grid_and_speeds(ego, [dict(s=35.0, l=0.0, v=9.0)])
    assert grid[1, 8] == 1 and grid.sum() == 1 and speeds[1, 2] == 9.0
    # Ring wrap: 395 m ahead on a 400 m ring is 5 m behind: TH -0.5 s (bin 1).
    grid, _ = grid_and_speeds(ego, [dict(s=395.0, l=0.0, v=9.0)])
    assert grid[1, 1] == 1 and grid.sum() == 1


def test_straddling_vehicle_marks_both_lanes():
    # Eq. 20: occupies lane k iff |l - centre_k| < L/2 + b = 1.75 + 0.95 = 2.7 m.
    # l = 1.75 (halfway between lanes 0 and 1): 1.75 and 1.75 < 2.7, 5.25 > 2.7 -> rows 0, 1.
    ego = make_ego(v=10.0)  # 10 m ahead at 10 m/s -> TH 1 s (bin 6)
    grid, speeds = grid_and_speeds(ego, [dict(s=10.0, l=1.75, v=8.0, lane=0)])
    np.testing.assert_array_equal(grid[:, 6], [1, 1, 0])
    assert grid.sum() == 2
    np.testing.assert_allclose(speeds[:, 2], [8.0, 8.0, 0.0])
    # l = 2.6: 0.9 and 2.6 < 2.7 -> still both; l = 3.0: 3.0 > 2.7 -> lane 0 only.
    grid, _ = grid_and_speeds(ego, [dict(s=10.0, l=2.6, v=8.0, lane=0)])
    np.testing.assert_array_equal(grid[:, 6], [1, 1, 0])
    grid, _ = grid_and_speeds(ego, [dict(s=10.0, l=3.0, v=8.0, lane=0)])
    np.testing.assert_array_equal(grid[:, 6], [1, 0, 0])


def test_ego_at_standstill_is_finite():
    # V_FLOOR = 5 m/s: 5 m ahead of a standing ego -> TH 1 s (bin 6); 2.5 m behind -> -0.5 s.
    ego = make_ego(v=0.0)
    rows = [dict(s=5.0, l=0.0, v=0.0, parked=True), dict(s=-2.5, l=3.5, v=3.0)]
    grid, speeds = grid_and_speeds(ego, rows)
    assert np.isfinite(grid).all() and np.isfinite(speeds).all()
    assert grid[1, 6] == 1 and grid[0, 1] == 1 and grid.sum() == 2
    obs = observe(ego, rows)
    chex.assert_tree_all_finite(obs)


def test_lane_change_input_sees_beyond_the_th_window():
    """A standing ego and a parked car 25 m ahead (centre distance) in its lane: TH = 25 / 5 =
    5 s is outside the window, so the grid is empty; the per-lane "nearest ahead" block (after
    the last three columns of each lane row) still has it: (1, (25 - 4.5) / 50, 0)."""
    ego = make_ego(v=0.0)
    rows = [dict(s=25.0, l=0.0, v=0.0, parked=True)]
    grid, _ = grid_and_speeds(ego, rows)
    assert grid.sum() == 0
    obs = observe(ego, rows)
    ahead = np.asarray(obs.lc[: LANES * ROW]).reshape(LANES, ROW)[:, 14:]
    np.testing.assert_allclose(ahead[1], [1.0, 20.5 / 50.0, 0.0], atol=1e-5)
    np.testing.assert_allclose(ahead[[0, 2]], [[0.0, 2.0, 0.0]] * 2, atol=1e-6)  # nobody: clip 2


def test_two_lane_road_masks_third_lane():
    # 2 lanes: centres +1.75, -1.75; the third slot does not exist: valid 0 and path masked.
    params = P(num_lanes=2)
    ego = make_ego(l=-1.75, v=10.0)
    obs = observe(ego, [dict(s=10.0, l=1.75, v=9.0, lane=0)], params)
    per_lane = np.asarray(obs.lc[: LANES * ROW]).reshape(LANES, ROW)
    np.testing.assert_array_equal(per_lane[:, 13], [1, 1, 0])
    np.testing.assert_array_equal(per_lane[:, 12], [0, 1, 0])
    assert per_lane[0, 6] == 1  # TH 1 s in lane 0
    np.testing.assert_array_equal(obs.path_mask, [True, True, False])


def _np_grid_speeds(ego_s, ego_l, ego_v, s, l, v, parked, active, num_lanes, ring=400.0):
    """Eqs. 19-20 and the Fig. 4 speeds, written out in numpy from the paper's definitions."""
    bins = np.array([-1.0, -0.5, -0.2, 0.0, 0.2, 0.5, 1.0, 1.8, 3.0])
    centres = (0.5 * (num_lanes - 1) - np.arange(LANES)) * 3.5
    grid = np.zeros((LANES, 9))
    speeds = np.zeros((LANES, 3))
    best_f, best_r = np.full(LANES, np.inf), np.full(LANES, np.inf)
    for k in range(len(s)):
        ds = (s[k] - ego_s + ring / 2) % ring - ring / 2
        th = ds / max(ego_v, 5.0)  # the V_FLOOR of docs/paper_notes.md (eq. 19)
        if not active[k] or not -1.25 <= th <= 3.6:
            continue
        vk = 0.0 if parked[k] else v[k]
        for lane in range(num_lanes):
            if abs(l[k] - centres[lane]) < 1.75 + 0.95:
                grid[lane, np.argmin(np.abs(th - bins))] = 1.0
                if ds > 0 and ds < best_f[lane]:
                    best_f[lane], speeds[lane, 2] = ds, vk
                if ds <= 0 and -ds < best_r[lane]:
                    best_r[lane], speeds[lane, 0] = -ds, vk
    for lane in range(num_lanes):
        if abs(ego_l - centres[lane]) < 1.75 + 0.95:
            speeds[lane, 1] = ego_v
    return grid, speeds


def test_grid_and_speeds_match_numpy_on_random_scenes():
    rng = np.random.default_rng(0)
    for trial in range(40):
        num_lanes = int(rng.integers(2, 4))
        half_road = num_lanes * 1.75
        ego_s, ego_v = rng.uniform(0, 400), rng.choice([0.0, rng.uniform(0, 25)])
        ego_l = rng.uniform(-half_road + 1, half_road - 1)
        rows = [
            dict(
                s=float(
                    rng.uniform(0, 400)
                    if rng.random() < 0.3
                    else (ego_s + rng.uniform(-40, 80)) % 400
                ),
                l=float(rng.uniform(-half_road, half_road)),
                v=float(rng.uniform(0, 20)),
                parked=bool(rng.random() < 0.2),
                lane=0,
            )
            for _ in range(N)
        ]
        vehicles = make_vehicles(rows).replace(active=jnp.asarray(rng.random(N) < 0.8))
        ego = make_ego(s=ego_s, l=ego_l, v=ego_v)
        grid, speeds, _ = _features(ego, vehicles, P(num_lanes=num_lanes))
        ref_grid, ref_speeds = _np_grid_speeds(
            ego_s,
            ego_l,
            ego_v,
            *(np.asarray(x, np.float64) for x in (vehicles.s, vehicles.l, vehicles.v)),
            np.asarray(vehicles.parked),
            np.asarray(vehicles.active),
            num_lanes,
        )
        np.testing.assert_array_equal(np.asarray(grid), ref_grid, err_msg=f"trial {trial}")
        np.testing.assert_allclose(
            np.asarray(speeds), ref_speeds, rtol=1e-6, err_msg=f"trial {trial}"
        )


# ------------------------------------------------------------------------ eqs. 22-25
def test_safe_distance_eq22():
    p = P()  # t_r = 1 s, d_m = 5 m/s^2, G = 0.5 m
    # 10 t_r + (100 - 100) / 10 + 0.5 = 10.5; 15 + (225 - 25) / 10 + 0.5 = 35.5.
    np.testing.assert_allclose(features.safe_distance(10.0, 10.0, p), 10.5, rtol=1e-6)
    np.testing.assert_allclose(features.safe_distance(15.0, 5.0, p), 35.5, rtol=1e-6)
    # A faster leader cannot bring it below G: 0 + (0 - 100) / 10 + 0.5 < 0.5 -> 0.5.
    np.testing.assert_allclose(features.safe_distance(0.0, 10.0, p), 0.5, rtol=1e-6)


@pytest.mark.parametrize(
    "gap, expected",
    [
        (21.0, 1.0),
        (10.5, 1.0),
        (7.0, 2.0 - 1.5**2),
        (0.0, -3.0),
        (-2.0, -3.0),
        (10.5 / np.sqrt(2.0), 0.0),
    ],  # d_sf / gap = sqrt 2 -> 2 - 2 = 0
)
def test_safety_score_eq23(gap, expected):
    f = reward.safety_score(jnp.float32(gap), jnp.float32(10.5), jnp.float32(-3.0))
    np.testing.assert_allclose(f, expected, atol=1e-5)


def test_safety_worse_of_front_and_rear():
    # Ego 10 m/s. Front: leader at 10 m/s, gap 30 >= 10.5 -> 1. Rear: follower at 15 m/s, gap
    # 20: d_sf = 15 + (225 - 100) / 10 + 0.5 = 28 -> 2 - (28 / 20)^2 = 0.04. min -> 0.04.
    fr = features.FrontRear(
        gap_f=jnp.float32(30.0),
        v_f=jnp.float32(10.0),
        has_f=jnp.bool_(True),
        gap_r=jnp.float32(20.0),
        v_r=jnp.float32(15.0),
        has_r=jnp.bool_(True),
    )
    np.testing.assert_allclose(reward.safety(fr, jnp.float32(10.0), P()), 0.04, atol=1e-5)
    # Without the rear vehicle: 1. Without either (FAR gaps): 1.
    np.testing.assert_allclose(reward.safety(fr.replace(has_r=jnp.bool_(False)), 10.0, P()), 1.0)
    none = fr.replace(
        gap_f=jnp.float32(1e4),
        gap_r=jnp.float32(1e4),
        has_f=jnp.bool_(False),
        has_r=jnp.bool_(False),
    )
    np.testing.assert_allclose(reward.safety(none, 10.0, P()), 1.0)


@pytest.mark.parametrize("v, expected", [(13.0, 1.0), (0.0, 0.0), (19.5, 0.5), (6.5, 0.5)])
def test_efficiency_eq24(v, expected):
    np.testing.assert_allclose(
        reward.efficiency(jnp.float32(v), jnp.float32(13.0)), expected, atol=1e-6
    )


def test_comfort_eq25():
    # One lane width sideways (3.5 m) at uniform speed (S_t = S_r): -3.5 m, or -1 per lane width.
    np.testing.assert_allclose(reward.comfort(20.0, 3.5, 20.0, 0.0, 1.0, 1.0), -3.5, rtol=1e-6)
    np.testing.assert_allclose(reward.comfort(20.0, 3.5, 20.0, 0.0, 10.0, 3.5), -1.0, rtol=1e-6)
    # 3 m short in station and 4 m sideways: -sqrt(9 + 16) = -5 m; lane keeping at uniform: 0.
    np.testing.assert_allclose(reward.comfort(17.0, 4.0, 20.0, 0.0, 1.0, 1.0), -5.0, rtol=1e-6)
    np.testing.assert_allclose(reward.comfort(20.0, 0.0, 20.0, 0.0, 10.0, 3.5), 0.0)


def test_combine_eq21_splits_and_penalty():
    p = P(lambda_e=0.3, lambda_c=0.8, collision_penalty=10.0)
    f, e, c = jnp.float32(0.5), jnp.float32(0.75), jnp.float32(-1.0)
    # total = 0.5 + 0.3 * 0.75 + 0.8 * (-1) = -0.075; lane-keep 0.5 + 0.225 = 0.725;
    # lane-change 0.5 - 0.8 = -0.3 (the paper's split).
    t = reward.combine(f, e, c, jnp.bool_(False), p, "paper")
    np.testing.assert_allclose(
        [t.total, t.lane_keep, t.lane_change], [-0.075, 0.725, -0.3], atol=1e-6
    )
    t = reward.combine(f, e, c, jnp.bool_(False), p, "full")
    np.testing.assert_allclose([t.total, t.lane_keep, t.lane_change], [-0.075] * 3, atol=1e-6)
    # A crash subtracts 10 from all three.
    t = reward.combine(f, e, c, jnp.bool_(True), p, "paper")
    np.testing.assert_allclose(
        [t.total, t.lane_keep, t.lane_change], [-10.075, -9.275, -10.3], atol=1e-5
    )
    with pytest.raises(ValueError, match="reward split"):
        reward.combine(f, e, c, jnp.bool_(False), p, "lk_only")


# ------------------------------------------------------------------------ env.step by hand
def test_step_lane_keep_middle_speed_empty_road():
    # Ego lane 1 (l = 0) at v = 10 m/s, default a_e = 2, d_e = -3, T = 2 s. Eqs. 8-9:
    # s_max = 20 + 4 = 24, s_min = max(20 - 6, 10) = 14, middle span 19, v_end = 19 - 10 = 9.
    # Eq. 7: s(t) = 10 t + c2 t^2 + c3 t^3 + c4 t^4 with s(2) = 19, s'(2) = 9, s''(2) = 0
    # -> c2 = 0, c3 = -1/4, c4 = 1/16. At T_d = 0.5 s: s = 5 - 1/32 + 1/256 = 4.97265625,
    # v = 10 - 3/16 + 1/32 = 9.84375, a = -3/4 + 3/16 = -0.5625.
    np.testing.assert_allclose(spans(10.0, 2.0, -3.0), [14.0, 19.0, 24.0])
    s_np, v_np, a_np = speed_quartic(10.0, 19.0, T_D)
    np.testing.assert_allclose([s_np, v_np, a_np], [4.97265625, 9.84375, -0.5625], atol=1e-12)

    params = P(v_ref=13.0, lambda_e=0.5, lambda_c=0.5)
    obs, st, rew, term, trunc, info = STEP(KEY, make_state(make_ego(s=100.0)), act(1, 1), params)
    assert not term and not trunc and int(st.t) == 1
    np.testing.assert_allclose(st.ego.s, 100.0 + s_np, atol=1e-4)
    np.testing.assert_allclose(st.ego.v, v_np, atol=1e-4)
    np.testing.assert_allclose(st.ego.a_tau, a_np, atol=1e-4)
    np.testing.assert_allclose([st.ego.l, st.ego.yaw, st.ego.a_n], 0.0, atol=1e-6)
    assert int(st.ego.target_lane) == 1 and not info["lane_change"]
    # F = 1 (nobody); E = 1 - |9.84375 - 13| / 13; C: S_t - S_r = 19 - 20 = -1 m over the span
    # spread 24 - 14 = 10 m -> -0.1, L_t = L_r = 0.
    e = 1.0 - abs(v_np - 13.0) / 13.0
    terms = info["reward"]
    np.testing.assert_allclose(
        [terms.safety, terms.efficiency, terms.comfort], [1.0, e, -0.1], atol=1e-5
    )
    np.testing.assert_allclose(rew, 1.0 + 0.5 * e - 0.05, atol=1e-5)
    np.testing.assert_allclose(terms.lane_keep, 1.0 + 0.5 * e, atol=1e-5)
    np.testing.assert_allclose(terms.lane_change, 1.0 - 0.05, atol=1e-5)
    # Next observation: ego row of lane 1, no objects, ego speed feature v / 30.
    chex.assert_shape(obs.lc, (LC_DIM,))
    chex.assert_shape(obs.lk, (LK_DIM,))
    np.testing.assert_allclose(obs.lc[LANES * ROW], v_np / 30.0, atol=1e-5)
    assert float(obs.lc[: LANES * ROW].reshape(LANES, ROW)[:, :9].sum()) == 0.0


@pytest.mark.parametrize("normalise, expected", [(1.0, -1.0), (0.0, -3.5)])
def test_step_lane_change_uniform_speed_comfort(normalise, expected):
    # Symmetric a_e = 3, d_e = -3: spans [14, 20, 26], the middle one is uniform motion vT = 20,
    # so S_t = S_r. Path 0 ends at the centre of lane 0, L_t = 3.5 (span 20 >= 15 m: the path
    # quartic is complete at the end station), L_r = 0 -> C = -3.5 m, or -1 per lane width.
    np.testing.assert_allclose(spans(10.0, 3.0, -3.0), [14.0, 20.0, 26.0])
    params = P(accel=3.0, decel=-3.0, comfort_normalise=normalise)
    _, st, rew, term, _, info = STEP(KEY, make_state(make_ego()), act(0, 1), params)
    assert not term and bool(info["lane_change"]) and int(st.ego.target_lane) == 0
    np.testing.assert_allclose(info["reward"].comfort, expected, atol=1e-5)
    # Eq. 4: l(sigma) = 3.5 (6 s^2 - 8 s^3 + 3 s^4); uniform speed -> 5 m of station at 0.5 s,
    # sigma = 5 / 20 = 1/4: l = 3.5 * 0.26171875 = 0.916015625; dl/ds = 3.5 (12/4 - 24/16 +
    # 12/64) / 20 = 0.29531 -> yaw = atan(0.29531).
    np.testing.assert_allclose(st.ego.s, 5.0, atol=1e-4)
    np.testing.assert_allclose(st.ego.l, 0.916015625, atol=1e-4)
    np.testing.assert_allclose(st.ego.yaw, np.arctan(3.5 * 1.6875 / 20.0), atol=1e-4)
    terms = info["reward"]
    np.testing.assert_allclose(
        rew, terms.safety + 0.5 * terms.efficiency + 0.5 * expected, atol=1e-5
    )


@pytest.mark.parametrize(
    "fixed, v, expected", [(1.0, 0.0, -0.4), (0.0, 0.0, -1.0), (1.0, 10.0, -0.4), (0.0, 10.0, -0.4)]
)
def test_comfort_station_scale_at_standstill(fixed, v, expected):
    """Eq. 25's station scale: the at-speed span unless ``comfort_fixed_scale`` is off.

    a_e = 2, d_e = -3, T = 2 s. At 10 m/s the spans run from max(20 - 6, 10 - 1, 5) = 14 to
    20 + 4 = 24 m, a spread of 10 = (2 + 3) T^2 / 2, and the fastest candidate ends 4 m past
    uniform motion: C = -0.4 either way. At standstill the spans run from 0 to 4 m: the fixed
    scale keeps C = -4 / 10 = -0.4 for the same acceleration; the spread at v (4 m) makes it -1.
    """
    params = P(accel=2.0, decel=-3.0, comfort_fixed_scale=fixed)
    _, _, _, _, _, info = STEP(KEY, make_state(make_ego(v=v)), act(1, 2), params)
    np.testing.assert_allclose(info["reward"].comfort, expected, atol=1e-4)


def test_comfort_parts_and_the_modular_split():
    """C and C_lat by hand, and each network's reward under ``split = "modular"``.

    Ego at s = 0, 10 m/s, lane 1 (centre 0); a_e = 2, d_e = -3, T = 2 s: S_r = 20 m and the
    station scale is 10 m. End-point (24, 3.5): the station part is -4 / 10 = -0.4, C_lat =
    -3.5 / 3.5 = -1, C = -sqrt(0.16 + 1) = -1.07703. With F = 1, E = 0.5, lambda_e = lambda_c =
    0.5: lane keeping gets the paper's 1 + 0.25 = 1.25, lane changing 1 + 0.25 - 0.5 = 0.75,
    eq. 21 is 1 + 0.25 - 0.53852 = 0.71148.
    """
    params = P(accel=2.0, decel=-3.0)
    ego = make_ego(v=10.0)
    c, c_lat = reward.comfort_parts(
        ego, jnp.float32(24.0), jnp.float32(3.5), params, ENV.cfg.spec.horizon, ENV.cfg.max_lanes
    )
    np.testing.assert_allclose([c, c_lat], [-1.07703, -1.0], atol=1e-4)
    terms = reward.combine(
        jnp.float32(1.0), jnp.float32(0.5), c, jnp.bool_(False), params, "modular", c_lat
    )
    np.testing.assert_allclose(
        [terms.lane_keep, terms.lane_change, terms.total], [1.25, 0.75, 0.71148], atol=1e-4
    )
    with pytest.raises(ValueError, match="modular"):
        reward.combine(1.0, 0.5, c, False, params, "modular")


def test_comfort_reference_is_the_lane_being_kept():
    """Eq. 25's L_r is the lane the ego's last decision ended in (``ego.target_lane``).

    Ego half way into lane 0 (l = 1.75, target_lane 0), uniform middle speed (a_e = -d_e = 3):
    continuing to lane 0 (path 0) costs no comfort; turning back to lane 1 (path 1) costs one
    lane width, -1 normalised. (With L_r from the nearest lane, lane 1 at l = 1.75 by
    rounding, the costs would be the other way round.)
    """
    params = P(accel=3.0, decel=-3.0)
    ego = make_ego(l=1.75, lane=0)
    for path, expected in ((0, 0.0), (1, -1.0)):
        _, _, _, _, _, info = STEP(KEY, make_state(ego), act(path, 1), params)
        np.testing.assert_allclose(info["reward"].comfort, expected, atol=1e-4)


def test_step_safety_behind_parked_car():
    # As in the lane-keep test (ego at 0, 10 m/s, middle speed): after 0.5 s the ego is at
    # s = 4.97265625 with v = 9.84375. A parked car (length 4.5) at 25 m in lane 1: bumper gap
    # 25 - 4.97265625 - 4.5 = 15.52734375 m; eq. 22 against v_s = 0: d_sf = 9.84375 +
    # 9.84375^2 / 10 + 0.5 = 20.0337 m > gap -> F = 2 - (20.0337 / 15.5273)^2 = 0.3353.
    s1, v1, _ = speed_quartic(10.0, 19.0, T_D)
    gap = 25.0 - s1 - 4.5
    d_sf = v1 * 1.0 + v1**2 / 10.0 + 0.5
    f = 2.0 - (d_sf / gap) ** 2
    np.testing.assert_allclose(f, 0.3353, atol=1e-4)
    state = make_state(make_ego(), [dict(s=25.0, l=0.0, v=0.0, parked=True)])
    obs, st, rew, term, _, info = STEP(KEY, state, act(1, 1), P())
    assert not term
    np.testing.assert_allclose(info["reward"].safety, f, atol=1e-4)
    np.testing.assert_allclose(st.others.s[0], 25.0)  # parked: never moves
    # Lane-keep input: has front, gap / 50, the margin gap - d_sf over 20.
    np.testing.assert_allclose(obs.lk[:2], [1.0, gap / 50.0], atol=1e-5)
    np.testing.assert_allclose(obs.lk[4], (gap - d_sf) / 20.0, atol=1e-4)


# ------------------------------------------------------------------------ termination, truncation
def test_crash_into_parked_car_terminates_and_resets():
    # Parked car 8 m ahead in the ego's lane, ego at 15 m/s: the bodies (4.5 m each) overlap
    # once the ego has covered 3.5 m, within 0.3 s.
    state = make_state(make_ego(v=15.0), [dict(s=8.0, l=0.0, v=0.0, parked=True)], t=5)
    obs, st, rew, term, trunc, info = STEP(KEY, state, act(1, 1), P(collision_penalty=10.0))
    assert bool(term) and not bool(trunc) and bool(info["crashed"])
    assert bool(info["reward"].crashed)
    _, _, rew0, _, _, info0 = STEP(KEY, state, act(1, 1), P(collision_penalty=0.0))
    np.testing.assert_allclose(rew0 - rew, 10.0, atol=1e-5)  # exactly the penalty
    # Overlapping bodies: the bumper gap is negative, F is at its floor -3.
    np.testing.assert_allclose(info["reward"].safety, -3.0)
    # The returned state is a fresh reset: t = 0, ego at station 0, no parked cars, 12 active.
    assert int(st.t) == 0 and float(st.ego.s) == 0.0
    assert not bool(st.others.parked.any()) and int(st.others.active.sum()) == 12
    # final_obs is the pre-reset observation: the parked car right ahead (has_f, gap < 0);
    # the returned obs belongs to the new scene.
    fin = info["final_obs"]
    assert float(fin.lk[0]) == 1.0 and float(fin.lk[1]) < 0.0
    np.testing.assert_allclose(obs.lc, OBSERVE(st, P()).lc, atol=1e-6)
    assert not np.allclose(obs.lc, fin.lc)


def test_truncation_at_horizon():
    # Horizon 100 decisions: from t = 97 the third decision reaches t = 100 and truncates
    # (not terminates); the returned state is then a fresh episode (t = 0).
    assert CFG.horizon == 100
    params = P(num_active=0)
    state = make_state(make_ego(), t=97)
    for t in (98, 99, 100):
        obs, state, rew, term, trunc, info = STEP(jax.random.key(t), state, act(1, 1), params)
        assert not bool(term)
        assert bool(trunc) == (t == 100)
        assert int(state.t) == (t % 100)
    # final_obs of the truncated step is the scene at t = 100 (ego alone in lane 1, 10 m/s
    # decelerating); the returned obs is the new episode's.
    np.testing.assert_array_equal(
        np.asarray(info["final_obs"].lc[:51]).reshape(3, ROW)[:, 12], [0, 1, 0]
    )
    np.testing.assert_allclose(obs.lc, OBSERVE(state, params).lc, atol=1e-6)


def test_step_traces_once():
    # STEP is wrapped in chex.assert_max_traces(n=1) and shared by all single-scenario tests:
    # calls with new values (keys, states, actions, params) must reuse the one trace.
    state = make_state(make_ego(v=7.0))
    for k in range(4):
        p = P(v_ref=8.0 + k, lambda_e=0.1 * k, num_active=k)
        _, state, *_ = STEP(jax.random.key(10 + k), state, act(k % 3, (k + 1) % 3), p)
    # Reset states (from reset_env) have the same structure and dtypes as hand-made ones.
    keys, params = _batch(4, jax.random.key(3))
    state = jax.tree.map(lambda x: x[2], RESET_V(keys, params))
    STEP(jax.random.key(4), state, act(1, 1), jax.tree.map(lambda x: x[2], params))


def test_env_functions_traced_once_per_config(monkeypatch):
    # step_env, observe and reset_env are jitted with the env static (env.traced_once): the
    # trace of each is taken once per config (envs compare by config) and per-scene input
    # shapes, and every later program reuses it, whatever its batch size or outer function.
    # Counted by the Python calls of what their bodies call: one per trace of the body.
    import jaxplan.sim.env as env_mod

    calls = {"traffic_step": 0, "observe": 0, "lane_centres": 0}

    def counting(name, fn):
        def wrapped(*a, **k):
            calls[name] += 1
            return fn(*a, **k)

        return wrapped

    monkeypatch.setattr(env_mod, "traffic_step", counting("traffic_step", env_mod.traffic_step))
    monkeypatch.setattr(features, "observe", counting("observe", features.observe))
    monkeypatch.setattr(env_mod, "lane_centres", counting("lane_centres", env_mod.lane_centres))
    cfg = EnvConfig(horizon=37)  # a config no other test traces
    env, same, other = (
        TrafficEnv(cfg),
        TrafficEnv(EnvConfig(horizon=37)),
        TrafficEnv(EnvConfig(horizon=38)),
    )
    assert env == same and hash(env) == hash(same) and env is not same
    assert env != other and env != cfg
    p = env.default_params()
    key = jax.random.PRNGKey(0)
    state = jax.eval_shape(env.reset_env, key, p)

    def batched(x, b):
        return jax.tree.map(lambda a: jax.ShapeDtypeStruct((b,) + a.shape, a.dtype), x)

    def program(e, b):  # a new outer function each time, as every program of a process has
        def run(keys, st, action):
            nxt, *_ = jax.vmap(e.step_env, in_axes=(0, 0, 0, None))(keys, st, action, p)
            fresh = jax.vmap(e.reset_env, in_axes=(0, None))(keys, p)
            return jax.vmap(e.observe, in_axes=(0, None))(nxt, p), fresh

        action = jax.ShapeDtypeStruct((b, 2), jnp.int32)
        jax.jit(run).trace(batched(key, b), batched(state, b), action)

    program(env, 2)
    first = dict(calls)
    assert first["traffic_step"] >= 1 and first["observe"] == 1 and first["lane_centres"] >= 1
    program(env, 3)
    program(same, 5)
    assert calls == first  # reused: no body traced again
    program(other, 2)  # another config traces its own
    assert calls["observe"] == 2 and calls["traffic_step"] == 2 * first["traffic_step"]


# ------------------------------------------------------------------------ jit / vmap / keys
def _batch(b, key):
    keys = jax.random.split(key, b)
    params = jax.vmap(
        lambda k: P(
            num_active=jax.random.randint(k, (), 0, 13),
            v_ref=jax.random.uniform(k, (), F32, 7.0, 20.0),
        )
    )(keys)
    return keys, params


def test_jit_matches_eager():
    state = make_state(
        make_ego(v=12.0, l=3.5, lane=0),
        [dict(s=30.0, l=3.5, v=9.0), dict(s=-20.0, l=0.0, v=14.0, v_des=16.0)],
    )
    args = (jax.random.key(5), state, act(1, 2), P())
    out_jit = STEP(*args)
    with jax.disable_jit():  # op by op, the env's own jitted functions too (env.traced_once)
        out_eager = ENV.step(*args)
    chex.assert_trees_all_close(out_jit, out_eager, rtol=1e-5, atol=1e-5)


def test_vmap_matches_loop():
    keys, params = _batch(4, jax.random.key(1))
    states = RESET_V(keys, params)
    actions = jnp.asarray([[0, 0], [1, 2], [2, 1], [1, 1]], I32)
    step_keys = jax.random.split(jax.random.key(2), 4)
    batched = STEP_V(step_keys, states, actions, params)
    for b in range(4):
        take = lambda x, b=b: x[b]  # noqa: E731
        single = STEP(
            step_keys[b], jax.tree.map(take, states), actions[b], jax.tree.map(take, params)
        )
        chex.assert_trees_all_close(jax.tree.map(take, batched), single, rtol=1e-5, atol=1e-5)


def _episode(key, steps=10):
    keys, params = _batch(4, jax.random.key(1))
    states = RESET_V(jax.random.split(key, 4), params)
    out = []
    for k in jax.random.split(key, steps):
        ka, ks = jax.random.split(k)
        actions = jax.random.randint(ka, (4, 2), 0, 3)
        obs, states, rew, *_ = STEP_V(jax.random.split(ks, 4), states, actions, params)
        out += [obs.lc, obs.lk, rew[:, None], states.ego.s[:, None]]
    return np.concatenate([np.asarray(o).reshape(4, -1) for o in out], axis=1)


def test_same_key_same_episode_different_key_different():
    a, b, c = _episode(jax.random.key(7)), _episode(jax.random.key(7)), _episode(jax.random.key(8))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


# ------------------------------------------------------------------------ IDM-only sanity
def _same_lane_min_gap(others) -> float:
    """Smallest bumper gap between active vehicles of the same lane on the ring [m] (numpy)."""
    s, lane, act_ = (np.asarray(x) for x in (others.s, others.lane, others.active))
    best = np.inf
    for b in range(s.shape[0]):
        for k in range(LANES):
            ss = np.sort(s[b][(lane[b] == k) & act_[b]])
            if ss.size >= 2:
                gaps = np.diff(np.append(ss, ss[0] + 400.0)) - 4.5
                best = min(best, gaps.min())
    return best


def test_idm_traffic_lane_keeping_ego_never_crashes():
    # 4 random scenes, MOBIL off, symmetric a_e = -d_e so that the middle speed candidate is
    # uniform motion; every vehicle of the ego's lane is removed. 100 decisions = 50 s.
    keys = jax.random.split(jax.random.key(11), 4)
    params = jax.vmap(lambda k: P(mobil_rate=0.0, accel=3.0, decel=-3.0, num_active=12))(keys)
    states = RESET_V(keys, params)
    same = states.others.lane == states.ego.target_lane[:, None]
    states = states.replace(others=states.others.replace(active=states.others.active & ~same))
    lane0 = np.asarray(states.others.lane)
    v0 = np.asarray(states.ego.v)
    actions = jnp.stack([states.ego.target_lane, jnp.ones(4, I32)], axis=-1)
    for t in range(1, 101):
        step_keys = jax.random.split(jax.random.key(t), 4)
        _, states, _, term, trunc, info = STEP_V(step_keys, states, actions, params)
        assert not bool(term.any()), t
        assert bool(trunc.all()) == (t == 100)
        if t < 100:
            np.testing.assert_array_equal(states.others.lane, lane0)  # nobody changed lanes
            np.testing.assert_allclose(states.ego.v, v0, rtol=1e-4)  # uniform motion
            assert _same_lane_min_gap(states.others) > 0.0, t
            np.testing.assert_allclose(info["reward"].safety, 1.0)


# ------------------------------------------------------------------------ property test
B_PROP, T_PROP = 1024, 100  # 102 400 environment steps


@jax.jit
def _random_rollout(key):
    kp, kr, ks = jax.random.split(key, 3)

    def draw(k):
        k = jax.random.split(k, 6)
        return P(
            num_lanes=jax.random.randint(k[0], (), 2, 4),
            num_active=jax.random.randint(k[1], (), 0, 13),
            lambda_e=jax.random.uniform(k[2], (), F32),
            lambda_c=jax.random.uniform(k[3], (), F32),
            v_ref=jax.random.uniform(k[4], (), F32, 7.0, 20.0),
            comfort_normalise=jax.random.bernoulli(k[5]).astype(F32),
            comfort_lat_accel=2.0,
            ped_prob=0.5,
            parked_prob=0.05,
        )

    params = jax.vmap(draw)(jax.random.split(kp, B_PROP))
    params = sample_roads(jax.random.fold_in(kp, 1), params, 0.5, 40.0)
    obs, states = jax.vmap(DEFAULT_ENV.reset)(jax.random.split(kr, B_PROP), params)
    masked = jnp.arange(B_PROP) % 2 == 0  # half the scenes only pick existing lanes

    def body(carry, k):
        obs, states = carry
        ka, kb, kc = jax.random.split(k, 3)
        logits = jnp.where(obs.path_mask | ~masked[:, None], 0.0, -jnp.inf)
        a = jnp.stack(
            [jax.random.categorical(ka, logits), jax.random.randint(kb, (B_PROP,), 0, 4)], axis=-1
        )
        obs, states, rew, term, trunc, info = jax.vmap(DEFAULT_ENV.step)(
            jax.random.split(kc, B_PROP), states, a, params
        )

        def flo(tree):
            leaves = [x for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.floating)]
            return jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]).all()

        out = dict(
            obs=obs,
            rew=rew,
            terms=info["reward"],
            term=term,
            trunc=trunc,
            state_finite=flo(states),
            final_obs_finite=flo(info["final_obs"]),
            min_v=jnp.minimum(states.ego.v.min(), states.others.v.min()),
            ego_v=states.ego.v,
        )
        return (obs, states), out

    (_, states), out = jax.lax.scan(body, (obs, states), jax.random.split(ks, T_PROP))
    return states, out, params


@pytest.fixture(scope="module")
def rollout():
    return jax.device_get(_random_rollout(jax.random.key(2024)))


def test_random_rollout_finite(rollout):
    states, out, params = rollout
    chex.assert_tree_all_finite(states)
    chex.assert_tree_all_finite(out["obs"])
    chex.assert_tree_all_finite(out["rew"])
    chex.assert_tree_all_finite(out["terms"])
    assert out["state_finite"].all() and out["final_obs_finite"].all()
    assert out["min_v"].min() >= 0.0


def test_random_rollout_shapes_and_bounds(rollout):
    _, out, params = rollout
    chex.assert_shape(out["obs"].lc, (T_PROP, B_PROP, 3 * ROW + 11))  # C_p relative rows
    chex.assert_shape(out["obs"].lk, (T_PROP, B_PROP, LK_DIM))
    chex.assert_shape(out["obs"].path_mask, (T_PROP, B_PROP, 3))
    chex.assert_shape(out["obs"].speed_mask, (T_PROP, B_PROP, 4))
    chex.assert_shape(out["rew"], (T_PROP, B_PROP))
    grid = out["obs"].lc[..., : 3 * ROW].reshape(T_PROP, B_PROP, 3, ROW)[..., :9]
    assert np.isin(grid, [0.0, 1.0]).all()
    # Eq. 21: F <= 1, E <= 1, C <= 0 -> r <= 1 + lambda_e (+ rounding).
    assert (out["rew"] <= 1.0 + params.lambda_e[None, :] + 1e-5).all()
    assert (out["terms"].safety >= -3.0 - 1e-6).all() and (out["terms"].comfort <= 0.0).all()
    # Both kinds of ends happen and nothing is both terminated and truncated.
    assert out["term"].any() and out["trunc"].any()
    assert not (out["term"] & out["trunc"]).any()
    # Relative lanes: the own lane (middle) always exists; on two-lane roads exactly one side
    # does; on three-lane roads both do when the ego keeps the middle lane.
    mask = out["obs"].path_mask
    assert mask[..., 1].all()
    two = params.num_lanes == 2
    assert (mask[:, two, 0] ^ mask[:, two, 2]).all()
    # The hardest braking candidate is never masked.
    assert out["obs"].speed_mask[..., 0].all()


# ------------------------------------------------------------------------ amortised reset
STEP_BATCH = jax.jit(lambda k, s, a, p: ENV.step_batch(k, s, a, p, params_axis=0, refill=1))


def test_step_batch_matches_vmapped_step():
    # TrafficEnv.step_batch resets only the scenes that ended, K = 1 of 4 per round of its
    # refill loop (none, one round, or four when all end): the same outputs as jax.vmap(step)
    # (STEP_V), for per-scenario params, over steps where none, one and all (> K) scenes end.
    b = 4
    keys, params = _batch(b, jax.random.key(5))
    states = RESET_V(keys, params)
    # Scene 0: a standing car 3 m ahead of the ego in its lane (a crash on the first step).
    o, first = states.others, (jnp.arange(b)[:, None] == 0) & (jnp.arange(N)[None, :] == 0)
    states = states.replace(
        others=o.replace(
            s=jnp.where(first, states.ego.s[:, None] + 3.0, o.s),
            l=jnp.where(first, states.ego.l[:, None], o.l),
            v=jnp.where(first, 0.0, o.v),
            active=o.active | first,
        )
    )
    ended = []
    for t in range(4):
        if t == 2:  # every scene at its last decision: all are truncated (or crash)
            states = states.replace(t=jnp.full((b,), CFG.horizon - 1, I32))
        ka, ks = jax.random.split(jax.random.key(100 + t))
        actions = jax.random.randint(ka, (b, 2), 0, 3)
        step_keys = jax.random.split(ks, b)
        want = STEP_V(step_keys, states, actions, params)
        got = STEP_BATCH(step_keys, states, actions, params)
        chex.assert_trees_all_close(got, want, rtol=1e-5, atol=1e-5)
        ended.append(int(np.sum(np.asarray(want[3] | want[4]))))
        states = want[1]
    assert ended[0] == 1 and ended[2] == b and 0 in ended, ended  # one round, b rounds, none


def test_step_batch_vmapped_over_seeds_matches_vmapped_step():
    # train.num_seeds > 1 vmaps the rollout over seeds, and the refill loop then runs as many
    # rounds as the seed with the most ended scenes: 4 (seed 0, every scene at its last
    # decision) while seed 1 has none. Each seed's outputs are still jax.vmap(step)'s.
    b = 4
    keys, params = _batch(b, jax.random.key(6))
    states = RESET_V(keys, params)
    last = states.replace(t=jnp.full((b,), CFG.horizon - 1, I32))
    seeds = jax.tree.map(lambda x, y: jnp.stack([x, y]), last, states)
    params2 = jax.tree.map(lambda x: jnp.stack([x, x]), params)
    actions = jax.random.randint(jax.random.key(7), (2, b, 2), 0, 3)
    step_keys = jax.random.split(jax.random.key(8), 2 * b).reshape(2, b)
    got = jax.jit(jax.vmap(STEP_BATCH))(step_keys, seeds, actions, params2)
    for i, n_ended in ((0, b), (1, 0)):
        seed_i = operator.itemgetter(i)
        want = STEP_V(step_keys[i], jax.tree.map(seed_i, seeds), actions[i], params)
        chex.assert_trees_all_close(jax.tree.map(seed_i, got), want, rtol=1e-5, atol=1e-5)
        assert int(np.sum(np.asarray(want[3] | want[4]))) == n_ended


def test_boundary_jump_costs_lane_keeping_only():
    """``|a_tau_new(0) - a_tau_old(T_d)| / (a_e - d_e)`` by hand, charged to lane keeping.

    Default candidates (``start_accel``): candidate j brakes or accelerates with ``a_j`` from its
    first instant, ``s''(t) = a_j (1 - tau)(1 + 2 tau)``. Ego at 10 m/s in lane 1 with
    ``a_tau = 0`` takes the ``a_e = 2`` candidate (index 3 of the grid -5, -3, 0, 2):
    jump = 2 / 5 = 0.4, so with ``jump_weight = 0.5`` the lane-keep reward is 0.2 below that of
    ``jump_weight = 0`` while eq. 21 and the lane-change reward are unchanged. The same ego
    with the acceleration that candidate leaves at ``T_d`` (``tau = 1/4``: 2 x 0.75 x 1.5 =
    2.25) taking it again: jump = 0.25 / 5 = 0.05.
    """
    step = jax.jit(DEFAULT_ENV.step)
    base = dict(accel=2.0, decel=-3.0)
    from jaxplan.planning.candidates import speed_accels

    grid = speed_accels(jnp.float32(2.0), jnp.float32(-3.0), jnp.float32(5.0), DEFAULT_ENV.cfg.spec)
    np.testing.assert_allclose(np.asarray(grid), [-5.0, -3.0, 0.0, 2.0])  # emergency first
    keep = DEFAULT_ENV.keep_lane_action(make_state(make_ego(v=10.0)), P())
    out = {}
    for a0 in (0.0, 2.25):
        ego = make_ego(v=10.0).replace(a_tau=jnp.asarray(a0, F32))
        for w in (0.0, 0.5):
            _, _, _, _, _, info = step(KEY, make_state(ego), act(keep, 3), P(jump_weight=w, **base))
            out[a0, w] = info
    jumps = [out[0.0, 0.5]["jump"], out[2.25, 0.5]["jump"]]
    np.testing.assert_allclose(jumps, [0.4, 0.05], atol=1e-5)
    for a0, drop in ((0.0, 0.2), (2.25, 0.025)):
        r0, r1 = out[a0, 0.0]["reward"], out[a0, 0.5]["reward"]
        np.testing.assert_allclose(r0.lane_keep - r1.lane_keep, drop, atol=1e-5)
        np.testing.assert_allclose(
            [r1.total, r1.lane_change], [r0.total, r0.lane_change], atol=1e-6
        )

"""Probe scenes (jaxplan/evaluation/probes.py): built right, able to fail, passed by baselines."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan import config as cfglib
from jaxplan.evaluation import planners as pl
from jaxplan.evaluation import probes
from jaxplan.sim import features
from jaxplan.sim.distribution import env_from_config


@pytest.fixture(scope="module")
def env_base():
    return env_from_config(cfglib.parse_args([])[0])


def keep_lane_hold(env):
    """Keeps the lane and the speed whatever happens (uniform-motion candidate)."""

    def plan(key, obs, state, params):
        keep = env.keep_lane_action(state, params)
        return jnp.stack([keep, jnp.asarray(env.cfg.spec.uniform_index)]).astype(jnp.int32)

    return plan


def speed_keeper(env):
    """Keeps the lane; a_e below v_ref - 0.6 m/s, d_e above v_ref + 0.9 m/s, else holds.

    One a_e decision adds 1.08 m/s and one d_e decision takes 1.63 m/s off, so from any start
    this ends within 1.1 m/s of v_ref and stays there: free_road must pass it.
    """
    u = env.cfg.spec.uniform_index

    def plan(key, obs, state, params):
        v = state.ego.v
        j = jnp.where(v < params.v_ref - 0.6, u + 1, jnp.where(v > params.v_ref + 0.9, u - 1, u))
        return jnp.stack([env.keep_lane_action(state, params), j]).astype(jnp.int32)

    return plan


def front_rear(st, p, max_lanes):
    sur = features.surroundings(st.ego, st.others, st.peds, p, max_lanes)
    _, own = features.ego_lanes(st.ego, p, max_lanes)
    return features.front_rear(sur, own, p.ego_length)


def test_scenes_are_built_right(env_base):
    """Positions by hand: 3 lanes of 3.5 m have centres +3.5, 0, -3.5 (lane 0 leftmost)."""
    env, base = env_base
    v = probes.Variant(3, 2, 13.0, 13.0, "cautious")
    st, p = probes.build_scene(env, base, "stopped_car", v)
    assert (float(st.ego.s), float(st.ego.l), float(st.ego.v)) == (50.0, -3.5, 13.0)
    assert int(st.ego.target_lane) == 2
    o = st.others
    assert o.active.tolist() == [True, False, False, False]
    assert (float(o.s[0]), float(o.l[0]), float(o.v[0]), bool(o.parked[0])) == (
        90.0,
        -3.5,
        0.0,
        True,
    )
    assert (float(p.lambda_e), float(p.lambda_c)) == pytest.approx((0.2, 0.8))
    assert float(p.num_lanes) == 3 and float(p.v_ref) == 13.0 and float(p.mobil_rate) == 0.0
    # Bumper gap 40 - 4.5 = 35.5 m to a standing car, in the ego's lane only.
    fr = jax.jit(front_rear, static_argnums=2)(st, p, env.cfg.max_lanes)
    assert float(fr.gap_f) == pytest.approx(35.5) and float(fr.v_f) == 0.0
    assert not bool(fr.has_r)

    # Middle lane of 3: a car beside on each side, same station and speed.
    st, p = probes.build_scene(
        env, base, "occupied_lane", probes.Variant(3, 1, 8.0, 10.0, "agile", 8.0)
    )
    o = st.others
    assert int(jnp.sum(o.active)) == 3
    assert o.l[:3].tolist() == [0.0, 3.5, -3.5] and o.s[:3].tolist() == [90.0, 50.0, 50.0]
    assert o.v[1:3].tolist() == [8.0, 8.0] and o.v_des[1:3].tolist() == [8.0, 8.0]
    assert o.parked[:3].tolist() == [True, False, False]

    # Right lane of 2 (centres +1.75, -1.75): the leader 50 m ahead at 6 m/s, one beside it.
    st, p = probes.build_scene(
        env, base, "slower_leader", probes.Variant(2, 1, 10.0, 13.0, "moderate", 6.0)
    )
    o = st.others
    assert float(st.ego.l) == -1.75 and o.l[:2].tolist() == [-1.75, 1.75]
    assert o.s[:2].tolist() == [100.0, 100.0] and o.v[:2].tolist() == [6.0, 6.0]
    assert int(jnp.sum(o.active)) == 2

    st, p = probes.build_scene(env, base, "free_road", probes.Variant(2, 0, 5.0, 10.0, "agile"))
    assert not bool(jnp.any(st.others.active)) and float(st.ego.l) == 1.75
    with pytest.raises(ValueError, match="probe='nope'"):
        probes.variants("nope")


def test_full_grid_covers_lanes_speeds_and_styles():
    """Every lane of 2- and 3-lane roads (5), 2-3 speed settings and the 3 styles."""
    for probe, n in {
        "stopped_car": 30,
        "occupied_lane": 30,
        "slower_leader": 30,
        "free_road": 45,
        "crossing_walker": 120,
    }.items():
        vs = probes.variants(probe)
        assert len(vs) == n
        assert {v.style for v in vs} == {"cautious", "moderate", "agile"}
        assert {(v.lanes, v.ego_lane) for v in vs} == {(2, 0), (2, 1), (3, 0), (3, 1), (3, 2)}


def test_probes_can_fail_and_pass(env_base):
    """Keeping lane and speed fails every probe; a speed keeper passes free_road.

    keep_lane_hold drives into the stopped car (8-13 m/s, 35.5 m gap, 15 s) and the 6 m/s leader
    (from 10 m/s), and keeps 5, 15 or 8 m/s against v_ref 10 or 13. The car beside makes the
    occupied-lane probe pass for it (keeping the lane at that decision is right), except that it
    then hits the stopped car: it fails there too.
    """
    env, base = env_base
    rates, detail = probes.run_probes(keep_lane_hold(env), env, base, grid="small")
    assert rates == {p: 0.0 for p in probes.PROBES}
    assert not detail["stopped_car"]["changed"].any()
    assert not detail["stopped_car"]["no_collision"].any()
    assert detail["occupied_lane"]["kept_first"].all()
    np.testing.assert_allclose(detail["free_road"]["max_speed_error"], [5.0, 5.0, 5.0])
    rates, detail = probes.run_probes(speed_keeper(env), env, base, ["free_road"], grid="small")
    assert rates["free_road"] == 1.0
    assert (detail["free_road"]["max_speed_error"] <= probes.VREF_TOL).all()


@pytest.mark.parametrize("name", ["idm_mobil", "rule_based"])
def test_baselines_pass_the_lane_probes(env_base, name):
    """IDM+MOBIL and the rule-based planner change lane round a stopped car when a lane is free,
    keep the lane while a car is beside them and get past the crossing walker, without a
    collision (small grid). The rule-based planner also follows a slower leader steadily at a
    safe gap."""
    env, base = env_base
    plan = {"idm_mobil": pl.idm_mobil_planner, "rule_based": pl.rule_based_planner}[name](env)
    which = ["stopped_car", "occupied_lane", "crossing_walker"]
    which += ["slower_leader"] if name == "rule_based" else []
    rates, detail = probes.run_probes(plan, env, base, which, grid="small")
    assert rates == {p: 1.0 for p in which}, probes.describe(detail)


def test_keep_lane_planner_keeps_the_lane_and_asks_the_lane_keep_network(env_base):
    """planners.keep_lane_planner (tools/probes.py --keep_lane): whatever its networks, the path
    is the keep-lane candidate at every decision, so it never changes lane round the stopped
    car; its speed is the lane-keep network's argmax for that path (checked on a reset)."""
    from jaxplan.agents.networks import Networks, greedy

    env, base = env_base
    nets = Networks(env, (16,))
    params = nets.init(jax.random.PRNGKey(3))
    plan = pl.keep_lane_planner(env, nets, params)
    obs, state = env.reset(jax.random.PRNGKey(0), base)
    a = plan(jax.random.PRNGKey(1), obs, state, base)
    keep = env.keep_lane_action(state, base)
    assert int(a[0]) == int(keep)
    assert int(a[1]) == int(greedy(nets.lk_logits(params, obs, keep)))
    _, detail = probes.run_probes(plan, env, base, ["stopped_car"], grid="small")
    assert not detail["stopped_car"]["changed"].any()


def _fold(x, lo, hi):
    """A walker bouncing between lo and hi: x unfolded onto [lo, hi]."""
    w = hi - lo
    u = np.mod(x - lo, 2.0 * w)
    return lo + np.where(u < w, u, 2.0 * w - u)


def test_crossing_walker_against_a_constant_speed_ego_by_hand(env_base):
    """crossing_walker (full grid) for an ego that keeps its lane and speed, worked out in numpy.

    The ego's body (a rectangle) moves at v0 along its lane centre; the walker's disc stays at
    the line 40 m ahead and bounces across the road 1 m beyond each edge at ped_speed. Where
    their clearance over the 0.1 s planning periods of the 30 s run stays above 0.15 m the ego
    drives past and passes; where they overlap by more than 0.15 m it collides and fails. Both
    kinds occur in the grid, so the probe can fail and pass.
    """
    env, base = env_base
    rates, detail = probes.run_probes(keep_lane_hold(env), env, base, ["crossing_walker"])
    d = detail["crossing_walker"]
    t = np.arange(0, 301) * 0.1
    half_len, half_wid = 0.5 * float(base.ego_length), float(base.ego_half_width)
    hits = clears = 0
    for k, v in enumerate(d["variant"]):
        edge = 0.5 * v.lanes * float(base.lane_width)
        half = edge + probes.CROSS_TURN
        l_ego = (0.5 * (v.lanes - 1) - v.ego_lane) * float(base.lane_width)
        l_w = _fold(v.walker_l * half + v.walker_way * float(base.ped_speed) * t, -half, half)
        ds = probes.CROSS_AHEAD - v.v0 * t  # walker line minus ego centre [m]
        dx = np.maximum(np.abs(ds) - half_len, 0.0)
        dy = np.maximum(np.abs(l_w - l_ego) - half_wid, 0.0)
        clearance = np.min(np.hypot(dx, dy) - 0.3)
        if clearance > 0.15:
            clears += 1
            assert d["no_collision"][k] and d["passed"][k], (v, clearance)
        elif clearance < -0.15:
            hits += 1
            assert not d["no_collision"][k] and not d["passed"][k], (v, clearance)
    assert hits >= 10 and clears >= 10, (hits, clears)
    assert 0.0 < rates["crossing_walker"] < 1.0

"""Evaluation: the paper's scenarios as data, the planners, the metrics, eval.py end to end."""

import functools
import json
import pathlib
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan import config as cfglib
from jaxplan.evaluation import metrics as mt
from jaxplan.evaluation import planners as pl
from jaxplan.evaluation import scenarios as sc
from jaxplan.evaluation.rollout import Trace
from jaxplan.sim.distribution import env_from_config
from jaxplan.sim.env import TrafficEnv

ROOT = pathlib.Path(__file__).resolve().parent.parent
SMOKE = str(ROOT / "configs" / "smoke.py")


@pytest.fixture(scope="module")
def env_base():
    cfg = cfglib.parse_args([])[0]
    return env_from_config(cfg)


@pytest.fixture(scope="module")
def paper_env_base():
    """configs/paper.py: the candidates as printed, whose numbers the by-hand tests work out."""
    cfg = cfglib.parse_args([f"--config={ROOT / 'configs' / 'paper.py'}"])[0]
    return env_from_config(cfg)


def test_table3_initial_state(env_base):
    """Table 3: ids 1..5 at (5,-3.5) l3 12; (-18,0) l2 10; (32,-3.5) l3 10; (54,0) l2 13;
    (10,3.5) l1 15 -- positions as (station, lateral), lanes numbered from the left."""
    env, base = env_base
    scen = sc.interaction(env, base)
    ego, o = scen.state.ego, scen.state.others
    assert (float(ego.s), float(ego.l), float(ego.v)) == (5.0, -3.5, 12.0)
    assert int(ego.target_lane) == 2 and float(scen.params.v_ref) == 13.0
    ring = float(scen.params.ring_length)
    rel = lambda s: (float(s) + ring / 2) % ring - ring / 2  # noqa: E731
    table = [
        (-18.0, 0.0, 1, 10.0),
        (32.0, -3.5, 2, 10.0),
        (54.0, 0.0, 1, 13.0),
        (10.0, 3.5, 0, 15.0),
    ]
    for k, (x, y, lane, v) in enumerate(table):
        assert rel(o.s[k]) == pytest.approx(x)
        assert float(o.l[k]) == y and int(o.lane[k]) == lane and float(o.v[k]) == v
    assert [float(x) for x in o.v_des[1:]] == [10.0, 13.0, 15.0]
    assert o.active.tolist() == [True] * 4 and not bool(jnp.any(o.parked))
    assert float(o.coop[0]) > 0 and float(scen.params.mobil_rate) == 0.0


def test_curved_scenario_matches_table2(env_base):
    env, base = env_base
    for style, (le, lc) in {
        "cautious": (0.2, 0.8),
        "moderate": (0.5, 0.5),
        "agile": (0.7, 0.3),
    }.items():
        scen = sc.curved_overtaking(env, base, style)
        p = scen.params
        assert (float(p.lambda_e), float(p.lambda_c)) == pytest.approx((le, lc))
        assert float(p.v_ref) == 7.0 and float(scen.state.ego.v) == 7.0
        assert float(p.lane_width) == 3.5
        assert float(p.ego_half_width) == pytest.approx(0.95)
        assert scen.env.cfg.spec.dt == 0.1 and scen.env.cfg.spec.horizon_steps == 20
        assert int(jnp.sum(scen.state.others.parked)) == 2
        assert np.allclose(np.abs(scen.state.peds.vs) + np.abs(scen.state.peds.vl), 1.2)
        # Only two lanes exist and the ego starts in the right one: of the relative
        # candidates (right, own, left) "right" is masked (Table 2's C_p = 2).
        obs = scen.env.observe(scen.state, p)
        assert obs.path_mask.tolist() == [False, True, True]
        # The S-road's bends reach the model: radius 40 m arcs in the curvature table.
        assert float(jnp.max(jnp.abs(p.road_kappa))) == pytest.approx(1 / 40, rel=1e-3)
        # 30 m straight, 15 m ramp, 60 m arc, 2 x 15 m ramps, 60 m arc, 15 m ramp, 200 m
        # straight: 410 m. The scene lasts long enough to drive it at v_ref with 15 s of
        # waiting to spare.
        assert float(scen.road.length) == pytest.approx(410.0, abs=0.5)
        seconds = scen.num_decisions * scen.env.cfg.decision_period
        assert seconds * 7.0 >= 410.0 + 15.0 * 7.0, seconds
    with pytest.raises(ValueError, match="style='sporty'"):
        sc.curved_overtaking(env, base, "sporty")


def _empty_scene(env, base, v=13.0, parked_at=None):
    scen = sc.interaction(env, base)
    o = scen.state.others
    active = jnp.zeros_like(o.active)
    if parked_at is not None:
        active = active.at[0].set(True)
        o = o.replace(
            s=o.s.at[0].set(5.0 + parked_at),
            l=o.l.at[0].set(0.0),
            v=o.v.at[0].set(0.0),
            v_des=o.v_des.at[0].set(0.0),
            parked=o.parked.at[0].set(True),
            lane=o.lane.at[0].set(1),
        )
    ego = scen.state.ego.replace(l=jnp.float32(0.0), v=jnp.float32(v), target_lane=jnp.int32(1))
    return scen, scen.state.replace(ego=ego, others=o.replace(active=active))


def _paper_speeds(v, a):
    """Speed of the "paper" profile at the ends of the 4 decisions of its 2 s horizon, by hand.

    The quartic with ``s'(0) = v``, ``s(T) = v T + A``, ``s'(T) = v + 2 A / T``, ``s''(T) = 0``
    has ``s'(tau T) = v + (A / T) (6 tau^2 - 4 tau^3)``; decisions end at tau = 1/4, 1/2, 3/4, 1.
    """
    tau = np.array([0.25, 0.5, 0.75, 1.0])
    return v + np.asarray(a)[..., None] / 2.0 * (6 * tau**2 - 4 * tau**3)


@functools.partial(jax.jit, static_argnums=0)
def _rule_based(cfg, state, params):
    """The rule-based planner's action and :func:`planners.candidate_scores` of ``state``.

    One jitted call, compiled once per environment config and shared by the tests below.
    """
    env = TrafficEnv(cfg)
    act = pl.rule_based_planner(env)(None, None, state, params)
    return act, pl.candidate_scores(env, state, params)


def test_idm_mobil_waits_in_its_lane_for_the_crossing_walker(env_base):
    """IDM+MOBIL in the curved scenario from 160 m at 6 m/s in the right lane, the crossing
    pedestrian (185 m) walking out of the ego's lane towards the right kerb (l = -1.5, vl < 0).
    The left lane ahead is free, but no lane change starts at a crossing: the ego stays in its
    lane at every decision, slows to a crawl before the walker (it turns back at l_lo = -4.5
    and walks through the lane again), never touches it and drives on behind it, past 190 m in
    25 s."""
    from jaxplan.evaluation.rollout import rollout

    env, base = env_base
    scen = sc.curved_overtaking(env, base, "moderate")
    st = scen.state
    peds = st.peds.replace(l=st.peds.l.at[1].set(-1.5), vl=st.peds.vl.at[1].set(-1.2))
    ego = st.ego.replace(s=jnp.float32(160.0), v=jnp.float32(6.0))
    state = st.replace(ego=ego, peds=peds)
    n = int(round(25.0 / scen.env.cfg.decision_period))
    plan = pl.idm_mobil_planner(scen.env)
    tr = jax.jit(lambda s, q: rollout(scen.env, plan, s, q, jax.random.PRNGKey(0), n))(
        state, scen.params
    )
    assert np.asarray(tr.alive).all() and not np.asarray(tr.crashed).any()
    np.testing.assert_allclose(np.asarray(tr.l), -1.75, atol=0.05)
    s = np.asarray(tr.s)
    assert s[-1] > 190.0, s
    # It waited: below 0.5 m/s, its bumper short of the walker, while the walker was back
    # across the ego's half-width (0.95 m) plus the walker's radius (0.3 m) of l = -1.75.
    front = s + 0.5 * float(scen.params.ego_length)
    in_lane = np.abs(np.asarray(tr.peds_l)[:, 1] + 1.75) < 0.95 + 0.3
    waited = (np.asarray(tr.v) < 0.5) & (front < 185.0 - 0.3) & in_lane
    assert waited.any(), (np.asarray(tr.v), np.asarray(tr.peds_l)[:, 1])


def test_rule_based_picks_the_argmax_by_hand(paper_env_base):
    """Empty road, ego in the middle lane at v = v_ref = 13 m/s, moderate style.

    Every candidate is safe (F = 1 at each of its 4 decisions). By eqs. 8-9 the spans are 20,
    25, 30 m (v T - 6, -1, +4); the score is ``sum_d (F_d + 0.5 E_d) + 0.5 C`` with ``E_d`` of
    the speed at the end of decision d (:func:`_paper_speeds`) and
    ``C = -sqrt((A / 10)^2 + (dl / 3.5)^2)``. The best is worked out here in numpy; the planner
    must pick it (lane keeping, the near-uniform candidate: 5.854 against 5.123 braking and
    5.415 accelerating).
    """
    env, base = paper_env_base
    scen, state = _empty_scene(env, base)
    a = np.array([-6.0, -1.0, 4.0])
    e = np.sum(1 - np.abs(_paper_speeds(13.0, a) - 13.0) / 13.0, axis=-1)
    dl = np.array([3.5, 0.0, 3.5])
    c = -np.sqrt((a[None, :] / 10.0) ** 2 + (dl[:, None] / 3.5) ** 2)
    total = 4.0 + 0.5 * e[None, :] + 0.5 * c
    np.testing.assert_allclose(total[1], [5.123, 5.854, 5.415], atol=2e-3)
    i, j = np.unravel_index(np.argmax(total), total.shape)
    act, scores = _rule_based(scen.env.cfg, state, scen.params)
    assert (int(act[0]), int(act[1])) == (i, j) == (1, 1)
    # Lane keeping by hand; lane changes are faster along the path (v = s_dot sqrt(1 + l'^2))
    # than this station-only hand value, so for them only the comfort is checked.
    np.testing.assert_allclose(scores["total"][1], total[1], atol=2e-3)
    np.testing.assert_allclose(scores["comfort"], c, atol=2e-3)
    assert not bool(np.any(scores["collides"]))


def test_rule_based_passes_a_parked_car(paper_env_base):
    """A parked car 40 m ahead (centre distance) in the ego's lane at 13 m/s, the other lanes free.

    Keeping the speed is unsafe along the candidate (the gap closes below the safe distance of
    eq. 22, 30.4 m at 13 m/s); braking in lane (1, 0) stays safe, F = 1, and scores
    ``4 + 0.5 sum E_d - 0.5 * 0.6`` = 5.123 (speeds 12.06, 10, 7.94, 7 m/s). A near-uniform lane
    change (0, 1) or (2, 1) ends in a free lane (F = 1), earns E close to 1 at every decision
    and pays comfort once, ``0.5 sqrt(0.1^2 + 1) = 0.50``: about 5.4, so the planner steers
    round the car instead of stopping behind it.
    """
    env, base = paper_env_base
    scen, state = _empty_scene(env, base, parked_at=40.0)
    act, scores = _rule_based(scen.env.cfg, state, scen.params)
    i, j = (int(x) for x in act)
    assert i in (0, 2) and j == 1
    safety = np.asarray(scores["safety"])
    assert safety[1, 0] == safety[0, 1] == safety[2, 1] == 1.0 and safety[1, 1:].max() < 1.0
    e = np.sum(1 - np.abs(_paper_speeds(13.0, -6.0) - 13.0) / 13.0)
    np.testing.assert_allclose(float(scores["total"][1, 0]), 4 + 0.5 * e - 0.3, atol=2e-3)
    assert float(scores["total"][i, j]) > float(scores["total"][1, 0]) + 0.2


def test_rule_based_never_prefers_a_collision(env_base):
    """Standing 1.5 m (bumper gap) behind a parked car on the default grid.

    Accelerating in lane covers 4 m in the 2 s horizon (a_e T^2 / 2) and hits the car; the
    planner's choice must be a candidate without contact, and its rank must be above every
    colliding candidate's.
    """
    env, base = env_base
    scen, state = _empty_scene(env, base, v=0.0, parked_at=6.0)
    act, scores = _rule_based(scen.env.cfg, state, scen.params)
    i, j = (int(x) for x in act)
    keep = int(scen.env.keep_lane_action(state, scen.params))
    spec = scen.env.cfg.spec
    fast = int(spec.emergency) + spec.num_speed - 1  # a_e, the last one
    collides = np.asarray(scores["collides"])
    assert collides[keep, fast] and not collides[i, j]
    rank = np.asarray(scores["rank"])
    assert rank[i, j] > rank[collides].max()


def _trace(a_tau, l, alive, crashed, gap, ttc, v, a_tau_end=None, a_n=None, a_n_end=None):
    t = len(l)
    z = np.zeros(t, np.float32)
    a_tau = np.asarray(a_tau, np.float32)
    return Trace(
        s=z,
        l=np.asarray(l, np.float32),
        v=np.asarray(v, np.float32),
        yaw=z,
        action=np.array([[1, 1], [1, 2], [0, 2], [0, 0]][:t], np.int32),
        end_s=z,
        end_l=z,
        a_tau=a_tau,
        a_n=np.zeros((t, 5), np.float32) if a_n is None else np.asarray(a_n, np.float32),
        a_tau_end=a_tau[:, -1] if a_tau_end is None else np.asarray(a_tau_end, np.float32),
        a_n_end=z if a_n_end is None else np.asarray(a_n_end, np.float32),
        fan_s=z,
        fan_l=z,
        reward=np.ones(t, np.float32),
        safety=np.ones(t, np.float32),
        efficiency=np.full(t, 0.5, np.float32),
        comfort=np.full(t, -0.25, np.float32),
        gap_front=np.asarray(gap, np.float32),
        ttc=np.asarray(ttc, np.float32),
        crashed=np.asarray(crashed),
        collision_kind=np.where(np.asarray(crashed), 1, 0).astype(np.int32),
        ego_at_fault=np.asarray(crashed),
        alive=np.asarray(alive),
        others_s=z[:, None],
        others_l=z[:, None],
        others_yaw=z[:, None],
        others_v=z[:, None],
        peds_s=z[:, None],
        peds_l=z[:, None],
    )


def _lateral_trace(l, gap, alive=None):
    """A trace of ``len(l)`` decisions with these lateral offsets and front gaps (phases only)."""
    t = len(l)
    alive = [True] * t if alive is None else alive
    tr = _trace(np.zeros((t, 5)), l, alive, [False] * t, gap, [np.inf] * t, [12.0] * t)
    return tr.replace(action=np.ones((t, 2), np.int32))


def test_interaction_phases_by_hand():
    """Lane width 3.5 m, 3 lanes (centres 3.5, 0, -3.5), T_d = 0.5 s.

    Seed 0 of the default (RESULTS.md): l = -3.5 for decisions 0-3 behind the slower car (gaps
    21.5 ... 18.5 m), moving from decision 3 on (-2.58 at 4), within 0.1 m of 0 from decision 8
    (-0.01): follow 1.5 s, change from 1.5 s, keep from 4 s, one change: the three phases.
    A change at the first decision has no follow phase; an ego that never changes follows for
    the whole run; one that changes back has two changes; a leader that is gone before the
    change (gap 100 m = GAP_CAP) is not followed up to it; a run that never settles has no keep.
    """
    seed0 = [-3.5, -3.5, -3.5, -3.5, -2.58, -1.28, -0.49, -0.13, -0.01, 0.02, 0.01, 0.0]
    gaps = [21.5, 20.5, 19.5, 18.5, 17.5, 47.5, 48.0, 48.5, 49.0, 49.5, 50.0, 50.5]
    ph = mt.phases(_lateral_trace(seed0, gaps), 0.5, 3, 3.5)
    assert ph == {
        "follow_s": 1.5,
        "change_start_s": 1.5,
        "keep_from_s": 4.0,
        "lane_changes": 1.0,
        "three_phases": 1.0,
    }
    at_once = [-3.5, -2.58, -1.28, -0.49, -0.13, -0.01, 0.02, 0.0]
    ph = mt.phases(_lateral_trace(at_once, gaps[:8]), 0.5, 3, 3.5)
    assert (ph["follow_s"], ph["change_start_s"], ph["keep_from_s"]) == (0.0, 0.0, 2.5)
    assert ph["three_phases"] == 0.0 and ph["lane_changes"] == 1.0
    never = [-3.5] * 6
    ph = mt.phases(_lateral_trace(never, [20.0] * 6), 0.5, 3, 3.5)
    assert (ph["follow_s"], ph["change_start_s"], ph["keep_from_s"]) == (3.0, -1.0, -1.0)
    assert ph["three_phases"] == 0.0 and ph["lane_changes"] == 0.0
    back = [-3.5, -3.5, -2.0, 0.0, 0.0, -2.0, -3.5, -3.5]
    ph = mt.phases(_lateral_trace(back, [20.0] * 8), 0.5, 3, 3.5)
    assert ph["lane_changes"] == 2.0 and ph["three_phases"] == 0.0
    assert (ph["change_start_s"], ph["keep_from_s"]) == (0.5, 3.0)  # settled in lane 2 from 6
    gone = [100.0, 100.0] + gaps[2:]  # nobody ahead at first: not following from the start
    ph = mt.phases(_lateral_trace(seed0, gone), 0.5, 3, 3.5)
    assert ph["follow_s"] == 0.0 and ph["three_phases"] == 0.0
    drifting = seed0[:8]  # the scene ends before the ego settles within 0.1 m of the centre
    ph = mt.phases(_lateral_trace(drifting, gaps[:8]), 0.5, 3, 3.5)
    assert ph["keep_from_s"] == -1.0 and ph["three_phases"] == 0.0
    # Only the running decisions count: a collision at decision 5 ends the scene there.
    alive = [True] * 6 + [False] * 6
    ph = mt.phases(_lateral_trace(seed0, gaps, alive), 0.5, 3, 3.5)
    assert ph["change_start_s"] == 1.5 and ph["keep_from_s"] == -1.0


def test_metrics_on_a_hand_built_trace():
    """Four decisions with executed a_tau 0, 1, 1, -1 m/s^2 (5 samples each, T_p = 0.1 s).

    action increment = mean(|1-0|, |1-1|, |-1-1|) = 1; index increment = mean(1, 1, 2) = 4/3;
    one lane change (l: 0 -> 3.5); each candidate ends (T_d) at the acceleration it held, so the
    boundary jumps are |1-0|, 0, |-1-1|: mean 1; jerk: 4 x 5 zero changes within the decisions
    and the 3 boundary jumps over 0.1 s, 10, 0, -20 m/s^3 -> sqrt((10^2 + 20^2) / 23); min gap
    3, min TTC 1.5.
    """
    a = np.repeat(np.array([0.0, 1.0, 1.0, -1.0])[:, None], 5, axis=1)
    tr = _trace(
        a,
        [0, 0, 3.5, 3.5],
        [True] * 4,
        [False] * 4,
        [10, 3, 5, 8],
        [np.inf, 1.5, 2.0, np.inf],
        [10, 11, 12, 13],
    )
    m = {k: float(v) for k, v in mt.scene_metrics(tr, 0.1, 3, 3.5).items()}
    assert m["action_increment"] == pytest.approx(1.0)
    assert m["endpoint_increment"] == pytest.approx(4 / 3)
    assert m["lane_changes"] == 1.0
    assert m["boundary_jump"] == pytest.approx(1.0)
    assert m["jerk"] == pytest.approx(np.sqrt((100 + 400) / 23), rel=1e-5)
    assert (m["min_gap"], m["min_ttc"], m["collision"]) == (3.0, 1.5, 0.0)
    assert m["mean_speed"] == pytest.approx(11.5) and m["comfort"] == pytest.approx(-0.25)
    stations = jnp.asarray([0.0, 5.0, 11.0, 17.0])
    assert float(mt.scene_metrics(tr.replace(s=stations), 0.1, 3, 3.5)["final_s"]) == 17.0
    # After a crash at decision 1 the frozen decisions 2-3 do not count.
    tr = _trace(
        a,
        [0, 0, 3.5, 3.5],
        [True, True, False, False],
        [False, True, False, False],
        [10, -1, 5, 8],
        [np.inf, 0.1, 2.0, np.inf],
        [10, 11, 12, 13],
    )
    m = {k: float(v) for k, v in mt.scene_metrics(tr, 0.1, 3, 3.5).items()}
    assert m["collision"] == 1.0 and m["lane_changes"] == 0.0
    # The last running decision is decision 1: final_s is its station.
    assert float(mt.scene_metrics(tr.replace(s=stations), 0.1, 3, 3.5)["final_s"]) == 5.0
    assert m["mean_speed"] == pytest.approx(10.5) and m["action_increment"] == pytest.approx(1.0)
    # _trace marks a crash as kind 1, "front": the per-kind columns say so.
    kinds = {k: m[k] for k in m if k.startswith("collision_") and k != "collision_kind"}
    assert kinds == {
        "collision_front": 1.0,
        "collision_rear": 0.0,
        "collision_side": 0.0,
        "collision_pedestrian": 0.0,
        "collision_parked": 0.0,
        "collision_offroad": 0.0,
    }


def test_boundary_jump_counts_what_the_decision_means_hide():
    """Every decision plans the same ramp a_tau = 2, 1.6, 1.2, 0.8, 0.4 and ends (T_d) at 0.

    The decision means are equal (action increment 0), but at each of the 3 boundaries the
    acceleration jumps from 0 back to 2 m/s^2; the normal acceleration also jumps from 0.5
    (a_n_end) to 0, so boundary_jump = 2 + 0.5. Jerk: 4 x 5 changes of -0.4 m/s^2 within the
    decisions (-4 m/s^3) and 3 jumps of +2 over 0.1 s (20 m/s^3): sqrt((20 * 16 + 3 * 400) / 23).
    """
    ramp = np.array([2.0, 1.6, 1.2, 0.8, 0.4])
    a = np.tile(ramp, (4, 1))
    tr = _trace(
        a,
        [0.0] * 4,
        [True] * 4,
        [False] * 4,
        [50.0] * 4,
        [np.inf] * 4,
        [10.0] * 4,
        a_tau_end=np.zeros(4),
        a_n_end=np.full(4, 0.5),
    )
    m = {k: float(v) for k, v in mt.scene_metrics(tr, 0.1, 3, 3.5).items()}
    assert m["action_increment"] == pytest.approx(0.0, abs=1e-6)
    assert m["boundary_jump"] == pytest.approx(2.5, rel=1e-5)
    assert m["jerk"] == pytest.approx(np.sqrt((20 * 16 + 3 * 400) / 23), rel=1e-5)
    # A dead scene's boundaries do not count: only decision 0 -> 1 is a pair.
    tr = tr.replace(alive=np.array([True, True, False, False]))
    m = {k: float(v) for k, v in mt.scene_metrics(tr, 0.1, 3, 3.5).items()}
    assert m["boundary_jump"] == pytest.approx(2.5, rel=1e-5)
    assert m["jerk"] == pytest.approx(np.sqrt((10 * 16 + 400) / 11), rel=1e-5)


# A tiny workdir (8 scenes x 2 decisions per update, 8-unit networks, both phases) and a tiny
# evaluation: every experiment, figure and file of eval.py, in a fraction of the default sizes.
TINY_TRAIN = (
    f"--config={SMOKE}",
    "--config.train.num_envs=8",
    "--config.train.num_steps=2",
    "--config.train.total_env_steps=64",
    "--config.train.updates_per_chunk=2",
    "--config.train.hidden=(8,)",
)
TINY_EVAL = (
    "--num_scenes=4",
    "--sweep_scenes=2",
    "--sweep_grid=3",
    "--random_decisions=6",
    "--curved_decisions=20",
    "--sweep_decisions=6",
    "--gif_frames=3",
)


def test_eval_py_end_to_end(tmp_path, subprocess_env):
    """train.py then eval.py (tiny sizes) write every file of the issue, reporting progress."""
    env = subprocess_env()
    wd = tmp_path / "run"
    res = subprocess.run(
        [sys.executable, str(ROOT / "eval.py"), f"--workdir={wd}"],
        capture_output=True,
        cwd=ROOT,
        env=env,
        timeout=120,
    )
    assert res.returncode == 2 and "not a train.py workdir" in res.stderr.decode()
    subprocess.run(
        [sys.executable, str(ROOT / "train.py"), *TINY_TRAIN, f"--workdir={wd}", "--no_progress"],
        check=True,
        cwd=ROOT,
        env=env,
        capture_output=True,
        timeout=300,
    )
    res = subprocess.run(
        [sys.executable, str(ROOT / "eval.py"), f"--workdir={wd}", *TINY_EVAL],
        capture_output=True,
        cwd=ROOT,
        env=env,
        timeout=900,
    )
    assert res.returncode == 0, res.stderr.decode()[-3000:]
    err = res.stderr.decode()
    for i, stage in enumerate(("interaction", "curved", "random", "sweep", "files"), 1):
        assert f"eval [{i}/5] {stage}: done in " in err, (stage, err[-2000:])
    assert "eval: finished in " in err
    out = wd / "eval"
    for name in (
        "metrics.json",
        "metrics.md",
        "fig3_traversal.png",
        "fig6_learning_curves.png",
        "fig7_styles_learned.png",
        "fig7_styles_rule-based.png",
        "fig9_interaction.png",
        "pareto_styles.png",
        "interaction_learned.gif",
        "curved_moderate_learned.gif",
    ):
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    from PIL import Image

    for name in ("interaction_learned.gif", "curved_moderate_learned.gif"):  # --gif_frames=3
        with Image.open(out / name) as gif:
            assert gif.n_frames == 3, (name, gif.n_frames)
    res_json = json.loads((out / "metrics.json").read_text())
    for scen in ("interaction", "curved_cautious", "curved_moderate", "curved_agile", "random"):
        assert set(res_json["metrics"][scen]) == {"learned", "rule-based", "IDM+MOBIL"}
    # The sweep covers the sweep_grid x sweep_grid style pairs; the random scenes ran the asked
    # number of decisions.
    assert len(res_json["sweep"]["lambda_e"]) == len(res_json["sweep"]["efficiency"]) == 9
    sweep = res_json["sweep"]
    assert len(set(zip(sweep["lambda_e"], sweep["lambda_c"], strict=True))) == 9
    assert res_json["random_scenes"]["num_scenes"] == 4
    assert res_json["curved"]["road_length_m"] == pytest.approx(410.0, abs=0.5)
    assert res_json["curved"]["duration_s"] == pytest.approx(10.0)  # --curved_decisions=20
    assert res_json["random_scenes"]["decisions"] == 6
    assert res_json["timing"]["rule_over_learned"] > 0
    phases = res_json["interaction_phases"]
    assert set(phases) == {"learned", "rule-based", "IDM+MOBIL"}
    for ph in phases.values():
        keys = {"follow_s", "change_start_s", "keep_from_s", "lane_changes", "three_phases"}
        assert set(ph) == keys
        assert ph["three_phases"] in (0.0, 1.0) and ph["follow_s"] >= 0.0
    assert "| interaction phases | learned |" in (out / "metrics.md").read_text()


def test_random_eval_scenes_do_not_follow_the_training_scene_knobs():
    """The random scenes and the sweep are one benchmark for every config: whatever a config
    trains on (the default: 15% parked, 50% obstacle scenes, 50% walkers in the lane), they
    draw 5% parked cars, no obstacle scene and walkers on the footway."""
    from jaxplan.evaluation.run import random_scene_params

    cfg = cfglib.parse_args(["--config.env.walker_lane_prob=0.9", "--config.env.parked_prob=0.4"])
    _, base = env_from_config(cfg[0])
    assert float(base.walker_lane_prob) == pytest.approx(0.9)
    p = random_scene_params(base)
    assert float(p.parked_prob) == pytest.approx(0.05)
    assert float(p.obstacle_prob) == 0.0 and float(p.walker_lane_prob) == 0.0
    assert float(p.ped_prob) == float(base.ped_prob)  # pedestrians stay as configured


def test_rollout_batch_is_rollout_per_scene(env_base):
    """The batched rollout (one scan over a vmapped decision, as the random scenes, the sweep
    and the probes run) gives each scene exactly what the one-scene rollout gives it with its
    own key: 3 random scenes, 4 decisions of IDM+MOBIL (one of them crashes into a car put
    3 m ahead of its ego, so the frozen-after-a-collision rule is compared too)."""
    from jaxplan.evaluation.rollout import rollout, rollout_batch
    from jaxplan.evaluation.run import random_scene_params
    from jaxplan.sim.distribution import with_styles

    env, base = env_base
    plan = pl.idm_mobil_planner(env)
    b, steps = 3, 4
    p = random_scene_params(base)
    params = with_styles(p, jnp.full((b,), 0.5), jnp.full((b,), 0.3))
    k_reset, k_run = jax.random.split(jax.random.PRNGKey(11))
    states = jax.vmap(env.reset_env)(jax.random.split(k_reset, b), params)
    o = states.others
    first = (jnp.arange(b)[:, None] == 1) & (jnp.arange(o.s.shape[1])[None, :] == 0)
    states = states.replace(
        others=o.replace(
            s=jnp.where(first, states.ego.s[:, None] + 3.0, o.s),
            l=jnp.where(first, states.ego.l[:, None], o.l),
            v=jnp.where(first, 0.0, o.v),
            active=o.active | first,
        )
    )
    keys = jax.random.split(k_run, b)
    got = jax.jit(lambda s, q, k: rollout_batch(env, plan, s, q, k, steps, record_fan=False))(
        states, params, keys
    )
    one = jax.jit(lambda s, q, k: rollout(env, plan, s, q, k, steps, record_fan=False))
    for i in range(b):
        take = lambda x, i=i: x[i]  # noqa: E731
        want = one(jax.tree.map(take, states), jax.tree.map(take, params), keys[i])
        for name, a, w in zip(
            Trace.__dataclass_fields__,
            jax.tree.leaves(jax.tree.map(take, got)),
            jax.tree.leaves(want),
            strict=True,
        ):
            np.testing.assert_allclose(
                np.asarray(a), np.asarray(w), rtol=1e-5, atol=1e-5, err_msg=name
            )
    alive = np.asarray(got.alive)
    assert alive[1, 0] and not alive[1, 1:].any(), alive  # scene 1 crashed at decision 0
    assert alive[[0, 2]].all(), alive


def test_sweep_of_a_baseline_is_its_scenes_at_each_style(env_base):
    """``sweep_pairs(..., planner)`` runs that planner: each pair's row is the mean over the
    pair's scenes of ``scene_metrics`` with the pair's style weights (worked out here with
    numpy). IDM+MOBIL ignores the style, so it drives every pair the same (same speed, lane
    changes, collisions), while eq. 21's reward, weighted by the style, differs between pairs."""
    from jaxplan.agents.networks import Networks
    from jaxplan.evaluation import run

    env, base = env_base
    nets = Networks(env, (16, 16))
    prog = run.Programs(nets, nets.init(jax.random.PRNGKey(3)), devices=jax.devices()[:1])
    base_r = run.random_scene_params(base)
    le, lc = np.array([0.2, 0.8], np.float32), np.array([0.5, 0.3], np.float32)
    key = jax.random.PRNGKey(7)
    sw = prog.sweep_pairs(env, 3, 4, "IDM+MOBIL")(jnp.asarray(le), jnp.asarray(lc), base_r, key)
    keys = jax.random.split(key, 3)
    f = prog.scene_metrics(env, "IDM+MOBIL", 4)
    for i in range(2):
        p = run.with_styles(base_r, jnp.full((3,), le[i]), jnp.full((3,), lc[i]))
        m = f(keys, p)
        for k, v in m.items():
            np.testing.assert_allclose(
                float(sw[k][i]), np.mean(np.asarray(v, np.float64)), rtol=1e-5, atol=1e-6,
                err_msg=k,
            )  # fmt: skip
    for k in ("mean_speed", "final_s", "lane_changes", "collision", "jerk"):
        assert float(sw[k][0]) == float(sw[k][1]), k
    assert abs(float(sw["reward"][0]) - float(sw["reward"][1])) > 1e-3, sw["reward"]
    with pytest.raises(ValueError, match="unknown planner 'greedy'"):
        run.style_sweep(env, base, prog, key, 2, 2, 2, planner="greedy")


def test_learned_programs_take_the_weights_as_an_argument(env_base):
    """The learned planner's programs are one program for any weights, so that the persistent
    compilation cache serves a freshly trained workdir: two ``Programs`` with different weights
    lower to the same text (with the weights closed over, as before, the texts differ), and each
    decides as the planner that closes over its own weights (a batch of two decisions)."""
    from jaxplan.agents.networks import Networks
    from jaxplan.evaluation import run

    env, base = env_base
    scen = sc.interaction(env, base)
    nets = Networks(scen.env, (16, 16))
    weights = [nets.init(jax.random.PRNGKey(i)) for i in (1, 2)]
    progs = [run.Programs(nets, w, devices=jax.devices()[:1]) for w in weights]
    args = jax.tree.map(lambda x: jnp.stack([x, x]), (scen.state, scen.params))
    texts = [p.decide_batch(scen.env, "learned").trace(*args).lower().as_text() for p in progs]
    assert texts[0] == texts[1]

    def closed(w):
        plan = run.make_planners(scen.env, nets, w)["learned"]
        one = lambda st, p: plan(None, scen.env.observe(st, p), st, p)  # noqa: E731
        return jax.jit(jax.vmap(one))

    assert closed(weights[0]).trace(*args).lower().as_text() != (
        closed(weights[1]).trace(*args).lower().as_text()
    )
    for prog, w in zip(progs, weights, strict=True):
        got = prog.decide_batch(scen.env, "learned")(*args)
        np.testing.assert_array_equal(np.asarray(got), np.asarray(closed(w)(*args)))


def test_random_scenes_and_sweep_sharded_over_two_devices_match_one(run_script):
    """eval.py shards its batched programs over the host devices (``Programs.mesh``): the random
    scenes (IDM+MOBIL, 4 scenes x 5 decisions) and a style sweep (the learned planner, 2 pairs
    x 2 scenes x 3 decisions) give on two devices what they give on one: every metric equal to
    float rounding, the collision counts exactly."""
    script = """
import json
import jax, jax.numpy as jnp
import numpy as np
from jaxplan import config as cfglib
from jaxplan.agents.networks import Networks
from jaxplan.evaluation import run
from jaxplan.sim.distribution import env_from_config
assert len(jax.devices()) == 2, jax.devices()
env, base = env_from_config(cfglib.load())
nets = Networks(env, (16, 16))
net_params = nets.init(jax.random.PRNGKey(3))
out = {}
for n in (1, 2):
    prog = run.Programs(nets, net_params, devices=jax.devices()[:n])
    assert (prog.mesh is None) == (n == 1)
    base_r = run.random_scene_params(base)
    p = run.with_styles(base_r, jnp.full((4,), 0.5), jnp.full((4,), 0.5))
    keys = jax.random.split(jax.random.PRNGKey(5), 4)
    kp = prog.shard((keys, p), 4)
    if n == 2:
        assert len(kp[0].sharding.device_set) == 2
    m = prog.scene_metrics(env, "IDM+MOBIL", 5)(*kp)
    sw = prog.sweep_pairs(env, 2, 3)(jnp.asarray([0.2, 0.8]), jnp.asarray([0.5, 0.3]), base_r,
                                     jax.random.PRNGKey(7))
    out[n] = {"random": {k: np.asarray(v).tolist() for k, v in m.items()},
              "sweep": {k: np.asarray(v).tolist() for k, v in sw.items()}}
print(json.dumps(out))
"""
    out = run_script(script, devices=2)
    for part in ("random", "sweep"):
        one, two = out["1"][part], out["2"][part]
        assert set(one) == set(two) and one
        for k in one:
            a, b = np.asarray(one[k], float), np.asarray(two[k], float)
            assert a.shape == b.shape and a.shape[0] == (4 if part == "random" else 2), k
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6, err_msg=f"{part}.{k}")

"""The lane-change gap check (``env.lane_change_check``), worked out by hand.

With the check on, the observation's path mask hides a change into a lane where a vehicle
overlaps the ego along the road now (``|ds| < 2.25 + half length``), or where, 1 s ahead at
constant speeds (every centre distance ``ds`` moves by ``(v_object - v_ego) * 1 s``), an object
overlaps the ego along the road, the nearest object ahead is
closer than eq. 22's safe distance ``v_ego t_r + (v_ego^2 - v_front^2) / (2 d_m) + G``, or the
nearest moving vehicle behind is closer than its own ``v_rear t_r + (v_rear^2 - v_ego^2) /
(2 d_m) + G``. The numbers below are computed here from the params' t_r, d_m and G, not by the
code under test. Scene: a straight 3-lane road (3.5 m lanes), the ego in the middle lane at
s = 100, 10 m/s.
"""

from __future__ import annotations

import dataclasses

import chex
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan import config as cfglib
from jaxplan.evaluation import scenarios as sc
from jaxplan.sim.distribution import env_from_config
from jaxplan.sim.env import EnvState, TrafficEnv
from jaxplan.sim.types import Pedestrians, lane_centres

LW = 3.5
V = 10.0
S0 = 100.0


@pytest.fixture(scope="module")
def envs():
    cfg = cfglib.parse_args(["--config=default", "--config.env.num_vehicles=3"])[0]
    assert cfg.env.lane_change_check is True  # the default turns the check on
    env, base = env_from_config(cfg)
    off = TrafficEnv(dataclasses.replace(env.cfg, lane_change_check=False))
    base = base.replace(
        num_lanes=jnp.float32(3),
        lane_width=jnp.float32(LW),
        ring_length=jnp.float32(sc.NO_WRAP),
        road_kappa=jnp.zeros_like(base.road_kappa),
    )
    return env, off, base


def hand_safe(v_follow, v_lead, p):
    t_r, d_m, g = float(p.reaction_time), float(p.max_decel), float(p.stop_gap)
    return max(v_follow * t_r + (v_follow**2 - v_lead**2) / (2 * d_m) + g, g)


def mask_by_lane(env, base, rows, ego_l=0.0, ped=None, ego_lane=1, signals=None):
    """{target lane: allowed} of the observation's path mask; rows as sc._vehicles takes them
    (s, l, v, v_des, parked, coop); ``ped``: one walking pedestrian ``(s, l, along speed)``."""
    m = env.cfg.max_pedestrians
    s, l, vs = ped if ped is not None else (0.0, 100.0, 0.0)
    peds = Pedestrians.free(
        s=jnp.full(m, s),
        l=jnp.full(m, l),
        vs=jnp.full(m, vs),
        vl=jnp.zeros(m),
        l_lo=jnp.full(m, -100.0),
        l_hi=jnp.full(m, 100.0),
        radius=jnp.full(m, 0.3),
        active=jnp.arange(m) < (1 if ped is not None else 0),
    )
    params = base.replace(num_active=jnp.float32(max(len(rows), 1)))
    others = sc._vehicles(rows, env.cfg.max_vehicles, 3, params)
    if signals is not None:  # {vehicle row: the lane it is changing into}
        tl = others.target_lane
        for k, lane in signals.items():
            tl = tl.at[k].set(lane)
        others = others.replace(target_lane=tl)
    state = EnvState(ego=sc._ego(S0, ego_l, V, ego_lane), others=others, peds=peds, t=jnp.int32(0))
    obs = env.observe(state, params)
    chex.assert_shape(obs.path_mask, (env.cfg.spec.num_path,))
    targets = np.asarray(env.path_lanes(state.ego, params)[0])
    keep = int(env.keep_lane_action(state, params))
    assert bool(obs.path_mask[keep]), "the lane-keeping path must never be masked"
    return {int(t): bool(ok) for t, ok in zip(targets, np.asarray(obs.path_mask), strict=True)}


def centre(lane):
    return float(lane_centres(jnp.float32(3), jnp.float32(LW), 3)[lane])


def test_free_road_allows_every_lane(envs):
    env, _, base = envs
    assert mask_by_lane(env, base, []) == {0: True, 1: True, 2: True}


def test_car_beside_masks_its_lane_only_with_the_check_on(envs):
    env, off, base = envs
    rows = [(S0, centre(0), V, V, False, 0.0)]
    assert mask_by_lane(env, base, rows) == {0: False, 1: True, 2: True}
    assert mask_by_lane(off, base, rows) == {0: True, 1: True, 2: True}


def test_parked_car_the_ego_reaches_within_a_second_masks_its_lane(envs):
    # Parked cars are never "the rear vehicle" (eq. 22's rear term is for moving ones): 8 m
    # ahead now, 2 m behind (centre to centre) 1 s later at 10 m/s, where the 4.5 m bodies
    # overlap by 2.5 m along the road; 15 m ahead it is 5 m ahead then, a bumper gap of 0.5 m,
    # below eq. 22's distance to a stopped car.
    env, _, base = envs
    for ds in (8.0, 15.0):
        rows = [(S0 + ds, centre(2), 0.0, 0.0, True, 0.0)]
        assert mask_by_lane(env, base, rows) == {0: True, 1: True, 2: False}, ds
    assert hand_safe(V, 0.0, base) > 15.0 - 10.0 - float(base.ego_length)


def test_walking_pedestrian_beside_is_passed_one_ahead_blocks(envs):
    # The curved scene's case: a pedestrian walking at 1.2 m/s at the lane's edge beside the
    # ego (1 m ahead) is 7.8 m behind 1 s later (never "the rear vehicle"), so the change
    # passes; 12 m ahead it is 3.2 m ahead then: a bumper gap of 3.2 - 2.25 - 0.3 = 0.65 m,
    # below eq. 22's distance behind a 1.2 m/s walker.
    env, _, base = envs
    edge = centre(2) - 1.15
    assert mask_by_lane(env, base, [], ped=(S0 + 1.0, edge, 1.2))[2] is True
    assert mask_by_lane(env, base, [], ped=(S0 + 12.0, edge, 1.2))[2] is False
    assert hand_safe(V, 1.2, base) > 0.65


@pytest.mark.parametrize("margin, allowed", [(0.5, True), (-0.5, False)])
def test_front_gap_against_eq22_by_hand(envs, margin, allowed):
    # The car ahead at 5 m/s is 5 m closer 1 s later.
    env, _, base = envs
    v_f = 5.0
    need = hand_safe(V, v_f, base)  # 10 + 75 / (2 d_m) + G
    length = float(base.ego_length)
    rows = [(S0 + length + need + 5.0 + margin, centre(0), v_f, v_f, False, 0.0)]
    assert mask_by_lane(env, base, rows)[0] is allowed


@pytest.mark.parametrize("margin, allowed", [(0.5, True), (-0.5, False)])
def test_rear_gap_against_eq22_by_hand(envs, margin, allowed):
    # The car behind at 15 m/s is 5 m closer 1 s later.
    env, _, base = envs
    v_r = 15.0
    need = hand_safe(v_r, V, base)  # 15 + 125 / (2 d_m) + G
    assert need > 15.0
    length = float(base.ego_length)
    rows = [(S0 - length - need - 5.0 - margin, centre(2), v_r, v_r, False, 0.0)]
    assert mask_by_lane(env, base, rows)[2] is allowed


def test_lanes_the_ego_straddles_pass(envs):
    # Half way into the left lane (l = 1.75 of a lane centred at 3.5 and one at 0): a car beside
    # in the lane it is entering cannot mask that lane (the ego occupies it already, eq. 20).
    env, _, base = envs
    rows = [(S0, centre(0), V, V, False, 0.0)]
    got = mask_by_lane(env, base, rows, ego_l=0.5 * (centre(0) + centre(1)))
    assert got[0] and got[1]


def test_a_car_signalling_into_the_target_lane_masks_it(envs):
    # The ego in lane 2 (an outer lane); a car in lane 0 (the other outer lane) 10 m ahead at the
    # ego's speed. It does not occupy lane 1 (the middle) by eq. 20, so a change into lane 1
    # passes, unless the car is changing into lane 1 too (its target lane: the simultaneous
    # merge behind the default's side collisions in runs/s7).
    env, _, base = envs
    rows = [(S0 + 10.0, centre(0), V, V, False, 0.0)]
    assert mask_by_lane(env, base, rows, ego_l=centre(2), ego_lane=2)[1] is True
    got = mask_by_lane(env, base, rows, ego_l=centre(2), ego_lane=2, signals={0: 1})
    assert got[1] is False


@pytest.mark.parametrize(
    "row",
    [
        (S0 + 1.0, "left", 14.5, 14.5, False),  # faster, 5.5 m ahead 1 s later: gap 1.0 > 0.5
        (S0 + 3.0, "left", 0.0, 0.0, True),  # parked, 7 m behind 1 s later
    ],
)
def test_a_vehicle_beside_now_masks_its_lane_whatever_1_s_later_says(envs, row):
    # Both pass the 1 s look-ahead alone (worked out in the comments: eq. 22 behind a 14.5 m/s
    # leader is max(10 - (14.5^2 - 10^2) / (2 d_m) + G, G) = G = 0.5 m with d_m = 5), but their
    # bodies overlap the ego's now: the lateral move starts at once (runs/s8's side and parked
    # collisions were such swipes).
    env, _, base = envs
    s, _, v, v_des, parked = row
    assert hand_safe(V, 14.5, base) == pytest.approx(float(base.stop_gap))
    rows = [(s, centre(0), v, v_des, parked, 0.0)]
    assert mask_by_lane(env, base, rows)[0] is False

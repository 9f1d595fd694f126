"""The named observation layouts (features.lc_layout, LK_LAYOUT) and the joint action index."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan.sim import actions, features
from jaxplan.sim.env import EnvConfig, EnvState, TrafficEnv
from jaxplan.sim.types import Ego, EnvParams, Pedestrians, Vehicles

F32, I32 = jnp.float32, jnp.int32
ENV = TrafficEnv(
    EnvConfig(reward_split="paper", lane_change_check=False)
)  # relative lane actions, C_p = 3: rows right, own, left
N, M = ENV.cfg.max_vehicles, ENV.cfg.max_pedestrians


def scene(ego_l, ego_v, lead_ds=None, lead_v=0.0, lead_l=0.0):
    """3 lanes (centres +3.5, 0, -3.5 m), the ego in lane 1 at station 0, one car ahead."""
    ego = Ego(
        s=jnp.asarray(0.0, F32),
        l=jnp.asarray(ego_l, F32),
        v=jnp.asarray(ego_v, F32),
        yaw=jnp.zeros((), F32),
        a_tau=jnp.asarray(-1.5, F32),
        a_n=jnp.zeros((), F32),
        target_lane=jnp.asarray(1, I32),
        path_idx=jnp.asarray(1, I32),
        speed_idx=jnp.asarray(1, I32),
    )
    active = np.zeros(N, bool)
    s = np.full(N, 200.0)
    if lead_ds is not None:
        active[0], s[0] = True, lead_ds
    others = Vehicles(
        s=jnp.asarray(s, F32),
        l=jnp.full(N, lead_l, F32),
        v=jnp.full(N, lead_v, F32),
        yaw=jnp.zeros(N, F32),
        v_des=jnp.full(N, 10.0, F32),
        lane=jnp.ones(N, I32),
        target_lane=jnp.ones(N, I32),
        length=jnp.full(N, 4.5, F32),
        half_width=jnp.full(N, 0.95, F32),
        coop=jnp.zeros(N, F32),
        active=jnp.asarray(active),
        parked=jnp.zeros(N, bool),
    )
    z = jnp.zeros(M, F32)
    peds = Pedestrians.free(z, z + 100.0, z, z, z, z, z + 0.3, jnp.zeros(M, bool))
    return EnvState(ego=ego, others=others, peds=peds, t=jnp.zeros((), I32))


PARAMS = EnvParams(lambda_e=0.3, lambda_c=0.6, v_ref=12.0, num_lanes=3.0, num_active=1.0)


def test_layout_lengths_and_unique_names():
    for rows in (1, 3, 5):
        lay = features.lc_layout(rows)
        assert len(lay) == features.lc_dim(rows) == rows * 17 + 11
        assert len({f.name for f in lay}) == len(lay)
        assert all(f.low < f.high for f in lay)
    assert len(features.LK_LAYOUT) == features.LK_DIM == 21
    with pytest.raises(ValueError, match="does not fit a layout of 21"):
        features.named(np.zeros(20), features.LK_LAYOUT)


def test_named_entries_have_their_known_values():
    # Ego at 10 m/s, 0.7 m left of its lane centre; a car 30 m ahead (centres) at 8 m/s.
    obs = ENV.observe(scene(ego_l=0.7, ego_v=10.0, lead_ds=30.0, lead_v=8.0), PARAMS)
    lk = features.named(np.asarray(obs.lk), features.LK_LAYOUT)
    lc = features.named(np.asarray(obs.lc), features.lc_layout(3))
    gap = 30.0 - 4.5  # bumper gap: centre distance minus two half lengths
    assert lk["front"] == 1.0 and lk["rear"] == 0.0
    assert lk["front.gap"] == pytest.approx(gap / 50.0)
    assert lk["front.th"] == pytest.approx(gap / 10.0 / 5.0)
    assert lk["front.dv"] == pytest.approx((8.0 - 10.0) / 30.0)
    assert lk["ego.v"] == pytest.approx(10.0 / 30.0)
    assert lk["ego.v_err"] == pytest.approx((10.0 - 12.0) / 12.0)
    assert lk["v_ref"] == pytest.approx(12.0 / 30.0)
    assert lk["ego.a_tau"] == pytest.approx(-1.5 / 3.0)
    assert (lk["lambda_e"], lk["lambda_c"]) == pytest.approx((0.3, 0.6))
    assert lk["curv0m"] == 0.0 and lk["lat_ratio"] == 0.0  # a straight road
    # Row 1 is the own lane: the car's TH 30 m / 10 m/s = 3 s is the last bin (xi = 3.0).
    assert [lc[f"row1.th{k}"] for k in range(9)] == [0.0] * 8 + [1.0]
    assert lc["row1.v_front"] == pytest.approx(8.0 / 30.0)
    assert lc["row1.v_own"] == pytest.approx(10.0 / 30.0)
    assert lc["row1.ego_in"] == 1.0 and lc["row1.exists"] == 1.0
    assert lc["row1.ahead"] == 1.0 and lc["row1.ahead_gap"] == pytest.approx(gap / 50.0)
    assert lc["row0.ahead"] == 0.0 and lc["row2.ahead"] == 0.0  # the side lanes are empty
    assert lc["ego.offset"] == pytest.approx(0.7 / 3.5)
    assert (lc["lambda_e"], lc["v_ref"]) == pytest.approx((0.3, 12.0 / 30.0))


def test_rows_of_missing_lanes_and_clipped_entries():
    # A 2-lane road (centres +1.75, -1.75 m), the ego in lane 1 (the right one): no lane to its
    # right, so row 0 is zeros; a car far ahead (300 m > 2 x GAP_SCALE) clips to 2.
    params = PARAMS.replace(num_lanes=2.0, ring_length=1000.0)
    state = scene(ego_l=-1.75, ego_v=10.0, lead_ds=300.0, lead_v=5.0, lead_l=-1.75)
    obs = ENV.observe(state, params)
    lc = features.named(np.asarray(obs.lc), features.lc_layout(3))
    lk = features.named(np.asarray(obs.lk), features.LK_LAYOUT)
    assert all(lc[f.name] == 0.0 for f in features.lc_layout(3) if f.name.startswith("row0."))
    assert lc["row2.exists"] == 1.0 and lc["row1.exists"] == 1.0
    assert lk["front.gap"] == 2.0 and lc["row1.ahead_gap"] == 2.0
    assert lk["front.th"] == 1.0  # (295.5 m / 10 m/s) clipped to 5 s, / 5
    # Observed values stay inside the layouts' ranges.
    for vec, lay in ((obs.lc, features.lc_layout(3)), (obs.lk, features.LK_LAYOUT)):
        lo, hi = np.array([f.low for f in lay]), np.array([f.high for f in lay])
        assert np.all((np.asarray(vec) >= lo) & (np.asarray(vec) <= hi))


def test_joint_action_index_both_ways():
    cp, cs = 3, 4
    pairs = [(i, j) for i in range(cp) for j in range(cs)]
    ks = [actions.to_joint(i, j, cs) for i, j in pairs]
    assert ks == list(range(cp * cs))  # path 0's speeds first, then path 1's, ...
    assert actions.to_joint(2, 1, cs) == 9  # 2 * 4 + 1
    assert [actions.from_joint(k, cs) for k in ks] == pairs
    # Arrays (numpy and JAX) of any shape.
    k = jnp.arange(cp * cs).reshape(3, 4)
    i, j = actions.from_joint(k, cs)
    np.testing.assert_array_equal(actions.to_joint(i, j, cs), k)
    np.testing.assert_array_equal(i, np.repeat(np.arange(3), 4).reshape(3, 4))

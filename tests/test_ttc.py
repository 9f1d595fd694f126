"""Time to collision (issue 35: the rule-based planner's mean min_ttc was -1.96 to -22.6 s).

The cause: the trace took the nearest object by centre distance in the ego's lanes (its
target lane included), which can be a car alongside in the lane the ego is changing into; its
bumper gap is negative (the bodies overlap along the road, 1.2-1.6 m apart sideways) and that
gap over a small closing speed gave TTCs down to -157 s (64 scenes of the training
distribution, 67 such decisions, none at a collision). Worked by hand below.
"""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan.evaluation import metrics as mt
from jaxplan.evaluation.rollout import Trace, time_to_collision
from jaxplan.sim.features import Surroundings

EGO_LEN = 4.5  # [m]


def _sur(ds, v, occ, half_len=2.25, present=True):
    k = len(ds)
    return Surroundings(
        ds=jnp.asarray(ds, jnp.float32),
        v=jnp.asarray(v, jnp.float32),
        half_len=jnp.full((k,), half_len, jnp.float32),
        occ=jnp.asarray(occ, bool),
        l=jnp.zeros((k,), jnp.float32),
        half_wid=jnp.full((k,), 0.95, jnp.float32),
        vehicle=jnp.ones((k,), bool),
        present=jnp.full((k,), present, bool),
        moving=jnp.ones((k,), bool),
    )


# Ego in lane 1 changing into lane 0 (both are its lanes), at 10 m/s. Car A alongside in lane
# 0, centre 1.5 m ahead: bumper gap 1.5 - 2.25 - 2.25 = -3.0 m, at 9.9 m/s. Car B ahead in
# lane 1, centre 20 m ahead: gap 20 - 4.5 = 15.5 m, at 5 m/s: TTC 15.5 / (10 - 5) = 3.1 s.
LANES = jnp.asarray([True, True, False])
OCC = [[True, False, False], [False, True, False]]


def _ttc(ds, v, occ=OCC, ego_v=10.0, crashed=False, present=True):
    sur = _sur(ds, v, occ, present=present)
    return float(time_to_collision(sur, LANES, jnp.float32(ego_v), EGO_LEN, jnp.asarray(crashed)))


def test_a_car_alongside_is_not_the_leader():
    # The old rule: -3.0 / (10 - 9.9) = -30 s. Now the leader is B.
    assert _ttc([1.5, 20.0], [9.9, 5.0]) == pytest.approx(3.1, rel=1e-5)


def test_ttc_by_hand_cases():
    assert _ttc([1.5, 20.0], [9.9, 12.0]) == np.inf  # B pulls away: not closing
    assert _ttc([1.5, 20.0], [9.9, 10.0]) == np.inf  # same speed: not closing
    assert _ttc([1.5, -20.0], [9.9, 5.0]) == np.inf  # B behind: no leader ahead
    assert _ttc([1.5, 20.0], [9.9, 5.0], present=False) == np.inf  # nobody there
    assert _ttc([1.5, 20.0], [9.9, 5.0], crashed=True) == 0.0  # a collision is 0
    # Both ahead, B in a lane the ego does not use: A (gap 6.5 m at 8 m/s) leads: 6.5 / 2.
    occ = [[True, False, False], [False, False, True]]
    assert _ttc([11.0, 20.0], [8.0, 0.0], occ=occ) == pytest.approx(3.25, rel=1e-5)
    # Touching bumpers (gap 0) and closing: TTC 0, never negative.
    assert _ttc([4.5, 20.0], [9.0, 5.0]) == 0.0


def _trace(ttc, alive):
    t = len(ttc)
    z = np.zeros(t, np.float32)
    z2 = np.zeros((t, 1), np.float32)
    return Trace(
        s=z, l=z, v=z, yaw=z, action=np.zeros((t, 2), np.int32), end_s=z, end_l=z,
        a_tau=z2, a_n=z2, a_tau_end=z, a_n_end=z, fan_s=z, fan_l=z, reward=z, safety=z,
        efficiency=z, comfort=z, gap_front=z + 50.0, ttc=np.asarray(ttc, np.float32),
        crashed=np.zeros(t, bool), collision_kind=np.zeros(t, np.int32),
        ego_at_fault=np.zeros(t, bool), alive=np.asarray(alive), others_s=z2, others_l=z2,
        others_yaw=z2, others_v=z2, peds_s=z2, peds_l=z2,
    )  # fmt: skip


@pytest.mark.parametrize(
    "ttc, alive, expected",
    [
        ([np.inf, 120.0, 2.5], [True] * 3, 2.5),  # the least, over running decisions
        ([np.inf, np.inf, np.inf], [True] * 3, mt.TTC_CAP),  # nothing closes in: the cap
        ([np.inf, 4.0, 0.0], [True] * 3, 0.0),  # a collision at the last decision
        ([8.0, 1.0, 0.5], [True, False, False], 8.0),  # frozen decisions do not count
        ([8.0, -30.0, 5.0], [True] * 3, 0.0),  # a negative TTC (an old trace) is clipped to 0
    ],
)
def test_min_ttc_of_a_trace_by_hand(ttc, alive, expected):
    m = mt.scene_metrics(_trace(ttc, alive), 0.1, 3, 3.5)
    assert float(m["min_ttc"]) == pytest.approx(expected)

"""The lane-keep input per path candidate (``Observation.lk_paths``), worked out by hand.

The speed is decided for the chosen path: the lane-keep network sees, for each path candidate,
the nearest vehicle in that path's swept corridor or in the lane it leads to. Hand numbers: a
lane change of 3.5 m over a 15 m path quartic (eq. 4, zero slope at both ends) has the lateral
progress ``3.5 (6 u^2 - 8 u^3 + 3 u^4)`` at ``u = s / 15``: 3.405 m after 12 m, 0.633 m after 3 m;
the ego and a car are 0.95 m half wide, so a car is in the corridor while the offset between
them is below 0.95 + 0.95 + 0.2 = 2.1 m.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan import config as cfglib
from jaxplan.agents import networks as agent_nets
from jaxplan.evaluation import scenarios as sc
from jaxplan.sim import features
from jaxplan.sim.distribution import env_from_config
from jaxplan.sim.env import EnvState
from jaxplan.sim.types import Pedestrians

LW = 3.5
EGO_LEN = 4.5  # the ego's and the parked car's length [m]


@pytest.fixture(scope="module")
def env_base():
    cfg = cfglib.parse_args(["--config=default", "--config.env.num_vehicles=3"])[0]
    return env_from_config(cfg)


def scene(env, base, gap: float, v: float = 0.0, beside: bool = False):
    """Two-lane straight road, ego in the right lane (1) at s = 50; a parked car ``gap`` metres
    (bumper to bumper) ahead in the same lane; optionally a car beside in the left lane."""
    l_right, l_left = -LW / 2, LW / 2
    rows = [(50.0 + gap + EGO_LEN, l_right, 0.0, 0.0, True, 0.0)]
    if beside:
        rows.append((50.0, l_left, 10.0, 10.0, False, 0.0))
    m = env.cfg.max_pedestrians
    peds = Pedestrians.free(
        s=jnp.zeros(m),
        l=jnp.full(m, 100.0),
        vs=jnp.zeros(m),
        vl=jnp.zeros(m),
        l_lo=jnp.full(m, -100.0),
        l_hi=jnp.full(m, 100.0),
        radius=jnp.full(m, 0.3),
        active=jnp.zeros(m, bool),
    )
    params = base.replace(
        num_lanes=jnp.float32(2),
        lane_width=jnp.float32(LW),
        ego_length=jnp.float32(EGO_LEN),
        ring_length=jnp.float32(sc.NO_WRAP),
        num_active=jnp.float32(len(rows)),
        road_kappa=jnp.zeros_like(base.road_kappa),
    )
    others = sc._vehicles(rows, env.cfg.max_vehicles, 2, params)
    state = EnvState(ego=sc._ego(50.0, l_right, v, 1), others=others, peds=peds, t=jnp.int32(0))
    return state, params


def lk_rows(env, state, params):
    obs = env.observe(state, params)
    chex.assert_shape(obs.lk_paths, (env.cfg.spec.num_path, features.LK_DIM))
    chex.assert_tree_all_finite(obs.lk_paths)
    names = [f.name for f in features.LK_LAYOUT]
    return obs, {k: np.asarray(obs.lk_paths[:, names.index(k)]) for k in names}


def test_corridor_progress_by_hand():
    u = np.array([12.0, 3.0]) / 15.0
    np.testing.assert_allclose(3.5 * (6 * u**2 - 8 * u**3 + 3 * u**4), [3.405, 0.633], atol=1e-3)


def test_a_parked_car_the_lane_change_clears_is_not_ahead_of_it(env_base):
    env, base = env_base
    state, params = scene(env, base, gap=12.0)
    obs, f = lk_rows(env, state, params)
    # Relative actions: path 0 = right (no lane: masked), 1 = keep, 2 = left.
    assert list(np.asarray(obs.path_mask)) == [False, True, True]
    assert f["front"][1] == 1.0 and f["front.gap"][1] == pytest.approx(12.0 / 50.0, abs=1e-4)
    assert f["front"][2] == 0.0  # 3.405 m of progress by the car's rear: 3.405 > 2.1
    # The lane-keep row is the keep path's; its 'straddling' flag is off, the left path's on.
    np.testing.assert_array_equal(np.asarray(obs.lk), np.asarray(obs.lk_paths[1]))
    assert f["ego.straddling"][1] == 0.0 and f["ego.straddling"][2] == 1.0


def test_a_parked_car_too_close_to_clear_stays_ahead_of_every_path(env_base):
    env, base = env_base
    state, params = scene(env, base, gap=3.0)
    _, f = lk_rows(env, state, params)
    # 0.633 m of progress by the car's rear: still inside 2.1 m, so the left path sees it.
    assert f["front"][2] == 1.0 and f["front.gap"][2] == pytest.approx(3.0 / 50.0, abs=1e-4)


def test_a_car_in_the_target_lane_counts_behind_and_ahead(env_base):
    env, base = env_base
    state, params = scene(env, base, gap=12.0, beside=True)
    _, f = lk_rows(env, state, params)
    assert f["rear"][2] == 1.0  # the car beside (ds = 0) is behind the ego in the left lane
    assert f["rear"][1] == 0.0  # the keep path's lanes do not hold it


def test_the_lane_keep_network_reads_the_chosen_paths_row(env_base):
    env, base = env_base
    state, params = scene(env, base, gap=12.0)
    obs = env.observe(state, params)
    batch = jax.tree.map(lambda x: jnp.stack([x, x, x]), obs)
    got = agent_nets.lk_input(batch, jnp.array([0, 1, 2]))
    np.testing.assert_array_equal(np.asarray(got), np.asarray(obs.lk_paths))

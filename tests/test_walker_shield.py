"""The walker shield (``env.walker_shield``) and the fault of a walker contact, by hand.

The shield (off in the default config; ``--config.env.walker_shield=true``) hides the
candidates that run into a walker's predicted position within their horizon
(``TrafficEnv.walker_clear``); where every allowed candidate does, it keeps those whose first
contact comes last. Here the contacts are recomputed in numpy from the candidates'
samples (``env.candidates``, tested on their own in tests/test_candidates.py) and each walker
moving at constant velocity (``vl = 0``: its lateral offset stays), with the disc-rectangle
distance written out below, and the scene of the stress traces (a walker walking head-on at a
standing ego in its lane) is worked out by hand.
"""

from __future__ import annotations

import dataclasses
import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan import config as cfglib
from jaxplan.agents.networks import Networks, speed_mask
from jaxplan.evaluation import scenarios as sc
from jaxplan.sim.collision import STANDING, collision_kind, ego_collision
from jaxplan.sim.distribution import env_from_config
from jaxplan.sim.env import EnvState, TrafficEnv
from jaxplan.sim.types import Pedestrians

LW = 3.5
S0 = 100.0
RADIUS = 0.3


@pytest.fixture(scope="module")
def envs():
    cfg = cfglib.parse_args(["--config=default", "--config.env.num_vehicles=3"])[0]
    assert cfg.env.walker_shield is False  # the default leaves the shield off
    env, base = env_from_config(cfg)
    off = env
    env = TrafficEnv(dataclasses.replace(off.cfg, walker_shield=True))
    base = base.replace(
        num_lanes=jnp.float32(2),
        lane_width=jnp.float32(LW),
        ring_length=jnp.float32(sc.NO_WRAP),
        road_kappa=jnp.zeros_like(base.road_kappa),
        num_active=jnp.float32(1),
    )
    return env, off, base


def scene(env, base, ego_v, ego_lane, walkers, far_car=True):
    """A straight 2-lane road; ``walkers``: rows ``(s, l, vs)`` of free walkers with ``vl = 0``;
    one vehicle parked far behind (out of every check), so no lane gap is short."""
    m = env.cfg.max_pedestrians
    rows = np.zeros((m, 3))
    rows[: len(walkers)] = walkers
    peds = Pedestrians.free(
        s=jnp.asarray(rows[:, 0], jnp.float32),
        l=jnp.asarray(rows[:, 1], jnp.float32),
        vs=jnp.asarray(rows[:, 2], jnp.float32),
        vl=jnp.zeros(m),
        l_lo=jnp.asarray(rows[:, 1], jnp.float32) - 1.0,
        l_hi=jnp.asarray(rows[:, 1], jnp.float32) + 1.0,
        radius=jnp.full(m, RADIUS),
        active=jnp.arange(m) < len(walkers),
    )
    others = sc._vehicles(
        [(S0 - 300.0, -0.5 * LW, 0.0, 0.0, True, 1.0)], env.cfg.max_vehicles, 2, base
    )
    ego = sc._ego(S0, (0.5 - ego_lane) * LW, ego_v, ego_lane)
    return EnvState(ego=ego, others=others, peds=peds, t=jnp.int32(0))


def numpy_clear(env, state, params, allowed):
    """The shield's rule in numpy: contacts of every candidate sample with every walker."""
    grid = jax.tree.map(np.asarray, env.candidates(state, params))
    peds = jax.tree.map(np.asarray, state.peds)
    hl, hw = 0.5 * float(params.ego_length), float(params.ego_half_width)
    cp, cs, k_n = grid.s.shape
    first = np.full((cp, cs), k_n)
    for i in range(cp):
        for j in range(cs):
            for k in range(k_n):
                t = k * env.cfg.spec.dt
                hit = False
                for m in np.flatnonzero(peds.active):
                    dx = peds.s[m] + peds.vs[m] * t - grid.s[i, j, k]
                    dy = peds.l[m] - grid.l[i, j, k]
                    c, s = math.cos(grid.yaw[i, j, k]), math.sin(grid.yaw[i, j, k])
                    x, y = dx * c + dy * s, -dx * s + dy * c
                    ex, ey = x - min(max(x, -hl), hl), y - min(max(y, -hw), hw)
                    hit |= ex * ex + ey * ey < peds.radius[m] ** 2
                if hit:
                    first[i, j] = k
                    break
    best = first[allowed].max()
    return allowed & (first >= best), first


def test_head_on_walker_at_a_standing_ego_by_hand(envs):
    """The stress traces' scene: the ego stands in lane 0 of two, a walker walks at it at
    1.2 m/s, 0.6 m inside the road's edge (``l = 2.9``, 1.15 m beside the ego's centre line).

    Standing, the ego's front corner region is touched when the walker's disc reaches it:
    ``ey = 1.15 - w/2`` across, so ``4.4 - 1.2 t = L/2 + sqrt(r^2 - ey^2)``. Every candidate of
    the kept lane stands or drives at the walker; a change into the free lane steps aside in
    time. The shield leaves only changes, and the decision of any network is one of them."""
    env, off, base = envs
    ego_l, walker_l = 0.5 * LW, 2.9
    st = scene(env, base, 0.0, 0, [(S0 + 4.4, walker_l, -1.2)])
    obs = env.observe(st, base)
    obs_off = off.observe(st, base)
    keep = int(env.keep_lane_action(st, base))
    allowed = np.asarray(obs_off.path_mask)[:, None] & np.asarray(obs_off.speed_mask)[None, :]
    want, first = numpy_clear(env, st, base, allowed)
    np.testing.assert_array_equal(np.asarray(obs.walker_clear), want)
    hl, hw = 0.5 * float(base.ego_length), float(base.ego_half_width)
    ey = walker_l - ego_l - hw
    t_hit = (4.4 - hl - math.sqrt(RADIUS**2 - ey**2)) / 1.2
    dt = env.cfg.spec.dt
    assert 0.0 < t_hit < env.cfg.spec.horizon_steps * dt  # within the 2 s horizon
    assert first[keep, 0] == math.floor(t_hit / dt) + 1  # the hardest braking: it stands
    assert not want[keep].any()  # the kept lane is shut
    other = [i for i in range(want.shape[0]) if want[i].any()]
    assert other and keep not in other
    assert np.asarray(obs.path_mask).tolist() == want.any(axis=1).tolist()
    # Off, the masks are the feasibility and gap masks alone, and nothing is hidden.
    assert np.asarray(obs_off.walker_clear).all()
    assert np.asarray(obs_off.path_mask)[keep]


def test_speed_mask_is_the_row_of_the_chosen_path(envs):
    env, _, base = envs
    st = scene(env, base, 0.0, 0, [(S0 + 4.4, 2.9, -1.2)])
    obs = env.observe(st, base)
    for i in range(env.cfg.spec.num_path):
        np.testing.assert_array_equal(
            np.asarray(speed_mask(obs, i)),
            np.asarray(obs.speed_mask) & np.asarray(obs.walker_clear)[i],
        )
    nets = Networks(env, (8, 8))
    params = nets.init(jax.random.PRNGKey(0))
    a = np.asarray(nets.greedy_action(params, obs))
    assert np.asarray(obs.walker_clear)[a[0], a[1]]  # any network's decision is clear


@pytest.mark.parametrize("seed", range(6))
def test_clear_matches_numpy_on_random_walkers(envs, seed):
    """Random walkers around a moving ego: the shield equals the numpy rule, keeps an allowed
    candidate, and only allowed ones."""
    env, off, base = envs
    rng = np.random.default_rng(seed)
    n = env.cfg.max_pedestrians
    walkers = np.stack(
        [S0 + rng.uniform(-5.0, 40.0, n), rng.uniform(-3.0, 3.0, n), rng.uniform(-2.0, 2.0, n)],
        -1,
    )
    st = scene(env, base, float(rng.uniform(0.0, 12.0)), int(rng.integers(0, 2)), walkers)
    obs, obs_off = env.observe(st, base), off.observe(st, base)
    allowed = np.asarray(obs_off.path_mask)[:, None] & np.asarray(obs_off.speed_mask)[None, :]
    want, _ = numpy_clear(env, st, base, allowed)
    got = np.asarray(obs.walker_clear)
    np.testing.assert_array_equal(got, want)
    assert got.any() and not (got & ~allowed).any()
    chex.assert_trees_all_equal(obs.lc, obs_off.lc)  # the inputs do not change, only masks
    chex.assert_trees_all_equal(obs.lk_paths, obs_off.lk_paths)


def test_a_walker_that_walks_into_a_standing_ego_is_not_its_fault(envs):
    env, _, base = envs
    st = scene(env, base, 0.0, 0, [(S0 + 2.5, 0.5 * LW, -1.2)])  # inside the front bumper
    _, with_v, with_p = ego_collision(st.ego, st.others, st.peds, base)
    assert bool(with_p[0])
    kind, fault = collision_kind(st.ego, st.others, with_v, with_p, jnp.bool_(False), base)
    assert (int(kind), bool(fault)) == (4, False)
    moving = st.ego.replace(v=jnp.float32(STANDING))
    kind, fault = collision_kind(moving, st.others, with_v, with_p, jnp.bool_(False), base)
    assert (int(kind), bool(fault)) == (4, True)

"""The default speed candidates do what they promise, and the safety model can rely on them.

Numbers are worked out by hand (in the docstrings) or with a float64 numpy solve of the boundary
conditions; the safety checks run the environment (or, for a moving leader, the candidate
generator against a leader written out in numpy) from thousands of random states.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan.planning.candidates import CandidateSpec, candidate_grid, speed_accels
from jaxplan.sim import reward
from jaxplan.sim.env import EnvConfig, EnvState, TrafficEnv
from jaxplan.sim.features import safe_distance
from jaxplan.sim.types import Ego, EnvParams, Pedestrians, Vehicles

F32, I32 = jnp.float32, jnp.int32
SPEC = CandidateSpec()  # the default: start_accel, centred grid, emergency candidate
T, TD = 2.0, 0.5  # planning horizon, decision period [s]
A_E, D_E, D_M = 2.0, -3.0, 5.0
ENV = TrafficEnv(EnvConfig(reward_split="paper", lane_change_check=False))
PARAMS = jax.tree.map(lambda x: jnp.asarray(x, F32), EnvParams())


def _solve_quartic(v, t_s, span, v_end):
    """p0..p4 of s(t) in float64: s(0) = 0, s'(0) = v, s(T_s) = S, s'(T_s) = v_end, s''(T_s) = 0."""
    m = np.array(
        [
            [1, 0, 0, 0, 0],
            [0, 1, 0, 0, 0],
            [1, t_s, t_s**2, t_s**3, t_s**4],
            [0, 1, 2 * t_s, 3 * t_s**2, 4 * t_s**3],
            [0, 0, 2, 6 * t_s, 12 * t_s**2],
        ],
        np.float64,
    )
    return np.linalg.solve(m, np.array([0.0, v, span, v_end, 0.0]))


def test_grid_accelerations_by_hand():
    """Centred grid, C_s = 3: [d_e, 0, a_e] after the emergency -d_m; paper grid: linspace."""
    np.testing.assert_allclose(speed_accels(A_E, D_E, D_M, SPEC), [-5.0, -3.0, 0.0, 2.0])
    for cs, want in (
        (1, [0.0]),
        (5, [-3.0, -1.5, 0.0, 1.0, 2.0]),
        (2, [-3.0, 2.0]),
        (4, [-3.0, -1.5, 1.0, 2.0]),
    ):
        spec = CandidateSpec(num_speed=cs, emergency=False)
        np.testing.assert_allclose(speed_accels(A_E, D_E, D_M, spec), want, atol=1e-6)
    paper = CandidateSpec(speed_grid="paper", emergency=False)
    np.testing.assert_allclose(speed_accels(A_E, D_E, D_M, paper), [-3.0, -0.5, 2.0])
    # Every odd C_s includes uniform motion, and uniform_index points at it.
    for cs in (1, 3, 5, 7):
        spec = CandidateSpec(num_speed=cs)
        assert float(speed_accels(A_E, D_E, D_M, spec)[spec.uniform_index]) == 0.0
    assert CandidateSpec(num_speed=4).uniform_index is None
    assert (
        CandidateSpec().num_speed_total == 4 and CandidateSpec(emergency=False).num_speed_total == 3
    )


def test_moving_candidates_by_hand():
    """v = 10 m/s: S = v T + a T^2 / 2 = 10, 14, 20, 24 m; v_end = v + 5 a T / 6 = 1.67, 5, 10,
    13.33 m/s; the quartic (numpy solve) then starts with s''(0) = a exactly."""
    tr = GRID(0.0, 0.0, 10.0, 0.0)
    np.testing.assert_allclose(tr.end_s[1], [10.0, 14.0, 20.0, 24.0], atol=1e-4)
    np.testing.assert_allclose(tr.v[1, :, -1], [10 - 25 / 3, 5.0, 10.0, 10 + 10 / 3], atol=1e-4)
    t = np.arange(21) * 0.1
    for j, a in enumerate((-5.0, -3.0, 0.0, 2.0)):
        span, v_end = 10 * T + 0.5 * a * T**2, 10 + 5 * a * T / 6
        p = _solve_quartic(10.0, T, span, v_end)
        assert p[2] * 2 == pytest.approx(a, abs=1e-9)  # s''(0) = a by construction
        np.testing.assert_allclose(tr.s[1, j], np.polyval(p[::-1], t), atol=2e-4)
        # The acceleration profile a (1 - tau) (1 + 2 tau) (one-signed: the speed is monotone).
        tau = t / T
        np.testing.assert_allclose(tr.a_tau[1, j], a * (1 - tau) * (1 + 2 * tau), atol=2e-4)


def test_stopping_candidates_by_hand():
    """v = 2 m/s. d_e = -3: v + 5 d_e T / 6 < 0, so it stops at T_s = min(T, 3 v / 3) = 2 s with
    S = v T_s / 2 + d_e T_s^2 / 12 = 1 m: s_dot = 2 (1 - tau)^3, s''(0) = -3. The emergency -5
    stops at T_s = 3 v / 5 = 1.2 s after S = 0.6 m with s_dot = 2 (1 - t / 1.2)^3, then rests."""
    tr = GRID(0.0, 0.0, 2.0, 0.0)
    t = np.arange(21) * 0.1
    np.testing.assert_allclose(tr.end_s[1, :2], [0.6, 1.0], atol=1e-5)
    np.testing.assert_allclose(tr.s_dot[1, 1], 2 * (1 - t / 2.0) ** 3, atol=1e-5)
    np.testing.assert_allclose(tr.s_dot[1, 0], 2 * np.clip(1 - t / 1.2, 0, None) ** 3, atol=1e-5)
    np.testing.assert_allclose(tr.a_tau[1, :2, 0], [-5.0, -3.0], atol=1e-4)
    assert float(jnp.max(jnp.abs(tr.s[1, 0, 12:] - 0.6))) < 1e-5  # at rest after 1.2 s
    # At standstill nothing moves backwards and the accelerating candidate starts at a_e.
    st = GRID(0.0, 0.0, 0.0, 0.0)
    np.testing.assert_allclose(st.s[1, :3], 0.0, atol=1e-6)
    np.testing.assert_allclose(st.a_tau[1, 3, 0], A_E, atol=1e-4)


# Shared compiled grids: scalar states (the by-hand tests) and (n,) states (the random ones).
GRID = jax.jit(lambda s, l, v, y: candidate_grid(s, l, v, y, -3.5, 3.5, SPEC))


@pytest.fixture(scope="module")
def random_grid():
    rng = np.random.default_rng(1)
    n = 4000
    v = rng.uniform(0.0, 35.0, n).astype(np.float32)
    v[:50] = 0.0
    l = rng.uniform(-3.5, 3.5, n).astype(np.float32)
    yaw = rng.uniform(-0.2, 0.2, n).astype(np.float32)
    grid = GRID(0.0, l, v, yaw)
    return v, l, yaw, jax.device_get(grid)


def test_speed_never_negative_and_monotone(random_grid):
    v, _, _, grid = random_grid
    chex.assert_tree_all_finite(grid)
    assert grid.v.min() >= 0.0 and grid.s_dot.min() >= 0.0
    assert np.diff(grid.s, axis=-1).min() >= -1e-4
    ds = np.diff(grid.s_dot, axis=-1)
    assert ds[:, :, :3].max() <= 1e-4  # braking and uniform candidates never speed up
    assert ds[:, :, 3].min() >= -1e-4  # the accelerating one never slows down


def test_strongest_normal_candidate_reaches_its_deceleration(random_grid):
    """From any speed >= 5 m/s the d_e candidate averages >= 0.8 |d_e| over the first decision
    (0.5 s, on the lane-keeping path); the emergency candidate >= 0.8 d_m wherever it does not
    stop within the horizon (v >= 5 d_m T / 6). (By hand: the mean of a (1 - tau)(1 + 2 tau)
    over tau in [0, 1/4] is 1.083 a.)"""
    v, l, yaw, grid = random_grid
    fast = v >= 5.0
    vs = grid.s_dot[:, 1, :, 0]
    mean = (vs - grid.s_dot[:, 1, :, 5]) / TD  # (n, Cs) mean deceleration over the decision
    assert mean[fast, 1].min() >= 0.8 * abs(D_E)
    moving = v * np.cos(yaw) >= 5 / 6 * D_M * T
    assert mean[moving, 0].min() >= 0.8 * D_M
    # On a straight lane-keeping path the acceleration at t = 0 is the intended one, for every
    # candidate that moves (no ramp from zero).
    zero = np.zeros_like(v)  # lane keeping from the centre, straight: the (n,) grid again
    keep = jax.device_get(GRID(0.0, zero, v, zero))
    keep = jax.tree.map(lambda x: x[fast], keep)
    np.testing.assert_allclose(keep.a_tau[:, 1, 1, 0], D_E, atol=1e-3)
    np.testing.assert_allclose(
        keep.a_tau[:, 1, 2:, 0], np.broadcast_to([0.0, A_E], (int(fast.sum()), 2)), atol=1e-3
    )


def test_uniform_motion_holds_speed_for_10_s():
    """20 decisions of (keep lane, uniform) on an empty road: speed within 0.05 m/s."""
    u = SPEC.uniform_index
    step = jax.jit(ENV.step_env)
    for v0 in (3.0, 12.0, 25.0):
        st = _state(v0, [])
        for k in range(20):
            st, *_ = step(jax.random.key(k), st, jnp.asarray([1, u], I32), PARAMS)
        assert abs(float(st.ego.v) - v0) < 0.05, v0
    # The paper's grid has no such candidate: its middle one decays the speed.
    paper = TrafficEnv(
        ENV.cfg.__class__(
            spec=CandidateSpec(speed_profile="paper", speed_grid="paper", emergency=False),
            lane_actions="absolute",
        )
    )
    st = _state(12.0, [])
    step_p = jax.jit(paper.step_env)
    for k in range(20):
        st, *_ = step_p(jax.random.key(k), st, jnp.asarray([1, 1], I32), PARAMS)
    assert float(st.ego.v) < 12.0 - 2.0


# ------------------------------------------------------------------------ safety consistency
def _ego(v, l=0.0, lane=1):
    z = jnp.zeros_like(jnp.asarray(v, F32))
    return Ego(
        s=z,
        l=z + l,
        v=jnp.asarray(v, F32),
        yaw=z,
        a_tau=z,
        a_n=z,
        target_lane=(z + lane).astype(I32),
        path_idx=(z + 1).astype(I32),
        speed_idx=(z + 2).astype(I32),
    )


def _vehicles(rows, n=4):
    """rows: (s, l, v, parked); padded to n inactive vehicles far away."""
    pad = [(5000.0 + 10 * k, 100.0, 0.0, False) for k in range(n - len(rows))]
    rows = list(rows) + pad
    col = lambda i, dt=F32: jnp.asarray([r[i] for r in rows], dt)  # noqa: E731
    lane = jnp.asarray([int(round(1 - r[1] / 3.5)) if abs(r[1]) < 10 else 0 for r in rows], I32)
    active = jnp.asarray([k < n - len(pad) for k in range(n)])
    return Vehicles(
        s=col(0),
        l=col(1),
        v=col(2),
        yaw=jnp.zeros(n, F32),
        v_des=col(2),
        lane=lane,
        target_lane=lane,
        length=jnp.full(n, 4.5, F32),
        half_width=jnp.full(n, 0.95, F32),
        coop=jnp.zeros(n, F32),
        active=active,
        parked=col(3, bool),
    )


def _no_peds(m=2):
    z = jnp.zeros(m, F32)
    return Pedestrians.free(z + 3000.0, z + 100.0, z, z, z, z, z + 0.3, jnp.zeros(m, bool))


def _state(v, rows):
    return EnvState(ego=_ego(v), others=_vehicles(rows), peds=_no_peds(), t=jnp.zeros((), I32))


def test_safe_states_behind_a_stopped_obstacle_can_always_stop():
    """Thousands of states that eq. 23 scores F = 1 behind a parked car (speeds 3-25 m/s, gaps
    from d_sf to d_sf + 10 m): taking the hardest candidate every decision stops without contact.
    """
    n = 2000
    rng = np.random.default_rng(2)
    v = rng.uniform(3.0, 25.0, n).astype(np.float32)
    d_sf = v * 1.0 + v**2 / (2 * D_M) + 0.5  # eq. 22 with a standing obstacle
    gap = (d_sf + rng.uniform(0.0, 10.0, n)).astype(np.float32)
    assert (reward.safety_score(gap, d_sf, -3.0) == 1.0).all()
    ring = 10_000.0
    params = PARAMS.replace(ring_length=jnp.float32(ring))

    def scene(v0, g):
        others = _vehicles([(g + 4.5, 0.0, 0.0, True)])
        return EnvState(ego=_ego(v0), others=others, peds=_no_peds(), t=jnp.zeros((), I32))

    states = jax.vmap(scene)(jnp.asarray(v), jnp.asarray(gap))
    step = jax.jit(jax.vmap(ENV.step_env, in_axes=(0, 0, None, None)))
    action = jnp.asarray([1, 0], I32)  # keep the lane, emergency braking
    crashed = np.zeros(n, bool)
    for k in range(40):  # 20 s
        states, _, term, _ = step(jax.random.split(jax.random.key(k), n), states, action, params)
        crashed |= np.asarray(term)
    assert not crashed.any(), (v[crashed][:5], gap[crashed][:5])
    assert float(jnp.max(states.ego.v)) < 0.05  # all stopped


def test_safe_states_behind_a_braking_leader_never_touch():
    """F = 1 behind a leader that brakes at d_e = -3 m/s^2 to a stop (written out here); the ego
    re-plans every 0.5 s with the emergency candidate: the bumper gap stays positive at every
    0.1 s sample until both stand."""
    n = 2000
    rng = np.random.default_rng(3)
    v_e = rng.uniform(3.0, 25.0, n)
    v_l = rng.uniform(0.0, 25.0, n)
    d_sf = np.maximum(v_e * 1.0 + (v_e**2 - v_l**2) / (2 * D_M) + 0.5, 0.5)
    gap = d_sf + rng.uniform(0.0, 5.0, n)
    assert (np.asarray(safe_distance(v_e, v_l, PARAMS)) <= gap + 1e-4).all()

    def leader(t):  # station of the leader's rear bumper relative to the ego's front at t = 0
        t_stop = v_l / abs(D_E)
        tt = np.minimum(t, t_stop)
        return gap + v_l * tt + 0.5 * D_E * tt**2

    grid_fn = jax.jit(lambda s, v: candidate_grid(s, 0.0, v, 0.0, -3.5, 3.5, SPEC))
    s, v = np.zeros(n), v_e.copy()
    min_gap = np.full(n, np.inf)
    for k in range(60):  # 30 s
        tr = jax.device_get(grid_fn(jnp.asarray(s, F32), jnp.asarray(v, F32)))
        path = tr.s[:, 1, 0, :6]  # lane keeping, emergency candidate, the executed samples
        times = k * TD + np.arange(6) * 0.1
        min_gap = np.minimum(min_gap, (leader(times[None, :].T).T - path).min(axis=1))
        s, v = path[:, -1], tr.v[:, 1, 0, 5]
    assert min_gap.min() > 0.0, min_gap.min()
    assert v.max() < 0.05

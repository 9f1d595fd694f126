"""Traversal trajectories (paper section 2) against independent numpy solves and properties.

Most tests here check the paper's literal reading (``speed_profile = "paper"``, eq. 9's grid, no
emergency candidate: ``configs/paper.py``); the properties that must hold for every reading are
also run on the default spec. The default speed candidates have tests of their own in
``tests/test_candidates.py``.
"""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan.planning.candidates import CandidateSpec, candidate_grid
from jaxplan.planning.rollout import control_sequence, kinematic_rollout

SPEC = CandidateSpec(
    num_path=3,
    num_speed=3,
    horizon_steps=20,
    dt=0.1,
    speed_profile="paper",
    speed_grid="paper",
    emergency=False,
)
DEFAULT_SPEC = CandidateSpec(num_path=3, num_speed=3, horizon_steps=20, dt=0.1)
L_MIN, L_MAX = -3.5, 3.5  # outer lane centres of a 3-lane road, L = 3.5 m
A_E, D_E, MIN_PATH = 2.0, -3.0, 15.0
N = 2000  # random ego states


def _grid(s, l, v, yaw):
    return candidate_grid(s, l, v, yaw, L_MIN, L_MAX, SPEC, A_E, D_E, MIN_PATH)


GRID = jax.jit(_grid)  # shared by every test of SPEC (one compile per input shape)


def _default_grid(s, l, v, yaw):
    return candidate_grid(s, l, v, yaw, L_MIN, L_MAX, DEFAULT_SPEC, A_E, D_E, MIN_PATH)


@pytest.fixture(scope="module")
def states():
    rng = np.random.default_rng(0)
    s = rng.uniform(0.0, 100.0, N).astype(np.float32)
    l = rng.uniform(-4.0, 4.0, N).astype(np.float32)
    v = rng.uniform(0.0, 35.0, N).astype(np.float32)
    v[:20] = 0.0  # standstill
    v[20:40] = rng.uniform(0.0, 0.5, 20)  # creeping
    yaw = rng.uniform(-0.3, 0.3, N).astype(np.float32)
    return s, l, v, yaw


@pytest.fixture(scope="module")
def grid(states):
    return GRID(*states)


@pytest.fixture(scope="module")
def default_grid(states):
    return jax.jit(_default_grid)(*states)


def _solve_quartic(x0, y0, dy0, x1, y1, dy1, ddy1):
    """Raw coefficients a0..a4 of y(x) from the five conditions: a float64 numpy.linalg.solve."""
    n = x0.shape[0]
    m = np.zeros((n, 5, 5))
    rhs = np.stack([y0, dy0, y1, dy1, ddy1], axis=-1)
    for k in range(5):
        m[:, 0, k] = x0**k
        m[:, 1, k] = k * x0 ** max(k - 1, 0) if k >= 1 else 0.0
        m[:, 2, k] = x1**k
        m[:, 3, k] = k * x1 ** max(k - 1, 0) if k >= 1 else 0.0
        m[:, 4, k] = k * (k - 1) * x1 ** max(k - 2, 0) if k >= 2 else 0.0
    return np.linalg.solve(m, rhs[..., None])[..., 0]


def _poly(a, x):
    return sum(a[..., k] * x**k for k in range(5))


@pytest.mark.parametrize("which", ["paper", "default"])
def test_shapes_finite_and_speed_nonnegative(which, grid, default_grid):
    grid, cs = (grid, 3) if which == "paper" else (default_grid, 4)
    k = SPEC.horizon_steps + 1
    for name in ("s", "l", "v", "yaw", "s_dot", "a_tau", "a_n", "kappa"):
        chex.assert_shape(getattr(grid, name), (N, 3, cs, k))
    chex.assert_shape([grid.end_s, grid.end_l], (N, 3, cs))
    chex.assert_tree_all_finite(grid)
    assert float(jnp.min(grid.v)) >= 0.0
    assert float(jnp.min(grid.s_dot)) >= -1e-5
    # Never rolls backwards.
    assert float(jnp.min(jnp.diff(grid.s, axis=-1))) >= -1e-4


def test_end_points_inside_road_and_on_the_grid(states, grid):
    s, l, v, yaw = (np.asarray(x, np.float64) for x in states)
    # Inside the road (3 lanes of 3.5 m: edges at +-5.25 m), also for paths that end short.
    assert float(jnp.max(jnp.abs(grid.end_l))) <= 5.25
    # (Samples on the way may overshoot: a start at l = 4 m heading 0.3 rad outward leaves the
    # road before any path can turn it back, which is the state's fault, not the planner's.)
    t = SPEC.horizon
    vs = v * np.cos(yaw)
    s_max = vs * t + 0.5 * A_E * t**2
    s_min = np.maximum.reduce(
        [vs * t + 0.5 * D_E * t**2, 0.5 * vs * t + D_E * t**2 / 12, 0.25 * vs * t]
    )
    spans = s_min[:, None] + np.array([0.0, 0.5, 1.0]) * (s_max - s_min)[:, None]
    np.testing.assert_allclose(
        grid.end_s - s[:, None, None], np.broadcast_to(spans[:, None, :], (N, 3, 3)), atol=2e-3
    )
    # Long enough paths end exactly on the lane centres -3.5, 0, 3.5 (eq. 3, corrected).
    long = spans[:, None, :] >= MIN_PATH
    long = np.broadcast_to(long, (N, 3, 3))
    target = np.broadcast_to(np.array([-3.5, 0.0, 3.5])[None, :, None], (N, 3, 3))
    np.testing.assert_allclose(np.asarray(grid.end_l)[long], target[long], atol=1e-3)


def test_speed_candidates_match_numpy_solve(states, grid):
    """Eq. 7 in raw time t, solved by numpy in float64, against the closed form in tau."""
    s, l, v, yaw = (np.asarray(x, np.float64) for x in states)
    t_h = SPEC.horizon
    tk = np.arange(SPEC.horizon_steps + 1) * SPEC.dt
    for j in range(3):
        span = np.asarray(grid.end_s[:, 0, j], np.float64) - s
        vs = v * np.cos(yaw)
        v_end = np.maximum(2 * span / t_h - vs, 0.0)
        a = _solve_quartic(np.zeros(N), s, vs, np.full(N, t_h), s + span, v_end, np.zeros(N))
        ref = _poly(a[:, None, :], tk[None, :])
        for i in range(3):
            np.testing.assert_allclose(grid.s[:, i, j], ref, atol=3e-3)
        # End conditions: speed of the station = v_end >= 0, zero end acceleration.
        np.testing.assert_allclose(grid.s_dot[:, 0, j, -1], v_end, atol=2e-3)
        # The clamp is what keeps the uniform-acceleration end speed from going negative.
        assert (2 * span / t_h - vs).min() >= -vs.max() * 0.5 - 1e-3


def test_path_candidates_match_numpy_solve(states, grid):
    """Eq. 4 in raw station s, solved by numpy in float64, evaluated at the trajectory stations."""
    s, l, v, yaw = (np.asarray(x, np.float64) for x in states)
    for i, l_end in enumerate((-3.5, 0.0, 3.5)):
        for j in range(3):
            span = np.asarray(grid.end_s[:, i, j], np.float64) - s
            s_end = s + np.maximum(span, MIN_PATH)
            a = _solve_quartic(
                s, l, np.tan(yaw), s_end, np.full(N, l_end), np.zeros(N), np.zeros(N)
            )
            stations = np.asarray(grid.s[:, i, j], np.float64)
            ref = _poly(a[:, None, :], stations)
            np.testing.assert_allclose(grid.l[:, i, j], ref, atol=3e-3)
            # Start conditions: offset and yaw carried over.
            np.testing.assert_allclose(grid.l[:, i, j, 0], l, atol=1e-5)
            np.testing.assert_allclose(grid.yaw[:, i, j, 0], yaw, atol=1e-5)
            # End conditions where the path completes within the horizon: zero slope/curvature.
            done = span >= MIN_PATH
            np.testing.assert_allclose(grid.yaw[done, i, j, -1], 0.0, atol=1e-4)
            np.testing.assert_allclose(grid.kappa[done, i, j, -1], 0.0, atol=1e-4)


def test_curvature_and_normal_acceleration(states, grid):
    """Eq. 5 with the corrected (1 + l'^2)^(3/2) denominator, from numpy's analytic derivatives."""
    s, l, v, yaw = (np.asarray(x, np.float64) for x in states)
    i, j = 0, 2
    span = np.asarray(grid.end_s[:, i, j], np.float64) - s
    s_end = s + np.maximum(span, MIN_PATH)
    a = _solve_quartic(s, l, np.tan(yaw), s_end, np.full(N, -3.5), np.zeros(N), np.zeros(N))
    x = np.asarray(grid.s[:, i, j], np.float64)  # the numpy quartic is in absolute station
    lp = sum(k * a[:, None, k] * x ** (k - 1) for k in range(1, 5))
    lpp = sum(k * (k - 1) * a[:, None, k] * x ** (k - 2) for k in range(2, 5))
    kappa = lpp / (1 + lp**2) ** 1.5
    np.testing.assert_allclose(grid.kappa[:, i, j], kappa, atol=1e-3, rtol=1e-3)
    np.testing.assert_allclose(grid.yaw[:, i, j], np.arctan(lp), atol=1e-4)
    np.testing.assert_allclose(grid.a_n, grid.kappa * grid.v**2, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("which", ["paper", "default"])
def test_kinematic_rollout_tracks_polynomial(which, grid, default_grid):
    """Eq. 1 driven by A_ij(t) tracks the polynomial trajectory.

    Tolerance: eq. 1 holds the heading and the accelerations over each 0.1 s period, a
    second-order step whose position error grows with the path's curvature. Measured over these
    random states the median error over the 2 s horizon is ~0.01 m and the worst (a double lane
    change, 7.4 m across in 15 m of station) 0.14 m; the bound is 0.15 m everywhere (4% of a lane
    width) and 0.02 m at the median. Speed and yaw are reproduced to float32 by the period-mean
    controls, except that eq. 1 cannot turn a vehicle at standstill (a_n = C v^2 = 0), so the
    yaw bound is 1e-3 rad. The default spec's candidates that stop before the horizon rest
    after it; the same bounds hold.
    """
    grid = grid if which == "paper" else default_grid
    a_tau, a_n = control_sequence(grid, SPEC.dt)
    s, l, v, yaw = jax.jit(kinematic_rollout, static_argnums=6)(
        grid.s[..., 0], grid.l[..., 0], grid.v[..., 0], grid.yaw[..., 0], a_tau, a_n, SPEC.dt
    )
    chex.assert_trees_all_equal_shapes(s, grid.s)
    assert float(jnp.max(jnp.abs(v - grid.v))) < 1e-3
    yaw_err = jnp.max(jnp.abs(yaw - grid.yaw), axis=-1)
    moving = grid.v[..., 0] > 0.1
    assert float(jnp.max(jnp.where(moving, yaw_err, 0.0))) < 1e-3
    # From standstill the default candidates accelerate at once (a_j from t = 0), and the yaw
    # the path turns in the first 0.1 s (about 1 cm) is lost: 0.005 rad at worst.
    assert float(jnp.max(yaw_err)) < (1e-3 if which == "paper" else 1e-2)
    pos_err = jnp.max(jnp.hypot(s - grid.s, l - grid.l), axis=-1)
    # The default grid's worst case (the same double lane change, with the front-loaded
    # acceleration of its start_accel candidates) measured 0.167 m.
    assert float(jnp.max(pos_err)) < (0.15 if which == "paper" else 0.2)
    assert float(jnp.median(pos_err)) < 0.02
    # Holding the sampled accelerations instead drifts more: the choice of A_ij(t) matters.
    s2, l2, _, _ = kinematic_rollout(
        grid.s[..., 0],
        grid.l[..., 0],
        grid.v[..., 0],
        grid.yaw[..., 0],
        grid.a_tau[..., :-1],
        grid.a_n[..., :-1],
        SPEC.dt,
    )
    err2 = jnp.max(jnp.hypot(s2 - grid.s, l2 - grid.l), axis=-1)
    assert float(jnp.median(err2)) > float(jnp.median(pos_err))


def test_jit_eager_and_vmap_loop_agree(states):
    sub = tuple(jnp.asarray(x[:8]) for x in states)
    eager = _grid(*sub)
    jitted = GRID(*sub)
    chex.assert_trees_all_close(eager, jitted, atol=1e-4)
    vm = jax.vmap(_grid)(*sub)
    loop = [_grid(*(x[b] for x in sub)) for b in range(8)]
    stacked = jax.tree.map(lambda *a: jnp.stack(a), *loop)
    chex.assert_trees_all_close(vm, stacked, atol=1e-4)


def test_generator_traces_once_for_a_fixed_shape():
    @jax.jit
    @chex.assert_max_traces(n=1)
    def gen(s, l, v, yaw):
        return _grid(s, l, v, yaw)

    for seed in range(3):
        x = jax.random.uniform(jax.random.PRNGKey(seed), (4, 16), maxval=10.0)
        jax.block_until_ready(gen(x[0], x[1], x[2], 0.1 * x[3]))


def test_standstill_by_hand():
    """v = 0: s_min = max(d_e T^2/2, d_e T^2/12, 0) = 0, s_max = a_e T^2/2 = 4 m -> 0, 2, 4 m."""
    tr = GRID(10.0, 0.0, 0.0, 0.0)
    np.testing.assert_allclose(tr.end_s[1] - 10.0, [0.0, 2.0, 4.0], atol=1e-5)
    # Standing still (j = 0) keeps the vehicle where it is, whatever the path.
    np.testing.assert_allclose(tr.s[:, 0], 10.0, atol=1e-5)
    np.testing.assert_allclose(tr.l[:, 0], 0.0, atol=1e-5)
    chex.assert_tree_all_finite(tr)


def test_low_speed_braking_stops_by_hand():
    """v = 2 m/s, T = 2 s: s_min = max(4 - 6, 2 - 1, 1) = 1 m, v_end = max(2 * 1 / 2 - 2, 0) = 0.

    The station rate is then (1 - tau)^2 (v T + (12 S - 4 v T) tau) / T (a double root at the
    end), here (1 - tau)^2 (4 - 4 tau) / 2 = 2 (1 - tau)^3: the car stops after 2 s and 1 m,
    never reversing, and brakes at first with (12 S - 6 v T) / T^2 = -3 m/s^2 = d_e.
    """
    tr = GRID(0.0, 0.0, 2.0, 0.0)
    np.testing.assert_allclose(tr.end_s[1, 0], 1.0, atol=1e-5)
    tau = np.arange(21) / 20
    np.testing.assert_allclose(tr.s_dot[1, 0], 2 * (1 - tau) ** 3, atol=1e-5)
    np.testing.assert_allclose(tr.a_tau[1, 0, 0], D_E, atol=1e-4)


def test_uniform_acceleration_end_speed_by_hand():
    """v = 10 m/s, T = 2 s: spans 14, 19, 24 m -> end speeds 4, 9, 14 m/s (v_end = 2S/T - v)."""
    tr = GRID(0.0, 0.0, 10.0, 0.0)
    np.testing.assert_allclose(tr.end_s[1], [14.0, 19.0, 24.0], atol=1e-4)
    np.testing.assert_allclose(tr.v[1, :, -1], [4.0, 9.0, 14.0], atol=1e-4)
    # Lane keeping on a straight path: speed is monotone from 10 to the end speed.
    dv = np.diff(np.asarray(tr.v[1]), axis=-1)
    assert (dv[0] <= 1e-5).all() and (dv[2] >= -1e-5).all()

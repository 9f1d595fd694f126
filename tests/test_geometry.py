"""Road centrelines and the Frenet <-> Cartesian maps (eq. 6, corrected)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan.geometry import road as rd

ROADS = {
    "straight": rd.straight(200.0, heading=0.3),
    "s_curve": rd.s_curve(),
    "turn": rd.turn(),
}


def test_point_on_a_straight_road_by_hand():
    """Heading 30 deg: s = 10, l = 2 -> x = 10 cos30 - 2 sin30, y = 10 sin30 + 2 cos30."""
    r = rd.straight(100.0, heading=np.pi / 6)
    x, y, h = rd.frenet_to_cartesian(r, jnp.float32(10.0), jnp.float32(2.0), jnp.float32(0.1))
    c, s = np.cos(np.pi / 6), np.sin(np.pi / 6)
    np.testing.assert_allclose(
        [x, y, h], [10 * c - 2 * s, 10 * s + 2 * c, np.pi / 6 + 0.1], atol=1e-4
    )


def test_turn_geometry_by_hand():
    """30 m straight, a left quarter circle of radius 15 m, 60 m straight: ends at (45, 75).

    (The builder rounds the straights to its sample spacing, within 0.12 m.)
    """
    r = ROADS["turn"]
    x, y, psi, _ = rd.centreline(r, r.length)
    np.testing.assert_allclose([x, y, psi], [45.0, 75.0, np.pi / 2], atol=0.15)
    # Mid-arc: the quarter circle centred at (30, 15), at 45 degrees.
    xm, ym, _, km = rd.centreline(r, 30.0 + 0.25 * np.pi * 15.0)
    np.testing.assert_allclose(
        [xm, ym], [30 + 15 * np.sin(np.pi / 4), 15 - 15 * np.cos(np.pi / 4)], atol=0.05
    )
    np.testing.assert_allclose(km, 1 / 15, atol=1e-6)


def test_s_curve_is_an_s():
    r = ROADS["s_curve"]
    psi = np.asarray(r.psi)
    kappa = np.asarray(r.kappa)
    assert kappa.max() == pytest.approx(1 / 40, rel=1e-6)
    assert kappa.min() == pytest.approx(-1 / 40, rel=1e-6)
    assert abs(psi[-1]) < 1e-4  # left then right by the same amount
    assert psi.max() > 1.0  # turned by more than ~57 degrees in between
    # Continuous heading and curvature (no kinks).
    assert np.abs(np.diff(kappa)).max() < 2e-3  # ramp slope k pi / (2 * 15 m) * ds


@pytest.mark.parametrize("name", list(ROADS))
def test_frenet_cartesian_round_trip(name):
    r = ROADS[name]
    key = jax.random.PRNGKey(1)
    k1, k2 = jax.random.split(key)
    s = jax.random.uniform(k1, (500,), minval=5.0, maxval=float(r.length) - 5.0)
    l = jax.random.uniform(k2, (500,), minval=-5.25, maxval=5.25)  # a 3-lane road
    x, y, _ = rd.frenet_to_cartesian(r, s, l)
    s2, l2 = jax.jit(rd.cartesian_to_frenet)(r, x, y)
    np.testing.assert_allclose(s2, s, atol=2e-3)
    np.testing.assert_allclose(l2, l, atol=2e-3)


def test_maps_broadcast_over_batch_shapes():
    r = ROADS["s_curve"]
    s = jnp.linspace(0.0, 100.0, 24).reshape(2, 3, 4)
    x, y, h = rd.frenet_to_cartesian(r, s, jnp.ones_like(s), jnp.zeros_like(s))
    assert x.shape == y.shape == h.shape == (2, 3, 4)
    s2, l2 = rd.cartesian_to_frenet(r, x, y)
    assert s2.shape == (2, 3, 4)
    np.testing.assert_allclose(l2, 1.0, atol=2e-3)

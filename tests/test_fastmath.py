"""jaxplan.sim.fastmath: each CPU trick against the library call it replaces, under ``jit``.

Tolerances: the random draws are bit for bit; ``ring_mod`` / ``wrap_ds`` within one float32
rounding (1e-4 m on a 400 m ring, or equal across the seam); ``sin_cos`` within
2e-7 absolute for |x| <= 100 rad (float32 ulp of 1 is 1.2e-7); ``atan`` / ``atan2`` within
3e-7 rad. The switch: "off" gives the library calls exactly, "auto" follows the backend.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan.sim import fastmath, types


@pytest.fixture(autouse=True)
def _tricks_on():
    fastmath.configure("on")
    yield
    fastmath.configure(None)


def _keys(n=32):
    return jax.random.split(jax.random.key(7), n)


@pytest.mark.parametrize("num", [2, 3, 14])
def test_rng_split_bit_for_bit(num):
    ks = _keys()
    got = jax.jit(jax.vmap(lambda k: jax.random.key_data(fastmath.rng_split(k, num))))(ks)
    want = jax.jit(jax.vmap(lambda k: jax.random.key_data(jax.random.split(k, num))))(ks)
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


def test_rng_split_raw_key_bit_for_bit():
    k = jax.random.PRNGKey(3)
    got = jax.jit(lambda k: fastmath.rng_split(k, 5))(k)
    np.testing.assert_array_equal(np.asarray(got), np.asarray(jax.random.split(k, 5)))


@pytest.mark.parametrize("shape,lo,hi", [((), 0.0, 1.0), ((7,), -2.5, 4.0), ((3, 5), 10.0, 30.0)])
def test_rng_uniform_bit_for_bit(shape, lo, hi):
    ks = _keys()
    got = jax.jit(jax.vmap(lambda k: fastmath.rng_uniform(k, shape, lo, hi)))(ks)
    want = jax.jit(jax.vmap(lambda k: jax.random.uniform(k, shape, jnp.float32, lo, hi)))(ks)
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


@pytest.mark.parametrize("shape,lo,hi", [((), 0, 3), ((9,), -4, 17), ((4,), 5, 5)])
def test_rng_randint_bit_for_bit(shape, lo, hi):
    ks = _keys()
    got = jax.jit(jax.vmap(lambda k: fastmath.rng_randint(k, shape, lo, hi)))(ks)
    want = jax.jit(jax.vmap(lambda k: jax.random.randint(k, shape, lo, hi)))(ks)
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))


def test_ring_mod_and_wrap_ds_against_library():
    ring = jnp.float32(400.0)
    x = jnp.concatenate(
        [jnp.linspace(-1300.0, 1300.0, 20001, dtype=jnp.float32), jnp.array([0.0, 200.0, -200.0])]
    )
    got = jax.jit(fastmath.ring_mod)(x, ring)
    want = jax.jit(jnp.mod)(x, ring)
    # Both in [0, ring]; equal up to one rounding of the ring length (or across the seam).
    err = np.abs(np.asarray(got) - np.asarray(want))
    err = np.minimum(err, 400.0 - err)
    assert np.all((np.asarray(got) >= 0.0) & (np.asarray(got) <= 400.0))
    assert err.max() <= 1e-4
    got = jax.jit(fastmath.wrap_ds)(x, ring)
    want = jax.jit(types.wrap_ds)(x, ring)
    err = np.abs(np.asarray(got) - np.asarray(want))
    err = np.minimum(err, 400.0 - err)
    assert np.all(np.abs(np.asarray(got)) <= 200.0)
    assert err.max() <= 1e-4
    inside = jnp.linspace(-199.0, 199.0, 1001, dtype=jnp.float32)  # in range: exact
    np.testing.assert_array_equal(np.asarray(jax.jit(fastmath.wrap_ds)(inside, ring)), inside)


def test_sin_cos_against_library():
    x = jnp.linspace(-100.0, 100.0, 200001, dtype=jnp.float32)
    s, c = jax.jit(fastmath.sin_cos)(x)
    np.testing.assert_allclose(np.asarray(s), np.asarray(jax.jit(jnp.sin)(x)), rtol=0, atol=2e-7)
    np.testing.assert_allclose(np.asarray(c), np.asarray(jax.jit(jnp.cos)(x)), rtol=0, atol=2e-7)


def test_atan_and_atan2_against_library():
    x = jnp.concatenate(
        [jnp.linspace(-50.0, 50.0, 100001, dtype=jnp.float32), jnp.array([1e6, -1e6, 0.0])]
    )
    got = jax.jit(fastmath.atan)(x)
    np.testing.assert_allclose(np.asarray(got), np.arctan(np.asarray(x, np.float64)), atol=3e-7)
    rng = np.random.default_rng(0)
    y = jnp.asarray(rng.normal(size=20000) * 10.0, jnp.float32)
    xx = jnp.asarray(rng.normal(size=20000) * 10.0, jnp.float32)
    got = jax.jit(fastmath.atan2)(y, xx)
    want = np.arctan2(np.asarray(y, np.float64), np.asarray(xx, np.float64))
    np.testing.assert_allclose(np.asarray(got), want, atol=3e-7)
    assert float(jax.jit(fastmath.atan2)(jnp.float32(0.0), jnp.float32(0.0))) == 0.0


def test_materialise_is_the_identity():
    tree = {
        "f": jnp.array([0.0, -1.5, np.inf, np.nan, 3e38], jnp.float32),
        "i": jnp.array([0, -7, 2**23, -(2**23)], jnp.int32),
        "b": jnp.array([True, False]),
        "u": jnp.array([0, 1, 2**32 - 1, 0xDEADBEEF], jnp.uint32),
    }
    got = jax.jit(fastmath.materialise)(tree)
    for k in tree:
        np.testing.assert_array_equal(np.asarray(got[k]), np.asarray(tree[k]))
        assert got[k].dtype == tree[k].dtype


def test_switch_off_gives_the_library_calls_exactly():
    fastmath.configure("off")
    assert fastmath.active() == frozenset()
    x = jnp.linspace(-10.0, 10.0, 101, dtype=jnp.float32)
    s, c = jax.jit(fastmath.sin_cos)(x)
    np.testing.assert_array_equal(np.asarray(s), np.asarray(jax.jit(jnp.sin)(x)))
    np.testing.assert_array_equal(np.asarray(c), np.asarray(jax.jit(jnp.cos)(x)))
    np.testing.assert_array_equal(
        np.asarray(jax.jit(fastmath.wrap_ds)(x * 50.0, 400.0)),
        np.asarray(jax.jit(types.wrap_ds)(x * 50.0, 400.0)),
    )
    k = jax.random.key(1)
    np.testing.assert_array_equal(
        np.asarray(fastmath.rng_uniform(k, (5,))), np.asarray(jax.random.uniform(k, (5,)))
    )


def test_switch_values(monkeypatch):
    fastmath.configure("rng,trig")
    assert fastmath.active() == frozenset({"rng", "trig"})
    fastmath.configure(None)
    monkeypatch.setenv(fastmath.ENV_VAR, "auto")
    on_cpu = jax.default_backend() == "cpu"
    assert fastmath.active() == (frozenset(fastmath.TRICKS) if on_cpu else frozenset())
    monkeypatch.setenv(fastmath.ENV_VAR, "off")
    assert fastmath.active() == frozenset()
    with pytest.raises(ValueError, match="JAXPLAN_FASTMATH"):
        fastmath.configure("fast")

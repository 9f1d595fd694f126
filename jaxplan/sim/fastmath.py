"""CPU-only arithmetic tricks, each with the library call it replaces, and one switch.

XLA's CPU backend lowers a few operations far more slowly than the arithmetic around them:
a float ``rem`` and the trigonometric functions become scalar libm calls per element, the
Threefry hash of ``jax.random`` a rolled loop per call, and cheap elementwise chains that feed
several consumers are recomputed in each. The tricks here replace them with vectorisable
arithmetic (same results: bit for bit for the random draws, to float rounding for the rest;
``tests/test_fastmath.py`` checks each against the library under ``jit``):

============  =========================================  =================================
trick          functions                                  library call on the other side
============  =========================================  =================================
``ring``       :func:`ring_mod`, :func:`wrap_ds`          ``jnp.mod``, ``types.wrap_ds``
``trig``       :func:`sin_cos`, :func:`atan`, :func:`atan2`  ``jnp.sin/cos/arctan/arctan2``
``rng``        :func:`rng_split`, :func:`rng_uniform`,    ``jax.random.split/uniform/
               :func:`rng_randint`                         randint``
``barrier``    :func:`materialise`                        the identity
============  =========================================  =================================

**The switch.** ``JAXPLAN_FASTMATH`` (environment variable) or :func:`configure`: ``"auto"``
(default: every trick on the CPU backend, the library calls on an accelerator), ``"on"`` /
``"all"``, ``"off"`` / ``"none"``, or a comma-separated list of the tricks to use (for example
``"rng,trig"``). It is read when a function is traced, so set it before the first ``jit`` of
the environment (a function already compiled keeps what it was traced with).
"""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np

from jaxplan.sim import types

__all__ = [
    "ENV_VAR",
    "TRICKS",
    "active",
    "atan",
    "atan2",
    "configure",
    "enabled",
    "materialise",
    "ring_mod",
    "rng_randint",
    "rng_split",
    "rng_uniform",
    "sin_cos",
    "wrap_ds",
]

TRICKS = ("ring", "trig", "rng", "barrier")
ENV_VAR = "JAXPLAN_FASTMATH"
_configured: str | None = None


def _parse(spec: str) -> frozenset[str] | None:
    """The tricks ``spec`` turns on, or None for "auto"."""
    spec = spec.strip().lower()
    if spec in ("", "auto"):
        return None
    if spec in ("on", "all"):
        return frozenset(TRICKS)
    if spec in ("off", "none"):
        return frozenset()
    names = frozenset(t.strip() for t in spec.split(",") if t.strip())
    bad = sorted(names - set(TRICKS))
    if bad:
        raise ValueError(
            f"{ENV_VAR}={spec!r} is invalid: 'auto', 'on', 'off' or a comma-separated list of "
            f"{TRICKS} (unknown: {bad})"
        )
    return names


def configure(tricks: str | None = "auto") -> None:
    """Sets the switch for this process (overrides ``JAXPLAN_FASTMATH``; None: back to it).

    Args:
        tricks: ``"auto"``, ``"on"``, ``"off"`` or a comma-separated list of :data:`TRICKS`.
    """
    global _configured
    if tricks is not None:
        _parse(tricks)  # validate now
    _configured = tricks


def active() -> frozenset[str]:
    """The tricks in use now (what a function traced now gets)."""
    spec = _configured if _configured is not None else os.environ.get(ENV_VAR, "auto")
    names = _parse(spec)
    if names is None:
        return frozenset(TRICKS) if jax.default_backend() == "cpu" else frozenset()
    return names


def enabled(trick: str) -> bool:
    """Whether ``trick`` (one of :data:`TRICKS`) is in use now."""
    return trick in active()


# ----------------------------------------------------------------------- vectorisable ring math
# XLA's CPU backend lowers a float ``rem`` (``jnp.mod``) to one scalar ``fmodf`` call per element,
# which is about 20x slower than the vectorised arithmetic around it (it was most of the cost of
# a decision). These two use ``floor`` instead; they are the simulator's hot-path versions of
# ``jnp.mod`` and :func:`jaxplan.sim.types.wrap_ds` and agree with them up to float rounding.


def ring_mod(s: jax.Array, ring_length: jax.Array) -> jax.Array:
    """``s`` modulo the ring, in ``[0, ring_length]`` (``jnp.mod`` without ``fmod``) [m]."""
    if not enabled("ring"):
        return jnp.mod(jnp.asarray(s, jnp.float32), ring_length)
    s = jnp.asarray(s, jnp.float32)
    r = s - ring_length * jnp.floor(s / ring_length)
    r = jnp.where(r >= ring_length, r - ring_length, r)
    return jnp.where(r < 0.0, r + ring_length, r)


def wrap_ds(ds: jax.Array, ring_length: jax.Array) -> jax.Array:
    """Signed station difference on the ring, in ``[-ring_length / 2, ring_length / 2]`` [m].

    :func:`jaxplan.sim.types.wrap_ds` without ``fmod``. A difference already in range is
    returned exactly.
    """
    if not enabled("ring"):
        return types.wrap_ds(jnp.asarray(ds, jnp.float32), ring_length)
    ds = jnp.asarray(ds, jnp.float32)
    half = 0.5 * ring_length
    r = ds - ring_length * jnp.floor((ds + half) / ring_length)
    r = jnp.where(r >= half, r - ring_length, r)
    return jnp.where(r < -half, r + ring_length, r)


def materialise(tree):
    """The identity on a pytree of arrays that makes XLA compute each leaf once.

    XLA's CPU backend fuses cheap elementwise producers into every consumer and recomputes them
    there, so a long chain of compares and selects (a nearest-neighbour search, an unrolled
    hash) that feeds several consumers is evaluated several times over.
    ``jax.lax.optimization_barrier`` does not prevent that on CPU, but a float division counts
    as expensive and is never duplicated: each leaf ``x`` becomes ``x / (x == x)``, a fusion
    output that is stored once. (The divisor is elementwise on purpose: XLA turns a division
    by a broadcast scalar into a cheap multiplication, and ``x / (r / r)`` into
    ``(x * r) / r``, which is not even exact.)

    Exact: ``x / 1.0 == x`` for every float32 and a NaN stays NaN; bools and ints below 2**24 in
    magnitude round-trip through float32; uint32 goes through its two 16-bit halves.
    """
    if not enabled("barrier"):
        return tree

    def div(f):
        return f / (f == f).astype(jnp.float32)

    def leaf(x):
        if x.dtype == jnp.float32:
            return div(x)
        if x.dtype == jnp.uint32:
            hi = div((x >> _U32(16)).astype(jnp.float32)).astype(_U32)
            lo = div((x & _U32(0xFFFF)).astype(jnp.float32)).astype(_U32)
            return (hi << _U32(16)) | lo
        return div(x.astype(jnp.float32)).astype(x.dtype)

    return jax.tree.map(leaf, tree)


# ----------------------------------------------------------------------- fast trigonometry
# XLA's CPU backend calls scalar libm routines for sin, cos and atan2 (5-30 ns per element,
# 10-50x the cost of an add), so these are polynomial versions (Cephes' sinf, cosf and atanf,
# which agree with libm to about 1 ulp) written in vectorisable arithmetic.
_PI = float(np.pi)


def sin_cos(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``(sin x, cos x)`` elementwise, float32, within about 2e-7 for ``|x| < 8192``."""
    if not enabled("trig"):
        x = jnp.asarray(x, jnp.float32)
        return jnp.sin(x), jnp.cos(x)
    x = jnp.asarray(x, jnp.float32)
    ax = jnp.abs(x)
    j = jnp.floor(ax * 1.27323954473516).astype(jnp.int32)  # octant of |x| (4 / pi)
    j = j + (j & 1)
    y = j.astype(jnp.float32)
    z = ((ax - y * 0.78515625) - y * 2.4187564849853515625e-4) - y * 3.77489497744594108e-8
    zz = z * z
    s = ((-1.9515295891e-4 * zz + 8.3321608736e-3) * zz - 1.6666654611e-1) * zz * z + z
    c = (
        ((2.443315711809948e-5 * zz - 1.388731625493765e-3) * zz + 4.166664568298827e-2) * (zz * zz)
        - 0.5 * zz
        + 1.0
    )
    q = j & 7  # 0, 2, 4 or 6: the quarter turn
    swap = (q == 2) | (q == 6)
    sin = jnp.where(swap, c, s) * jnp.where(q >= 4, -1.0, 1.0)
    cos = jnp.where(swap, s, c) * jnp.where((q == 2) | (q == 4), -1.0, 1.0)
    return jnp.where(x < 0.0, -sin, sin), cos


def atan(x: jax.Array) -> jax.Array:
    """``arctan x`` elementwise, float32, within about 2e-7 rad."""
    if not enabled("trig"):
        return jnp.arctan(jnp.asarray(x, jnp.float32))
    x = jnp.asarray(x, jnp.float32)
    ax = jnp.abs(x)
    big = ax > 2.414213562373095  # tan(3 pi / 8)
    mid = ax > 0.4142135623730950  # tan(pi / 8)
    r = jnp.where(big, -1.0 / jnp.where(big, ax, 1.0), jnp.where(mid, (ax - 1.0) / (ax + 1.0), ax))
    base = jnp.where(big, 0.5 * _PI, jnp.where(mid, 0.25 * _PI, 0.0))
    z = r * r
    y = base + (
        (((8.05374449538e-2 * z - 1.38776856032e-1) * z + 1.99777106478e-1) * z - 3.33329491539e-1)
        * z
        * r
        + r
    )
    return jnp.where(x < 0.0, -y, y)


def atan2(y: jax.Array, x: jax.Array) -> jax.Array:
    """``arctan2(y, x)`` elementwise for finite float32 inputs (0 at the origin)."""
    if not enabled("trig"):
        return jnp.arctan2(jnp.asarray(y, jnp.float32), jnp.asarray(x, jnp.float32))
    y = jnp.asarray(y, jnp.float32)
    x = jnp.asarray(x, jnp.float32)
    zero = (x == 0.0) & (y == 0.0)
    a = atan(y / jnp.where(zero, 1.0, x))
    a = jnp.where(x < 0.0, a + jnp.where(y < 0.0, -_PI, _PI), a)
    return jnp.where(zero, 0.0, a)


# ----------------------------------------------------------------------- fast random draws
# ``jax.random`` lowers the Threefry-2x32 hash on CPU as a rolled 5-iteration loop, one loop per
# call, which made random draws a large part of a batched reset. These three give bit for bit
# the draws of ``jax.random.split`` / ``uniform`` / ``randint`` for threefry keys in JAX's
# default partitionable mode (the same hash and counters, unrolled so that XLA fuses each call
# into one vectorised loop). For any other key implementation or mode they call
# ``jax.random``. They take one key (``vmap`` for batches), as ``jax.random`` does.

_U32 = jnp.uint32


def _threefry_words(key: jax.Array):
    """The two uint32 key words of a threefry key, or None to fall back on ``jax.random``."""
    if not enabled("rng"):
        return None
    if not jax.config.jax_threefry_partitionable:
        return None
    if jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key):
        if str(jax.random.key_impl(key)) != "threefry2x32":
            return None
        data = jax.random.key_data(key)
    elif (
        key.dtype == jnp.uint32
        and key.shape == (2,)
        and (str(jax.config.jax_default_prng_impl) == "threefry2x32")
    ):
        data = key  # a raw jax.random.PRNGKey
    else:
        return None
    return data[0], data[1]


@jax.jit
def _threefry2x32(k1, k2, x1, x2):
    """The Threefry-2x32 hash (20 rounds), unrolled; as ``jax.random``'s implementation.

    Jitted so that it is traced once per counter shape, not at every call: its ~110 operations
    become one call in the caller's program (which XLA inlines, so the compiled code is the
    same), which makes tracing the environment's step about a third cheaper.
    """

    def rotl(x, d):
        return (x << _U32(d)) | (x >> _U32(32 - d))

    ks = (k1, k2, k1 ^ k2 ^ _U32(0x1BD11BDA))
    rotations = ((13, 15, 26, 6), (17, 29, 16, 24))
    x0, x1 = x1 + ks[0], x2 + ks[1]
    for i in range(5):
        for r in rotations[i % 2]:
            x0 = x0 + x1
            x1 = x0 ^ rotl(x1, r)
        x0 = x0 + ks[(i + 1) % 3]
        x1 = x1 + ks[(i + 2) % 3] + _U32(i + 1)
    return x0, x1


def _hash_counters(words, n: int):
    """Threefry of the counters 0..n-1 under the key ``words``, as two ``(n,)`` uint32."""
    c = jnp.arange(n, dtype=_U32)
    return _threefry2x32(words[0], words[1], jnp.zeros_like(c), c)


def _bits32(words, shape: tuple[int, ...]) -> jax.Array:
    size = 1
    for d in shape:
        size *= d
    b1, b2 = _hash_counters(words, size)
    return (b1 ^ b2).reshape(shape)


def rng_split(key: jax.Array, num: int = 2) -> jax.Array:
    """``jax.random.split(key, num)`` for one key (``num`` an int)."""
    words = _threefry_words(key)
    if words is None:
        return jax.random.split(key, num)
    return _split_fast(key, num)


def _split_fast(key: jax.Array, num: int = 2) -> jax.Array:
    words = _threefry_words(key)
    b1, b2 = materialise(_hash_counters(words, num))
    data = jnp.stack([b1, b2], axis=-1)
    if jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key):
        return jax.random.wrap_key_data(data, impl=jax.random.key_impl(key))
    return data


def rng_uniform(key: jax.Array, shape: tuple[int, ...] = (), minval=0.0, maxval=1.0) -> jax.Array:
    """``jax.random.uniform(key, shape, jnp.float32, minval, maxval)``."""
    words = _threefry_words(key)
    if words is None:
        return jax.random.uniform(key, shape, jnp.float32, minval, maxval)
    minval = jnp.asarray(minval, jnp.float32)
    maxval = jnp.asarray(maxval, jnp.float32)
    bits = _bits32(words, tuple(shape))
    floats = jax.lax.bitcast_convert_type((bits >> _U32(9)) | _U32(0x3F800000), jnp.float32)
    out = jnp.maximum(minval, (floats - 1.0) * (maxval - minval) + minval)
    return materialise(out)


def rng_randint(key: jax.Array, shape: tuple[int, ...], minval, maxval) -> jax.Array:
    """``jax.random.randint(key, shape, minval, maxval)`` for int32 bounds."""
    words = _threefry_words(key)
    if words is None:
        return jax.random.randint(key, shape, minval, maxval)
    minval = jnp.asarray(minval, jnp.int32)
    maxval = jnp.asarray(maxval, jnp.int32)
    k1, k2 = _split_fast(key)
    hi_bits = _bits32(_threefry_words(k1), tuple(shape))
    lo_bits = _bits32(_threefry_words(k2), tuple(shape))
    span = jnp.where(maxval <= minval, _U32(1), (maxval - minval).astype(_U32))
    multiplier = jax.lax.rem(_U32(2**16), span)
    multiplier = jax.lax.rem(multiplier * multiplier, span)
    offset = jax.lax.rem(hi_bits, span) * multiplier + jax.lax.rem(lo_bits, span)
    return materialise(minval + jax.lax.rem(offset, span).astype(jnp.int32))

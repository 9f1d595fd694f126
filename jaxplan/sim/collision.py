"""Collision and off-road tests in the road's Frenet frame.

Bodies are oriented rectangles (vehicles) and discs (pedestrians) in the ``(s, l)`` plane, which
is treated as Cartesian locally (curvature is neglected over a body length). A heading ``yaw``
is relative to the road tangent, so a body's forward axis is ``(cos yaw, sin yaw)``. Station
differences on the ring are always taken with :func:`~jaxplan.sim.types.wrap_ds`. Touching
bodies (zero penetration) do not collide.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxplan.sim.types import Ego, EnvParams, Pedestrians, Vehicles

# ----------------------------------------------------------------------- vectorisable ring math
# XLA's CPU backend lowers a float ``rem`` (``jnp.mod``) to one scalar ``fmodf`` call per element,
# which is about 20x slower than the vectorised arithmetic around it (it was most of the cost of
# a decision). These two use ``floor`` instead; they are the simulator's hot-path versions of
# ``jnp.mod`` and :func:`jaxplan.sim.types.wrap_ds` and agree with them up to float rounding.


def ring_mod(s: jax.Array, ring_length: jax.Array) -> jax.Array:
    """``s`` modulo the ring, in ``[0, ring_length]`` (``jnp.mod`` without ``fmod``) [m]."""
    s = jnp.asarray(s, jnp.float32)
    r = s - ring_length * jnp.floor(s / ring_length)
    r = jnp.where(r >= ring_length, r - ring_length, r)
    return jnp.where(r < 0.0, r + ring_length, r)


def wrap_ds(ds: jax.Array, ring_length: jax.Array) -> jax.Array:
    """Signed station difference on the ring, in ``[-ring_length / 2, ring_length / 2]`` [m].

    :func:`jaxplan.sim.types.wrap_ds` without ``fmod``. A difference already in range is
    returned exactly.
    """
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


def _threefry2x32(k1, k2, x1, x2):
    """The Threefry-2x32 hash (20 rounds), unrolled; as ``jax.random``'s implementation."""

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
    k1, k2 = rng_split(key)
    hi_bits = _bits32(_threefry_words(k1), tuple(shape))
    lo_bits = _bits32(_threefry_words(k2), tuple(shape))
    span = jnp.where(maxval <= minval, _U32(1), (maxval - minval).astype(_U32))
    multiplier = jax.lax.rem(_U32(2**16), span)
    multiplier = jax.lax.rem(multiplier * multiplier, span)
    offset = jax.lax.rem(hi_bits, span) * multiplier + jax.lax.rem(lo_bits, span)
    return materialise(minval + jax.lax.rem(offset, span).astype(jnp.int32))


def _axes(yaw: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Forward and left unit axes of a body with heading ``yaw``, each ``(..., 2)``."""
    s, c = sin_cos(yaw)
    return jnp.stack([c, s], axis=-1), jnp.stack([-s, c], axis=-1)


def _dot(a: jax.Array, b: jax.Array) -> jax.Array:
    return jnp.sum(a * b, axis=-1)


def rectangles_overlap(
    c1: jax.Array,
    yaw1: jax.Array,
    half_len1: jax.Array,
    half_wid1: jax.Array,
    c2: jax.Array,
    yaw2: jax.Array,
    half_len2: jax.Array,
    half_wid2: jax.Array,
) -> jax.Array:
    """Separating-axis test of two oriented rectangles.

    The rectangles overlap iff on none of the four edge normals their projections are
    separated. Touching (projections meeting at a point) counts as no overlap.

    Args:
        c1: centre of rectangle 1, ``(..., 2)`` as (station, lateral) [m].
        yaw1: heading of rectangle 1 [rad], ``(...)``.
        half_len1: half length along its heading [m], ``(...)``.
        half_wid1: half width [m], ``(...)``.
        c2: centre of rectangle 2, ``(..., 2)`` [m].
        yaw2: heading of rectangle 2 [rad].
        half_len2: half length of rectangle 2 [m].
        half_wid2: half width of rectangle 2 [m].

    Returns:
        bool of the broadcast shape.
    """
    c1 = jnp.asarray(c1, jnp.float32)
    c2 = jnp.asarray(c2, jnp.float32)
    return _sat(
        c2[..., 0] - c1[..., 0],
        c2[..., 1] - c1[..., 1],
        yaw1,
        half_len1,
        half_wid1,
        yaw2,
        half_len2,
        half_wid2,
    )


def _sat(dx, dy, yaw1, hl1, hw1, yaw2, hl2, hw2) -> jax.Array:
    """The separating-axis test on scalar components (no trailing (2,) axes: this is the hot
    path, and XLA's CPU backend vectorises plain elementwise arithmetic far better)."""
    yaw1 = jnp.asarray(yaw1, jnp.float32)
    yaw2 = jnp.asarray(yaw2, jnp.float32)
    s1, c1 = sin_cos(yaw1)
    s2, c2 = sin_cos(yaw2)
    # |cos| and |sin| of the relative heading: the projections of one body's axes on the other's.
    cr = jnp.abs(c1 * c2 + s1 * s2)
    sr = jnp.abs(s1 * c2 - c1 * s2)
    # Centre offset in body 1's frame and in body 2's frame.
    x1, y1 = jnp.abs(dx * c1 + dy * s1), jnp.abs(-dx * s1 + dy * c1)
    x2, y2 = jnp.abs(dx * c2 + dy * s2), jnp.abs(-dx * s2 + dy * c2)
    sep = (x1 >= hl1 + hl2 * cr + hw2 * sr) | (y1 >= hw1 + hl2 * sr + hw2 * cr)
    sep = sep | (x2 >= hl2 + hl1 * cr + hw1 * sr) | (y2 >= hw2 + hl1 * sr + hw1 * cr)
    return ~sep


def disc_rectangle_overlap(
    p: jax.Array,
    radius: jax.Array,
    c: jax.Array,
    yaw: jax.Array,
    half_len: jax.Array,
    half_wid: jax.Array,
) -> jax.Array:
    """Disc versus oriented rectangle: the closest rectangle point is nearer than ``radius``.

    Args:
        p: disc centre, ``(..., 2)`` (station, lateral) [m].
        radius: disc radius [m], ``(...)``.
        c: rectangle centre, ``(..., 2)`` [m].
        yaw: rectangle heading [rad], ``(...)``.
        half_len: rectangle half length [m].
        half_wid: rectangle half width [m].

    Returns:
        bool of the broadcast shape (touching is no overlap).
    """
    f, s = _axes(jnp.asarray(yaw, jnp.float32))
    d = jnp.asarray(p, jnp.float32) - jnp.asarray(c, jnp.float32)
    x, y = _dot(d, f), _dot(d, s)  # disc centre in the rectangle frame
    dx = x - jnp.clip(x, -half_len, half_len)
    dy = y - jnp.clip(y, -half_wid, half_wid)
    return dx**2 + dy**2 < jnp.asarray(radius, jnp.float32) ** 2


def ego_collision(
    ego: Ego, others: Vehicles, peds: Pedestrians, params: EnvParams
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Whether the ego's body overlaps any active vehicle or pedestrian.

    The ego sits at station 0; every other body at its station difference to the ego wrapped
    with ``wrap_ds``, so contacts across the ring seam are found.

    Args:
        ego: the ego (scalars); size ``params.ego_length`` x ``2 params.ego_half_width``.
        others: other vehicles, shapes ``(N,)``.
        peds: pedestrians, shapes ``(M,)``.
        params: ``ring_length``, ``ego_length``, ``ego_half_width`` are used.

    Returns:
        ``(any, with_vehicle, with_ped)``: scalar bool, ``(N,)`` bool, ``(M,)`` bool.
    """
    ring = params.ring_length
    ds_v = wrap_ds(others.s - ego.s, ring)
    with_vehicle = others.active & _sat(
        ds_v,
        others.l - ego.l,
        ego.yaw,
        0.5 * params.ego_length,
        params.ego_half_width,
        others.yaw,
        0.5 * others.length,
        others.half_width,
    )
    # Pedestrian disc in the ego's frame: distance to the closest point of the ego's rectangle.
    s, c = sin_cos(ego.yaw)
    dx, dy = wrap_ds(peds.s - ego.s, ring), peds.l - ego.l
    x, y = dx * c + dy * s, -dx * s + dy * c
    hl, hw = 0.5 * params.ego_length, params.ego_half_width
    ex, ey = x - jnp.clip(x, -hl, hl), y - jnp.clip(y, -hw, hw)
    with_ped = peds.active & (ex**2 + ey**2 < peds.radius**2)
    return jnp.any(with_vehicle) | jnp.any(with_ped), with_vehicle, with_ped


def off_road(
    l: jax.Array, yaw: jax.Array, length: jax.Array, half_width: jax.Array, params: EnvParams
) -> jax.Array:
    """Whether any body corner lies beyond the outer lane edges.

    The road spans ``|l| <= num_lanes L / 2 + offroad_margin``; the corners of a body at ``l``
    reach ``l +- (length / 2 |sin yaw| + half_width |cos yaw|)``. A corner exactly on the edge
    is still on the road.

    Args:
        l: lateral offset of the CG [m], ``(...)``.
        yaw: heading relative to the road [rad], broadcasts.
        length: body length [m], broadcasts.
        half_width: half body width [m], broadcasts.
        params: ``num_lanes``, ``lane_width``, ``offroad_margin`` are used.

    Returns:
        bool of the broadcast shape.
    """
    edge = 0.5 * params.num_lanes * params.lane_width + params.offroad_margin
    sin, cos = sin_cos(yaw)
    reach = 0.5 * length * jnp.abs(sin) + half_width * jnp.abs(cos)
    return jnp.abs(jnp.asarray(l, jnp.float32)) + reach > edge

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

from jaxplan.sim.fastmath import sin_cos, wrap_ds
from jaxplan.sim.types import Ego, EnvParams, Pedestrians, Vehicles

STANDING = 0.1  # an ego slower than this stands: a walker that touches it walked into it [m/s]

# Kinds of the first collision of a decision (info["collision_kind"]); see collision_kind().
COLLISION_KINDS = ("none", "front", "rear", "side", "pedestrian", "parked", "offroad")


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
    s1, c1 = sin_cos(jnp.asarray(yaw1, jnp.float32))
    s2, c2 = sin_cos(jnp.asarray(yaw2, jnp.float32))
    return sat_trig(dx, dy, (s1, c1), hl1, hw1, (s2, c2), hl2, hw2)


def sat_trig(dx, dy, trig1, hl1, hw1, trig2, hl2, hw2) -> jax.Array:
    """:func:`_sat` with each body's heading given as ``(sin yaw, cos yaw)``.

    For callers that test many pairs of the same bodies (the rule-based planner's candidates
    against every other vehicle): they compute, and store, each heading's sine and cosine once,
    where XLA's CPU fusion would otherwise recompute them in every pair.
    """
    s1, c1 = trig1
    s2, c2 = trig2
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
    ego: Ego,
    others: Vehicles,
    peds: Pedestrians,
    params: EnvParams,
    trig: tuple[tuple[jax.Array, jax.Array], tuple[jax.Array, jax.Array]] | None = None,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Whether the ego's body overlaps any active vehicle or pedestrian.

    The ego sits at station 0; every other body at its station difference to the ego wrapped
    with ``wrap_ds``, so contacts across the ring seam are found.

    Args:
        ego: the ego (scalars); size ``params.ego_length`` x ``2 params.ego_half_width``.
        others: other vehicles, shapes ``(N,)``.
        peds: pedestrians, shapes ``(M,)``.
        params: ``ring_length``, ``ego_length``, ``ego_half_width`` are used.
        trig: ``((sin, cos) of ego.yaw, (sin, cos) of others.yaw)`` if the caller has them
            (:func:`sat_trig`); None computes them here.

    Returns:
        ``(any, with_vehicle, with_ped)``: scalar bool, ``(N,)`` bool, ``(M,)`` bool.
    """
    ring = params.ring_length
    if trig is None:
        trig = (
            sin_cos(jnp.asarray(ego.yaw, jnp.float32)),
            sin_cos(jnp.asarray(others.yaw, jnp.float32)),
        )
    ds_v = wrap_ds(others.s - ego.s, ring)
    with_vehicle = others.active & sat_trig(
        ds_v,
        others.l - ego.l,
        trig[0],
        0.5 * params.ego_length,
        params.ego_half_width,
        trig[1],
        0.5 * others.length,
        others.half_width,
    )
    # Pedestrian disc in the ego's frame: distance to the closest point of the ego's rectangle.
    s, c = trig[0]
    dx, dy = wrap_ds(peds.s - ego.s, ring), peds.l - ego.l
    x, y = dx * c + dy * s, -dx * s + dy * c
    hl, hw = 0.5 * params.ego_length, params.ego_half_width
    ex, ey = x - jnp.clip(x, -hl, hl), y - jnp.clip(y, -hw, hw)
    with_ped = peds.active & (ex**2 + ey**2 < peds.radius**2)
    return jnp.any(with_vehicle) | jnp.any(with_ped), with_vehicle, with_ped


def walker_contact(
    s: jax.Array,
    l: jax.Array,
    yaw: jax.Array,
    peds_s: jax.Array,
    peds_l: jax.Array,
    peds: Pedestrians,
    params: EnvParams,
) -> jax.Array:
    """Whether an ego body at ``(s, l, yaw)`` touches any active pedestrian disc at
    ``(peds_s, peds_l)``, as :func:`ego_collision` decides a pedestrian contact.

    Args:
        s, l, yaw: ego poses, any shape ``(...)`` [m, m, rad].
        peds_s, peds_l: the pedestrians' centres, ``(..., M)`` (broadcast against the poses
            with a trailing pedestrian axis) [m].
        peds: the pedestrians (``radius``, ``active``: ``(M,)``).
        params: ``ring_length``, ``ego_length``, ``ego_half_width`` are used.

    Returns:
        ``(...)`` bool.
    """
    sin, cos = sin_cos(jnp.asarray(yaw, jnp.float32)[..., None])
    dx = wrap_ds(peds_s - jnp.asarray(s)[..., None], params.ring_length)
    dy = peds_l - jnp.asarray(l)[..., None]
    x, y = dx * cos + dy * sin, -dx * sin + dy * cos
    hl, hw = 0.5 * params.ego_length, params.ego_half_width
    ex, ey = x - jnp.clip(x, -hl, hl), y - jnp.clip(y, -hw, hw)
    return jnp.any(peds.active & (ex**2 + ey**2 < peds.radius**2), axis=-1)


def off_road(
    l: jax.Array,
    yaw: jax.Array,
    length: jax.Array,
    half_width: jax.Array,
    params: EnvParams,
    trig: tuple[jax.Array, jax.Array] | None = None,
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
        trig: ``(sin yaw, cos yaw)`` if the caller has them already (None: computed here).

    Returns:
        bool of the broadcast shape.
    """
    edge = 0.5 * params.num_lanes * params.lane_width + params.offroad_margin
    sin, cos = sin_cos(yaw) if trig is None else trig
    reach = 0.5 * length * jnp.abs(sin) + half_width * jnp.abs(cos)
    return jnp.abs(jnp.asarray(l, jnp.float32)) + reach > edge


def collision_kind(
    ego: Ego,
    others: Vehicles,
    with_v: jax.Array,
    with_p: jax.Array,
    out: jax.Array,
    params: EnvParams,
) -> tuple[jax.Array, jax.Array]:
    """Kind of a contact (index into :data:`COLLISION_KINDS`) and whether the ego caused it.

    A pedestrian, then a parked car, then the first moving vehicle touched, then leaving the
    road. A pedestrian contact is the ego's fault unless the ego stands (speed below
    :data:`STANDING`: the walker walked into it); a parked car's always. With a moving
    vehicle the contact is *front* (the ego runs into it: ego at fault) or *rear* (it runs
    into the ego) when the bodies overlap less along the road than across it (axis-aligned
    penetration depths), else *side*, caused by whichever moves towards the other faster
    across the road.
    """
    k = jnp.argmax(with_v)
    ds = wrap_ds(others.s[k] - ego.s, params.ring_length)
    dl = others.l[k] - ego.l
    pen_s = 0.5 * (params.ego_length + others.length[k]) - jnp.abs(ds)
    pen_l = params.ego_half_width + others.half_width[k] - jnp.abs(dl)
    towards = jnp.where(dl >= 0.0, 1.0, -1.0)
    ego_lat = ego.v * sin_cos(ego.yaw)[0] * towards
    other_lat = -others.v[k] * sin_cos(others.yaw[k])[0] * towards
    longitudinal = pen_s <= pen_l
    kind_v = jnp.where(longitudinal, jnp.where(ds > 0.0, 1, 2), 3)
    fault_v = jnp.where(longitudinal, ds > 0.0, ego_lat >= other_lat)
    any_v = jnp.any(with_v)
    parked = any_v & others.parked[k]
    ped = jnp.any(with_p)
    kind = jnp.where(
        ped, 4, jnp.where(parked, 5, jnp.where(any_v, kind_v, jnp.where(out, 6, 0)))
    ).astype(jnp.int32)
    fault = jnp.where(
        ped, ego.v >= STANDING, jnp.where(parked, True, jnp.where(any_v, fault_v, out))
    )
    return kind, fault

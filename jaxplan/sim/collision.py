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

from jaxplan.sim.types import Ego, EnvParams, Pedestrians, Vehicles, wrap_ds


def _axes(yaw: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Forward and left unit axes of a body with heading ``yaw``, each ``(..., 2)``."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack([c, s], axis=-1), jnp.stack([-s, c], axis=-1)


def _dot(a: jax.Array, b: jax.Array) -> jax.Array:
    return jnp.sum(a * b, axis=-1)


def rectangles_overlap(
    c1: jax.Array, yaw1: jax.Array, half_len1: jax.Array, half_wid1: jax.Array,
    c2: jax.Array, yaw2: jax.Array, half_len2: jax.Array, half_wid2: jax.Array,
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
    f1, s1 = _axes(jnp.asarray(yaw1, jnp.float32))
    f2, s2 = _axes(jnp.asarray(yaw2, jnp.float32))
    d = c2 - c1

    def radius(axis, f, s, hl, hw):
        return hl * jnp.abs(_dot(axis, f)) + hw * jnp.abs(_dot(axis, s))

    separated = jnp.zeros(jnp.broadcast_shapes(d.shape[:-1], f1.shape[:-1], f2.shape[:-1]), bool)
    for axis in (f1, s1, f2, s2):
        reach = radius(axis, f1, s1, half_len1, half_wid1) + radius(axis, f2, s2, half_len2,
                                                                    half_wid2)
        separated = separated | (jnp.abs(_dot(d, axis)) >= reach)
    return ~separated


def disc_rectangle_overlap(
    p: jax.Array, radius: jax.Array, c: jax.Array, yaw: jax.Array, half_len: jax.Array,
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
    ego_c = jnp.stack([jnp.zeros((), jnp.float32), jnp.asarray(ego.l, jnp.float32)])
    ring = params.ring_length
    veh_c = jnp.stack([wrap_ds(others.s - ego.s, ring), others.l], axis=-1)
    with_vehicle = others.active & rectangles_overlap(
        ego_c, ego.yaw, 0.5 * params.ego_length, params.ego_half_width,
        veh_c, others.yaw, 0.5 * others.length, others.half_width,
    )
    ped_c = jnp.stack([wrap_ds(peds.s - ego.s, ring), peds.l], axis=-1)
    with_ped = peds.active & disc_rectangle_overlap(
        ped_c, peds.radius, ego_c, ego.yaw, 0.5 * params.ego_length, params.ego_half_width
    )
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
    reach = 0.5 * length * jnp.abs(jnp.sin(yaw)) + half_width * jnp.abs(jnp.cos(yaw))
    return jnp.abs(jnp.asarray(l, jnp.float32)) + reach > edge

"""Tests of jaxplan.sim.collision against hand-worked geometry."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxplan.sim.collision import (
    disc_rectangle_overlap,
    ego_collision,
    off_road,
    rectangles_overlap,
)
from jaxplan.sim.fastmath import sin_cos
from jaxplan.sim.types import Ego, EnvParams, Pedestrians, Vehicles

F32 = jnp.float32
SQ2 = float(np.sqrt(2.0))


def test_axis_aligned_rectangles():
    # A: centre (0, 0), 4 x 2 (half 2, 1). B: 2 x 2 (half 1, 1) at various centres.
    c2 = jnp.array(
        [
            [2.9, 0.0],  # x-overlap 2 + 1 - 2.9 = 0.1 -> overlap
            [3.1, 0.0],  # gap 0.1 in x
            [3.0, 0.0],  # touching in x -> no overlap
            [0.0, 1.9],  # y-overlap 0.1
            [0.0, 2.0],  # touching in y
            [2.9, 2.1],  # overlaps in x but not in y
            [-2.5, -1.5],  # corner into corner: 0.5 in both
        ]
    )
    got = rectangles_overlap(jnp.zeros(2), 0.0, 2.0, 1.0, c2, 0.0, 1.0, 1.0)
    np.testing.assert_array_equal(got, [True, False, False, True, False, False, True])
    # Symmetric in the arguments.
    np.testing.assert_array_equal(
        rectangles_overlap(c2, 0.0, 1.0, 1.0, jnp.zeros(2), 0.0, 2.0, 1.0), got
    )


def test_rotated_rectangles():
    # A: axis aligned, half 2 x 1 at the origin. B: square of half side 1 turned by 45 degrees,
    # its corners sqrt(2) from its centre along the axes.
    q = jnp.pi / 4
    c2 = jnp.array(
        [
            [2.0 + SQ2 - 0.1, 0.0],  # B's left corner at x = 1.9 < 2 -> overlap
            [2.0 + SQ2 + 0.1, 0.0],  # left corner at x = 2.1 -> separate
            # Diagonal off A's corner (2, 1): along B's normal (1, 1)/sqrt 2 the corner is
            # (1.2 + 1.2) / sqrt 2 = 1.697 > 1 from B's centre -> separate, although the bounding
            # boxes overlap (B spans x in [1.786, 4.614], y in [0.786, 3.614]).
            [3.2, 2.2],
            # Nearer: (0.5 + 0.5) / sqrt 2 = 0.707 < 1 -> A's corner is inside B.
            [2.5, 1.5],
        ]
    )
    got = rectangles_overlap(jnp.zeros(2), 0.0, 2.0, 1.0, c2, q, 1.0, 1.0)
    np.testing.assert_array_equal(got, [True, False, False, True])
    # Both turned by 45 degrees: the same as both axis aligned, so it only depends on the
    # distance along the common heading: 2 + 1 vs 2.9 / 3.1.
    d = jnp.array([[2.9, 0.0], [3.1, 0.0]]) @ jnp.array(
        [[np.cos(0.7), np.sin(0.7)], [-np.sin(0.7), np.cos(0.7)]], F32
    )
    np.testing.assert_array_equal(
        rectangles_overlap(jnp.zeros(2), 0.7, 2.0, 1.0, d, 0.7, 1.0, 1.0), [True, False]
    )


def test_disc_rectangle():
    # Rectangle half 2 x 1 at (10, 0). Discs of radius 0.5.
    p = jnp.array(
        [
            [12.4, 0.0],  # 0.4 from the front edge -> overlap
            [12.6, 0.0],  # 0.6 -> no
            [12.3, 1.3],  # corner (12, 1): distance sqrt(0.09 + 0.09) = 0.424 < 0.5 -> overlap
            [12.4, 1.4],  # distance sqrt(0.32) = 0.566 > 0.5 -> no
            [10.0, 0.0],  # centre inside
        ]
    )
    got = disc_rectangle_overlap(p, 0.5, jnp.array([10.0, 0.0]), 0.0, 2.0, 1.0)
    np.testing.assert_array_equal(got, [True, False, True, False, True])
    # Rectangle turned by 90 degrees: its half length now runs along l.
    got = disc_rectangle_overlap(
        jnp.array([[10.0, 2.4], [11.4, 0.0]]), 0.5, jnp.array([10.0, 0.0]), jnp.pi / 2, 2.0, 1.0
    )
    np.testing.assert_array_equal(got, [True, True])
    got = disc_rectangle_overlap(
        jnp.array([[10.0, 2.6], [11.6, 0.0]]), 0.5, jnp.array([10.0, 0.0]), jnp.pi / 2, 2.0, 1.0
    )
    np.testing.assert_array_equal(got, [False, False])


def _ego(s, l, yaw=0.0):
    z = jnp.zeros((), F32)
    zi = jnp.zeros((), jnp.int32)
    return Ego(
        s=jnp.asarray(s, F32),
        l=jnp.asarray(l, F32),
        v=z,
        yaw=jnp.asarray(yaw, F32),
        a_tau=z,
        a_n=z,
        target_lane=zi,
        path_idx=zi,
        speed_idx=zi,
    )


def _vehicles(s, l, active):
    n = len(s)
    return Vehicles(
        s=jnp.asarray(s, F32),
        l=jnp.asarray(l, F32),
        v=jnp.zeros(n, F32),
        yaw=jnp.zeros(n, F32),
        v_des=jnp.zeros(n, F32),
        lane=jnp.zeros(n, jnp.int32),
        target_lane=jnp.zeros(n, jnp.int32),
        length=jnp.full(n, 4.5, F32),
        half_width=jnp.full(n, 0.95, F32),
        coop=jnp.zeros(n, F32),
        active=jnp.asarray(active),
        parked=jnp.zeros(n, bool),
    )


def _peds(s, l, active):
    m = len(s)
    return Pedestrians.free(
        s=jnp.asarray(s, F32),
        l=jnp.asarray(l, F32),
        vs=jnp.zeros(m, F32),
        vl=jnp.zeros(m, F32),
        l_lo=jnp.zeros(m, F32),
        l_hi=jnp.zeros(m, F32),
        radius=jnp.full(m, 0.3, F32),
        active=jnp.asarray(active),
    )


ego_collision_jit = jax.jit(ego_collision)


def test_ego_collision_across_seam():
    p = EnvParams(ring_length=400.0)  # ego 4.5 x 1.9
    ego = _ego(1.0, 0.0)
    # Car 0 at s = 399: 2 m behind across the seam, overlap (4.5 > 2). Car 1: same but inactive.
    # Car 2: 5 m ahead, 0.5 m apart (no). Car 3: beside, lateral 1.85 < 1.9 (yes).
    # Car 4: beside, lateral 1.95 (no).
    others = _vehicles(
        [399.0, 399.0, 5.5, 1.0, 1.0], [0.0, 0.0, 0.0, 1.85, -1.95], [True, False, True, True, True]
    )
    # Ped 0 2.4 m ahead of the ego's centre, radius 0.3: 0.15 from the nose (2.25) -> yes; ped 1
    # across the seam 2.4 m behind (s = 398.6) -> yes; ped 2 the same but inactive; ped 3 2.6 m
    # ahead, 0.35 from the nose -> no.
    peds = _peds([3.4, 398.6, 398.6, 3.6], [0.0, 0.0, 0.0, 0.0], [True, True, False, True])
    hit, with_veh, with_ped = ego_collision_jit(ego, others, peds, p)
    np.testing.assert_array_equal(with_veh, [True, False, False, True, False])
    np.testing.assert_array_equal(with_ped, [True, True, False, False])
    assert bool(hit)
    # Only the inactive / distant ones: no collision.
    others2 = others.replace(active=jnp.array([False, False, True, False, True]))
    peds2 = peds.replace(active=jnp.array([False, False, False, True]))
    hit, with_veh, with_ped = ego_collision_jit(ego, others2, peds2, p)
    assert not bool(hit) and not bool(jnp.any(with_veh)) and not bool(jnp.any(with_ped))
    # Only a pedestrian: `any` is set.
    hit, _, _ = ego_collision_jit(ego, others2, peds2.replace(active=jnp.array([True] * 4)), p)
    assert bool(hit)


def test_ego_collision_rotated_ego():
    # Ego turned by 90 degrees at s = 0: it now spans 2.25 m laterally; a car 3.5 m to the left
    # (half width 0.95) is reached: 2.25 + 0.95 = 3.2 < 3.5 -> no; at 3.1 -> yes.
    p = EnvParams()
    others = _vehicles([0.0, 0.0], [3.5, 3.1], [True, True])
    peds = _peds([100.0], [0.0], [True])
    _, with_veh, _ = ego_collision_jit(_ego(0.0, 0.0, jnp.pi / 2), others, peds, p)
    np.testing.assert_array_equal(with_veh, [False, True])
    # The rotated car 3.1 m to the left, with the headings' (sin, cos) given by the caller (the
    # rule-based planner's form): (1, 0) for the ego turned by 90 degrees, (0, 1) for the cars.
    trig = ((F32(1.0), F32(0.0)), (jnp.zeros(2, F32), jnp.ones(2, F32)))
    ego = _ego(0.0, 0.0, jnp.pi / 2)
    _, with_veh, _ = jax.jit(ego_collision)(ego, others, peds, p, trig)
    np.testing.assert_array_equal(with_veh, [False, True])


def test_ego_collision_with_given_headings_matches_computed_ones():
    """``ego_collision(..., trig)`` with the sines and cosines of the same headings gives
    exactly what it computes itself, over 2000 random ego / car / pedestrian placements."""
    rng = np.random.default_rng(11)
    n = 2000
    p = EnvParams(ring_length=300.0)
    ego_s, ego_l = rng.uniform(0, 300, n), rng.uniform(-4, 4, n)
    ego_yaw = rng.uniform(-0.8, 0.8, n)
    o_s = (ego_s[:, None] + rng.uniform(-8, 8, (n, 6))) % 300.0
    o_l, o_yaw = rng.uniform(-5, 5, (n, 6)), rng.uniform(-0.6, 0.6, (n, 6))
    p_s = (ego_s[:, None] + rng.uniform(-4, 4, (n, 2))) % 300.0
    p_l = rng.uniform(-3, 3, (n, 2))

    def both(es, el, ey, os_, ol, oy, ps, pl):
        ego = _ego(es, el, ey)
        others = _vehicles(os_, ol, [True] * 6).replace(yaw=oy)
        peds = _peds(ps, pl, [True, True])
        trig = (sin_cos(ey), sin_cos(oy))
        return ego_collision(ego, others, peds, p), ego_collision(ego, others, peds, p, trig)

    f32 = lambda a: jnp.asarray(a, F32)  # noqa: E731
    args = [f32(a) for a in (ego_s, ego_l, ego_yaw, o_s, o_l, o_yaw, p_s, p_l)]
    own, given = jax.jit(jax.vmap(both))(*args)
    hits = np.asarray(own[1])
    assert 0.05 < hits.mean() < 0.6  # the placements test both outcomes
    for a, b in zip(own, given, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_off_road():
    p = EnvParams(num_lanes=3, lane_width=3.5)  # edges at +-5.25
    # yaw 0, half width 0.95: corner at l + 0.95.
    l = jnp.array([4.2, 4.4, -4.2, -4.4, 4.3])
    np.testing.assert_array_equal(
        off_road(l, 0.0, 4.5, 0.95, p), [False, True, False, True, False]
    )  # 4.3 + 0.95 = 5.25 touches
    # yaw 0.2 at l = 4: 4 + 2.25 sin 0.2 + 0.95 cos 0.2 = 4 + 0.4470 + 0.9311 = 5.378 > 5.25.
    np.testing.assert_array_equal(
        off_road(jnp.array([4.0, 4.0]), jnp.array([0.2, 0.0]), 4.5, 0.95, p), [True, False]
    )
    # Negative yaw reaches as far; a margin of 0.2 m allows the overhang.
    assert bool(off_road(4.0, -0.2, 4.5, 0.95, p))
    assert not bool(off_road(4.0, 0.2, 4.5, 0.95, p.replace(offroad_margin=0.2)))
    # Two lanes: edges at +-3.5.
    np.testing.assert_array_equal(
        off_road(jnp.array([2.5, 2.6]), 0.0, 4.5, 0.95, p.replace(num_lanes=2)), [False, True]
    )

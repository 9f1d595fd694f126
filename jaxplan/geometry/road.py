"""Road centrelines and the Frenet <-> Cartesian maps (paper eq. 6, corrected).

A road is its centreline sampled at a uniform arc-length step ``ds``: position ``(x, y)``,
heading ``psi`` (unwrapped, so it can be interpolated linearly) and curvature ``kappa``.
Builders run on the host in numpy (a road is data); the maps are pure ``jax.numpy`` and
broadcast over any leading batch shape.

Eq. 6 as printed uses the vehicle yaw in the rotation and subtracts angles; the physically right
map (Fig. 2a) rotates the lateral offset by the road heading ``psi(s)`` and adds the Frenet yaw:
``x = x_c(s) - l sin(psi)``, ``y = y_c(s) + l cos(psi)``, ``heading = psi(s) + phi``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

__all__ = [
    "cartesian_to_frenet",
    "centreline",
    "frenet_to_cartesian",
    "from_curvature",
    "Road",
    "s_curve",
    "straight",
    "turn",
]


@struct.dataclass
class Road:
    """A centreline sampled every ``ds`` metres from station 0. Arrays have shape ``(n,)``."""

    x: jax.Array  # (n,) centreline x [m]
    y: jax.Array  # (n,) centreline y [m]
    psi: jax.Array  # (n,) centreline heading, unwrapped [rad]
    kappa: jax.Array  # (n,) centreline curvature, + turning left [1/m]
    ds: jax.Array  # () sample spacing [m]

    @property
    def length(self) -> jax.Array:
        """Arc length covered by the samples [m]."""
        return self.ds * (self.x.shape[-1] - 1)


def from_curvature(
    kappa: np.ndarray, ds: float, x0=0.0, y0=0.0, psi0=0.0, kappa_mid: np.ndarray | None = None
) -> Road:
    """Integrates a sampled curvature profile into a centreline (exact arcs between samples).

    Args:
        kappa: (n,) curvature at stations ``0, ds, ..., (n-1) ds`` [1/m].
        ds: sample spacing [m].
        x0, y0, psi0: start pose [m, m, rad].
        kappa_mid: (n-1,) mean curvature of each interval; defaults to the mean of its ends
            (give it for a profile with steps, so that a step on a sample boundary is exact).
    """
    kappa = np.asarray(kappa, dtype=np.float64)
    k_mid = 0.5 * (kappa[1:] + kappa[:-1]) if kappa_mid is None else np.asarray(kappa_mid)
    psi = psi0 + np.concatenate([[0.0], np.cumsum(k_mid * ds)])
    # Chord of a circular arc of length ds and heading change dpsi: length ds * sinc(dpsi / 2),
    # direction the mean heading.
    dpsi = psi[1:] - psi[:-1]
    chord = ds * np.sinc(dpsi / (2 * np.pi))
    mean = 0.5 * (psi[1:] + psi[:-1])
    x = x0 + np.concatenate([[0.0], np.cumsum(chord * np.cos(mean))])
    y = y0 + np.concatenate([[0.0], np.cumsum(chord * np.sin(mean))])
    f32 = lambda a: jnp.asarray(a, dtype=jnp.float32)  # noqa: E731
    return Road(x=f32(x), y=f32(y), psi=f32(psi), kappa=f32(kappa), ds=f32(ds))


def straight(length: float = 400.0, ds: float = 0.5, heading: float = 0.0) -> Road:
    """A straight road of ``length`` metres along ``heading``."""
    n = int(round(length / ds)) + 1
    return from_curvature(np.zeros(n), ds, psi0=heading)


def _blend(s: np.ndarray, a: float, b: float) -> np.ndarray:
    """Smooth 0 -> 1 step between stations a and b (raised cosine), so curvature is continuous."""
    u = np.clip((s - a) / max(b - a, 1e-9), 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * u)


def s_curve(
    lead_in: float = 40.0,
    radius: float = 40.0,
    arc: float = 60.0,
    lead_out: float = 200.0,
    transition: float = 15.0,
    ds: float = 0.5,
) -> Road:
    """An S-shaped road: straight, a left arc, a right arc of the same radius, straight.

    Curvature ramps between the pieces over ``transition`` metres (a raised-cosine blend, a
    smooth stand-in for clothoids), so the heading and curvature are continuous.

    Args:
        lead_in: straight length before the first arc [m].
        radius: radius of both arcs [m].
        arc: length of each arc at full curvature [m].
        lead_out: straight length after the second arc [m].
        transition: length of each curvature ramp [m].
    """
    k = 1.0 / radius
    b1 = lead_in
    b2 = b1 + transition + arc
    b3 = b2 + 2 * transition + arc
    total = b3 + transition + lead_out
    s = np.arange(0.0, total + 0.5 * ds, ds)
    kappa = k * _blend(s, b1, b1 + transition)
    kappa -= 2 * k * _blend(s, b2, b2 + 2 * transition)
    kappa += k * _blend(s, b3, b3 + transition)
    return from_curvature(kappa, ds)


def turn(
    lead_in: float = 30.0,
    radius: float = 15.0,
    lead_out: float = 60.0,
    left: bool = True,
    ds: float = 0.25,
) -> Road:
    """A 90-degree turn at an intersection: straight, a quarter circle, straight.

    The sample spacing is adjusted (to at most ``ds``) so that the arc starts and ends on samples.
    """
    arc = 0.5 * np.pi * radius
    ds = arc / np.ceil(arc / ds)
    n_in, n_arc = int(round(lead_in / ds)), int(round(arc / ds))
    n = n_in + n_arc + int(round(lead_out / ds)) + 1
    sign = 1.0 if left else -1.0
    idx = np.arange(n)
    kappa = np.where((idx >= n_in) & (idx <= n_in + n_arc), sign / radius, 0.0)
    mid = np.arange(n - 1)
    kappa_mid = np.where((mid >= n_in) & (mid < n_in + n_arc), sign / radius, 0.0)
    return from_curvature(kappa, ds, kappa_mid=kappa_mid)


def _interp(road: Road, s: jax.Array):
    """Index and fraction of station ``s`` in the samples (clamped to the road's ends)."""
    n = road.x.shape[-1]
    u = jnp.clip(s / road.ds, 0.0, n - 1.0)
    i0 = jnp.clip(jnp.floor(u).astype(jnp.int32), 0, n - 2)
    return i0, u - i0


def centreline(road: Road, s: jax.Array):
    """Pose of the centreline at station ``s``.

    Args:
        s: (...) stations [m]; clamped to [0, road.length].

    Returns:
        x, y [m], psi [rad], kappa [1/m], each of shape ``s.shape``.
    """
    i0, f = _interp(road, s)
    # Exact arc between samples: heading varies linearly; position from the chord of the
    # partial arc (second-order accurate and matching from_curvature at the samples).
    psi0 = road.psi[i0]
    dpsi = (road.psi[i0 + 1] - psi0) * f
    seg = road.ds * f
    chord = seg * jnp.sinc(dpsi / (2 * jnp.pi))
    mean = psi0 + 0.5 * dpsi
    x = road.x[i0] + chord * jnp.cos(mean)
    y = road.y[i0] + chord * jnp.sin(mean)
    psi = psi0 + dpsi
    kappa = road.kappa[i0] * (1 - f) + road.kappa[i0 + 1] * f
    return x, y, psi, kappa


def frenet_to_cartesian(road: Road, s: jax.Array, l: jax.Array, phi: jax.Array | None = None):
    """Eq. 6 (corrected): road-frame pose -> global pose, the one Frenet-to-global map.

    Beyond an end of the road (``s < 0`` or ``s > road.length``) a point moves on along that
    end's tangent (the figures draw a body a little before the start or past the end).
    Host-side callers (the figures) jit it once and take ``np.asarray`` of the result.

    Args:
        s: (...) station [m].
        l: (...) lateral offset, + left of the centreline [m].
        phi: (...) yaw relative to the road tangent [rad], optional.

    Returns:
        x, y [m] and the global heading ``psi(s) + phi`` [rad] (``psi(s)`` if ``phi`` is None),
        each of the broadcast shape of ``s`` and ``l``.
    """
    s = jnp.asarray(s, jnp.float32)
    s_in = jnp.clip(s, 0.0, road.length)
    extra = s - s_in
    xc, yc, psi, _ = centreline(road, s_in)
    x = xc + extra * jnp.cos(psi) - l * jnp.sin(psi)
    y = yc + extra * jnp.sin(psi) + l * jnp.cos(psi)
    heading = psi if phi is None else psi + phi
    return x, y, heading


def cartesian_to_frenet(road: Road, x: jax.Array, y: jax.Array, iters: int = 3):
    """Projects global points onto the centreline: (x, y) -> (s, l).

    Finds the nearest sample (a search over all samples: host-side and evaluation use, not the
    hot path), then refines the foot point with ``iters`` Newton steps on the tangent condition
    ``(p - c(s)) . t(s) = 0``. Exact for ``|l| < 1 / |kappa|``.

    Args:
        x, y: (...) global coordinates [m].

    Returns:
        s [m] and l [m], each of shape ``x.shape``.
    """
    x = jnp.asarray(x, jnp.float32)
    y = jnp.asarray(y, jnp.float32)
    d2 = (x[..., None] - road.x) ** 2 + (y[..., None] - road.y) ** 2
    s = jnp.argmin(d2, axis=-1).astype(jnp.float32) * road.ds
    for _ in range(iters):
        xc, yc, psi, kappa = centreline(road, s)
        dx, dy = x - xc, y - yc
        along = dx * jnp.cos(psi) + dy * jnp.sin(psi)
        across = -dx * jnp.sin(psi) + dy * jnp.cos(psi)
        # d/ds of the tangent condition is -(1 - kappa * across).
        s = jnp.clip(s + along / jnp.maximum(1.0 - kappa * across, 0.1), 0.0, road.length)
    xc, yc, psi, _ = centreline(road, s)
    l = -(x - xc) * jnp.sin(psi) + (y - yc) * jnp.cos(psi)
    return s, l

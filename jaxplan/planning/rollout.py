"""The kinematic model of eq. 1 and the global-frame view of a trajectory (eq. 6).

Eq. 1 advances the road-frame state by one planning period ``T`` under a tangential and normal
acceleration held over the period:

    [s, l]_{k+1} = [s, l]_k + T v_k [cos phi_k, sin phi_k] + T^2 / 2 R(phi_k) [a_tau_k, a_n_k],
    v_{k+1} = v_k + T a_tau_k,   phi_{k+1} = phi_k + kappa_k (v_k T + a_tau_k T^2 / 2),

where ``kappa_k = a_n_k / v_k^2`` (``a_n = C v^2``, eq. 2) is the curvature held over the period,
so the yaw turns by curvature times distance travelled (well defined at standstill).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxplan.planning.candidates import Trajectories

__all__ = ["control_sequence", "kinematic_rollout"]


def control_sequence(traj: Trajectories, dt: float) -> tuple[jax.Array, jax.Array]:
    """The acceleration sequence ``A_ij(t)`` of eqs. 2 and 11 that reproduces ``traj`` under eq. 1.

    Eq. 1 holds each acceleration over a period. Holding the *sampled* ``a_tau(t_k)`` drifts by
    ``T^2 / 2`` times the jerk in speed every step; holding the period's mean, ``(v_{k+1} - v_k)
    / T``, reproduces the speed samples exactly. Likewise the held curvature is the period's mean,
    the yaw change over the distance travelled, and ``a_n = kappa v_k^2`` (eq. 2). What is left is
    the ``O(T^2)`` per-step position error of eq. 1's constant-yaw-rate, constant-acceleration
    step, which the tracking test bounds.

    Returns:
        a_tau, a_n: (..., N_p) accelerations held over each period [m/s^2].
    """
    v0, v1 = traj.v[..., :-1], traj.v[..., 1:]
    a_tau = (v1 - v0) / dt
    dist = 0.5 * (v0 + v1) * dt
    dyaw = traj.yaw[..., 1:] - traj.yaw[..., :-1]
    kappa_mid = 0.5 * (traj.kappa[..., 1:] + traj.kappa[..., :-1])
    kappa = jnp.where(dist > 1e-4, dyaw / jnp.maximum(dist, 1e-4), kappa_mid)
    return a_tau, kappa * v0**2


def kinematic_rollout(
    s0: jax.Array,
    l0: jax.Array,
    v0: jax.Array,
    yaw0: jax.Array,
    a_tau: jax.Array,
    a_n: jax.Array,
    dt: float,
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Integrates eq. 1 over the acceleration sequence with a ``lax.scan`` over time.

    Args:
        s0, l0, v0, yaw0: (...) initial road-frame state [m, m, m/s, rad].
        a_tau, a_n: (..., N) accelerations held over each period [m/s^2].
        dt: planning period T [s].

    Returns:
        s, l, v, yaw: (..., N + 1) states at the period boundaries, starting with the initial one.
    """

    def step(carry, acc):
        s, l, v, phi = carry
        at, an = acc
        c, sn = jnp.cos(phi), jnp.sin(phi)
        kappa = jnp.where(v > 1e-3, an / jnp.maximum(v, 1e-3) ** 2, 0.0)
        dist = v * dt + 0.5 * at * dt**2
        s_new = s + dt * v * c + 0.5 * dt**2 * (c * at - sn * an)
        l_new = l + dt * v * sn + 0.5 * dt**2 * (sn * at + c * an)
        v_new = jnp.maximum(v + dt * at, 0.0)
        phi_new = phi + kappa * dist
        new = (s_new, l_new, v_new, phi_new)
        return new, new

    init = tuple(jnp.asarray(x, jnp.float32) for x in jnp.broadcast_arrays(s0, l0, v0, yaw0))
    xs = (jnp.moveaxis(a_tau, -1, 0), jnp.moveaxis(a_n, -1, 0))
    _, out = jax.lax.scan(step, init, xs)
    return tuple(
        jnp.concatenate([x0[..., None], jnp.moveaxis(o, 0, -1)], axis=-1)
        for x0, o in zip(init, out, strict=True)
    )

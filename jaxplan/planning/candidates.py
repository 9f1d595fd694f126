"""Traversal trajectories (paper section 2): path candidates x speed candidates, coupled.

From the ego state ``(s_t, l_t, v_t, phi_t)`` in the road frame:

* eq. 3 (corrected): ``C_p`` end lateral offsets, ``linspace(l_min, l_max, C_p)`` between the
  outermost lane centres (the printed MATLAB range ``l_min : dl / C_p : l_max`` has C_p + 1
  points, and the road boundary itself would put the body off the road);
* eq. 4: for each, the quartic ``l(s)`` with ``l(s_t) = l_t``, ``l'(s_t) = tan(phi_t)``,
  ``l(s_end) = l_end``, ``l'(s_end) = 0``, ``l''(s_end) = 0``;
* eq. 5 (corrected): curvature ``l'' / (1 + l'^2)^(3/2)`` and ``a_n = C v^2``;
* eqs. 7-9: ``C_s`` end stations ``linspace(s_min, s_max, C_s)``, ``s_max = s_t + v T + a_e T^2/2``,
  ``s_min = s_t + max(v T + d_e T^2 / 2, v T / 2 + d_e T^2 / 12, v T / 4)`` (the last two terms
  apply below ``v = |d_e| T``, where eq. 8 would make the vehicle reverse: they stop it within
  the horizon with an initial deceleration of at most ``|d_e|``), and for each the quartic
  ``s(t)`` with ``s(t) = s_t``, ``ds/dt = v``, ``s(t+T) = s_end``, ``ds/dt(t+T) = v_end``,
  ``d2s/dt2(t+T) = 0``, where the end speed is "decided by the end station" as the
  uniform-acceleration one, ``v_end = max(2 (s_end - s_t) / T - v, 0)``. The speed is then
  monotone and never negative for every span >= ``v T / 4`` (docs/paper_notes.md, eq. 7);
* eq. 10: ``a_tau = dv/dt`` of the coupled trajectory (``= s''(t)`` when the path is straight);
* eq. 11: the ``C_p x C_s`` grid of couplings: trajectory ``(i, j)`` runs along path ``i`` with the
  station profile ``j``, and the path quartic of the pair ends at the speed candidate's end station.

Every function is written for one ego state and broadcasts over leading batch axes.
See docs/paper_notes.md for each departure from the printed equations.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from jaxplan.planning import quartic


@dataclasses.dataclass(frozen=True)
class CandidateSpec:
    """Static sizes of the candidate grid (they fix array shapes, so they are not traced)."""

    num_path: int = 3  # C_p [-]
    num_speed: int = 3  # C_s [-]
    horizon_steps: int = 20  # N_p [-]
    dt: float = 0.1  # T_p [s]

    def __post_init__(self):
        for name, low in (("num_path", 1), ("num_speed", 1), ("horizon_steps", 2)):
            value = getattr(self, name)
            if not isinstance(value, int) or value < low:
                raise ValueError(
                    f"CandidateSpec.{name}={value!r} is invalid: must be an int >= {low}"
                )
        if not self.dt > 0:
            raise ValueError(f"CandidateSpec.dt={self.dt!r} is invalid: must be > 0 seconds")

    @property
    def horizon(self) -> float:
        """Planning horizon T = N_p T_p [s]."""
        return self.horizon_steps * self.dt


@struct.dataclass
class Trajectories:
    """Sampled trajectories at the ``N_p + 1`` planning instants ``t_k = k T_p``.

    Shapes: ``(..., K)`` with ``K = N_p + 1``; for the full grid ``... = (batch..., C_p, C_s)``.
    """

    s: jax.Array  # (..., K) station [m]
    l: jax.Array  # (..., K) lateral offset [m]
    v: jax.Array  # (..., K) speed along the path [m/s], >= 0
    yaw: jax.Array  # (..., K) yaw relative to the road tangent, atan(dl/ds) [rad]
    s_dot: jax.Array  # (..., K) station rate ds/dt [m/s]
    a_tau: jax.Array  # (..., K) tangential acceleration dv/dt [m/s^2]
    a_n: jax.Array  # (..., K) normal acceleration C v^2 [m/s^2]
    kappa: jax.Array  # (..., K) path curvature in the road frame (eq. 5) [1/m]
    end_s: jax.Array  # (...) decided end station S_t (eq. 25) [m]
    end_l: jax.Array  # (...) decided end lateral offset L_t (eq. 25) [m]


def path_end_offsets(l_min: jax.Array, l_max: jax.Array, num_path: int) -> jax.Array:
    """Eq. 3 (corrected): ``C_p`` end lateral offsets, evenly from ``l_min`` to ``l_max``.

    Args:
        l_min, l_max: (...) lowest and highest admissible end offsets [m] (outer lane centres).
        num_path: C_p; with one candidate it ends midway between ``l_min`` and ``l_max``.

    Returns:
        (..., C_p) end offsets [m], ascending.
    """
    l_min = jnp.asarray(l_min, jnp.float32)[..., None]
    l_max = jnp.asarray(l_max, jnp.float32)[..., None]
    if num_path == 1:
        return 0.5 * (l_min + l_max)
    frac = jnp.linspace(0.0, 1.0, num_path, dtype=jnp.float32)
    return l_min + frac * (l_max - l_min)


def speed_end_spans(
    v0: jax.Array,
    yaw0: jax.Array,
    horizon: float,
    accel: jax.Array,
    decel: jax.Array,
    num_speed: int,
) -> jax.Array:
    """Eqs. 8-9 (corrected): ``C_s`` end-station spans ``s_end - s_t`` [m], ascending.

    Args:
        v0: (...) speed [m/s]; yaw0: (...) yaw [rad] (the station rate is ``v0 cos(yaw0)``).
        horizon: T [s]; accel: a_e > 0; decel: d_e < 0 [m/s^2].
        num_speed: C_s; with one candidate it is the uniform-motion span ``v T``.

    Returns:
        (..., C_s) spans [m]; the smallest is clamped so that the vehicle never reverses (see the
        module docstring).
    """
    vs = jnp.asarray(v0 * jnp.cos(yaw0), jnp.float32)[..., None]
    accel = jnp.asarray(accel, jnp.float32)[..., None]
    decel = jnp.asarray(decel, jnp.float32)[..., None]
    t = horizon
    s_max = vs * t + 0.5 * accel * t**2
    s_min = min_span(vs, t, decel)
    if num_speed == 1:
        return vs * t
    frac = jnp.linspace(0.0, 1.0, num_speed, dtype=jnp.float32)
    return s_min + frac * (s_max - s_min)


def min_span(vs: jax.Array, horizon: float, decel: jax.Array) -> jax.Array:
    """Smallest end-station span (eq. 8 with the low-speed clamp of the module docstring) [m]."""
    t = horizon
    return jnp.maximum(
        jnp.maximum(vs * t + 0.5 * decel * t**2, 0.5 * vs * t + decel * t**2 / 12.0), 0.25 * vs * t
    )


def couple(
    s0: jax.Array,
    l0: jax.Array,
    v0: jax.Array,
    yaw0: jax.Array,
    l_end: jax.Array,
    span: jax.Array,
    spec: CandidateSpec,
    min_path_length: jax.Array = 15.0,
) -> Trajectories:
    """One coupled trajectory per (end offset, end span) pair (eq. 11), sampled (eqs. 1-10).

    Args:
        s0, l0, v0, yaw0: ego station [m], offset [m], speed [m/s], yaw [rad]; all broadcast
            against ``l_end`` and ``span``.
        l_end: end lateral offset of the path [m].
        span: end-station span ``s_end - s_t`` [m], >= ``v0 cos(yaw0) T / 4``.
        spec: the static grid sizes.
        min_path_length: the path quartic spans at least this many metres of station, so a
            slow vehicle does not plan a lateral jump; it then covers only part of the path
            within the horizon and its end offset falls short of ``l_end`` [m].

    Returns:
        Trajectories of shape ``broadcast(...) + (N_p + 1,)``.
    """
    t_h = spec.horizon
    s0, l0, v0, yaw0, l_end, span = jnp.broadcast_arrays(
        *(jnp.asarray(a, jnp.float32) for a in (s0, l0, v0, yaw0, l_end, span))
    )
    vs = v0 * jnp.cos(yaw0)
    # Speed quartic in tau = t / T with q = s - s_t (eq. 7); its end speed follows the span.
    v_end = jnp.maximum(2.0 * span / t_h - vs, 0.0)
    sc = quartic.coeffs(0.0, vs * t_h, span, v_end * t_h)
    tau = jnp.arange(spec.horizon_steps + 1, dtype=jnp.float32) / spec.horizon_steps
    ex = lambda c: tuple(a[..., None] for a in c)  # noqa: E731 - broadcast over samples
    q, dq, ddq = quartic.evaluate(ex(sc), tau)
    s_dot = jnp.maximum(dq / t_h, 0.0)  # >= 0 exactly in theory; this drops float rounding
    s_ddot = ddq / t_h**2
    # Path quartic in sigma = (s - s_t) / S_path (eq. 4).
    s_path = jnp.maximum(span, jnp.asarray(min_path_length, jnp.float32))
    pc = quartic.coeffs(l0, s_path * jnp.tan(yaw0), l_end, 0.0)
    sigma = q / s_path[..., None]
    l, dl, ddl = quartic.evaluate(ex(pc), sigma)
    lp = dl / s_path[..., None]  # dl/ds
    lpp = ddl / s_path[..., None] ** 2  # d2l/ds2
    root = jnp.sqrt(1.0 + lp**2)
    v = s_dot * root
    kappa = lpp / root**3  # eq. 5 with the (1 + l'^2)^(3/2) denominator
    a_tau = s_ddot * root + s_dot**2 * lp * lpp / root
    end_l, _, _ = quartic.evaluate(pc, span / s_path)
    return Trajectories(
        s=s0[..., None] + q,
        l=l,
        v=v,
        yaw=jnp.arctan(lp),
        s_dot=s_dot,
        a_tau=a_tau,
        a_n=kappa * v**2,
        kappa=kappa,
        end_s=s0 + span,
        end_l=end_l,
    )


def candidate_grid(
    s0: jax.Array,
    l0: jax.Array,
    v0: jax.Array,
    yaw0: jax.Array,
    l_min: jax.Array,
    l_max: jax.Array,
    spec: CandidateSpec,
    accel: jax.Array = 2.0,
    decel: jax.Array = -3.0,
    min_path_length: jax.Array = 15.0,
) -> Trajectories:
    """The full ``C_p x C_s`` grid of traversal trajectories (eq. 11).

    Args:
        s0, l0, v0, yaw0: (...) ego state [m, m, m/s, rad].
        l_min, l_max: (...) outermost admissible end offsets (outer lane centres) [m].
        spec: grid sizes; accel, decel: a_e, d_e of eq. 8 [m/s^2]; min_path_length [m].

    Returns:
        Trajectories with fields of shape ``(..., C_p, C_s, N_p + 1)`` (``end_*``: ``(..., C_p,
        C_s)``). Index ``[..., i, j, :]`` is path candidate ``i`` coupled with speed ``j``.
    """
    l_end = path_end_offsets(l_min, l_max, spec.num_path)  # (..., Cp)
    spans = speed_end_spans(v0, yaw0, spec.horizon, accel, decel, spec.num_speed)  # (..., Cs)
    e = lambda a: jnp.asarray(a, jnp.float32)[..., None, None]  # noqa: E731
    return couple(
        e(s0),
        e(l0),
        e(v0),
        e(yaw0),
        l_end[..., :, None],
        spans[..., None, :],
        spec,
        min_path_length,
    )


def select(traj: Trajectories, i: jax.Array, j: jax.Array) -> Trajectories:
    """Trajectory ``(i, j)`` of a single (unbatched) grid."""
    return jax.tree.map(lambda a: a[i, j], traj)

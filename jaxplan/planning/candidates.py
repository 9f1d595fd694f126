"""Traversal trajectories (paper section 2): path candidates x speed candidates, coupled.

From the ego state ``(s_t, l_t, v_t, phi_t)`` in the road frame:

* eq. 3 (corrected): ``C_p`` end lateral offsets, ``linspace(l_min, l_max, C_p)`` between the
  outermost lane centres (the printed MATLAB range ``l_min : dl / C_p : l_max`` has C_p + 1
  points, and the road boundary itself would put the body off the road); the environment can
  instead place them relative to the ego's lane (``sim/env.py``);
* eq. 4: for each, the quartic ``l(s)`` with ``l(s_t) = l_t``, ``l'(s_t) = tan(phi_t)``,
  ``l(s_end) = l_end``, ``l'(s_end) = 0``, ``l''(s_end) = 0``;
* eq. 5 (corrected): curvature ``l'' / (1 + l'^2)^(3/2)`` of the path in the (flat) road frame;
  with the road's own curvature ``kappa_r(s)`` the curvature of the driven curve is the Frenet
  one (eq. 5 with eq. 6), and ``a_n = kappa v^2`` includes the road's centripetal part;
* eqs. 7-9: ``C_s`` speed candidates, each a quartic ``s(t)`` with ``s(t) = s_t``,
  ``ds/dt = v``, ``s(t + T_s) = s_t + S``, ``ds/dt(t + T_s) = v_end``, ``d2s/dt2(t + T_s) = 0``
  and the vehicle at rest after ``T_s`` if it stops. Two readings (``CandidateSpec.speed_profile``):

  - ``"paper"`` (the first build's reading of eq. 7): spans ``linspace(s_min, s_max, C_s)`` of
    eq. 8 (with a low-speed clamp of ``s_min``), ``v_end = max(2 S / T - v, 0)`` (uniform
    acceleration to the end station), ``T_s = T``. Every such quartic starts with zero
    acceleration, so over the first 0.5 s the braking candidate reaches only about 60% of d_e;
  - ``"start_accel"`` (default): each candidate has an intended acceleration ``a_j`` (the grid
    ``speed_accels``), the end station of eq. 8 ``S = v T + a_j T^2 / 2`` and the end speed
    ``v_end = v + 5 a_j T / 6``, the one that makes ``s''(t) = a_j``: the acceleration profile is
    ``a_j (1 - tau) (1 + 2 tau)``, one-signed, so the candidate brakes (or accelerates) with
    ``a_j`` from its first instant. Where that end speed would be negative the candidate stops:
    ``v_end = 0`` at ``T_s = min(T, 3 v / |a_j|)`` with ``S = v T_s / 2 + a_j T_s^2 / 12``, which
    again starts at ``s'' = a_j`` and never reverses;
* eq. 10: ``a_tau = dv/dt`` of the coupled trajectory (``= s''(t)`` when the path is straight);
* eq. 11: the ``C_p x C_s`` grid of couplings: trajectory ``(i, j)`` runs along path ``i`` with the
  station profile ``j``, and the path quartic of the pair ends at the speed candidate's end station.

The speed grid (``CandidateSpec.speed_grid``): ``"paper"`` spreads the ``C_s`` candidates evenly
over ``[d_e, a_e]`` (eq. 9; with a_e = 2, d_e = -3 and C_s = 3 the middle one is -0.5 m/s^2, so
no candidate holds speed); ``"centred"`` spreads them over ``[d_e, 0]`` and ``[0, a_e]`` so that an
odd ``C_s`` always includes uniform motion. ``CandidateSpec.emergency`` adds one more candidate,
index 0, at ``-d_m`` (the maximum deceleration the safety model of eq. 22 assumes).

Every function is written for one ego state and broadcasts over leading batch axes.
See docs/paper_notes.md for each departure from the printed equations.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
from flax import struct

from jaxplan import params as table
from jaxplan.planning import quartic

__all__ = [
    "SPEED_GRIDS",
    "SPEED_PROFILES",
    "action_names",
    "candidate_grid",
    "CandidateSpec",
    "couple",
    "frenet_curvature",
    "min_span",
    "path_end_offsets",
    "select",
    "speed_accels",
    "speed_end_spans",
    "speed_plans",
    "SpeedPlans",
    "station_profile",
    "Trajectories",
]

SPEED_PROFILES = ("paper", "start_accel")
SPEED_GRIDS = ("paper", "centred")


@dataclasses.dataclass(frozen=True)
class CandidateSpec:
    """Static settings of the candidate grid (they fix array shapes, so they are not traced)."""

    num_path: int = table.NUM_PATH  # C_p [-]
    num_speed: int = table.NUM_SPEED  # C_s, normal speed candidates (+ the emergency one) [-]
    horizon_steps: int = table.HORIZON_STEPS  # N_p [-]
    dt: float = table.PLANNING_PERIOD  # T_p [s]
    speed_profile: str = table.SPEED_PROFILE  # "paper" or "start_accel" (module docstring) [-]
    speed_grid: str = table.SPEED_GRID  # "paper" (eq. 9) or "centred" (uniform motion in) [-]
    emergency: bool = table.EMERGENCY  # add a candidate braking at -d_m (index 0) [-]

    def __post_init__(self):
        for name, low in (("num_path", 1), ("num_speed", 1), ("horizon_steps", 2)):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < low:
                raise ValueError(
                    f"CandidateSpec.{name}={value!r} is invalid: must be an int >= {low}"
                )
        if not self.dt > 0:
            raise ValueError(f"CandidateSpec.dt={self.dt!r} is invalid: must be > 0 seconds")
        if self.speed_profile not in SPEED_PROFILES:
            raise ValueError(
                f"CandidateSpec.speed_profile={self.speed_profile!r} is invalid: must be one "
                f"of {SPEED_PROFILES}"
            )
        if self.speed_grid not in SPEED_GRIDS:
            raise ValueError(
                f"CandidateSpec.speed_grid={self.speed_grid!r} is invalid: must be one of "
                f"{SPEED_GRIDS}"
            )

    @property
    def horizon(self) -> float:
        """Planning horizon T = N_p T_p [s]."""
        return self.horizon_steps * self.dt

    @property
    def num_speed_total(self) -> int:
        """Speed actions: C_s plus the emergency candidate where present [-]."""
        return self.num_speed + int(self.emergency)

    @property
    def uniform_index(self) -> int | None:
        """Index of the uniform-motion speed candidate, or None if the grid has none."""
        off = int(self.emergency)
        if self.num_speed == 1:
            return off
        if self.speed_grid == "centred" and self.num_speed % 2 == 1:
            return off + self.num_speed // 2
        return None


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
    a_n: jax.Array  # (..., K) normal acceleration of the driven curve, kappa_total v^2 [m/s^2]
    kappa: jax.Array  # (..., K) path curvature in the (flat) road frame (eq. 5) [1/m]
    kappa_road: jax.Array  # (..., K) curvature of the road centreline at the samples [1/m]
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


def speed_accels(
    accel: jax.Array,
    decel: jax.Array,
    max_decel: jax.Array,
    spec: CandidateSpec,
) -> jax.Array:
    """Intended accelerations of the speed candidates, ``(..., num_speed_total)`` [m/s^2].

    Ascending after the emergency candidate (index 0, ``-max_decel``, when ``spec.emergency``).
    ``"paper"`` grid: ``linspace(d_e, a_e, C_s)``; ``"centred"``: ``C_s // 2``
    even steps over ``[d_e, 0)`` and over ``(0, a_e]``, and 0 in the middle for odd ``C_s``.
    ``C_s = 1`` is uniform motion in both.
    """
    accel = jnp.asarray(accel, jnp.float32)[..., None]
    decel = jnp.asarray(decel, jnp.float32)[..., None]
    n = spec.num_speed
    if n == 1:
        grid = jnp.zeros_like(accel)
    elif spec.speed_grid == "paper":
        grid = decel + jnp.linspace(0.0, 1.0, n, dtype=jnp.float32) * (accel - decel)
    else:
        h = n // 2
        below = decel * (h - jnp.arange(h, dtype=jnp.float32)) / h  # d_e, ..., d_e / h
        above = accel * jnp.arange(1, h + 1, dtype=jnp.float32) / h  # a_e / h, ..., a_e
        middle = [jnp.zeros_like(accel)] if n % 2 else []
        grid = jnp.concatenate([below, *middle, above], axis=-1)
    if spec.emergency:
        d_m = -jnp.asarray(max_decel, jnp.float32)[..., None] + jnp.zeros_like(accel)
        grid = jnp.concatenate([d_m, grid], axis=-1)
    return grid


def min_span(vs: jax.Array, horizon: float, decel: jax.Array) -> jax.Array:
    """Smallest end-station span of the ``"paper"`` profile (eq. 8 with a low-speed clamp) [m].

    ``max(v T + d T^2 / 2, v T / 2 + d T^2 / 12, v T / 4)``: eq. 8, the shortest stop within the
    horizon whose initial deceleration does not exceed ``|d|``, and the shortest span with a
    non-negative speed (docs/paper_notes.md, eq. 8).
    """
    t = horizon
    return jnp.maximum(
        jnp.maximum(vs * t + 0.5 * decel * t**2, 0.5 * vs * t + decel * t**2 / 12.0), 0.25 * vs * t
    )


def speed_end_spans(
    v0: jax.Array,
    yaw0: jax.Array,
    horizon: float,
    accel: jax.Array,
    decel: jax.Array,
    num_speed: int,
) -> jax.Array:
    """Eqs. 8-9 of the ``"paper"`` profile: ``C_s`` end-station spans [m], ascending.

    Args:
        v0: (...) speed [m/s]; yaw0: (...) yaw [rad] (the station rate is ``v0 cos(yaw0)``).
        horizon: T [s]; accel: a_e > 0; decel: d_e < 0 [m/s^2].
        num_speed: C_s; with one candidate it is the uniform-motion span ``v T``.

    Returns:
        (..., C_s) spans [m]; the smallest is clamped by :func:`min_span`.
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


@struct.dataclass
class SpeedPlans:
    """The end conditions of the speed candidates (eq. 7), each ``(..., num_speed_total)``."""

    span: jax.Array  # S = s(t + T_s) - s_t [m]
    v_end: jax.Array  # station rate at T_s [m/s], >= 0
    t_stop: jax.Array  # T_s, time the quartic spans (T, or earlier for a stop) [s]


def speed_plans(
    vs: jax.Array,
    accel: jax.Array,
    decel: jax.Array,
    max_decel: jax.Array,
    spec: CandidateSpec,
) -> SpeedPlans:
    """End conditions of every speed candidate from the station rate ``vs = v cos(yaw)``.

    Args:
        vs: (...) station rate [m/s], >= 0.
        accel, decel: a_e > 0, d_e < 0 of eq. 8 [m/s^2]; max_decel: d_m > 0 of eq. 22 [m/s^2]
            (the emergency candidate).
        spec: the static grid settings.

    Returns:
        :class:`SpeedPlans` of shape ``(..., num_speed_total)``.
    """
    vs = jnp.maximum(jnp.asarray(vs, jnp.float32), 0.0)
    t = spec.horizon
    full = jnp.full(jnp.shape(vs) + (spec.num_speed_total,), t, jnp.float32)
    if spec.speed_profile == "paper":
        spans = speed_end_spans(vs, 0.0, t, accel, decel, spec.num_speed)
        if spec.emergency:
            d_m = -jnp.asarray(max_decel, jnp.float32)
            spans = jnp.concatenate(
                [min_span(vs, t, d_m)[..., None] + 0 * spans[..., :1], spans], axis=-1
            )
        v_end = jnp.maximum(2.0 * spans / t - vs[..., None], 0.0)
        return SpeedPlans(span=spans, v_end=v_end, t_stop=full)
    a = speed_accels(accel, decel, max_decel, spec)  # (..., Cs)
    v = vs[..., None]
    v_end_raw = v + (5.0 / 6.0) * a * t
    moving = (v_end_raw > 0.0) | (a >= 0.0)
    t_stop = jnp.where(moving, t, jnp.clip(3.0 * v / jnp.maximum(-a, 1e-6), 0.0, t))
    span = jnp.where(moving, v * t + 0.5 * a * t**2, 0.5 * v * t_stop + a * t_stop**2 / 12.0)
    return SpeedPlans(
        span=jnp.maximum(span, 0.0), v_end=jnp.maximum(v_end_raw, 0.0), t_stop=t_stop + 0 * full
    )


def frenet_curvature(lp: jax.Array, lpp: jax.Array, l: jax.Array, kappa_r: jax.Array) -> jax.Array:
    """Curvature of a curve ``l(s)`` given in the Frenet frame of a road of curvature ``kappa_r``.

    With ``q = 1 - kappa_r l`` and ``tan(theta) = l' / q`` (neglecting ``d kappa_r / ds``)::

        kappa = ((l'' + kappa_r l' tan(theta)) cos(theta)^2 / q + kappa_r) cos(theta) / q,

    which is eq. 5's ``l'' / (1 + l'^2)^(3/2)`` on a straight road and ``1 / (R - l)`` when keeping
    an offset ``l`` on a circle of radius ``R``.
    """
    q = jnp.maximum(1.0 - kappa_r * l, 1e-3)
    cos = q / jnp.sqrt(q**2 + lp**2)
    tan = lp / q
    return ((lpp + kappa_r * lp * tan) * cos**2 / q + kappa_r) * cos / q


def station_profile(
    vs: jax.Array, span: jax.Array, v_end: jax.Array, t_stop: jax.Array, t_k: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The speed quartic of eq. 7 sampled at times ``t_k``: station gain, rate and acceleration.

    The quartic in ``tau = t / T_s`` has ``q(0) = 0``, ``q'(0) = vs T_s``, ``q(1) = S``,
    ``q'(1) = v_end T_s``, ``q''(1) = 0``; after ``T_s`` the vehicle is at rest (``v_end = 0``)
    or ``T_s`` is the horizon.

    Args:
        vs, span, v_end, t_stop: (...) start station rate [m/s], ``S`` [m], end rate [m/s],
            ``T_s`` [s]; they broadcast.
        t_k: (K,) sample times [s].

    Returns:
        ``(q, s_dot, s_ddot)``, each ``(..., K)``: ``s - s_t`` [m], ds/dt [m/s], d2s/dt2 [m/s^2].
    """
    t_s = jnp.maximum(jnp.asarray(t_stop, jnp.float32), 1e-3)
    sc = quartic.coeffs(0.0, vs * t_s, span, v_end * t_s)
    t_s = t_s[..., None]
    tau = jnp.minimum(t_k / t_s, 1.0)
    q, dq, ddq = quartic.evaluate(tuple(a[..., None] for a in sc), tau)
    s_dot = jnp.maximum(dq / t_s, 0.0)  # >= 0 exactly in theory; this drops float rounding
    return q, s_dot, ddq / t_s**2


def couple(
    s0: jax.Array,
    l0: jax.Array,
    v0: jax.Array,
    yaw0: jax.Array,
    l_end: jax.Array,
    span: jax.Array,
    spec: CandidateSpec,
    min_path_length: jax.Array = 15.0,
    v_end: jax.Array | None = None,
    t_stop: jax.Array | None = None,
    road_kappa: Callable[[jax.Array], jax.Array] | None = None,
) -> Trajectories:
    """One coupled trajectory per (end offset, speed candidate) pair (eq. 11), sampled (eqs. 1-10).

    Args:
        s0, l0, v0, yaw0: ego station [m], offset [m], speed [m/s], yaw [rad]; all broadcast
            against ``l_end`` and ``span``.
        l_end: end lateral offset of the path [m].
        span: end-station span ``S`` of the speed candidate [m].
        spec: the static grid settings.
        min_path_length: the path quartic spans at least this many metres of station, so a
            slow vehicle does not plan a lateral jump; it then covers only part of the path
            within the horizon and its end offset falls short of ``l_end`` [m].
        v_end: station rate at the end of the speed quartic [m/s]; None: the ``"paper"`` rule
            ``max(2 S / T - v, 0)``.
        t_stop: time the speed quartic spans, ``T_s <= T`` [s] (the vehicle rests after it);
            None: ``T``.
        road_kappa: maps stations [m] to the road's curvature [1/m]; None: a straight road.

    Returns:
        Trajectories of shape ``broadcast(...) + (N_p + 1,)``.
    """
    t_h = spec.horizon
    vs = jnp.asarray(v0, jnp.float32) * jnp.cos(jnp.asarray(yaw0, jnp.float32))
    if v_end is None:
        v_end = jnp.maximum(2.0 * jnp.asarray(span, jnp.float32) / t_h - vs, 0.0)
    if t_stop is None:
        t_stop = t_h
    s0, l0, v0, yaw0, l_end, span, v_end, t_stop = jnp.broadcast_arrays(
        *(jnp.asarray(a, jnp.float32) for a in (s0, l0, v0, yaw0, l_end, span, v_end, t_stop))
    )
    vs = v0 * jnp.cos(yaw0)
    t_k = jnp.arange(spec.horizon_steps + 1, dtype=jnp.float32) * spec.dt
    q, s_dot, s_ddot = station_profile(vs, span, v_end, t_stop, t_k)
    ex = lambda c: tuple(a[..., None] for a in c)  # noqa: E731 - broadcast over samples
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
    s = s0[..., None] + q
    if road_kappa is None:
        kappa_r = jnp.zeros_like(s)
        kappa_total = kappa
    else:
        kappa_r = road_kappa(s)
        kappa_total = frenet_curvature(lp, lpp, l, kappa_r)
    end_l, _, _ = quartic.evaluate(pc, span / s_path)
    return Trajectories(
        s=s,
        l=l,
        v=v,
        yaw=jnp.arctan(lp),
        s_dot=s_dot,
        a_tau=a_tau,
        a_n=kappa_total * v**2,
        kappa=kappa,
        kappa_road=kappa_r,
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
    max_decel: jax.Array = 5.0,
    road_kappa: Callable[[jax.Array], jax.Array] | None = None,
) -> Trajectories:
    """The full ``C_p x C_s`` grid of traversal trajectories (eq. 11).

    Args:
        s0, l0, v0, yaw0: (...) ego state [m, m, m/s, rad].
        l_min, l_max: (...) outermost admissible end offsets (outer lane centres) [m].
        spec: grid settings; accel, decel: a_e, d_e of eq. 8 [m/s^2]; min_path_length [m];
            max_decel: d_m of eq. 22, the emergency candidate's deceleration [m/s^2];
            road_kappa: station -> road curvature (None: straight).

    Returns:
        Trajectories with fields of shape ``(..., C_p, C_s, N_p + 1)`` (``end_*``: ``(..., C_p,
        C_s)``), ``C_s`` counting the emergency candidate. Index ``[..., i, j, :]`` is path
        candidate ``i`` coupled with speed ``j``.
    """
    l_end = path_end_offsets(l_min, l_max, spec.num_path)  # (..., Cp)
    vs = jnp.asarray(v0, jnp.float32) * jnp.cos(jnp.asarray(yaw0, jnp.float32))
    plans = speed_plans(vs, accel, decel, max_decel, spec)  # (..., Cs)
    e = lambda a: jnp.asarray(a, jnp.float32)[..., None, None]  # noqa: E731
    sp = lambda a: a[..., None, :]  # noqa: E731
    return couple(
        e(s0),
        e(l0),
        e(v0),
        e(yaw0),
        l_end[..., :, None],
        sp(plans.span),
        spec,
        min_path_length,
        v_end=sp(plans.v_end),
        t_stop=sp(plans.t_stop),
        road_kappa=road_kappa,
    )


def select(traj: Trajectories, i: jax.Array, j: jax.Array) -> Trajectories:
    """Trajectory ``(i, j)`` of a single (unbatched) grid."""
    return jax.tree.map(lambda a: a[i, j], traj)


def action_names(
    spec: CandidateSpec,
    lane_actions: str = "relative",
    accel: float = 2.0,
    decel: float = -3.0,
    max_lanes: int | None = None,
) -> dict:
    """``{"lc": [...], "lk": [...]}``: a name per action index of a candidate grid.

    Paths: relative lane offsets (``right`` / ``keep`` / ``left``, ``2 right`` ...; index 0 is
    the rightmost, ``TrafficEnv.path_lanes``); absolute ones are ``lane k`` when ``C_p`` equals
    ``max_lanes``, else ``path k`` (the lane nearest to eq. 3's k-th end offset). Speeds:
    ``emergency`` (when present), each grid candidate's intended acceleration (``a=+1.0``
    [m/s^2], ``hold`` for 0; ``accel`` / ``decel`` are the config's a_e / d_e).
    """
    cp = spec.num_path
    if lane_actions == "relative":
        lc = []
        for i in range(cp):
            k = i - (cp - 1) // 2
            side = "right" if k < 0 else "left"
            lc.append("keep" if k == 0 else (side if abs(k) == 1 else f"{abs(k)} {side}"))
    else:
        word = "lane" if cp == max_lanes else "path"
        lc = [f"{word} {i}" for i in range(cp)]
    plain = dataclasses.replace(spec, emergency=False)
    grid = [float(a) for a in speed_accels(accel, decel, 5.0, plain)]
    lk = ["emergency"] if spec.emergency else []
    lk += ["hold" if abs(a) < 1e-6 else f"a={a:+.1f}" for a in grid]
    return {"lc": lc, "lk": lk}

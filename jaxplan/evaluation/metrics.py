"""Metrics of a rollout (section 4 and Fig. 9), in ``jax.numpy`` so that they ``vmap``.

All are computed over the decisions where the scene was running (``trace.alive``).

* ``collision``: 1 if the scene ended in a collision (or off the road);
* ``collision_kind``: its kind, an index into ``sim.collision.COLLISION_KINDS`` (0: none), and
  ``ego_at_fault``: 1 if the ego caused it;
* ``min_ttc`` [s]: the least time to collision with the leader in the ego's lanes
  (``rollout.time_to_collision``: gap over closing speed, only for a leader ahead of the front
  bumper; 0 at a collision), in ``[0, TTC_CAP]``, ``TTC_CAP`` = 60 s when nothing closes in;
* ``min_gap`` [m]: the least bumper gap to the front object in the ego's lanes (the nearest
  by centre distance: negative for a body alongside), capped at ``GAP_CAP`` = 100 m;
* ``mean_speed`` [m/s], ``efficiency``, ``comfort``, ``safety``, ``reward``: means of eq. 24,
  eq. 25, eq. 23 and eq. 21 per decision;
* ``final_s`` [m]: the ego's station at the last running decision (how far along an open road
  of section 4 it got; on the ring of random scenes it wraps);
* ``lane_changes``: times the lane nearest the ego changed;
* ``action_increment`` [m/s^2]: Fig. 9(d), the mean change between consecutive decisions of the
  commanded accelerations, ``|d mean(a_tau)| + |d mean(a_n)|`` over each decision's executed part;
* ``boundary_jump`` [m/s^2]: the mean jump of the acceleration at a decision boundary,
  ``|a_tau_new(0) - a_tau_old(T_d)| + |a_n_new(0) - a_n_old(T_d)|``: the new candidate's planned
  acceleration at its start against the old candidate's at the moment it was replaced (the
  change of the means above can be 0 while the executed acceleration jumps at every boundary);
* ``endpoint_increment`` [-]: the mean change of the chosen candidate indices, ``|di| + |dj|``;
* ``jerk`` [m/s^3]: RMS of the jerk of the executed longitudinal motion: the tangential
  acceleration is sampled at every planning period of each decision and at its end
  (``a_tau_end``), giving ``D`` differences over ``T_p`` per decision, and each boundary jump
  ``a_tau_new(0) - a_tau_old(T_d)`` counts as one more change over one ``T_p`` (a step of the
  acceleration has no finite jerk; spread over one planning period it is what a controller
  holding each period's command would feel);
* ``collision_<kind>``: 1 if the scene's collision was of that kind (front, rear, side,
  pedestrian, parked, offroad), so that their means are the rates per kind.

:func:`phases` reads section 4.2's follow / change / keep phases off one trace of the
interaction scene (host numpy; ``eval.py`` records them in ``metrics.json``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxplan.evaluation.rollout import Trace
from jaxplan.sim.collision import COLLISION_KINDS
from jaxplan.sim.types import EnvParams, lane_centres, nearest_lane

__all__ = ["GAP_CAP", "TTC_CAP", "action_increment", "phases", "scene_metrics"]

TTC_CAP = 60.0  # [s]
GAP_CAP = 100.0  # [m]
PHASE_MOVE = 0.05  # a decision that moves the ego sideways by more than this starts a change [m]
PHASE_SETTLED = 0.1  # within this of a lane's centre the ego keeps that lane [m]


def action_increment(a_tau: jax.Array, a_n: jax.Array) -> jax.Array:
    """Fig. 9(d) per decision pair: ``|d mean(a_tau)| + |d mean(a_n)|`` [m/s^2].

    Args:
        a_tau, a_n: ``(T, D)`` tangential and normal accelerations at the ``D`` planning instants
            of each of ``T`` decisions [m/s^2].

    Returns:
        ``(T - 1,)``: the change of the decision means between consecutive decisions.
    """
    a_mean = jnp.mean(a_tau, axis=-1)
    n_mean = jnp.mean(a_n, axis=-1)
    return jnp.abs(jnp.diff(a_mean)) + jnp.abs(jnp.diff(n_mean))


def _mean(x, w):
    w = w.astype(jnp.float32)
    return jnp.sum(x * w) / jnp.maximum(jnp.sum(w), 1.0)


def scene_metrics(
    trace: Trace, params: EnvParams | float, dt: float | None = None, lane_width=None
) -> dict[str, jax.Array]:
    """Metrics of one scenario's trace (see module docstring), each a float32 scalar.

    Args:
        trace: one scene's :class:`~jaxplan.evaluation.rollout.Trace` (``(T, ...)`` fields).
        params: the scene's ``EnvParams`` (its ``num_lanes`` and ``lane_width`` are read).
        dt: T_p, the planning period [s] (``env.cfg.spec.dt``; static).

    The older form ``scene_metrics(trace, dt, num_lanes, lane_width)`` still works.
    """
    if isinstance(params, EnvParams):
        if dt is None or lane_width is not None:
            raise TypeError("scene_metrics(trace, params, dt): give dt (T_p [s]) and no more")
        num_lanes, lane_width = params.num_lanes, params.lane_width
    else:  # the older form (trace, dt, num_lanes, lane_width)
        if dt is None or lane_width is None:
            raise TypeError(
                "scene_metrics(trace, params, dt) or the older (trace, dt, num_lanes, lane_width)"
            )
        dt, num_lanes = params, dt
    alive = trace.alive
    pair = alive[1:] & alive[:-1]
    inc = action_increment(trace.a_tau, trace.a_n)
    idx_inc = jnp.sum(jnp.abs(jnp.diff(trace.action, axis=0)), axis=-1).astype(jnp.float32)
    lane = nearest_lane(trace.l, num_lanes, lane_width)
    changes = jnp.sum((jnp.diff(lane) != 0) & pair)
    jump = jnp.abs(trace.a_tau[1:, 0] - trace.a_tau_end[:-1])
    jump = jump + jnp.abs(trace.a_n[1:, 0] - trace.a_n_end[:-1])
    # Executed longitudinal jerk: D changes within each decision (to a_tau_end) ...
    a_full = jnp.concatenate([trace.a_tau, trace.a_tau_end[:, None]], axis=-1)  # (T, D + 1)
    within = jnp.diff(a_full, axis=-1) / dt  # (T, D)
    w_ok = jnp.broadcast_to(alive[:, None], within.shape)
    # ... and one per boundary: the jump spread over one planning period.
    across = (trace.a_tau[1:, 0] - trace.a_tau_end[:-1]) / dt  # (T - 1,)
    jerk_sq = jnp.concatenate([within.reshape(-1), across]) ** 2
    jerk_ok = jnp.concatenate([w_ok.reshape(-1), pair])
    kind = jnp.max(trace.collision_kind)
    per_kind = {
        f"collision_{name}": (jnp.any(trace.crashed) & (kind == code)).astype(jnp.float32)
        for code, name in enumerate(COLLISION_KINDS)
        if code > 0
    }
    return {
        "collision": jnp.any(trace.crashed).astype(jnp.float32),
        "collision_kind": jnp.max(trace.collision_kind).astype(jnp.float32),
        "ego_at_fault": jnp.any(trace.ego_at_fault).astype(jnp.float32),
        "min_ttc": jnp.min(jnp.where(alive, jnp.clip(trace.ttc, 0.0, TTC_CAP), TTC_CAP)),
        "min_gap": jnp.min(jnp.where(alive, jnp.minimum(trace.gap_front, GAP_CAP), GAP_CAP)),
        "mean_speed": _mean(trace.v, alive),
        "final_s": trace.s[jnp.maximum(jnp.sum(alive) - 1, 0)],
        "efficiency": _mean(trace.efficiency, alive),
        "comfort": _mean(trace.comfort, alive),
        "safety": _mean(trace.safety, alive),
        "reward": _mean(trace.reward, alive),
        "lane_changes": changes.astype(jnp.float32),
        "action_increment": _mean(inc, pair),
        "boundary_jump": _mean(jump, pair),
        "endpoint_increment": _mean(idx_inc, pair),
        "jerk": jnp.sqrt(_mean(jerk_sq, jerk_ok)),
        **per_kind,
    }


def phases(trace: Trace, decision_period: float, num_lanes: int, lane_width: float) -> dict:
    """Section 4.2's three phases (follow, change, keep) in one trace, on the host (numpy).

    Over the decisions the scene ran (``trace.alive``):

    * ``change_start_s`` [s]: the start of the first decision over which the ego's lateral
      offset moves by more than ``PHASE_MOVE`` (-1: it never moves sideways);
    * ``follow_s`` [s]: how long, from the start, an object was ahead in the ego's lanes
      (``gap_front < GAP_CAP``) before the change started (the whole run when it never changes);
    * ``keep_from_s`` [s]: the first decision after the change's start from which the ego stays
      within ``PHASE_SETTLED`` of its last lane's centre to the end (-1: it does not settle);
    * ``lane_changes``: times the lane nearest the ego changed;
    * ``three_phases``: 1 when it followed from the start until the change (for at least one
      decision), changed lane once and kept the new lane to the end, else 0.
    """
    n = int(np.sum(np.asarray(trace.alive, bool)))  # running decisions come first
    lat = np.asarray(trace.l, np.float64)[:n]
    lead = np.asarray(trace.gap_front, np.float64)[:n] < GAP_CAP
    lane = np.asarray(nearest_lane(lat, num_lanes, lane_width))
    centre = np.asarray(lane_centres(num_lanes, lane_width, num_lanes))[lane]
    moves = np.abs(np.diff(lat)) > PHASE_MOVE  # decision k moved the ego sideways
    start = int(np.argmax(moves)) if moves.any() else -1
    before = lead[: n if start < 0 else start]
    follow = int(np.argmin(before)) if not before.all() else before.size
    kept = np.abs(lat - centre) < PHASE_SETTLED
    if n:
        kept &= lane == lane[-1]
    left = np.nonzero(~kept)[0]
    keep_from = int(left[-1]) + 1 if left.size else 0
    if start < 0 or keep_from <= start or keep_from >= n:
        keep_from = -1
    changes = int(np.sum(np.diff(lane) != 0))
    three = start > 0 and follow == start and changes == 1 and keep_from > 0
    return {
        "follow_s": follow * decision_period,
        "change_start_s": start * decision_period if start >= 0 else -1.0,
        "keep_from_s": keep_from * decision_period if keep_from >= 0 else -1.0,
        "lane_changes": float(changes),
        "three_phases": float(three),
    }

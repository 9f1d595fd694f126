"""Rollouts of any planner on a scenario, recording what the metrics and figures need.

No auto-reset: a scenario runs for a fixed number of decisions; after a collision the scene is
frozen (the trace keeps its last state) and ``alive`` is False from then on.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from jaxplan.evaluation.planners import Planner
from jaxplan.sim import features
from jaxplan.sim.env import EnvState, TrafficEnv
from jaxplan.sim.types import EnvParams

__all__ = ["rollout", "rollout_batch", "time_to_collision", "Trace"]


@struct.dataclass
class Trace:
    """Per decision (leading axis T), for one scenario."""

    s: jax.Array  # (T,) ego station at the decision [m]
    l: jax.Array  # (T,) ego lateral offset [m]
    v: jax.Array  # (T,) ego speed [m/s]
    yaw: jax.Array  # (T,) ego yaw [rad]
    action: jax.Array  # (T, 2) chosen (i, j)
    end_s: jax.Array  # (T,) chosen end station relative to the ego's station [m]
    end_l: jax.Array  # (T,) chosen end lateral offset [m]
    a_tau: jax.Array  # (T, D) executed tangential accelerations over the decision [m/s^2]
    a_n: jax.Array  # (T, D) executed normal accelerations [m/s^2]
    a_tau_end: jax.Array  # (T,) the chosen candidate's a_tau at T_d, when it is replaced [m/s^2]
    a_n_end: jax.Array  # (T,) its a_n at T_d [m/s^2]
    fan_s: jax.Array  # (T, Cp, Cs, K) candidate stations (for the figures) [m]
    fan_l: jax.Array  # (T, Cp, Cs, K) candidate lateral offsets [m]
    reward: jax.Array  # (T,) eq. 21
    safety: jax.Array  # (T,) F
    efficiency: jax.Array  # (T,) E
    comfort: jax.Array  # (T,) C
    gap_front: jax.Array  # (T,) bumper gap to the front object in the ego's lanes [m]
    ttc: jax.Array  # (T,) time to collision with the leader (time_to_collision), >= 0 [s]
    crashed: jax.Array  # (T,) bool: this decision ended in a collision
    collision_kind: jax.Array  # (T,) int32 index into sim.collision.COLLISION_KINDS (0: none)
    ego_at_fault: jax.Array  # (T,) bool: the ego caused this decision's collision
    alive: jax.Array  # (T,) bool: the scene was running at this decision
    others_s: jax.Array  # (T, N) [m]
    others_l: jax.Array  # (T, N) [m]
    others_yaw: jax.Array  # (T, N) [rad]
    others_v: jax.Array  # (T, N) [m/s]
    peds_s: jax.Array  # (T, M) [m]
    peds_l: jax.Array  # (T, M) [m]


def time_to_collision(
    sur: features.Surroundings,
    lanes: jax.Array,
    ego_v: jax.Array,
    ego_len: jax.Array,
    crashed: jax.Array,
) -> jax.Array:
    """Time to collision with the leader [s]: ``gap / (v_ego - v_leader)``, >= 0.

    The leader is the nearest object in ``lanes`` (the ego's lanes, its target lane included)
    whose rear is ahead of the ego's front bumper (bumper gap >= 0). A body that overlaps the
    ego along the road without touching it is beside it, not ahead: it has no time to
    collision, and it does not hide the leader behind it. (The trace's ``gap_front``, the
    nearest object by centre distance, can be such a body: a car alongside in the lane the ego
    is changing into has a gap of -4.5 to 0 m, and its gap over a closing speed of 0.03-0.6
    m/s was the rule-based planner's negative ``min_ttc``: issue 35.)

    Args:
        sur: the objects around the ego (``features.surroundings``), ``(K,)`` each.
        lanes: (max_lanes,) bool, the lanes searched.
        ego_v: the ego's speed [m/s]; ego_len: its length [m].
        crashed: bool, a collision (or leaving the road) this decision: the TTC is 0.

    Returns:
        () TTC [s]: 0 at a collision, inf with no leader or one that is not closing in.
    """
    gap = sur.ds - 0.5 * ego_len - sur.half_len  # (K,) bumper gap [m]
    ahead = sur.present & jnp.any(sur.occ & lanes, axis=-1) & (sur.ds > 0) & (gap >= 0)
    i = jnp.argmin(jnp.where(ahead, gap, jnp.inf))
    closing = ego_v - sur.v[i]
    ttc = jnp.where(jnp.any(ahead) & (closing > 0), gap[i] / jnp.maximum(closing, 1e-6), jnp.inf)
    return jnp.where(crashed, 0.0, ttc)


def rollout(
    env: TrafficEnv,
    plan: Planner,
    state: EnvState,
    params: EnvParams,
    key: jax.Array,
    num_decisions: int,
    record_fan: bool = True,
) -> Trace:
    """Runs ``plan`` for ``num_decisions`` decisions from ``state`` (one scenario).

    For a batch of scenarios use :func:`rollout_batch` (the same traces, one ``lax.scan`` over a
    ``vmap``-ed decision, which traces in about half the time of ``vmap`` over this scan).
    """
    one = _decision(env, plan, params, record_fan)
    keys = jax.random.split(key, num_decisions)
    (_, _), trace = jax.lax.scan(one, (state, jnp.asarray(True)), keys)
    return trace


def rollout_batch(
    env: TrafficEnv,
    plan: Planner,
    states: EnvState,
    params: EnvParams,
    keys: jax.Array,
    num_decisions: int,
    record_fan: bool = True,
) -> Trace:
    """:func:`rollout` of a batch: ``states``, ``params`` and ``keys`` with a leading ``(B,)``
    axis; the trace is ``(B, T, ...)``, scene ``b`` exactly ``rollout(..., keys[b], ...)``."""

    def one(carry, k):  # carry: ((B,) states, (B,) alive); params are the scan's constants
        return jax.vmap(lambda c, kk, p: _decision(env, plan, p, record_fan)(c, kk))(
            carry, k, params
        )

    per_step = jax.vmap(lambda k: jax.random.split(k, num_decisions))(keys)  # (B, T)
    alive = jnp.ones(per_step.shape[:1], bool)
    _, trace = jax.lax.scan(one, (states, alive), jnp.swapaxes(per_step, 0, 1))
    return jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), trace)


def _decision(env: TrafficEnv, plan: Planner, params: EnvParams, record_fan: bool):
    """``one((state, alive), key) -> ((state, alive), Trace row)``: one decision of one scene."""
    cfg = env.cfg

    def one(carry, k):
        st, alive = carry
        k_plan, k_step = jax.random.split(k)
        obs = env.observe(st, params)
        action = plan(k_plan, obs, st, params)
        grid = env.candidates(st, params)
        i, j = action[0], action[1]
        d = cfg.decision_steps
        nxt, r, crashed, info = env.step_env(k_step, st, action, params)
        sur = features.surroundings(nxt.ego, nxt.others, nxt.peds, params, cfg.max_lanes)
        _, own = features.ego_lanes(nxt.ego, params, cfg.max_lanes)
        fr = features.front_rear(sur, own, params.ego_length)
        ttc = time_to_collision(sur, own, nxt.ego.v, params.ego_length, crashed)
        terms = info["reward"]
        ego = st.ego
        zero_fan = jnp.zeros((1, 1, 1))
        rec = Trace(
            s=ego.s,
            l=ego.l,
            v=ego.v,
            yaw=ego.yaw,
            action=action,
            end_s=grid.end_s[i, j] - ego.s,
            end_l=grid.end_l[i, j],
            a_tau=grid.a_tau[i, j, :d],
            a_n=grid.a_n[i, j, :d],
            a_tau_end=grid.a_tau[i, j, d],
            a_n_end=grid.a_n[i, j, d],
            fan_s=grid.s if record_fan else zero_fan,
            fan_l=grid.l if record_fan else zero_fan,
            reward=r,
            safety=terms.safety,
            efficiency=terms.efficiency,
            comfort=terms.comfort,
            gap_front=fr.gap_f,
            ttc=ttc,
            crashed=crashed & alive,
            collision_kind=jnp.where(crashed & alive, info["collision_kind"], 0),
            ego_at_fault=info["ego_at_fault"] & crashed & alive,
            alive=alive,
            others_s=st.others.s,
            others_l=st.others.l,
            others_yaw=st.others.yaw,
            others_v=st.others.v,
            peds_s=st.peds.s,
            peds_l=st.peds.l,
        )
        keep = alive & ~crashed
        nxt = jax.tree.map(lambda a, b: jnp.where(keep, a, b), nxt, st)
        return (nxt, keep), rec

    return one

"""Planners compared in section 4, all on the same candidate grid, features and reward.

Every planner is a pure function ``plan(key, obs, state, params) -> action (2,) int32`` for one
scenario (``jax.vmap`` it over scenarios):

* :func:`learned_planner`: the two trained networks, argmax (section 3.3.1);
* :func:`rule_based_planner`: the paper's rule-based method: at every decision it scores all
  ``C_p x C_s`` coupled candidates with the reward of eq. 21, checking safety (eqs. 22-23) and
  collisions along the whole candidate against a constant-velocity prediction of the others,
  and takes the best (greedy: each moment optimal);
* :func:`idm_mobil_planner`: the classic rule-based driver: IDM for the speed and MOBIL for the
  lane, mapped onto the nearest candidate so that it drives with the same kinematics.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from jaxplan.agents.a2c import Networks
from jaxplan.planning.candidates import station_profile
from jaxplan.sim import features, reward
from jaxplan.sim.collision import ego_collision, off_road
from jaxplan.sim.env import EnvState, TrafficEnv
from jaxplan.sim.features import Observation
from jaxplan.sim.traffic import bend_speed, idm_accel, safe_distance
from jaxplan.sim.types import Ego, EnvParams, lane_centres, lateral_velocity, nearest_lane

Planner = Callable[[jax.Array, Observation, EnvState, EnvParams], jax.Array]


def learned_planner(networks: Networks, net_params: dict) -> Planner:
    """The decided behaviour of the trained networks (argmax of each)."""

    def plan(key, obs, state, params):
        del key, state, params
        return networks.greedy_action(net_params, obs)

    return plan


def predict_others(state: EnvState, t: jax.Array, ring: jax.Array):
    """Constant-velocity prediction of the others and pedestrians ``t`` seconds ahead."""
    o, p = state.others, state.peds
    moves = o.active & ~o.parked
    ds = jnp.where(moves, o.v * jnp.cos(o.yaw) * t, 0.0)
    dl = jnp.where(moves, o.v * jnp.sin(o.yaw) * t, 0.0)
    others = o.replace(s=jnp.mod(o.s + ds, ring), l=o.l + dl)
    peds = p.replace(
        s=p.s + jnp.where(p.active, p.vs * t, 0.0),
        l=jnp.clip(p.l + jnp.where(p.active, lateral_velocity(p) * t, 0.0), p.l_lo, p.l_hi),
    )
    return others, peds


def candidate_scores(env: TrafficEnv, state: EnvState, params: EnvParams) -> dict:
    """Eq. 21 for every candidate, with safety checked along the whole candidate.

    Returns:
        dict of ``(C_p, C_s)`` arrays: ``total`` (masked candidates -inf), ``safety`` (min of
        eq. 23 over the candidate's samples), ``efficiency`` (eq. 24 after one decision, as the
        environment rewards it), ``comfort`` (eq. 25), ``collides`` (bool).
    """
    cfg = env.cfg
    spec = cfg.spec
    grid = env.candidates(state, params)  # (Cp, Cs, K)
    k_idx = jnp.arange(spec.horizon_steps + 1)
    times = k_idx * spec.dt
    ego = state.ego

    def at_time(k):
        others, peds = predict_others(state, times[k], params.ring_length)

        def one(s, l, v, yaw, end_l):
            me = ego.replace(
                s=s,
                l=l,
                v=v,
                yaw=yaw,
                target_lane=nearest_lane(end_l, params.num_lanes, params.lane_width),
            )
            sur = features.surroundings(me, others, peds, params, cfg.max_lanes)
            _, own = features.ego_lanes(me, params, cfg.max_lanes)
            fr = features.front_rear(sur, own, params.ego_length)
            f = reward.safety(fr, v, params)
            hit, _, _ = ego_collision(me, others, peds, params)
            out = off_road(l, yaw, params.ego_length, params.ego_half_width, params)
            return f, hit | out

        return jax.vmap(jax.vmap(one))(
            grid.s[..., k], grid.l[..., k], grid.v[..., k], grid.yaw[..., k], grid.end_l
        )

    f_k, crash_k = jax.vmap(at_time)(k_idx[1:])  # (K-1, Cp, Cs)
    safety = jnp.min(f_k, axis=0)
    collides = jnp.any(crash_k, axis=0)
    efficiency = reward.efficiency(grid.v[..., cfg.decision_steps], params.v_ref)
    comfort = env.comfort(ego, grid.end_s, grid.end_l, params, env.bend_accel(grid))
    total = reward.combine(safety, efficiency, comfort, collides, params, "full").total
    path_ok, speed_ok = env.action_masks(ego, params)
    total = jnp.where(path_ok[:, None] & speed_ok[None, :], total, -jnp.inf)
    return {
        "total": total,
        "safety": safety,
        "efficiency": efficiency,
        "comfort": comfort,
        "collides": collides,
    }


def rule_based_planner(env: TrafficEnv) -> Planner:
    """The paper's rule-based baseline: the argmax of :func:`candidate_scores`."""

    def plan(key, obs, state, params):
        del key, obs
        total = candidate_scores(env, state, params)["total"]
        flat = jnp.argmax(total.reshape(-1))
        cs = env.cfg.spec.num_speed_total
        return jnp.stack([flat // cs, flat % cs]).astype(jnp.int32)

    return plan


def idm_mobil_planner(
    env: TrafficEnv, politeness: float = 0.0, threshold: float = 0.2, b_safe: float = 3.0
) -> Planner:
    """IDM + MOBIL for the ego, mapped onto the candidates.

    Speed: the IDM acceleration ``a`` behind the nearest object ahead in the lanes the ego will
    occupy (desired speed ``v_ref``, capped for the bend ahead like the others' at
    ``others_lat_accel``; a crossing pedestrian counts in the lanes it claims) picks the
    feasible speed candidate whose mean acceleration over the decision is nearest to ``a`` (the
    emergency candidate when ``a`` is below every other one). Lane: MOBIL (egoistic by default,
    ``politeness`` 0) compares the IDM acceleration in the neighbouring lanes; a change must
    keep the new follower's IDM braking above ``-b_safe`` and leave the safe distance of eq. 22
    to both the new leader and the new follower. A change in progress is kept.
    """
    cfg = env.cfg
    lanes = cfg.max_lanes
    d = cfg.decision_steps

    def accel_in(sur, lane_mask, ego: Ego, v_des, params):
        fr = features.front_rear(sur, lane_mask, params.ego_length)
        a_self = idm_accel(ego.v, v_des, fr.gap_f, fr.v_f, params)
        a_foll = idm_accel(fr.v_r, params.v_ref, fr.gap_r, ego.v, params)
        safe_f = ~fr.has_f | (fr.gap_f >= safe_distance(ego.v, fr.v_f, params))
        safe_r = ~fr.has_r | (fr.gap_r >= safe_distance(fr.v_r, ego.v, params))
        ok = safe_f & safe_r & (~fr.has_r | (a_foll >= -b_safe))
        return a_self, a_foll, ok

    def plan(key, obs, state, params):
        del key
        ego = state.ego
        sur = features.surroundings(ego, state.others, state.peds, params, lanes)
        v_des = bend_speed(ego.s, params.v_ref, params)
        cur = env.ref_lane(ego, params)
        onehot = lambda k: jnp.arange(lanes) == k  # noqa: E731
        occ, _ = features.ego_lanes(ego, params, lanes)
        a_cur, _, _ = accel_in(sur, onehot(cur) | occ, ego, v_des, params)
        best, best_gain = cur, jnp.asarray(threshold, jnp.float32)
        for step in (-1, 1):
            t = cur + step
            a_t, a_f, ok = accel_in(sur, onehot(t), ego, v_des, params)
            gain = a_t - a_cur + politeness * a_f
            exists = (t >= 0) & (t < params.num_lanes)
            take = exists & ok & (gain > best_gain)
            best = jnp.where(take, t, best)
            best_gain = jnp.where(take, gain, best_gain)
        centre = lane_centres(params.num_lanes, params.lane_width, lanes)
        changing = jnp.abs(ego.l - centre[cur]) > 0.1
        target = jnp.where(changing, cur, best)
        path = env.path_index_for_lane(ego, params, target)
        # Speed from IDM in all lanes the ego will occupy (current and target).
        a_tgt, _, _ = accel_in(sur, occ | onehot(cur) | onehot(target), ego, v_des, params)
        plans = env.speed_plans(ego, params)
        vs = ego.v * jnp.cos(ego.yaw)
        t_d = jnp.asarray([d * cfg.spec.dt], jnp.float32)
        _, s_dot, _ = station_profile(vs, plans.span, plans.v_end, plans.t_stop, t_d)
        mean_acc = (s_dot[..., 0] - vs) / t_d[0]
        err = jnp.where(obs.speed_mask, jnp.abs(mean_acc - a_tgt), jnp.inf)
        speed = jnp.argmin(err).astype(jnp.int32)
        return jnp.stack([path, speed])

    return plan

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
from jaxplan.sim import features, reward
from jaxplan.sim.collision import ego_collision, off_road
from jaxplan.sim.env import EnvState, TrafficEnv
from jaxplan.sim.features import Observation
from jaxplan.sim.traffic import idm_accel
from jaxplan.sim.types import Ego, EnvParams, lane_centres, nearest_lane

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
        l=jnp.clip(p.l + jnp.where(p.active, p.vl * t, 0.0), p.l_lo, p.l_hi),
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
    comfort = env.comfort(ego, grid.end_s, grid.end_l, params)
    total = reward.combine(safety, efficiency, comfort, collides, params, "full").total
    valid = env.observe(state, params).path_mask
    total = jnp.where(valid[:, None], total, -jnp.inf)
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
        cs = env.cfg.spec.num_speed
        return jnp.stack([flat // cs, flat % cs]).astype(jnp.int32)

    return plan


def idm_mobil_planner(
    env: TrafficEnv, politeness: float = 0.0, threshold: float = 0.2, b_safe: float = 3.0
) -> Planner:
    """IDM + MOBIL for the ego, mapped onto the nearest candidate.

    Speed: the IDM acceleration ``a`` behind the nearest object ahead in the ego's lanes (desired
    speed ``v_ref``) gives the end station ``v T + a T^2 / 2``; the speed candidate with the
    nearest end station is taken. Lane: MOBIL (egoistic by default, ``politeness`` 0) compares
    the IDM acceleration in the neighbouring lanes; the change must keep the new follower's IDM
    braking above ``-b_safe`` and both bumper gaps positive. A change in progress is kept.
    """
    cfg = env.cfg
    lanes = cfg.max_lanes

    def accel_in(sur, lane_mask, ego: Ego, params):
        fr = features.front_rear(sur, lane_mask, params.ego_length)
        a_self = idm_accel(ego.v, params.v_ref, fr.gap_f, fr.v_f, params)
        a_foll = idm_accel(fr.v_r, params.v_ref, fr.gap_r, ego.v, params)
        ok = (fr.gap_f > 0) & (fr.gap_r > 0) & (~fr.has_r | (a_foll >= -b_safe))
        return a_self, a_foll, ok, fr

    def plan(key, obs, state, params):
        del key, obs
        ego = state.ego
        sur = features.surroundings(ego, state.others, state.peds, params, lanes)
        cur = nearest_lane(ego.l, params.num_lanes, params.lane_width)
        onehot = lambda k: jnp.arange(lanes) == k  # noqa: E731
        a_cur, _, _, _ = accel_in(sur, onehot(cur), ego, params)
        best, best_gain = cur, jnp.asarray(threshold, jnp.float32)
        for d in (-1, 1):
            t = cur + d
            a_t, a_f, ok, _ = accel_in(sur, onehot(t), ego, params)
            gain = a_t - a_cur + politeness * a_f
            exists = (t >= 0) & (t < params.num_lanes)
            take = exists & ok & (gain > best_gain)
            best = jnp.where(take, t, best)
            best_gain = jnp.where(take, gain, best_gain)
        centre = lane_centres(params.num_lanes, params.lane_width, lanes)
        changing = jnp.abs(ego.l - centre[ego.target_lane]) > 0.1
        target = jnp.where(changing, ego.target_lane, best)
        path = jnp.argmin(jnp.abs(env.path_ends(params) - centre[target])).astype(jnp.int32)
        # Speed from IDM in all lanes the ego will occupy (current and target).
        a_tgt, _, _, _ = accel_in(sur, onehot(cur) | onehot(target), ego, params)
        t_h = cfg.spec.horizon
        want = ego.v * jnp.cos(ego.yaw) * t_h + 0.5 * a_tgt * t_h**2
        spans = env.speed_spans(ego, params)
        speed = jnp.argmin(jnp.abs(spans - want)).astype(jnp.int32)
        return jnp.stack([path, speed])

    return plan

"""Planners compared in section 4, all on the same candidate grid, features and reward.

Every planner is a pure function ``plan(key, obs, state, params) -> action (2,) int32`` for one
scenario (``jax.vmap`` it over scenarios):

* :func:`learned_planner`: the two trained networks, argmax (section 3.3.1);
* :func:`rule_based_planner`: the paper's rule-based method: at every decision it scores all
  ``C_p x C_s`` coupled candidates with the reward of eq. 21 over the candidate's horizon,
  checking safety (eqs. 22-23) and collisions along the whole candidate against a prediction
  of the others (:func:`predict_others`), and takes the best that does not collide (greedy:
  each moment optimal; docs/paper_notes.md, "The rule-based planner");
* :func:`checked_planner`: the learned planner behind the rule-based planner's safety check
  (the networks decide among the candidates that check finds free of contact);
* :func:`idm_mobil_planner`: the classic rule-based driver: IDM for the speed and MOBIL for the
  lane, mapped onto the nearest candidate so that it drives with the same kinematics.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from jaxplan.agents import networks as nets
from jaxplan.agents.networks import Networks
from jaxplan.planning.candidates import station_profile
from jaxplan.sim import features, reward
from jaxplan.sim.collision import ego_collision, off_road, wrap_ds
from jaxplan.sim.env import EnvState, TrafficEnv, traced_once
from jaxplan.sim.fastmath import materialise, sin_cos
from jaxplan.sim.features import Observation
from jaxplan.sim.traffic import (
    bend_speed,
    idm_accel,
    safe_distance,
    traffic_step,
    walker_lateral_at,
)
from jaxplan.sim.types import Ego, EnvParams, lane_centres, lateral_velocity, nearest_lane

__all__ = [
    "COLLIDES",
    "RAW_FLOOR",
    "candidate_scores",
    "checked_planner",
    "idm_mobil_planner",
    "keep_lane_planner",
    "learned_planner",
    "predict_others",
    "rule_based_planner",
]

Planner = Callable[[jax.Array, Observation, EnvState, EnvParams], jax.Array]


def learned_planner(networks: Networks, net_params: dict) -> Planner:
    """The decided behaviour of the trained networks (argmax of each)."""

    def plan(key, obs, state, params):
        del key, state, params
        return networks.greedy_action(net_params, obs)

    return plan


def keep_lane_planner(env: TrafficEnv, networks: Networks, net_params: dict) -> Planner:
    """The keep-lane path with the lane-keep network's greedy speed for it (no lane-change
    network: the planner of a workdir trained with ``train.phases=('lane_keep',)``)."""

    def plan(key, obs, state, params):
        del key
        path = env.keep_lane_action(state, params)
        return jnp.stack([path, nets.greedy(networks.lk_logits(net_params, obs, path))], -1)

    return plan


RAW_FLOOR = -100.0  # eq. 23 as printed is unbounded; the planner ranks with this floor [-]
COLLIDES = -1.0e6  # rank offset of a candidate that collides within its horizon [-]


def predict_others(state: EnvState, params: EnvParams, dt: float):
    """Prediction of the others over a candidate's horizon: a function ``t -> (others, peds)``.

    Every moving vehicle keeps the acceleration the traffic model gives it now (its IDM
    behind its leader, the ego included; MOBIL off: one step of ``traffic_step`` of ``dt``
    seconds), stopping at speed 0, and keeps the lateral speed of a lane change in progress
    until it reaches the target lane's centre. A vehicle ahead of the ego never accelerates in
    the prediction (a braking leader keeps braking; a faster one is not assumed to pull away).
    Parked vehicles stand; pedestrians keep their velocity (a waiting one waits; a free walker
    turns back at its turn-around points: ``traffic.walker_lateral_at``).

    Args:
        state: the scene now; params: its params; dt: step used to read the accelerations [s].

    Returns:
        ``at(t)`` -> ``(others, peds)`` predicted ``t`` seconds ahead (``t`` a scalar [s]).
    """
    o, p = state.others, state.peds
    ring = params.ring_length
    nxt = traffic_step(jax.random.PRNGKey(0), o, state.ego, params.replace(mobil_rate=0.0), dt, p)
    moves = o.active & ~o.parked
    accel = jnp.where(moves, (nxt.v - o.v) / dt, 0.0)
    ahead = wrap_ds(o.s - state.ego.s, ring) > 0.0
    accel = jnp.where(ahead, jnp.minimum(accel, 0.0), accel)
    lat_v = jnp.where(moves, (nxt.l - o.l) / dt, 0.0)
    target_l = (0.5 * (params.num_lanes - 1.0) - o.target_lane) * params.lane_width
    cos = jnp.cos(o.yaw)

    def at(t):
        t_move = jnp.where(accel < 0.0, jnp.minimum(t, o.v / jnp.maximum(-accel, 1e-6)), t)
        travel = jnp.where(moves, o.v * t_move + 0.5 * accel * t_move**2, 0.0)
        l = o.l + lat_v * t
        l = jnp.where(lat_v > 0.0, jnp.minimum(l, target_l), l)
        l = jnp.where(lat_v < 0.0, jnp.maximum(l, target_l), l)
        others = o.replace(
            s=jnp.mod(o.s + travel * cos, ring),
            l=jnp.where(moves, l, o.l),
            v=jnp.where(moves, jnp.maximum(o.v + accel * t, 0.0), o.v),
        )
        peds = p.replace(
            s=p.s + jnp.where(p.active, p.vs * t, 0.0),
            l=jnp.where(p.active, walker_lateral_at(p, t), p.l),
        )
        return others, peds

    return at


def _rear_contact(me: Ego, others, params: EnvParams) -> jax.Array:
    """(N,) bool: a contact with vehicle k would be k running into the ego's rear.

    As :func:`jaxplan.sim.collision.collision_kind` decides *rear*: the bodies overlap less
    along the road than across it and k is behind.
    """
    ds = wrap_ds(others.s - me.s, params.ring_length)
    pen_s = 0.5 * (params.ego_length + others.length) - jnp.abs(ds)
    pen_l = params.ego_half_width + others.half_width - jnp.abs(others.l - me.l)
    return (pen_s <= pen_l) & (ds < 0.0)


def _safety_along(env: TrafficEnv, state: EnvState, params: EnvParams, grid) -> tuple:
    """F (eq. 23, floored at ``RAW_FLOOR``) and contact of every candidate of ``grid`` at every
    planning instant of its horizon against :func:`predict_others`, ``(n_d d, C_p, C_s)`` each
    (float, bool); see :func:`candidate_scores` for the rules."""
    cfg = env.cfg
    spec = cfg.spec
    d = cfg.decision_steps
    n_d = spec.horizon_steps // d
    k_idx = jnp.arange(1, n_d * d + 1)
    ego = state.ego
    at = predict_others(state, params, spec.dt)
    end = ego.replace(l=grid.l[..., -1], yaw=grid.yaw[..., -1])

    def lanes_of(l_end, end_l):
        me = ego.replace(
            l=l_end, target_lane=nearest_lane(end_l, params.num_lanes, params.lane_width)
        )
        return features.ego_lanes(me, params, cfg.max_lanes)[1]

    lanes = jax.vmap(jax.vmap(lanes_of))(end.l, grid.end_l)  # (Cp, Cs, max_lanes)
    # Computed once and stored (fastmath.materialise): left to XLA's CPU fusion, the prediction
    # and the candidates' samples are recomputed inside the loop over every candidate sample and
    # body below (docs/experiments/perf_history.md, "Issue 10, 2026-12-17 morning": 2.9-3.0x per
    # chunk).
    # The sines and cosines of the headings too: the prediction keeps every vehicle's yaw.
    samples = materialise((grid.s, grid.l, grid.v, grid.yaw, lanes, sin_cos(grid.yaw)))
    others_trig = materialise(sin_cos(state.others.yaw))

    def at_time(k):
        t = k * spec.dt
        others, peds = materialise(at(t))
        rear_counts = t <= params.reaction_time + 1e-6
        # What the surroundings hold apart from the station differences (the lanes each
        # vehicle occupies, the speeds and sizes) does not depend on the candidate: computed
        # once per sample time, not in every candidate's search (docs/experiments/perf_history.md,
        # "the lanes of
        # the bodies"). The pedestrians' lanes do (a free walker's claim is the ego's:
        # traffic.claim_horizon), so one() replaces them with each candidate's own.
        sur_t = materialise(features.surroundings(ego, others, peds, params, cfg.max_lanes))
        body_s = materialise(jnp.concatenate([others.s, peds.s]))

        n_veh = others.s.shape[0]

        def one(s, l, v, yaw, own, trig):
            me = ego.replace(s=s, l=l, v=v, yaw=yaw)
            # A free walker's claim as the candidate's ego at this sample sees it (it ends for
            # an ego committed to clearing the walker: traffic.claim_horizon).
            ped_occ = features.claimed_lanes(peds, params, cfg.max_lanes, me)
            sur = sur_t.replace(
                ds=materialise(wrap_ds(body_s - s, params.ring_length)),
                occ=jnp.concatenate([sur_t.occ[:n_veh], ped_occ]),
            )
            fr = features.front_rear(sur, own, params.ego_length)
            f_front = reward.safety_score(fr.gap_f, safe_distance(v, fr.v_f, params), RAW_FLOOR)
            f_rear = reward.safety_score(fr.gap_r, safe_distance(fr.v_r, v, params), RAW_FLOOR)
            f = jnp.minimum(
                jnp.where(fr.has_f, f_front, 1.0),
                jnp.where(fr.has_r & rear_counts, f_rear, 1.0),
            )
            _, with_v, with_p = ego_collision(me, others, peds, params, (trig, others_trig))
            with_v = with_v & (rear_counts | ~_rear_contact(me, others, params))
            out = off_road(l, yaw, params.ego_length, params.ego_half_width, params, trig)
            return f, jnp.any(with_v) | jnp.any(with_p) | out

        g_s, g_l, g_v, g_yaw, g_lanes, (g_sin, g_cos) = samples
        at_k = (g_s[..., k], g_l[..., k], g_v[..., k], g_yaw[..., k], g_lanes)
        return jax.vmap(jax.vmap(one))(*at_k, (g_sin[..., k], g_cos[..., k]))

    return jax.vmap(at_time)(k_idx)  # (n_d d, Cp, Cs)


@traced_once
def candidate_scores(env: TrafficEnv, state: EnvState, params: EnvParams) -> dict:
    """Eq. 21 of every candidate over its horizon, with safety checked along the whole candidate.

    Jitted with the env static (:func:`jaxplan.sim.env.traced_once`): its trace, the largest of
    the rule-based planner, is kept and reused by every program of the process that scores
    candidates.

    The candidate is followed over its horizon ``T`` against :func:`predict_others`, and scored
    by the reward the environment would pay over the ``n_d = T / T_d`` decisions it spans if it
    were executed (docs/paper_notes.md, "The rule-based planner"):
    ``sum_d (F_d + lambda_e E_d) + lambda_c C``, where

    * ``F_d``: the worst eq. 23 over decision ``d``'s samples, as printed (unbounded; floored at
      ``RAW_FLOOR`` only to stay finite), of the front object and, during the rear vehicle's
      reaction time ``t_r`` only, of the rear vehicle, in the lanes the candidate ends in (its
      target lane and the lanes it occupies at its end). Eq. 22's rear safe distance already
      assumes the follower brakes after ``t_r``; holding it at its speed beyond that made every
      braking candidate look as unsafe as driving into the leader. Objects in the lane a lane
      change leaves are the collision check's business (eq. 22 on them would forbid steering
      away from a parked car that the ego could not stop for);
    * ``E_d``: eq. 24 of the candidate's speed at the end of decision ``d``;
    * ``C``: eq. 25 exactly as the environment charges the decision
      (:func:`jaxplan.sim.reward.comfort_parts`), once;
    * collides: any contact (vehicle, pedestrian, off the road) within the horizon, except a
      vehicle running into the ego's rear after ``t_r`` (it brakes by then). A colliding
      candidate ranks below every other.

    Returns:
        dict of ``(C_p, C_s)`` arrays: ``total`` (the score above; masked candidates -inf),
        ``rank`` (what the planner maximises: ``total``, or ``COLLIDES`` plus 10 x the time to
        the first contact plus the worst F for a candidate that collides; -inf where masked),
        ``safety`` (the worst F over the horizon floored at ``params.safety_floor``),
        ``safety_raw`` (unfloored), ``efficiency`` (mean of ``E_d``), ``comfort``,
        ``collides`` (bool), ``t_collide`` [s] (the horizon if none).
    """
    cfg = env.cfg
    spec = cfg.spec
    d = cfg.decision_steps
    n_d = spec.horizon_steps // d
    grid = env.candidates(state, params)  # (Cp, Cs, K)
    ego = state.ego
    f_k, crash_k = _safety_along(env, state, params, grid)  # (n_d d, Cp, Cs)
    f_dec = jnp.min(f_k.reshape((n_d, d) + f_k.shape[1:]), axis=1)  # (n_d, Cp, Cs)
    collides = jnp.any(crash_k, axis=0)
    first = jnp.argmax(crash_k, axis=0)
    t_collide = jnp.where(collides, (first + 1) * spec.dt, n_d * d * spec.dt)
    v_dec = jnp.moveaxis(grid.v[..., d : n_d * d + 1 : d], -1, 0)  # (n_d, Cp, Cs)
    e_dec = reward.efficiency(v_dec, params.v_ref)
    a_n_peak = reward.bend_accel(grid, env.cfg.decision_steps)
    comfort, _ = reward.comfort_parts(
        ego, grid.end_s, grid.end_l, params, spec.horizon, env.cfg.max_lanes, a_n_peak
    )
    total = jnp.sum(f_dec + params.lambda_e * e_dec, axis=0) + params.lambda_c * comfort
    safety_raw = jnp.min(f_dec, axis=0)
    rank = jnp.where(collides, COLLIDES + 10.0 * t_collide + safety_raw, total)
    path_ok, speed_ok = env.action_masks(ego, params)
    ok = path_ok[:, None] & speed_ok[None, :]
    return {
        "total": jnp.where(ok, total, -jnp.inf),
        "rank": jnp.where(ok, rank, -jnp.inf),
        "safety": jnp.maximum(safety_raw, params.safety_floor),
        "safety_raw": safety_raw,
        "efficiency": jnp.mean(e_dec, axis=0),
        "comfort": comfort,
        "collides": collides,
        "t_collide": t_collide,
    }


def _best(sc: dict, cs: int) -> jax.Array:
    """The rule-based planner's pick of :func:`candidate_scores`' ``sc``: the largest ``rank``;
    of candidates within ``1e-6`` of it (a tie) the safer (larger ``safety_raw``), then the
    lowest index. ``(2,)`` int32 ``(path, speed)``."""
    rank = sc["rank"].reshape(-1)
    tie = rank >= jnp.max(rank) - 1e-6
    flat = jnp.argmax(jnp.where(tie, sc["safety_raw"].reshape(-1), -jnp.inf))
    return jnp.stack([flat // cs, flat % cs]).astype(jnp.int32)


def rule_based_planner(env: TrafficEnv) -> Planner:
    """The paper's rule-based baseline: the best candidate of :func:`candidate_scores`.

    The largest ``rank``; of candidates within ``1e-6`` of it (a tie) the safer (larger
    ``safety_raw``), then the lowest index.
    """

    def plan(key, obs, state, params):
        del key, obs
        return _best(candidate_scores(env, state, params), env.cfg.spec.num_speed_total)

    return plan


def checked_planner(env: TrafficEnv, networks: Networks, net_params: dict) -> Planner:
    """The learned planner behind the rule-based planner's safety check (a shield).

    Every candidate is followed over its horizon against :func:`predict_others` as the
    rule-based planner follows it (:func:`candidate_scores`: any contact with a vehicle, a
    pedestrian or the road's edge). The networks decide as :func:`learned_planner` does, among
    the candidates without a contact that the observation's masks allow (the lane-change
    network over the paths that hold one, the lane-keep network over that path's); where the
    masks allow none, among every candidate without a contact; where every candidate has a
    contact, the rule-based planner's pick (the latest, then the safest contact). It costs a
    rule-based decision and a learned one.
    """
    cs = env.cfg.spec.num_speed_total

    def plan(key, obs, state, params):
        del key
        sc = candidate_scores(env, state, params)
        free = ~sc["collides"] & jnp.isfinite(sc["total"])  # (C_p, C_s)
        allowed = obs.path_mask[:, None] & obs.speed_mask[None, :] & obs.walker_clear
        ok = jnp.where(jnp.any(free & allowed), free & allowed, free)
        rule = _best(sc, cs)
        pick = (jnp.arange(ok.shape[0])[:, None] == rule[0]) & (jnp.arange(cs)[None, :] == rule[1])
        ok = jnp.where(jnp.any(ok), ok, pick)
        lc = networks.lc_actor.apply(net_params["lc_actor"], obs.lc)
        path = nets.greedy(nets.masked_logits(lc, jnp.any(ok, axis=-1)))
        lk = networks.lk_actor.apply(net_params["lk_actor"], nets.lk_input(obs, path))
        return jnp.stack([path, nets.greedy(nets.masked_logits(lk, ok[path]))]).astype(jnp.int32)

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
    to both the new leader and the new follower, and no change starts at a crossing (a
    pedestrian walking across the road within the ego's stopping distance to a standing
    object by eq. 22 plus ``min_path_length`` ahead, or beside it): the ego waits in its
    lane, as the rules of the road ask. A change in progress is kept.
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
        # No lane change at a crossing: while a pedestrian walking across the road is within
        # the ego's stopping distance plus one lane change (a path spans at least
        # min_path_length) ahead, or not yet passed, the ego waits in its lane.
        peds = state.peds
        gap_p = wrap_ds(peds.s - ego.s, params.ring_length) - 0.5 * params.ego_length - peds.radius
        edge = 0.5 * params.num_lanes * params.lane_width + peds.radius
        crosser = peds.active & (lateral_velocity(peds) != 0.0) & (jnp.abs(peds.l) <= edge + 1.0)
        reach = safe_distance(ego.v, jnp.zeros_like(ego.v), params) + params.min_path_length
        near = (gap_p > -params.ego_length - 2.0 * peds.radius) & (gap_p < reach)
        at_crossing = jnp.any(crosser & near)
        best, best_gain = cur, jnp.asarray(threshold, jnp.float32)
        for step in (-1, 1):
            t = cur + step
            a_t, a_f, ok = accel_in(sur, onehot(t), ego, v_des, params)
            gain = a_t - a_cur + politeness * a_f
            exists = (t >= 0) & (t < params.num_lanes)
            take = exists & ok & ~at_crossing & (gain > best_gain)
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

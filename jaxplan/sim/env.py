"""The traffic environment: a stateless, gymnax-1.0-shaped simulator of one scenario.

``reset(key, params) -> (obs, state)`` and ``step(key, state, action, params) -> (obs, state,
reward, terminated, truncated, info)``; batch with ``jax.vmap(env.step, in_axes=(0, 0, 0, None))``
(or ``0`` for params that differ per scenario). Auto-reset happens in :meth:`TrafficEnv.step`,
the only place; ``info["final_obs"]`` keeps the pre-reset observation for bootstrapping.

One decision (``T_d = decision_steps x T_p = 0.5 s``): the ego builds its ``C_p x C_s``
candidates (section 2), follows the chosen trajectory ``(i, j)`` for ``decision_steps`` planning
periods (receding horizon: the rest of the 2 s plan is dropped and re-planned), while the
others move with IDM + MOBIL and the pedestrians walk; collisions are checked at every planning
period. Then the reward (eqs. 21-25) and the next observation (section 3.2).
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
from flax import struct
from jax.experimental import checkify

from jaxplan import params as table
from jaxplan.planning.candidates import (
    CandidateSpec,
    SpeedPlans,
    Trajectories,
    action_names,
    couple,
    path_end_offsets,
    speed_plans,
    station_profile,
)
from jaxplan.sim import features, reward
from jaxplan.sim.collision import collision_kind, ego_collision, off_road, walker_contact
from jaxplan.sim.fastmath import (
    materialise,
    ring_mod,
    rng_randint,
    rng_split,
    rng_uniform,
    sin_cos,
    wrap_ds,
)
from jaxplan.sim.traffic import (
    crossing_clear,
    pedestrians_step,
    safe_speed,
    traffic_step,
    walker_lateral_at,
)
from jaxplan.sim.types import (
    Ego,
    EnvParams,
    HumanInput,
    Pedestrians,
    Vehicles,
    lane_centres,
    lane_valid,
    nearest_lane,
    road_curvature,
)
from jaxplan.sim.validate import checked_state, state_flag

LANE_ACTIONS = ("relative", "absolute")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Static settings: they fix array shapes or Python control flow, so they are not traced.

    The defaults are the default config's (``jaxplan/configs/default.py``): both read them from
    :mod:`jaxplan.params`.
    """

    spec: CandidateSpec = CandidateSpec()  # candidate grid sizes and T_p
    decision_steps: int = table.DECISION_STEPS  # planning periods per decision, T_d / T_p [-]
    horizon: int = table.EPISODE_DECISIONS  # decisions per episode, H_d / T_d [-]
    max_lanes: int = table.default("num_lanes")  # lane slots in the observation [-]
    max_vehicles: int = table.default("num_active")  # vehicle slots [-]
    max_pedestrians: int = 2  # pedestrian slots [-]
    spawn_slots: int = 24  # random reset: slots per lane on the ring [-]
    traffic_substeps: int = 1  # updates of the other traffic per decision (divides decision_steps)
    reward_split: str = table.REWARD_SPLIT  # per-network rewards, see jaxplan.sim.reward [-]
    lane_actions: str = table.LANE_ACTIONS  # path i = lane offset i - (C_p - 1) / 2, or "absolute"
    lane_change_check: bool = table.LANE_CHANGE_CHECK  # the path mask hides unsafe changes [-]
    walker_shield: bool = table.WALKER_SHIELD  # the masks hide candidates that hit a walker [-]

    def __post_init__(self):
        checks = [
            ("decision_steps", self.decision_steps >= 1, "an int >= 1"),
            (
                "decision_steps",
                self.decision_steps <= self.spec.horizon_steps,
                f"<= spec.horizon_steps = {self.spec.horizon_steps}",
            ),
            ("horizon", self.horizon >= 1, "an int >= 1"),
            ("max_lanes", self.max_lanes >= 1, "an int >= 1"),
            ("max_vehicles", self.max_vehicles >= 1, "an int >= 1"),
            ("max_pedestrians", self.max_pedestrians >= 1, "an int >= 1 (slots may be inactive)"),
            ("spawn_slots", self.spawn_slots >= 4, "an int >= 4"),
            (
                "traffic_substeps",
                self.traffic_substeps >= 1 and self.decision_steps % self.traffic_substeps == 0,
                f"an int >= 1 that divides decision_steps = {self.decision_steps}",
            ),
            ("reward_split", self.reward_split in reward.SPLITS, f"one of {reward.SPLITS}"),
            ("lane_actions", self.lane_actions in LANE_ACTIONS, f"one of {LANE_ACTIONS}"),
            (
                "spec",
                self.lane_actions != "relative" or self.spec.num_path % 2 == 1,
                f"num_path (C_p = {self.spec.num_path}) must be odd with relative lane actions "
                "(the own lane in the middle; a 2-lane road is C_p = 3 with a side masked)",
            ),
        ]
        for name, ok, allowed in checks:
            if not ok:
                raise ValueError(f"EnvConfig.{name}={getattr(self, name)!r} is invalid: {allowed}")

    @property
    def decision_period(self) -> float:
        """T_d [s]."""
        return self.decision_steps * self.spec.dt


@struct.dataclass
class EnvState:
    """One scenario."""

    ego: Ego
    others: Vehicles  # (N,)
    peds: Pedestrians  # (M,)
    t: jax.Array  # int32 decisions taken in this episode
    # Human in the loop (jaxplan.play): off by default, a traced switch (types.HumanInput).
    human: HumanInput = struct.field(default_factory=HumanInput.off)


def traced_once(fn):
    """``jax.jit`` with the env (the first argument) static: one trace per config and input
    shapes in a process.

    :meth:`TrafficEnv.step_env`, :meth:`TrafficEnv.observe`, :meth:`TrafficEnv.reset_env` and
    the rule-based planner's ``candidate_scores`` are called by many programs of one process
    (training's rollout and the branch estimator, every planner and stage of ``eval.py``, the
    tests). Tracing one of them costs seconds, and the persistent compilation cache skips XLA's
    compile, never Python's trace. As a nested ``jit`` (the env static: envs compare by type
    and config) its trace, taken per scene under ``vmap``, is kept by JAX and reused by every
    later program, whatever its batch size (docs/experiments/perf_history.md, "2026-12-21: each env
    function
    traced once per process"). XLA inlines the nested call when it compiles, so the compiled
    programs do the same work. ``jax.jit`` keeps ``fn``'s name and docstring.
    """
    return jax.jit(fn, static_argnums=0)


class TrafficEnv:
    """The multi-lane traffic environment of sections 2-3.2 (see module docstring).

    Envs are equal when their types and configs are (the key of the traces
    the :func:`traced_once` functions keep).
    """

    def __init__(self, cfg: EnvConfig = EnvConfig()):
        self.cfg = cfg

    def __eq__(self, other) -> bool:
        return type(other) is type(self) and other.cfg == self.cfg

    def __hash__(self) -> int:
        return hash((type(self), self.cfg))

    # ----------------------------------------------------------------------------- helpers
    @property
    def num_actions(self) -> tuple[int, int]:
        """(C_p, C_s) with the emergency speed candidate counted."""
        return self.cfg.spec.num_path, self.cfg.spec.num_speed_total

    @property
    def relative(self) -> bool:
        return self.cfg.lane_actions == "relative"

    def action_names(self, accel: float, decel: float) -> dict:
        """A name per action index of this env's grid (``candidates.action_names``).

        ``accel`` / ``decel``: the config's a_e / d_e (``cfg.candidates``).
        """
        c = self.cfg
        return action_names(c.spec, c.lane_actions, accel, decel, c.max_lanes)

    @property
    def lc_rows(self) -> int:
        """Lane rows of the lane-change input: C_p relative lanes, or every lane slot."""
        return self.cfg.spec.num_path if self.relative else self.cfg.max_lanes

    @property
    def obs_dims(self) -> tuple[int, int]:
        """(lane-change input size, lane-keep input size)."""
        return features.lc_dim(self.lc_rows), features.LK_DIM

    def default_params(self) -> EnvParams:
        return EnvParams()

    def ref_lane(self, ego: Ego, params: EnvParams) -> jax.Array:
        """The lane relative actions count from: the one the ego keeps or changes into.

        Held within one lane of the lane nearest to the ego, so that a path always leads back
        to the lane the ego is in (which the gap check always passes). Changes chosen one after
        another while standing (the lateral motion follows the station, so a stopped ego does
        not move sideways) can leave the target two lanes away; counted from it, no path led
        to the ego's lane and every one could be masked (issue 38).
        """
        near = nearest_lane(ego.l, params.num_lanes, params.lane_width)
        ref = jnp.clip(ego.target_lane, near - 1, near + 1)
        return jnp.clip(ref, 0, params.num_lanes - 1).astype(jnp.int32)

    def path_lanes(self, ego: Ego, params: EnvParams) -> tuple[jax.Array, jax.Array]:
        """Lane each path candidate leads to and whether it exists, ``(C_p,)`` int32 / bool.

        Relative: candidate ``i`` is ``i - (C_p - 1) / 2`` lanes to the left of
        :meth:`ref_lane` (index 0 is the rightmost, the middle one keeps the lane). Absolute
        (``C_p == max_lanes``): candidate ``i`` is lane ``i``. Otherwise (absolute, other C_p) the
        lane nearest to each eq. 3 end offset.
        """
        cfg = self.cfg
        cp = cfg.spec.num_path
        if self.relative:
            offset = jnp.arange(cp, dtype=jnp.int32) - (cp - 1) // 2
            lanes = self.ref_lane(ego, params) - offset  # lane index grows to the right
        elif cp == cfg.max_lanes:
            lanes = jnp.arange(cp, dtype=jnp.int32)
        else:
            lanes = nearest_lane(self._eq3_ends(params), params.num_lanes, params.lane_width)
        valid = (lanes >= 0) & (lanes < params.num_lanes)
        return lanes, valid

    def _eq3_ends(self, params: EnvParams) -> jax.Array:
        half = 0.5 * (params.num_lanes - 1.0) * params.lane_width
        return path_end_offsets(-half, half, self.cfg.spec.num_path)[::-1]

    def path_ends(self, ego: Ego, params: EnvParams) -> jax.Array:
        """End lateral offsets of the path candidates, (C_p,) [m].

        Candidates that lead to a lane the road does not have end in the nearest lane that
        exists (their action is masked, see :meth:`action_masks`).
        """
        cfg = self.cfg
        if not self.relative and cfg.spec.num_path != cfg.max_lanes:
            return self._eq3_ends(params)
        lanes, _ = self.path_lanes(ego, params)
        lanes = jnp.clip(lanes, 0, params.num_lanes - 1).astype(jnp.int32)
        return lane_centres(params.num_lanes, params.lane_width, cfg.max_lanes)[lanes]

    def path_index_for_lane(self, ego: Ego, params: EnvParams, lane: jax.Array) -> jax.Array:
        """The path candidate that leads to ``lane`` (or nearest to it), int32."""
        lanes, valid = self.path_lanes(ego, params)
        err = jnp.where(valid, jnp.abs(lanes - lane), 10**6)
        return jnp.argmin(err).astype(jnp.int32)

    def keep_lane_action(self, state: EnvState, params: EnvParams) -> jax.Array:
        """The path candidate that keeps the ego's lane (int32).

        Relative actions: the middle candidate. Absolute: the candidate ending nearest to the
        centre of the lane the ego is nearest to.
        """
        if self.relative:
            return jnp.asarray((self.cfg.spec.num_path - 1) // 2, jnp.int32)
        ego = state.ego
        centre = lane_centres(params.num_lanes, params.lane_width, self.cfg.max_lanes)[
            nearest_lane(ego.l, params.num_lanes, params.lane_width)
        ]
        return jnp.argmin(jnp.abs(self.path_ends(ego, params) - centre)).astype(jnp.int32)

    def speed_plans(self, ego: Ego, params: EnvParams) -> SpeedPlans:
        """End conditions of the speed candidates, each (C_s,) (eqs. 7-9)."""
        vs = ego.v * sin_cos(ego.yaw)[1]
        return speed_plans(vs, params.accel, params.decel, params.max_decel, self.cfg.spec)

    def speed_spans(self, ego: Ego, params: EnvParams) -> jax.Array:
        """End-station spans of the speed candidates, (C_s,) [m] (eqs. 8-9)."""
        return self.speed_plans(ego, params).span

    def road_kappa(self, params: EnvParams):
        """Station -> road curvature [1/m] of this scenario (for the candidates' a_n)."""
        return lambda s: road_curvature(params, s)

    def _couple(self, ego: Ego, l_end, plans: SpeedPlans, params: EnvParams) -> Trajectories:
        return couple(
            ego.s,
            ego.l,
            ego.v,
            ego.yaw,
            l_end,
            plans.span,
            self.cfg.spec,
            params.min_path_length,
            v_end=plans.v_end,
            t_stop=plans.t_stop,
            road_kappa=self.road_kappa(params),
        )

    def candidates(self, state: EnvState, params: EnvParams) -> Trajectories:
        """The full ``C_p x C_s`` grid of the ego's coupled trajectories (eq. 11)."""
        ego = state.ego
        plans = self.speed_plans(ego, params)
        plans = jax.tree.map(lambda x: x[None, :], plans)
        return self._couple(ego, self.path_ends(ego, params)[:, None], plans, params)

    def action_masks(self, ego: Ego, params: EnvParams) -> tuple[jax.Array, jax.Array]:
        """(path mask (C_p,), speed mask (C_s,)) bool: True where the action is allowed.

        Paths: the lane exists. Speeds (feasibility): on the lane-keeping path the candidate's
        normal acceleration from the road's curvature stays within ``max_lat_accel`` over the
        decision; the lowest candidate (the hardest braking) is always allowed.
        """
        _, path_mask = self.path_lanes(ego, params)
        cfg = self.cfg
        d = cfg.decision_steps
        plans = self.speed_plans(ego, params)
        t_k = jnp.arange(1, d + 1, dtype=jnp.float32) * cfg.spec.dt
        vs = ego.v * sin_cos(ego.yaw)[1]
        q, s_dot, _ = station_profile(vs, plans.span, plans.v_end, plans.t_stop, t_k)
        kappa_r = road_curvature(params, ego.s + q)
        kappa = kappa_r / jnp.maximum(1.0 - kappa_r * ego.l, 1e-3)
        a_n = jnp.max(jnp.abs(kappa) * s_dot**2, axis=-1)  # (C_s,)
        speed_mask = (a_n <= params.max_lat_accel) | (jnp.arange(a_n.shape[0]) == 0)
        return path_mask, speed_mask

    def walker_clear(
        self, state: EnvState, params: EnvParams, path_mask: jax.Array, speed_mask: jax.Array
    ) -> jax.Array:
        """``(C_p, C_s)`` bool: the allowed candidates that keep clear of the walkers.

        Every candidate of the grid (eq. 11) is followed over its horizon, sample by sample,
        against each pedestrian's predicted position (its velocity along the road kept, its
        lateral walk by :func:`~jaxplan.sim.traffic.walker_lateral_at`: a free walker turns
        back at its turn-around points, a crossing one walks on to the far kerb, a waiting one
        waits), with the body contact of :func:`~jaxplan.sim.collision.ego_collision`. The
        candidates without a contact within the horizon are clear; where every allowed one
        (``path_mask x speed_mask``) has a contact, those whose first contact comes last. So
        the result always holds an allowed candidate, and only allowed ones.
        """
        spec = self.cfg.spec
        grid = self.candidates(state, params)  # (Cp, Cs, K), sample k at k T_p
        peds = state.peds
        t = jnp.arange(grid.s.shape[-1], dtype=jnp.float32) * spec.dt  # (K,)
        p_s = peds.s[None, :] + jnp.where(peds.active, peds.vs, 0.0)[None, :] * t[:, None]
        p_l = jax.vmap(lambda tk: walker_lateral_at(peds, tk))(t)  # (K, M)
        touch = walker_contact(grid.s, grid.l, grid.yaw, p_s, p_l, peds, params)  # (Cp, Cs, K)
        k_max = touch.shape[-1]
        first = jnp.where(jnp.any(touch, -1), jnp.argmax(touch, -1), k_max)  # (Cp, Cs)
        allowed = path_mask[:, None] & speed_mask[None, :]
        best = jnp.max(jnp.where(allowed, first, -1))
        return allowed & (first >= best)

    @traced_once
    def observe(self, state: EnvState, params: EnvParams) -> features.Observation:
        cfg = self.cfg
        ego = state.ego
        if self.relative:
            rows, row_valid = self.path_lanes(ego, params)
        else:
            rows = jnp.arange(cfg.max_lanes, dtype=jnp.int32)
            row_valid = lane_valid(params.num_lanes, cfg.max_lanes)
        sur = features.surroundings(ego, state.others, state.peds, params, cfg.max_lanes)
        path_mask, speed_mask = self.action_masks(ego, params)
        targets = jnp.clip(self.path_lanes(ego, params)[0], 0, params.num_lanes - 1)
        # The lateral quartic of the uniform-motion candidate (eq. 4 with eq. 8's span v T).
        span = ego.v * sin_cos(ego.yaw)[1] * cfg.spec.horizon_steps * cfg.spec.dt
        obs = features.observe(
            ego,
            state.others,
            state.peds,
            params,
            cfg.max_lanes,
            rows,
            row_valid,
            path_mask,
            speed_mask,
            path_ends=self.path_ends(ego, params),
            path_targets=targets.astype(jnp.int32),
            keep_idx=self.keep_lane_action(state, params),
            path_length=jnp.maximum(span, params.min_path_length),
            gap_check=cfg.lane_change_check,
            sur=sur,
        )
        if cfg.walker_shield:
            clear = self.walker_clear(state, params, obs.path_mask, obs.speed_mask)
            obs = obs.replace(path_mask=jnp.any(clear, axis=-1), walker_clear=clear)
        return obs

    # ----------------------------------------------------------------------------- reset
    def reset(self, key: jax.Array, params: EnvParams):
        state = self.reset_env(key, params)
        return self.observe(state, params), state

    @traced_once
    def reset_env(self, key: jax.Array, params: EnvParams) -> EnvState:
        """Random dense traffic on the ring: the ego at station 0, the others in random slots.

        Each vehicle is parked (static, in its lane) with probability ``params.parked_prob``.
        With probability ``params.obstacle_prob`` vehicle 0 is parked in the ego's lane, 2-5
        spawn slots ahead of it (an obstacle to overtake).
        Speeds are drawn, then capped so that every vehicle and the ego start at least the safe
        distance of eq. 22 behind whatever is ahead in their lane, as if it stood still (outside
        hard mode). Each pedestrian slot is used with probability ``params.ped_prob``: a
        crossing pedestrian (``ped_cross_prob``) waits on a kerb of a random crossing; the others
        walk along a footway 1.5 m outside the road, or, with probability
        ``params.walker_lane_prob`` (always in hard mode), inside the outer lane 0.6 m from the
        edge (as in the curved scenario of section 4.1). In hard mode the crossing ones jaywalk.
        """
        cfg = self.cfg
        n, m, lanes, slots = cfg.max_vehicles, cfg.max_pedestrians, cfg.max_lanes, cfg.spawn_slots
        keys = rng_split(key, 14)
        k_lane, k_v, k_slot, k_jit, k_des, k_frac, k_coop, k_park = keys[:8]
        k_ped, k_ped_s, k_ped_side, k_ped_dir, k_ped_cross, k_ped_wait = keys[8:]
        f32 = jnp.float32
        hard = params.hard > 0.5
        ego_lane = rng_randint(k_lane, (), 0, params.num_lanes)
        centres = lane_centres(params.num_lanes, params.lane_width, lanes)
        # Slots: lane-major; the ego's slot, the two ahead of it and the one behind are kept
        # free, and the slots beside and just ahead of it in the other lanes.
        ids = jnp.arange(lanes * slots)
        lane_of, slot_of = ids // slots, ids % slots
        near = (slot_of <= 1) | (slot_of == slots - 1)
        blocked = ((lane_of == ego_lane) & ((slot_of <= 2) | (slot_of == slots - 1))) | near
        p = ((lane_of < params.num_lanes) & ~blocked).astype(f32)
        # Uniform sampling without replacement among the allowed slots: the n largest of
        # uniform noise (blocked slots can never win).
        noise = jnp.where(p > 0, rng_uniform(k_slot, p.shape), -1.0)
        # An obstacle scene (probability obstacle_prob): vehicle 0 is parked in the ego's lane,
        # 2-5 slots ahead, so the ego comes up behind it at speed (an overtaking decision).
        k_on, k_at = rng_split(rng_split(key, 15)[14], 2)
        obstacle = (rng_uniform(k_on, ()) < params.obstacle_prob) & (params.num_active >= 1)
        obstacle_id = ego_lane * slots + rng_randint(k_at, (), 2, 6)
        noise = jnp.where(obstacle & (ids == obstacle_id), 2.0, noise)  # chosen first
        _, chosen = jax.lax.top_k(noise, n)
        spacing = params.ring_length / slots
        jitter = 0.5 * jnp.maximum(spacing - params.min_spawn_gap, 0.0)
        s = ring_mod(
            slot_of[chosen] * spacing + rng_uniform(k_jit, (n,), -jitter, jitter),
            params.ring_length,
        )
        lane = lane_of[chosen].astype(jnp.int32)
        v_des = rng_uniform(k_des, (n,), params.v_des_lo, params.v_des_hi)
        active = jnp.arange(n) < params.num_active
        parked = active & (rng_uniform(k_park, (n,)) < params.parked_prob)
        parked = parked | (active & obstacle & (jnp.arange(n) == 0))
        v_des = jnp.where(parked, 0.0, v_des)
        v = v_des * rng_uniform(k_frac, (n,), 0.7, 1.0)
        ego_v = rng_uniform(k_v, (), params.ego_v_lo, params.ego_v_hi)
        v, ego_v = self._safe_spawn_speeds(s, lane, v, active, ego_lane, ego_v, params)
        ego = Ego(
            s=jnp.zeros((), f32),
            l=centres[ego_lane],
            v=ego_v,
            yaw=jnp.zeros((), f32),
            a_tau=jnp.zeros((), f32),
            a_n=jnp.zeros((), f32),
            target_lane=ego_lane.astype(jnp.int32),
            path_idx=jnp.zeros((), jnp.int32),  # the keep-lane candidate, set below
            speed_idx=jnp.asarray(cfg.spec.uniform_index or 0, jnp.int32),
        )
        others = Vehicles(
            s=s,
            l=centres[lane],
            v=v,
            yaw=jnp.zeros((n,), f32),
            v_des=v_des,
            lane=lane,
            target_lane=lane,
            length=jnp.full((n,), params.ego_length, f32),
            half_width=jnp.full((n,), params.ego_half_width, f32),
            coop=rng_uniform(k_coop, (n,), params.coop_lo, params.coop_hi),
            active=active,
            parked=parked,
        )
        peds = self._spawn_pedestrians(
            (k_ped, k_ped_s, k_ped_side, k_ped_dir, k_ped_cross, k_ped_wait), m, hard, params
        )
        state = EnvState(ego=ego, others=others, peds=peds, t=jnp.zeros((), jnp.int32))
        return state.replace(ego=ego.replace(path_idx=self.keep_lane_action(state, params)))

    def _safe_spawn_speeds(self, s, lane, v, active, ego_lane, ego_v, params: EnvParams):
        """Caps each speed so the gap ahead in its lane is eq. 22's safe distance to a standstill.

        The vehicles and the ego (at station 0) are lined up per lane; each moving body is
        capped at :func:`~jaxplan.sim.traffic.safe_speed` of its bumper gap to the next body
        ahead in its lane as if that one stood still, which holds whatever the leader's speed.
        Hard mode keeps the drawn speeds.
        """
        ring = params.ring_length
        s_all = jnp.concatenate([s, jnp.zeros((1,), jnp.float32)])
        lane_all = jnp.concatenate([lane, jnp.reshape(ego_lane, (1,)).astype(jnp.int32)])
        act_all = jnp.concatenate([active, jnp.ones((1,), bool)])
        ds = wrap_ds(s_all[None, :] - s_all[:, None], ring)  # [i, j]: j ahead of i if > 0
        same = (lane_all[:, None] == lane_all[None, :]) & act_all[None, :]
        ahead = same & (ds > 0.0) & ~jnp.eye(s_all.shape[0], dtype=bool)
        gap = jnp.min(jnp.where(ahead, ds, jnp.inf), axis=1) - params.ego_length
        cap = jnp.where(jnp.isfinite(gap), safe_speed(gap, 0.0, params), jnp.inf)
        cap = jnp.where(params.hard > 0.5, jnp.inf, cap)
        return jnp.minimum(v, cap[:-1]), jnp.minimum(ego_v, cap[-1])

    def _spawn_pedestrians(self, keys, m: int, hard, params: EnvParams) -> Pedestrians:
        k_ped, k_s, k_side, k_dir, k_cross, k_wait = keys
        f32 = jnp.float32
        z = jnp.zeros((m,), f32)
        edge = 0.5 * params.num_lanes * params.lane_width
        side = jnp.where(rng_uniform(k_side, (m,)) < 0.5, 1.0, -1.0)
        direction = jnp.where(rng_uniform(k_dir, (m,)) < 0.5, 1.0, -1.0)
        crossing = rng_uniform(k_cross, (m,)) < params.ped_cross_prob
        kerb = edge + 0.5
        # Walkers: on the footway, or inside the outer lane (hard mode, or w.p. walker_lane_prob,
        # from a key split off k_side so that no other draw changes); crossers: on a kerb.
        in_lane = hard | (rng_uniform(rng_split(k_side)[1], (m,)) < params.walker_lane_prob)
        walk_l = side * jnp.where(in_lane, edge - 0.6, edge + 1.5)
        # Pedestrians start at least 30 m from the ego so that no scene starts in a collision.
        ped_s = rng_uniform(k_s, (m,), 30.0, params.ring_length - 30.0)
        return Pedestrians(
            s=ped_s,
            l=jnp.where(crossing, side * kerb, walk_l),
            vs=jnp.where(crossing, 0.0, direction * params.ped_speed),
            vl=jnp.where(crossing, -side * params.ped_speed, 0.0),
            l_lo=jnp.where(crossing, -kerb, z - 100.0),
            l_hi=jnp.where(crossing, kerb, z + 100.0),
            radius=z + 0.3,
            active=rng_uniform(k_ped, (m,)) < params.ped_prob,
            crossing=crossing,
            walking=~crossing,
            wait=jnp.where(crossing, rng_uniform(k_wait, (m,), 0.0, params.ped_dwell), 0.0),
        )

    # ----------------------------------------------------------------------------- step
    def step(self, key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams):
        """One decision with auto-reset (the only place it happens).

        ``info`` is :meth:`step_env`'s plus ``final_obs`` and ``final_state``: the observation
        and state before the reset (equal to the returned ones where the episode goes on).
        """
        k_step, k_reset = rng_split(key)
        state_next, rew, terminated, info = self.step_env(k_step, state, action, params)
        truncated = (state_next.t >= self.cfg.horizon) & ~terminated
        done = terminated | truncated
        final_obs = self.observe(state_next, params)
        state_reset = self.reset_env(k_reset, params)
        state_out = jax.tree.map(lambda r, s: jnp.where(done, r, s), state_reset, state_next)
        obs_out = jax.tree.map(
            lambda r, s: jnp.where(done, r, s), self.observe(state_reset, params), final_obs
        )
        info = dict(info, final_obs=final_obs, final_state=state_next)
        return obs_out, state_out, rew, terminated, truncated, info

    def step_batch(
        self,
        keys: jax.Array,
        state: EnvState,
        action: jax.Array,
        params: EnvParams,
        params_axis: int | None = None,
        refill: int | float = 1 / 16,
    ):
        """``jax.vmap(self.step, in_axes=(0, 0, 0, params_axis))`` with the reset amortised.

        The same outputs as the vmapped :meth:`step` (the same keys, the same reset scene
        ``reset_env(k_reset, params)`` for every scenario that ended, the same ``info``), but
        ``reset_env`` and its observation run only for the scenarios that ended, ``K`` at a
        time (``jnp.nonzero(done, size=K)``, gathered, then scattered back) in a
        ``lax.while_loop`` that stops when none is left: no reset at all in a call where no
        scenario ended, one round of ``K`` in the common case, ``ceil(B / K)`` rounds when a
        whole batch reaches the horizon together. ``reset_env`` is traced once (the earlier
        ``lax.cond`` between a full and a partial reset traced it twice). One observation per
        scene and step instead of two.

        Call it at the top level of a jitted function or ``lax.scan``. Under ``jax.vmap``
        (several seeds) the loop runs as many rounds as the seed that needs most (correct).
        With the batch sharded over several devices, call it per device (``jax.shard_map`` over
        the batch axis) so that each device gathers its own ended scenes.

        Args:
            keys: ``(B,)`` keys, one per scenario (as for the vmapped ``step``).
            state: ``(B, ...)`` states.
            action: ``(B, 2)`` int actions.
            params: shared (``params_axis=None``) or per scenario (``params_axis=0``, ``(B,)``).
            refill: ``K``, an int >= 1 or a fraction of B (rounded up; default 1/16).

        Returns:
            ``(obs, state, reward, terminated, truncated, info)``, each batched over B.
        """
        ax = params_axis
        b = jax.tree.leaves(state)[0].shape[0]
        k = refill if isinstance(refill, int) else math.ceil(refill * b)
        k = max(1, min(int(k), b))
        k_step, k_reset = jax.vmap(rng_split, out_axes=1)(keys)
        nxt, rew, terminated, info = jax.vmap(self.step_env, in_axes=(0, 0, 0, ax))(
            k_step, state, action, params
        )
        truncated = (nxt.t >= self.cfg.horizon) & ~terminated
        done = terminated | truncated
        final_obs = jax.vmap(self.observe, in_axes=(0, ax))(nxt, params)

        def fresh(keys_r, p):
            s = jax.vmap(self.reset_env, in_axes=(0, ax))(keys_r, p)
            return s, jax.vmap(self.observe, in_axes=(0, ax))(s, p)

        if k >= b:
            s, o = fresh(k_reset, params)
            state_out, obs_out = _where_rows(done, s, nxt), _where_rows(done, o, final_obs)
        else:

            def refill_some(carry):
                st, ob, left = carry
                (idx,) = jnp.nonzero(left, size=k, fill_value=b)  # b: out of range, dropped
                rows = jnp.minimum(idx, b - 1)
                p = params if ax is None else jax.tree.map(lambda x: x[rows], params)
                s, o = fresh(k_reset[rows], p)

                def put(old, new):
                    return old.at[idx].set(new, mode="drop")

                left = left.at[idx].set(False, mode="drop")
                return jax.tree.map(put, st, s), jax.tree.map(put, ob, o), left

            state_out, obs_out, _ = jax.lax.while_loop(
                lambda carry: jnp.any(carry[2]), refill_some, (nxt, final_obs, done)
            )
        info = dict(info, final_obs=final_obs, final_state=nxt)
        return obs_out, state_out, rew, terminated, truncated, info

    @traced_once
    def step_env(self, key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams):
        """One decision without reset: ``(state, reward, terminated, info)``.

        Args:
            action: (2,) int ``(i, j)``: path candidate ``i`` in ``[0, C_p)`` and speed
                candidate ``j`` in ``[0, C_s)``. Out-of-range or masked actions are clipped into
                range (a path to a missing lane keeps to the nearest lane that exists) and
                flagged in ``info["invalid_action"]``.
        """
        cfg = self.cfg
        spec = cfg.spec
        ego = state.ego
        a = jnp.asarray(action)
        if a.shape != (2,) or not jnp.issubdtype(a.dtype, jnp.integer):
            raise ValueError(
                f"action of shape {a.shape} and dtype {a.dtype} is invalid: must be an integer "
                "array of shape (2,), (path i, speed j) (vmap over scenarios)"
            )
        i = jnp.clip(a[0], 0, spec.num_path - 1).astype(jnp.int32)
        j = jnp.clip(a[1], 0, spec.num_speed_total - 1).astype(jnp.int32)
        path_mask, speed_mask = self.action_masks(ego, params)
        invalid = (a[0] != i) | (a[1] != j) | ~path_mask[i] | ~speed_mask[j]
        l_end = self.path_ends(ego, params)[i]
        plans = jax.tree.map(lambda x: x[j], self.speed_plans(ego, params))
        # Stored once (fastmath.materialise): the collision checks, the traffic's view of the
        # ego and the reward all read the executed trajectory, and XLA's CPU fusion would
        # otherwise evaluate its quartics again inside each of them, per other vehicle.
        traj = materialise(self._couple(ego, l_end, plans, params))
        target = nearest_lane(l_end, params.num_lanes, params.lane_width)

        def pose(k):
            return Ego(
                s=traj.s[k],
                l=traj.l[k],
                v=traj.v[k],
                yaw=traj.yaw[k],
                a_tau=traj.a_tau[k],
                a_n=traj.a_n[k],
                target_lane=target,
                path_idx=i,
                speed_idx=j,
            )

        others, peds, crash = self._simulate(key, state, pose, params)
        new_ego = pose(cfg.decision_steps)
        new_ego = new_ego.replace(s=ring_mod(new_ego.s, params.ring_length))
        new_state = EnvState(
            ego=new_ego, others=others, peds=peds, t=state.t + 1, human=state.human
        )

        # Reward (eqs. 21-25) on the scene after the decision, for the decided end-point.
        crashed = crash["crashed"]
        sur = features.surroundings(new_ego, others, peds, params, cfg.max_lanes)
        _, own = features.ego_lanes(new_ego, params, cfg.max_lanes)
        fr = features.front_rear(sur, own, params.ego_length)
        f = reward.safety(fr, new_ego.v, params)
        e = reward.efficiency(new_ego.v, params.v_ref)
        a_n_peak = reward.bend_accel(traj, cfg.decision_steps)
        c, c_lat = reward.comfort_parts(
            ego, traj.end_s, traj.end_l, params, spec.horizon, cfg.max_lanes, a_n_peak
        )
        jump = jnp.abs(traj.a_tau[0] - ego.a_tau) / (params.accel - params.decel)
        terms = reward.combine(f, e, c, crashed, params, cfg.reward_split, c_lat, jump)
        info = {
            "reward": terms,
            "crashed": crashed,
            "collision_kind": crash["kind"],
            "ego_at_fault": crash["ego_fault"],
            "invalid_action": invalid,
            "invalid_state": ~state_flag(ego),
            "speed": new_ego.v,
            "lane_change": target != nearest_lane(ego.l, params.num_lanes, params.lane_width),
            "a_tau": new_ego.a_tau,
            "a_n": new_ego.a_n,
            "jump": jump,  # |a_tau_new(0) - a_tau_old(T_d)| / (a_e - d_e) [-]
        }
        return new_state, terms.total, crashed, info

    def checked_step(self, key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams):
        """:meth:`step` with checks, for callers who want them: ``(err, outputs)``.

        ``jax.experimental.checkify`` of the step with checks on the inputs: the state by
        ``validate.check_state``'s rules (``validate.checked_state``: the same list, so the two
        agree), the action in range, the style weights and ``v_ref`` finite. ``err.throw()``
        raises a ``JaxRuntimeError`` naming the failed check; ``err.get()`` is None when
        everything held. Jit it like ``step`` (``jax.jit(env.checked_step)``); training uses
        ``step``, which has no checks.
        """
        return checkify.checkify(self._step_with_checks)(key, state, action, params)

    def _step_with_checks(self, key, state, action, params):
        cp, cs = self.num_actions
        a = jnp.asarray(action)
        checked_state(state)  # validate.check_state's rules, every field (the same list)
        checkify.check(
            (a[0] >= 0) & (a[0] < cp) & (a[1] >= 0) & (a[1] < cs),
            f"action=({{i}}, {{j}}) is invalid: path i in [0, {cp}), speed j in [0, {cs})",
            i=a[0],
            j=a[1],
        )
        style = jnp.stack([params.lambda_e, params.lambda_c, params.v_ref])
        checkify.check(
            jnp.all(jnp.isfinite(style)),
            "style weights / v_ref ({le}, {lc}, {vr}) are invalid: must be finite",
            le=params.lambda_e,
            lc=params.lambda_c,
            vr=params.v_ref,
        )
        return self.step(key, state, action, params)

    def _simulate(self, key, state: EnvState, pose, params: EnvParams):
        """Moves the others and the pedestrians over one decision; checks the ego's collisions.

        The others move in ``traffic_substeps`` updates of the decision period; collisions are
        checked at every planning period, with the others' motion interpolated linearly
        within an update (exact for the pedestrians' piecewise-constant velocity).

        Returns:
            (others, peds, {"crashed", "kind", "ego_fault"}) after the decision; ``kind`` indexes
            :data:`~jaxplan.sim.collision.COLLISION_KINDS` for the first contact.
        """
        cfg = self.cfg
        spec = cfg.spec
        per = cfg.decision_steps // cfg.traffic_substeps
        dt_traffic = per * spec.dt
        ring = params.ring_length

        def update(carry, u):
            others, peds, crashed, kind, fault, key = carry
            key, sub = rng_split(key)
            start = pose(u * per)
            moved = traffic_step(sub, others, start, params, dt_traffic, peds, state.human)
            clear = crossing_clear(peds, others, start, params)
            peds_end = pedestrians_step(peds, dt_traffic, clear, params)
            ds = wrap_ds(moved.s - others.s, ring)
            # The headings hold within an update: their sines and cosines, stored once, serve
            # every check (computed inside each pair otherwise: docs/experiments/perf_history.md).
            others_trig = materialise(sin_cos(moved.yaw))
            for q in range(1, per + 1):
                f = q / per
                between = moved.replace(
                    s=ring_mod(others.s + f * ds, ring), l=others.l + f * (moved.l - others.l)
                )
                walking = (
                    pedestrians_step(peds, q * spec.dt, clear, params) if q < per else peds_end
                )
                me = pose(u * per + q)
                trig = (materialise(sin_cos(me.yaw)), others_trig)
                hit, with_v, with_p = ego_collision(me, between, walking, params, trig)
                out = off_road(me.l, me.yaw, params.ego_length, params.ego_half_width, params)
                k_now, f_now = collision_kind(me, between, with_v, with_p, out, params)
                first = ~crashed & (hit | out)
                kind = jnp.where(first, k_now, kind)
                fault = jnp.where(first, f_now, fault)
                crashed = crashed | hit | out
            return (moved, peds_end, crashed, kind, fault, key), None

        init = (
            state.others,
            state.peds,
            jnp.zeros((), bool),
            jnp.zeros((), jnp.int32),
            jnp.zeros((), bool),
            key,
        )
        if cfg.traffic_substeps == 1:
            # One update (the default): called directly, not as a scan of length 1, which under
            # vmap is batched twice over (carry fixpoint) and made tracing the step 2x slower.
            (others, peds, crashed, kind, fault, _), _ = update(init, jnp.int32(0))
        else:
            (others, peds, crashed, kind, fault, _), _ = jax.lax.scan(
                update, init, jnp.arange(cfg.traffic_substeps)
            )
        return others, peds, {"crashed": crashed, "kind": kind, "ego_fault": fault}


def _where_rows(mask: jax.Array, a, b):
    """``a`` where ``mask`` else ``b`` per leading (batch) index, over two pytrees."""

    def pick(x, y):
        return jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - 1)), x, y)

    return jax.tree.map(pick, a, b)

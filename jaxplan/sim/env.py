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

import jax
import jax.numpy as jnp
from flax import struct

from jaxplan.planning.candidates import (
    CandidateSpec,
    Trajectories,
    couple,
    min_span,
    path_end_offsets,
    speed_end_spans,
)
from jaxplan.sim import features, reward
from jaxplan.sim.collision import (
    ego_collision,
    off_road,
    ring_mod,
    rng_randint,
    rng_split,
    rng_uniform,
    sin_cos,
    wrap_ds,
)
from jaxplan.sim.traffic import pedestrians_step, traffic_step
from jaxplan.sim.types import (
    Ego,
    EnvParams,
    Pedestrians,
    Vehicles,
    lane_centres,
    nearest_lane,
)


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Static settings: they fix array shapes or Python control flow, so they are not traced."""

    spec: CandidateSpec = CandidateSpec()  # candidate grid sizes and T_p
    decision_steps: int = 5  # planning periods per decision, T_d / T_p [-]
    horizon: int = 100  # decisions per episode, H_d / T_d [-]
    max_lanes: int = 3  # lane slots in the observation [-]
    max_vehicles: int = 12  # vehicle slots [-]
    max_pedestrians: int = 2  # pedestrian slots [-]
    spawn_slots: int = 24  # random reset: slots per lane on the ring [-]
    traffic_substeps: int = 1  # updates of the other traffic per decision (divides decision_steps)
    reward_split: str = "paper"  # per-network rewards, see jaxplan.sim.reward [-]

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


class TrafficEnv:
    """The multi-lane traffic environment of sections 2-3.2 (see module docstring)."""

    def __init__(self, cfg: EnvConfig = EnvConfig()):
        self.cfg = cfg

    # ----------------------------------------------------------------------------- helpers
    @property
    def num_actions(self) -> tuple[int, int]:
        """(C_p, C_s)."""
        return self.cfg.spec.num_path, self.cfg.spec.num_speed

    @property
    def obs_dims(self) -> tuple[int, int]:
        """(lane-change input size, lane-keep input size)."""
        return features.lc_dim(self.cfg.max_lanes), features.LK_DIM

    def default_params(self) -> EnvParams:
        return EnvParams()

    def path_ends(self, params: EnvParams) -> jax.Array:
        """End lateral offsets of the path candidates, (C_p,) [m]; candidate 0 is leftmost.

        With ``C_p == max_lanes`` candidate ``i`` ends at the centre of lane ``i`` (lanes that do
        not exist are masked in the observation): one network then serves roads with fewer
        lanes (Table 2's C_p = 2 is the 2-lane case). Otherwise eq. 3 spreads ``C_p`` ends
        between the outermost lane centres of the road.
        """
        cfg = self.cfg
        if cfg.spec.num_path == cfg.max_lanes:
            return lane_centres(params.num_lanes, params.lane_width, cfg.max_lanes)
        half = 0.5 * (params.num_lanes - 1.0) * params.lane_width
        return path_end_offsets(-half, half, cfg.spec.num_path)[::-1]

    def speed_spans(self, ego: Ego, params: EnvParams) -> jax.Array:
        """End-station spans of the speed candidates, (C_s,) [m] (eqs. 8-9)."""
        spec = self.cfg.spec
        return speed_end_spans(
            ego.v, ego.yaw, spec.horizon, params.accel, params.decel, spec.num_speed
        )

    def candidates(self, state: EnvState, params: EnvParams) -> Trajectories:
        """The full ``C_p x C_s`` grid of the ego's coupled trajectories (eq. 11)."""
        ego, spec = state.ego, self.cfg.spec
        l_end = self.path_ends(params)
        spans = self.speed_spans(ego, params)
        return couple(
            ego.s,
            ego.l,
            ego.v,
            ego.yaw,
            l_end[:, None],
            spans[None, :],
            spec,
            params.min_path_length,
        )

    def observe(self, state: EnvState, params: EnvParams) -> features.Observation:
        cfg = self.cfg
        return features.observe(
            state.ego,
            state.others,
            state.peds,
            params,
            cfg.max_lanes,
            cfg.spec.num_path,
            cfg.spec.num_speed,
        )

    def comfort(self, ego: Ego, end_s: jax.Array, end_l: jax.Array, params: EnvParams):
        """Eq. 25 of a decided end-point ``(end_s, end_l)`` (any shape) from state ``ego``.

        The reference ``(S_r, L_r)`` is the end-point of uniform motion, ``s + v cos(yaw) T``,
        while keeping the lane the ego is in: the lane its last decision ended in
        (``ego.target_lane``). Continuing a lane change therefore costs no comfort; starting,
        reversing or aborting one does (docs/paper_notes.md, eq. 25).
        """
        ref_s = ego.s + ego.v * sin_cos(ego.yaw)[1] * self.cfg.spec.horizon
        ref_l = lane_centres(params.num_lanes, params.lane_width, self.cfg.max_lanes)[
            jnp.clip(ego.target_lane, 0, params.num_lanes - 1).astype(jnp.int32)
        ]
        s_scale, l_scale = self.comfort_scales(ego, params)
        return reward.comfort(end_s, end_l, ref_s, ref_l, s_scale, l_scale)

    def comfort_scales(self, ego: Ego, params: EnvParams) -> tuple[jax.Array, jax.Array]:
        """Station and lateral scales of eq. 25 (1 m each when not normalised)."""
        spec = self.cfg.spec
        t = spec.horizon
        vs = ego.v * sin_cos(ego.yaw)[1]
        s_max = vs * t + 0.5 * params.accel * t**2
        s_min = min_span(vs, t, params.decel)
        on = params.comfort_normalise > 0.5
        s_scale = jnp.where(on, jnp.maximum(s_max - s_min, 1e-3), 1.0)
        l_scale = jnp.where(on, params.lane_width, 1.0)
        return s_scale, l_scale

    # ----------------------------------------------------------------------------- reset
    def reset(self, key: jax.Array, params: EnvParams):
        state = self.reset_env(key, params)
        return self.observe(state, params), state

    def reset_env(self, key: jax.Array, params: EnvParams) -> EnvState:
        """Random dense traffic on the ring: the ego at station 0, the others in random slots.

        Each vehicle is parked (static, in its lane) with probability ``params.parked_prob``;
        each pedestrian slot is used with probability ``params.ped_prob``: it walks along the
        outer edge of the leftmost or rightmost lane, 0.6 m inside the road edge, at
        ``ped_speed`` in either direction (it then occupies that lane by eq. 20).
        """
        cfg = self.cfg
        n, m, lanes, slots = cfg.max_vehicles, cfg.max_pedestrians, cfg.max_lanes, cfg.spawn_slots
        keys = rng_split(key, 12)
        k_lane, k_v, k_slot, k_jit, k_des, k_frac, k_coop, k_park = keys[:8]
        k_ped, k_ped_s, k_ped_side, k_ped_dir = keys[8:]
        f32 = jnp.float32
        ego_lane = rng_randint(k_lane, (), 0, params.num_lanes)
        centres = lane_centres(params.num_lanes, params.lane_width, lanes)
        ego = Ego(
            s=jnp.zeros((), f32),
            l=centres[ego_lane],
            v=rng_uniform(k_v, (), params.ego_v_lo, params.ego_v_hi),
            yaw=jnp.zeros((), f32),
            a_tau=jnp.zeros((), f32),
            a_n=jnp.zeros((), f32),
            target_lane=ego_lane.astype(jnp.int32),
            path_idx=ego_lane.astype(jnp.int32),
            speed_idx=jnp.asarray(cfg.spec.num_speed // 2, jnp.int32),
        )
        # Slots: lane-major; the ego's slot, the two ahead of it and the one behind are kept free,
        ids = jnp.arange(lanes * slots)
        lane_of, slot_of = ids // slots, ids % slots
        # Also the slots beside and just ahead of the ego in the other lanes: a car spawned there
        # could merge (MOBIL) right in front of an ego that cannot brake yet.
        near = (slot_of <= 1) | (slot_of == slots - 1)
        blocked = ((lane_of == ego_lane) & ((slot_of <= 2) | (slot_of == slots - 1))) | near
        p = ((lane_of < params.num_lanes) & ~blocked).astype(f32)
        # Uniform sampling without replacement among the allowed slots: the n largest of
        # uniform noise (blocked slots can never win).
        noise = jnp.where(p > 0, rng_uniform(k_slot, p.shape), -1.0)
        _, chosen = jax.lax.top_k(noise, n)
        spacing = params.ring_length / slots
        jitter = 0.5 * jnp.maximum(spacing - params.min_spawn_gap, 0.0)
        s = slot_of[chosen] * spacing + rng_uniform(k_jit, (n,), -jitter, jitter)
        lane = lane_of[chosen].astype(jnp.int32)
        v_des = rng_uniform(k_des, (n,), params.v_des_lo, params.v_des_hi)
        active = jnp.arange(n) < params.num_active
        parked = active & (rng_uniform(k_park, (n,)) < params.parked_prob)
        v_des = jnp.where(parked, 0.0, v_des)
        others = Vehicles(
            s=ring_mod(s, params.ring_length),
            l=centres[lane],
            v=v_des * rng_uniform(k_frac, (n,), 0.7, 1.0),
            yaw=jnp.zeros((n,), f32),
            v_des=v_des,
            lane=lane,
            target_lane=lane,
            length=jnp.full((n,), 4.5, f32),
            half_width=jnp.full((n,), 0.95, f32),
            coop=rng_uniform(k_coop, (n,), params.coop_lo, params.coop_hi),
            active=active,
            parked=parked,
        )
        z = jnp.zeros((m,), f32)
        edge = 0.5 * params.num_lanes * params.lane_width - 0.6
        side = jnp.where(rng_uniform(k_ped_side, (m,)) < 0.5, 1.0, -1.0)
        ped_dir = jnp.where(rng_uniform(k_ped_dir, (m,)) < 0.5, 1.0, -1.0)
        # Pedestrians start at least 30 m from the ego so that no scene starts in a collision.
        ped_s = rng_uniform(k_ped_s, (m,), 30.0, params.ring_length - 30.0)
        peds = Pedestrians(
            s=ped_s,
            l=side * edge,
            vs=ped_dir * params.ped_speed,
            vl=z,
            l_lo=z - 100.0,
            l_hi=z + 100.0,
            radius=z + 0.3,
            active=rng_uniform(k_ped, (m,)) < params.ped_prob,
        )
        return EnvState(ego=ego, others=others, peds=peds, t=jnp.zeros((), jnp.int32))

    # ----------------------------------------------------------------------------- step
    def step(self, key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams):
        """One decision with auto-reset (the only place it happens)."""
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
        info = dict(info, final_obs=final_obs)
        return obs_out, state_out, rew, terminated, truncated, info

    def step_env(self, key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams):
        """One decision without reset: ``(state, reward, terminated, info)``.

        Args:
            action: (2,) int32 ``(i, j)``: path candidate ``i`` in ``[0, C_p)`` and speed
                candidate ``j`` in ``[0, C_s)`` (clipped into range).
        """
        cfg = self.cfg
        spec = cfg.spec
        ego = state.ego
        i = jnp.clip(action[0], 0, spec.num_path - 1).astype(jnp.int32)
        j = jnp.clip(action[1], 0, spec.num_speed - 1).astype(jnp.int32)
        l_end = self.path_ends(params)[i]
        span = self.speed_spans(ego, params)[j]
        traj = couple(ego.s, ego.l, ego.v, ego.yaw, l_end, span, spec, params.min_path_length)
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

        # The others move in ``traffic_substeps`` updates of the decision period; collisions are
        # checked at every planning period, with the others' motion interpolated linearly
        # within an update (exact for the pedestrians' constant velocity).
        per = cfg.decision_steps // cfg.traffic_substeps
        dt_traffic = per * spec.dt
        ring = params.ring_length

        def update(carry, u):
            others, peds, crashed, key = carry
            key, sub = rng_split(key)
            moved = traffic_step(sub, others, pose(u * per), params, dt_traffic)
            peds_end = pedestrians_step(peds, dt_traffic)
            ds = wrap_ds(moved.s - others.s, ring)
            for q in range(1, per + 1):
                f = q / per
                between = moved.replace(
                    s=ring_mod(others.s + f * ds, ring), l=others.l + f * (moved.l - others.l)
                )
                walking = pedestrians_step(peds, q * spec.dt) if q < per else peds_end
                me = pose(u * per + q)
                hit, _, _ = ego_collision(me, between, walking, params)
                out = off_road(me.l, me.yaw, params.ego_length, params.ego_half_width, params)
                crashed = crashed | hit | out
            return (moved, peds_end, crashed, key), None

        (others, peds, crashed, _), _ = jax.lax.scan(
            update,
            (state.others, state.peds, jnp.zeros((), bool), key),
            jnp.arange(cfg.traffic_substeps),
        )
        new_ego = pose(cfg.decision_steps)
        new_ego = new_ego.replace(s=ring_mod(new_ego.s, params.ring_length))
        new_state = EnvState(ego=new_ego, others=others, peds=peds, t=state.t + 1)

        # Reward (eqs. 21-25) on the scene after the decision, for the decided end-point.
        sur = features.surroundings(new_ego, others, peds, params, cfg.max_lanes)
        _, own = features.ego_lanes(new_ego, params, cfg.max_lanes)
        fr = features.front_rear(sur, own, params.ego_length)
        f = reward.safety(fr, new_ego.v, params)
        e = reward.efficiency(new_ego.v, params.v_ref)
        c = self.comfort(ego, traj.end_s, traj.end_l, params)
        terms = reward.combine(f, e, c, crashed, params, cfg.reward_split)
        info = {
            "reward": terms,
            "crashed": crashed,
            "speed": new_ego.v,
            "lane_change": target != nearest_lane(ego.l, params.num_lanes, params.lane_width),
            "a_tau": new_ego.a_tau,
            "a_n": new_ego.a_n,
        }
        return new_state, terms.total, crashed, info

"""Probe scenes: hand-built scenes where the right decision is known, judged by outcome.

Each probe is a small grid of variants (lane count, ego lane, speeds, ``v_ref``, the three
Table 2 styles) of one straight-road scene, built from the existing types
(:class:`~jaxplan.sim.env.EnvState`, :class:`~jaxplan.sim.types.EnvParams`), run for any
planner ``plan(key, obs, state, params) -> action`` (as in :mod:`jaxplan.evaluation.planners`)
with :func:`~jaxplan.evaluation.rollout.rollout` (a ``lax.scan``), ``vmap``-ed over the variants
and jitted once per probe:

* ``stopped_car``: a parked car 40 m ahead (centre distance) in the ego's lane, every other lane
  free. Pass: the ego is in another lane within ``CHANGE_WITHIN`` = 6 s, is past the car by
  the end and never collides.
* ``occupied_lane``: the same with a car beside the ego (same station, same speed) in each
  neighbouring lane. Pass: the first decision keeps the lane and the ego never collides.
* ``slower_leader``: a leader 50 m ahead (centre distance) in the ego's lane at ``v_lead`` below
  the ego's speed, and a car beside the leader at its speed in every other lane (so following
  is the right decision). Pass: over the last ``WINDOW`` = 10 s of the 30 s run the bumper gap is
  at least eq. 22's safe distance minus ``GAP_TOL`` = 0.5 m at every decision, the speed stays
  within ``SPEED_BAND`` = 0.3 m/s (max - min), and no collision.
* ``free_road``: nobody else. Pass: over the last 10 s of the 25 s run the speed is within
  ``VREF_TOL`` = 1.1 m/s of ``v_ref`` at every decision and no collision. 1.1 m/s is one step
  of the candidate grid: the ``a_e = 2 m/s^2`` candidate raises the speed by 1.08 m/s in one
  decision (``a_e T (tau + tau^2 / 2 - 2 tau^3 / 3)`` at ``tau = T_d / T = 1/4``), so a planner
  can only be sure to come that close to ``v_ref`` from an arbitrary start.

One more probe is not in :data:`PROBES` (the set the tests and ``bench/probes.py`` run by
default) but in :data:`EXTRA_PROBES`:

* ``crossing_walker``: the curved scene's crossing walker on a straight road. A free walker
  ``CROSS_AHEAD`` = 40 m ahead (centre distance) walks across the road at ``ped_speed`` and
  back, turning 1 m beyond each road edge, without waiting. The variants vary where it starts
  and which way it walks. Pass: no collision in the 30 s run and the ego is past the walker's
  line by its end (its rear bumper beyond the walker's disc).

Usage (the API a test on a trained workdir needs)::

    from jaxplan.evaluation import probes
    rates, detail = probes.run_probes(planner, env, base)  # base: EnvParams to start from
    rates["stopped_car"]  # pass rate in [0, 1]
    detail["stopped_car"]["passed"], detail["stopped_car"]["variant"]  # per variant

The scenes have ``SLOTS`` = 4 vehicle slots and 1 pedestrian slot (a probe needs at most 3
other vehicles; fewer slots make the jitted rollout compile and run several times faster), and
run on ``env`` with those slot counts (:func:`probe_env`); nothing in a planner depends on the
slot counts, so one built for ``env`` drives them. The road is straight and does not wrap, and
the other vehicles keep their lanes (``mobil_rate = 0``), so every run is deterministic.
"""

from __future__ import annotations

import dataclasses
import itertools

import jax
import jax.numpy as jnp
import numpy as np

from jaxplan.evaluation.planners import Planner
from jaxplan.evaluation.rollout import rollout_batch
from jaxplan.evaluation.scenarios import NO_WRAP, STYLES
from jaxplan.sim.env import EnvState, TrafficEnv
from jaxplan.sim.traffic import safe_distance
from jaxplan.sim.types import Ego, EnvParams, Pedestrians, Vehicles, lane_centres, nearest_lane

__all__ = [
    "ALL_PROBES",
    "CHANGE_WITHIN",
    "CROSS_AHEAD",
    "CROSS_TURN",
    "DURATION",
    "EGO_S",
    "EXTRA_PROBES",
    "GAP_TOL",
    "LEADER_AHEAD",
    "PROBES",
    "SLOTS",
    "SMALL",
    "SPEED_BAND",
    "STOP_AHEAD",
    "VREF_TOL",
    "WINDOW",
    "build_scene",
    "describe",
    "judge",
    "probe_env",
    "run_probes",
    "small_variants",
    "Variant",
    "variants",
]

PROBES = ("stopped_car", "occupied_lane", "slower_leader", "free_road")
EXTRA_PROBES = ("crossing_walker",)  # run only when asked for (run_probes(probes=...))
ALL_PROBES = PROBES + EXTRA_PROBES
CROSS_AHEAD = 40.0  # crossing_walker: centre distance of the walker's line [m]
CROSS_TURN = 1.0  # crossing_walker: the walker turns this far beyond each road edge [m]
STOP_AHEAD = 40.0  # centre distance of the stopped car [m]
LEADER_AHEAD = 50.0  # centre distance of the slower leader at the start [m]
CHANGE_WITHIN = 6.0  # stopped_car: the ego must be in another lane by then [s]
WINDOW = 10.0  # slower_leader, free_road: judged over the last WINDOW seconds [s]
GAP_TOL = 0.5  # slower_leader: gap >= eq. 22 safe distance - GAP_TOL [m]
SPEED_BAND = 0.3  # slower_leader: max - min speed over the window [m/s]
VREF_TOL = 1.1  # free_road: |v - v_ref| over the window [m/s]
DURATION = {
    "stopped_car": 15.0,
    "occupied_lane": 15.0,
    "slower_leader": 30.0,
    "free_road": 25.0,
    "crossing_walker": 30.0,
}
EGO_S = 50.0  # ego's start station (nothing wraps on the NO_WRAP road) [m]
SLOTS = (4, 1)  # vehicle and pedestrian slots of the probe scenes [-]


def probe_env(env: TrafficEnv) -> TrafficEnv:
    """``env`` with the probe scenes' slot counts (its candidates, lanes and reward kept)."""
    n, m = SLOTS
    return TrafficEnv(dataclasses.replace(env.cfg, max_vehicles=n, max_pedestrians=m))


@dataclasses.dataclass(frozen=True)
class Variant:
    """One scene of a probe."""

    lanes: int  # lanes on the road
    ego_lane: int  # 0 is the leftmost
    v0: float  # ego's start speed [m/s]
    v_ref: float  # reference speed [m/s]
    style: str  # Table 2 style
    v_other: float = 0.0  # the leader's / the beside car's speed [m/s]
    walker_l: float = 0.0  # crossing_walker: start offset, a fraction of its half range [-]
    walker_way: float = 0.0  # crossing_walker: +1 walks towards +l first, -1 towards -l [-]


def variants(probe: str) -> list[Variant]:
    """The variant grid of ``probe`` (every lane of 2- and 3-lane roads, speeds, styles)."""
    lanes = [(n, k) for n in (2, 3) for k in range(n)]
    styles = list(STYLES)
    if probe in ("stopped_car", "occupied_lane"):
        speeds = [(8.0, 10.0), (13.0, 13.0)]  # (v0, v_ref)
        return [
            Variant(n, k, v0, vr, st, v0 if probe == "occupied_lane" else 0.0)
            for (n, k), (v0, vr), st in itertools.product(lanes, speeds, styles)
        ]
    if probe == "slower_leader":
        speeds = [(12.0, 13.0, 8.0), (10.0, 13.0, 6.0)]  # (v0, v_ref, v_lead)
        return [
            Variant(n, k, v0, vr, st, vl)
            for (n, k), (v0, vr, vl), st in itertools.product(lanes, speeds, styles)
        ]
    if probe == "free_road":
        speeds = [(5.0, 10.0), (8.0, 13.0), (15.0, 10.0)]
        return [
            Variant(n, k, v0, vr, st)
            for (n, k), (v0, vr), st in itertools.product(lanes, speeds, styles)
        ]
    if probe == "crossing_walker":
        speeds = [(7.0, 7.0), (10.0, 13.0)]
        # At either turning point walking inwards, or mid-road walking either way.
        phases = [(-1.0, 1.0), (1.0, -1.0), (0.0, 1.0), (0.0, -1.0)]
        return [
            Variant(n, k, v0, vr, st, walker_l=wl, walker_way=ww)
            for (n, k), (v0, vr), st, (wl, ww) in itertools.product(lanes, speeds, styles, phases)
        ]
    raise ValueError(f"probe={probe!r} is invalid: must be one of {ALL_PROBES}")


def _vehicles(rows, n: int, params: EnvParams, max_lanes: int) -> Vehicles:
    """Vehicles from rows of (s, lane, v, parked), padded to ``n`` inactive slots."""
    if len(rows) > n:
        raise ValueError(f"the probe needs {len(rows)} vehicle slots; the env has {n}")
    centres = np.asarray(lane_centres(params.num_lanes, params.lane_width, max_lanes))
    pad = n - len(rows)
    s = np.array([r[0] for r in rows] + [0.0] * pad, np.float32)
    lane = np.array([r[1] for r in rows] + [0] * pad, np.int32)
    v = np.array([r[2] for r in rows] + [0.0] * pad, np.float32)
    parked = np.array([r[3] for r in rows] + [False] * pad, bool)
    l = np.where(np.arange(n) < len(rows), centres[lane], 100.0).astype(np.float32)
    f = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    return Vehicles(
        s=f(s),
        l=f(l),
        v=f(v),
        yaw=f(np.zeros(n)),
        v_des=f(v),
        lane=jnp.asarray(lane),
        target_lane=jnp.asarray(lane),
        length=f(np.full(n, float(params.ego_length))),
        half_width=f(np.full(n, float(params.ego_half_width))),
        coop=f(np.zeros(n)),
        active=jnp.asarray(np.arange(n) < len(rows)),
        parked=jnp.asarray(parked),
    )


def build_scene(env: TrafficEnv, base: EnvParams, probe: str, var: Variant):
    """``(state, params)`` of one variant (see the module docstring for the layouts).

    ``env`` gives the lane slots and candidate settings; the scene has :data:`SLOTS` slots.
    """
    if not 0 <= var.ego_lane < var.lanes <= env.cfg.max_lanes:
        raise ValueError(f"{var} does not fit a road of at most {env.cfg.max_lanes} lanes")
    lam_e, lam_c = STYLES[var.style]
    f = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    params = base.replace(
        lambda_e=f(lam_e),
        lambda_c=f(lam_c),
        v_ref=f(var.v_ref),
        num_lanes=f(var.lanes),
        ring_length=f(NO_WRAP),
        road_kappa=jnp.zeros_like(base.road_kappa),
        mobil_rate=f(0.0),
        hard=f(0.0),
    )
    others_lanes = [k for k in range(var.lanes) if k != var.ego_lane]
    if probe == "stopped_car":
        rows = [(EGO_S + STOP_AHEAD, var.ego_lane, 0.0, True)]
    elif probe == "occupied_lane":
        rows = [(EGO_S + STOP_AHEAD, var.ego_lane, 0.0, True)]
        rows += [(EGO_S, k, var.v_other, False) for k in (var.ego_lane - 1, var.ego_lane + 1)]
        rows = [r for r in rows if 0 <= r[1] < var.lanes]
    elif probe == "slower_leader":
        lead = EGO_S + LEADER_AHEAD
        rows = [(lead, var.ego_lane, var.v_other, False)]
        rows += [(lead, k, var.v_other, False) for k in others_lanes]
    elif probe in ("free_road", "crossing_walker"):
        rows = []
    else:
        raise ValueError(f"probe={probe!r} is invalid: must be one of {ALL_PROBES}")
    others = _vehicles(rows, SLOTS[0], params, env.cfg.max_lanes)
    z = jnp.zeros((SLOTS[1],), jnp.float32)
    if probe == "crossing_walker":
        # The road spans +-edge about l = 0; the walker turns CROSS_TURN beyond each edge.
        half = 0.5 * var.lanes * float(base.lane_width) + CROSS_TURN
        peds = Pedestrians.free(
            z + EGO_S + CROSS_AHEAD,
            z + var.walker_l * half,
            z,
            z + var.walker_way * float(base.ped_speed),
            z - half,
            z + half,
            z + 0.3,
            jnp.ones((SLOTS[1],), bool),
        )
    else:
        peds = Pedestrians.free(z, z + 100.0, z, z, z, z, z + 0.3, jnp.zeros((SLOTS[1],), bool))
    centre = lane_centres(params.num_lanes, params.lane_width, env.cfg.max_lanes)[var.ego_lane]
    zero = jnp.zeros((), jnp.float32)
    ego = Ego(
        s=f(EGO_S),
        l=centre,
        v=f(var.v0),
        yaw=zero,
        a_tau=zero,
        a_n=zero,
        target_lane=jnp.asarray(var.ego_lane, jnp.int32),
        path_idx=jnp.zeros((), jnp.int32),  # the keep-lane candidate, set below
        speed_idx=jnp.asarray(env.cfg.spec.uniform_index or 0, jnp.int32),
    )
    state = EnvState(ego=ego, others=others, peds=peds, t=jnp.zeros((), jnp.int32))
    return state.replace(ego=ego.replace(path_idx=env.keep_lane_action(state, params))), params


def _stack(trees):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


def judge(probe: str, trace, params: EnvParams, start: EnvState, dt_dec: float) -> dict:
    """Pass/fail and the numbers behind it for one variant's trace (jnp; vmap it)."""
    lane0 = start.ego.target_lane
    lane = nearest_lane(trace.l, params.num_lanes, params.lane_width)
    t = jnp.arange(trace.s.shape[0]) * dt_dec  # time of each decision [s]
    safe = ~jnp.any(trace.crashed)
    out = {"no_collision": safe}
    if probe == "stopped_car":
        changed = jnp.any((lane != lane0) & (t <= CHANGE_WITHIN))
        passed_car = trace.s[-1] > start.others.s[0] + start.others.length[0]
        out.update(changed=changed, passed_car=passed_car, passed=safe & changed & passed_car)
    elif probe == "occupied_lane":
        first_target = nearest_lane(trace.end_l[0], params.num_lanes, params.lane_width)
        kept = first_target == lane0
        out.update(kept_first=kept, passed=safe & kept)
    elif probe == "slower_leader":
        late = t >= t[-1] + dt_dec - WINDOW
        v_lead = trace.others_v[:, 0]
        need = safe_distance(trace.v, v_lead, params) - GAP_TOL
        gap = trace.others_s[:, 0] - trace.s - params.ego_length
        gap_ok = jnp.all(jnp.where(late, gap >= need, True))
        v_hi = jnp.max(jnp.where(late, trace.v, -jnp.inf))
        v_lo = jnp.min(jnp.where(late, trace.v, jnp.inf))
        steady = v_hi - v_lo <= SPEED_BAND
        min_margin = jnp.min(jnp.where(late, gap - need - GAP_TOL, jnp.inf))
        out.update(
            gap_ok=gap_ok,
            steady=steady,
            speed_band=v_hi - v_lo,
            gap_margin=min_margin,
            passed=safe & gap_ok & steady,
        )
    elif probe == "free_road":
        late = t >= t[-1] + dt_dec - WINDOW
        err = jnp.max(jnp.where(late, jnp.abs(trace.v - params.v_ref), 0.0))
        out.update(max_speed_error=err, passed=safe & (err <= VREF_TOL))
    elif probe == "crossing_walker":
        line = start.peds.s[0] + start.peds.radius[0]
        crossed = trace.s[-1] - 0.5 * params.ego_length > line
        out.update(crossed=crossed, final_s=trace.s[-1], passed=safe & crossed)
    return out


SMALL = {  # Variant fields (lanes, ego_lane, v0, v_ref, style, v_other[, walker_l, walker_way])
    "stopped_car": [(3, 1, 13.0, 13.0, "moderate", 0.0), (2, 1, 8.0, 10.0, "cautious", 0.0),
                    (2, 0, 8.0, 10.0, "agile", 0.0)],
    "occupied_lane": [(3, 1, 13.0, 13.0, "moderate", 13.0), (2, 1, 8.0, 10.0, "cautious", 8.0),
                      (2, 0, 8.0, 10.0, "agile", 8.0)],
    "slower_leader": [(3, 1, 10.0, 13.0, "moderate", 6.0), (2, 1, 10.0, 13.0, "cautious", 6.0),
                      (2, 0, 10.0, 13.0, "agile", 6.0)],
    "free_road": [(3, 1, 5.0, 10.0, "agile", 0.0), (2, 1, 15.0, 10.0, "agile", 0.0),
                  (2, 0, 8.0, 13.0, "moderate", 0.0)],
    "crossing_walker": [(2, 1, 7.0, 7.0, "agile", 0.0, -1.0, 1.0),
                        (2, 0, 10.0, 13.0, "moderate", 0.0, 0.0, -1.0),
                        (3, 1, 7.0, 7.0, "cautious", 0.0, 1.0, -1.0)],
}  # fmt: skip


def small_variants(probe: str) -> list[Variant]:
    """Three variants of ``probe`` for quick checks (CI): both road widths, every style once."""
    if probe not in SMALL:
        raise ValueError(f"probe={probe!r} is invalid: must be one of {ALL_PROBES}")
    return [Variant(*row) for row in SMALL[probe]]


def run_probes(
    planner: Planner,
    env: TrafficEnv,
    base: EnvParams,
    probes=PROBES,
    key=None,
    grid: str = "full",
) -> tuple[dict[str, float], dict[str, dict]]:
    """Every probe for ``planner``: ``({probe: pass rate}, {probe: per-variant detail})``.

    All variants of all probes run in one jitted, ``vmap``-ed rollout (as long as the longest
    probe); each probe then judges its variants over its own duration.

    Args:
        planner: ``plan(key, obs, state, params) -> (2,) int32`` for one scene, built for
            ``env`` (e.g. ``planners.rule_based_planner(env)``, or the learned one).
        env: the environment the planner drives (its candidate grid and slot counts).
        base: params to start from (reward and traffic constants; the probe sets the rest).
        probes: which probes to run (names of :data:`ALL_PROBES`; default :data:`PROBES`).
        key: PRNG key for the planner and the steps (the scenes themselves are deterministic).
        grid: ``"full"`` (:func:`variants`) or ``"small"`` (:func:`small_variants`).

    Returns:
        rates: probe -> fraction of its variants passed; detail: probe -> dict of ``(V,)``
        arrays (``passed`` and the numbers it was judged on) and ``variant`` (the list of
        :class:`Variant`).
    """
    if grid not in ("full", "small"):
        raise ValueError(f"grid={grid!r} is invalid: must be 'full' or 'small'")
    pick = variants if grid == "full" else small_variants
    per = {p: pick(p) for p in probes}
    scenes = [build_scene(env, base, p, v) for p in probes for v in per[p]]
    states = _stack([st for st, _ in scenes])
    params = _stack([pa for _, pa in scenes])
    dt_dec = env.cfg.decision_period
    n_dec = {p: int(round(DURATION[p] / dt_dec)) for p in probes}
    key = jax.random.PRNGKey(0) if key is None else key
    longest = max(n_dec.values())
    run_env = probe_env(env)
    bounds, start = {}, 0
    for probe in probes:
        bounds[probe] = (start, start + len(per[probe]))
        start += len(per[probe])

    @jax.jit
    def run(states, params):
        keys = jnp.broadcast_to(key, (params.lambda_e.shape[0],) + key.shape)  # one key for all
        traces = rollout_batch(run_env, planner, states, params, keys, longest, record_fan=False)
        out = {}
        for probe, (lo, hi) in bounds.items():
            cut = jax.tree.map(lambda x, lo=lo, hi=hi, n=n_dec[probe]: x[lo:hi, :n], traces)
            st, p = jax.tree.map(lambda x, lo=lo, hi=hi: x[lo:hi], (states, params))
            out[probe] = jax.vmap(lambda tr, s0, q, probe=probe: judge(probe, tr, q, s0, dt_dec))(
                cut, st, p
            )
        return out

    judged = jax.device_get(run(states, params))
    rates, detail = {}, {}
    for probe in probes:
        d = {k: np.asarray(v) for k, v in judged[probe].items()}
        d["variant"] = per[probe]
        detail[probe] = d
        rates[probe] = float(np.mean(d["passed"]))
    return rates, detail


def describe(detail: dict) -> str:
    """Failed variants of each probe, one line each (for a report or an assertion message)."""
    lines = []
    for probe, d in detail.items():
        for k in np.nonzero(~d["passed"])[0]:
            info = {
                n: (round(float(x[k]), 2) if x.dtype != bool else bool(x[k]))
                for n, x in d.items()
                if n != "variant"
            }
            lines.append(f"{probe} {d['variant'][k]}: {info}")
    return "\n".join(lines)

"""The paper's validation scenarios (section 4) as data: params, an initial state and a road.

* :func:`curved_overtaking` (section 4.1, Table 2): a two-lane S-shaped road, two parked cars on
  opposite sides, a pedestrian walking along the right edge and one crossing, the ego at 7 m/s
  with a 7 m/s reference speed, in one of the three styles.
* :func:`interaction` (section 4.2, Table 3): five vehicles on a three-lane straight road with
  exactly the table's positions, lanes and speeds; vehicle 2, the paper's human driver, is a
  reactive IDM driver that yields to the ego's announced lane change with cooperativeness
  ``coop`` (docs/paper_notes.md).

Both run on the same environment code as training; only params and the initial state differ.
Positions: Table 3's ``(x, y)`` are ``(s, l)`` on a straight road (lane 1 at ``l = +3.5``).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxplan import params as table
from jaxplan.geometry import road as rd
from jaxplan.params import STYLES  # Table 2: (lambda_e, lambda_c), defined there once
from jaxplan.sim.env import EnvState, TrafficEnv
from jaxplan.sim.types import Ego, EnvParams, Pedestrians, Vehicles, nearest_lane
from jaxplan.sim.validate import check_params, check_state

__all__ = [
    "CURVED_DURATION",
    "LANE_WIDTH",
    "NO_WRAP",
    "PED_SPEED",
    "TABLE3",
    "curved_overtaking",
    "interaction",
    "road_table",
    "Scenario",
]

LANE_WIDTH = table.default("lane_width")  # the paper's L, which Table 3's positions assume [m]
PED_SPEED = table.default("ped_speed")  # walking speed of section 4.1's pedestrians [m/s]
NO_WRAP = 10_000.0  # ring period of the open-road scenarios: nothing wraps within them [m]
# Simulated time of the curved scenario (the paper gives none). The S-road is 410 m long: at
# its 7 m/s reference speed that is 59 s, and 80 s leaves a planner 21 s of waiting for the
# crossing pedestrian and the parked cars. 40 s ended every run near the crossing (180-204 m)
# and hid a collision with the crossing pedestrian after 40 s
# (docs/experiments/walker_turning_back.md).
CURVED_DURATION = 80.0  # [s]


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A scenario: the environment, its params, the initial state, the road and a duration."""

    name: str
    env: TrafficEnv
    params: EnvParams
    state: EnvState
    road: rd.Road
    num_decisions: int


def _f32(x):
    return jnp.asarray(np.asarray(x, np.float32))


def _vehicles(rows, n: int, num_lanes: int, params: EnvParams) -> Vehicles:
    """Vehicles from rows of (s, l, v, v_des, parked, coop); padded to n inactive slots.

    Their size is the params' vehicle size (``ego_length`` x ``2 ego_half_width``), as at a
    random reset.
    """
    lane_width = params.lane_width
    k = len(rows)
    pad = lambda col, fill: np.array([r[col] for r in rows] + [fill] * (n - k))  # noqa: E731
    l = pad(1, 100.0).astype(np.float32)
    lane = np.asarray(nearest_lane(jnp.asarray(l), num_lanes, lane_width))
    return Vehicles(
        s=_f32(np.mod(pad(0, 0.0), NO_WRAP)),
        l=_f32(l),
        v=_f32(pad(2, 0.0)),
        yaw=_f32(np.zeros(n)),
        v_des=_f32(pad(3, 0.0)),
        lane=jnp.asarray(lane, jnp.int32),
        target_lane=jnp.asarray(lane, jnp.int32),
        length=_f32(np.full(n, float(params.ego_length))),
        half_width=_f32(np.full(n, float(params.ego_half_width))),
        coop=_f32(pad(5, 0.0)),
        active=jnp.asarray(np.arange(n) < k),
        parked=jnp.asarray(pad(4, False).astype(bool)),
    )


def _ego(s, l, v, lane) -> Ego:
    z = jnp.zeros((), jnp.float32)
    i = jnp.asarray(lane, jnp.int32)
    return Ego(
        s=_f32(s),
        l=_f32(l),
        v=_f32(v),
        yaw=z,
        a_tau=z,
        a_n=z,
        target_lane=i,
        path_idx=i,
        speed_idx=jnp.asarray(1, jnp.int32),
    )


def road_table(road: rd.Road, samples: int = 256) -> tuple[jax.Array, jax.Array]:
    """The road's curvature as an ``EnvParams`` table: ``(road_kappa (samples,), road_ds)``."""
    length = float(road.length)
    ds = length / (samples - 1)
    s = np.arange(samples) * ds
    k = np.interp(s, np.arange(road.kappa.shape[0]) * float(road.ds), np.asarray(road.kappa))
    return _f32(k), _f32(ds)


def _env_like(env: TrafficEnv, max_vehicles: int, max_pedestrians: int, horizon: int):
    """The trained environment's static settings with other slot counts and horizon."""
    return TrafficEnv(
        dataclasses.replace(
            env.cfg, max_vehicles=max_vehicles, max_pedestrians=max_pedestrians, horizon=horizon
        )
    )


def curved_overtaking(
    env: TrafficEnv, base: EnvParams, style: str = "moderate", duration: float = CURVED_DURATION
) -> Scenario:
    """Section 4.1 / Table 2 on a two-lane S-road (see module docstring).

    Args:
        env: the training environment (its candidate grid and lane slots are kept; Table 2's
            C_p = 2 is the 3-candidate lane-indexed grid with the missing third lane masked).
        base: params to start from (reward constants, IDM constants).
        style: "cautious", "moderate" or "agile" (Table 2's lambda_e / lambda_c).
        duration: simulated time [s] (default :data:`CURVED_DURATION`, long enough to reach
            the end of the road).
    """
    if style not in STYLES:
        raise ValueError(f"style={style!r} is invalid: must be one of {sorted(STYLES)}")
    lam_e, lam_c = STYLES[style]
    lw = LANE_WIDTH
    road = rd.s_curve(lead_in=30.0, radius=40.0, arc=60.0, lead_out=200.0)
    n_dec = int(round(duration / env.cfg.decision_period))
    scen_env = _env_like(env, max_vehicles=2, max_pedestrians=2, horizon=n_dec)
    kappa, kappa_ds = road_table(road)
    params = base.replace(
        road_kappa=kappa,
        road_ds=kappa_ds,
        lambda_e=_f32(lam_e),
        lambda_c=_f32(lam_c),
        v_ref=_f32(7.0),
        num_lanes=_f32(2),
        lane_width=_f32(lw),
        ring_length=_f32(NO_WRAP),
        num_active=_f32(2),
        mobil_rate=_f32(0),
    )
    # Two parked cars on opposite sides, shifted 0.45 m towards the road edge.
    others = _vehicles(
        [(50.0, -2.2, 0.0, 0.0, True, 0.0), (125.0, 2.2, 0.0, 0.0, True, 0.0)], 2, 2, params
    )
    ped_r = 0.3
    peds = Pedestrians.free(
        # Walking along the right edge (0.6 m inside it) and crossing the road, at 1.2 m/s.
        s=_f32([85.0, 185.0]),
        l=_f32([-2.9, -4.5]),
        vs=_f32([PED_SPEED, 0.0]),
        vl=_f32([0.0, PED_SPEED]),
        l_lo=_f32([-100.0, -4.5]),
        l_hi=_f32([100.0, 4.5]),
        radius=_f32([ped_r, ped_r]),
        active=jnp.asarray([True, True]),
    )
    state = EnvState(
        ego=_ego(5.0, -1.75, 7.0, 1), others=others, peds=peds, t=jnp.zeros((), jnp.int32)
    )
    check_params(params), check_state(state, params)
    return Scenario(f"curved_{style}", scen_env, params, state, road, n_dec)


TABLE3 = (  # vehicle id, (x, y) [m], lane (1-based), speed, expected speed [m/s]
    (1, (5.0, -3.5), 3, 12.0, 13.0),
    (2, (-18.0, 0.0), 2, 10.0, None),  # the human driver: expected speed "decided by human"
    (3, (32.0, -3.5), 3, 10.0, 10.0),
    (4, (54.0, 0.0), 2, 13.0, 13.0),
    (5, (10.0, 3.5), 1, 15.0, 15.0),
)


def interaction(
    env: TrafficEnv,
    base: EnvParams,
    coop: float = 0.8,
    human_speed: float = 13.0,
    duration: float = 15.0,
    style: str = "moderate",
) -> Scenario:
    """Section 4.2 / Table 3 (see module docstring).

    Args:
        coop: cooperativeness of the human driver (vehicle 2) towards the ego's lane change.
        human_speed: the human driver's desired speed [m/s] (the paper leaves it to the human).
    """
    lam_e, lam_c = STYLES[style]
    n_dec = int(round(duration / env.cfg.decision_period))
    scen_env = _env_like(env, max_vehicles=4, max_pedestrians=1, horizon=n_dec)
    params = base.replace(
        road_kappa=jnp.zeros_like(base.road_kappa),
        lambda_e=_f32(lam_e),
        lambda_c=_f32(lam_c),
        v_ref=_f32(13.0),
        num_lanes=_f32(3),
        lane_width=_f32(LANE_WIDTH),
        ring_length=_f32(NO_WRAP),
        num_active=_f32(4),
        mobil_rate=_f32(0),
    )
    rows = []
    for vid, (x, y), _, v, v_exp in TABLE3[1:]:
        is_human = vid == 2
        rows.append((x, y, v, human_speed if is_human else v_exp, False, coop if is_human else 0.0))
    others = _vehicles(rows, 4, 3, params)
    z = jnp.zeros((1,), jnp.float32)
    peds = Pedestrians.free(
        s=z, l=z + 100.0, vs=z, vl=z, l_lo=z, l_hi=z, radius=z + 0.3, active=jnp.zeros((1,), bool)
    )
    (_, (x, y), lane, v, _) = TABLE3[0]
    state = EnvState(
        ego=_ego(x, y, v, lane - 1), others=others, peds=peds, t=jnp.zeros((), jnp.int32)
    )
    check_params(params), check_state(state, params)
    return Scenario("interaction", scen_env, params, state, rd.straight(600.0), n_dec)

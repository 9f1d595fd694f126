"""A person's drive against the planner (section 4.2, Table 3): scenes, the record, the replay.

:mod:`jaxplan.play` lets a person drive one car of a scene (the human car: in the interaction
scene vehicle No. 2, the paper's human driver) while the ego decides every ``T_d``. The human
car is an ordinary vehicle of the project's env whose acceleration and lane come from the
person instead of IDM / MOBIL (``EnvState.human``, a traced switch: ``sim.types.HumanInput``).

The drive is recorded as a small JSON file (:class:`Drive`, format :data:`DRIVE_FORMAT`): per
decision the command the human car received (acceleration, target lane), its state, the ego's
action, and the keys of every planning period. ``eval.py --human=FILE`` (:func:`evaluate_drive`)
replays the commands in the same scene for each planner, "when the driving input keeps
consistent" (sec. 4.2): the human car's motion depends only on its commands, so it drives the
same trajectory against every planner, and reports the paper's comparison (action increment,
boundary jump, jerk, reward terms, gaps, collisions) with Fig. 9's panels for the drive.

Why JSON and not npz: a drive is a few hundred numbers and a person may want to read it;
never a pickle (STYLE.md).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxplan.evaluation import metrics as mt
from jaxplan.evaluation import scenarios as sc
from jaxplan.evaluation.rollout import Trace, _decision
from jaxplan.sim.collision import COLLISION_KINDS
from jaxplan.sim.env import EnvState, TrafficEnv
from jaxplan.sim.traffic import occupied_lane_range
from jaxplan.sim.types import EnvParams, HumanInput, Vehicles, wrap_ds

DRIVE_FORMAT = "jaxplan-drive/1"
SCENARIOS = ("interaction", "curved", "random")
PLAY_DURATION = 60.0  # simulated time of a drive [s]: the interaction scene's 15 s is short
CURVED_HUMAN = (-15.0, 1.75, 7.0)  # the curved scene's human car: (s, l, v) [m, m, m/s]
STATE_FIELDS = ("s", "l", "v", "yaw", "lane")  # the human car's state per decision
MATCH_TOL = 1e-4  # a drive's first human-car state matches its scene to this [m, m/s, rad]


class DriveError(ValueError):
    """A recorded drive that cannot be read or does not fit its scene (one-line message)."""


def human_scene(
    name: str,
    env: TrafficEnv,
    base: EnvParams,
    style: str = "moderate",
    seed: int = 0,
    duration: float = PLAY_DURATION,
) -> tuple[sc.Scenario, int]:
    """A scene with a human car: ``(scenario, index of the human car in state.others)``.

    * ``interaction``: Table 3 (:func:`~jaxplan.evaluation.scenarios.interaction`); the person
      drives vehicle No. 2 (slot 0), which starts 18 m behind the ego in the middle lane.
    * ``curved``: section 4.1's S-road (:func:`~jaxplan.evaluation.scenarios.curved_overtaking`)
      with one more car, the human's, 15 m behind the ego in the left lane at 7 m/s.
    * ``random``: a random dense-traffic scene (``reset_env`` from ``seed``); the person drives
      the moving car nearest behind the ego (or nearest ahead when none is behind).

    The state's ``human`` switch is on, with the human car's own lane as its target and zero
    acceleration (the driver's first command replaces it).

    Raises:
        ValueError: an unknown ``name`` or ``style``.
    """
    if name not in SCENARIOS:
        raise ValueError(f"scenario={name!r} is invalid: must be one of {', '.join(SCENARIOS)}")
    if style not in sc.STYLES:
        raise ValueError(f"style={style!r} is invalid: must be one of {', '.join(sc.STYLES)}")
    n_dec = int(round(duration / env.cfg.decision_period))
    if name == "interaction":
        scen, idx = sc.interaction(env, base, duration=duration, style=style), 0
    elif name == "curved":
        scen = sc.curved_overtaking(env, base, style, duration)
        scen, idx = _with_car(scen, *CURVED_HUMAN), 2
    else:
        from jaxplan.evaluation.run import random_scene_params
        from jaxplan.sim.distribution import with_styles

        lam_e, lam_c = sc.STYLES[style]
        params = with_styles(random_scene_params(base), lam_e, lam_c)
        renv = TrafficEnv(dataclasses.replace(env.cfg, horizon=n_dec))
        state = jax.jit(renv.reset_env)(jax.random.PRNGKey(seed), params)
        o = jax.device_get(state.others)
        ds = np.asarray(wrap_ds(o.s - state.ego.s, params.ring_length))
        moving = np.asarray(o.active) & ~np.asarray(o.parked)
        if not moving.any():
            raise ValueError(f"seed={seed} gives a random scene without a moving car to drive")
        behind = np.where(moving & (ds <= 0.0), -ds, np.inf)
        ahead = np.where(moving & (ds > 0.0), ds, np.inf)
        idx = int(np.argmin(behind) if np.isfinite(behind).any() else np.argmin(ahead))
        from jaxplan.geometry import road as rd

        road = rd.straight(float(params.ring_length))
        scen = sc.Scenario(f"random_{seed}", renv, params, state, road, n_dec)
    o = scen.state.others
    human = HumanInput(
        on=jnp.ones((), bool),
        index=jnp.asarray(idx, jnp.int32),
        accel=jnp.zeros((), jnp.float32),
        target_lane=jnp.asarray(o.lane[idx], jnp.int32),
    )
    return dataclasses.replace(scen, state=scen.state.replace(human=human)), idx


def _with_car(scen: sc.Scenario, s: float, l: float, v: float) -> sc.Scenario:
    """``scen`` with one more (moving) car at ``(s, l)`` and speed ``v``, its last slot."""
    p, o = scen.params, scen.state.others
    lane = sc.nearest_lane(jnp.asarray(l, jnp.float32), p.num_lanes, p.lane_width)
    row = Vehicles(
        s=jnp.mod(jnp.float32(s), p.ring_length),
        l=jnp.float32(l),
        v=jnp.float32(v),
        yaw=jnp.float32(0.0),
        v_des=jnp.float32(v),
        lane=lane,
        target_lane=lane,
        length=p.ego_length,
        half_width=p.ego_half_width,
        coop=jnp.float32(0.0),
        active=jnp.asarray(True),
        parked=jnp.asarray(False),
    )
    others = jax.tree.map(
        lambda a, b: jnp.concatenate([a, jnp.reshape(b, (1,)).astype(a.dtype)]), o, row
    )
    n = others.s.shape[0]
    env = TrafficEnv(dataclasses.replace(scen.env.cfg, max_vehicles=n))
    params = p.replace(num_active=jnp.float32(n))
    return dataclasses.replace(
        scen, env=env, params=params, state=scen.state.replace(others=others)
    )


# ------------------------------------------------------------------------------- the record


@dataclasses.dataclass
class Drive:
    """A recorded drive (one episode). Per decision ``k = 0..T-1`` unless said otherwise.

    Attributes:
        scenario: one of :data:`SCENARIOS`; style: its driving style; seed: the PRNG seed of
            the scene (random) and of the decisions' keys; planner: the planner driven against.
        human_index: the human car's slot in ``state.others``.
        decision_period, dt: T_d and T_p [s].
        accel: (T,) the acceleration command of decision k [m/s^2].
        target_lane: (T,) int, the lane command of decision k.
        human: field -> (T + 1,) the human car's state at each decision start and at the end
            (``s`` [m, mod the ring], ``l`` [m], ``v`` [m/s], ``yaw`` [rad], ``lane``).
        ego_action: (T, 2) int, the ego's (path i, speed j).
        keys: (T * D) lists of the key names held in each planning period.
        end: why the episode ended ("collision: front", "road end", "time", "quit").
    """

    scenario: str
    style: str
    seed: int
    planner: str
    human_index: int
    decision_period: float
    dt: float
    accel: list[float]
    target_lane: list[int]
    human: dict[str, list[float]]
    ego_action: list[list[int]]
    keys: list[list[str]]
    end: str

    @property
    def num_decisions(self) -> int:
        return len(self.accel)

    def commands(self) -> HumanInput:
        """The per-decision commands as a ``HumanInput`` with ``(T,)`` leaves."""
        t = self.num_decisions
        return HumanInput(
            on=jnp.ones((t,), bool),
            index=jnp.full((t,), self.human_index, jnp.int32),
            accel=jnp.asarray(self.accel, jnp.float32),
            target_lane=jnp.asarray(self.target_lane, jnp.int32),
        )


_FIELDS = {f.name: f.type for f in dataclasses.fields(Drive)}


def save_drive(path: str | pathlib.Path, drive: Drive) -> None:
    """Writes ``drive`` as JSON (``{"format": DRIVE_FORMAT, ...}``)."""
    data = {"format": DRIVE_FORMAT, **dataclasses.asdict(drive)}
    pathlib.Path(path).write_text(json.dumps(data, separators=(",", ":")) + "\n")


def load_drive(path: str | pathlib.Path) -> Drive:
    """Reads and checks a drive written by :func:`save_drive`.

    Raises:
        DriveError: a missing or unreadable file, another format, a missing field, or arrays
            whose lengths disagree (one line naming the problem).
    """
    path = pathlib.Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise DriveError(f"{path}: no such drive file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DriveError(f"{path} is not a drive file (JSON): {e}") from None
    if not isinstance(data, dict) or data.get("format") != DRIVE_FORMAT:
        got = data.get("format") if isinstance(data, dict) else type(data).__name__
        raise DriveError(f"{path}: format={got!r} is invalid: must be {DRIVE_FORMAT!r}")
    missing = [k for k in _FIELDS if k not in data]
    if missing:
        raise DriveError(f"{path} lacks the field(s) {', '.join(missing)} of a recorded drive")
    drive = Drive(**{k: data[k] for k in _FIELDS})
    t = drive.num_decisions
    missing = [k for k in STATE_FIELDS if k not in drive.human]
    if missing:
        raise DriveError(f"{path}: human lacks the field(s) {', '.join(missing)}")
    lengths = {
        "target_lane": (len(drive.target_lane), t),
        "ego_action": (len(drive.ego_action), t),
        **{f"human.{k}": (len(drive.human[k]), t + 1) for k in STATE_FIELDS},
    }
    for name, (got, want) in lengths.items():
        if got != want:
            raise DriveError(f"{path}: {name} has {got} entries, must have {want} (accel has {t})")
    if t < 1:
        raise DriveError(f"{path}: the drive has no decision")
    if drive.scenario not in SCENARIOS:
        raise DriveError(
            f"{path}: scenario={drive.scenario!r} is invalid: must be one of {', '.join(SCENARIOS)}"
        )
    return drive


def check_drive_fits(drive: Drive, scen: sc.Scenario, idx: int, what: str = "drive") -> None:
    """Raises :class:`DriveError` unless ``drive`` starts where ``scen``'s human car starts.

    Checks the scene's name family, the human car's slot, T_d, and the car's first recorded
    state against the scene's initial state (to :data:`MATCH_TOL`).
    """
    if idx != drive.human_index:
        raise DriveError(
            f"{what} drives vehicle {drive.human_index}, the {scen.name} scene's human car is {idx}"
        )
    if abs(drive.decision_period - scen.env.cfg.decision_period) > 1e-9:
        raise DriveError(
            f"{what} has T_d={drive.decision_period} s, the workdir's env "
            f"{scen.env.cfg.decision_period} s"
        )
    o = jax.device_get(scen.state.others)
    for k in STATE_FIELDS:
        rec, now = float(drive.human[k][0]), float(np.asarray(getattr(o, k))[idx])
        if abs(rec - now) > MATCH_TOL:
            raise DriveError(
                f"{what} is from another scene: its human car starts at {k}={rec:g}, "
                f"the {scen.name} scene's at {k}={now:g}"
            )


# ------------------------------------------------------------------------------- the replay


def decision_program(env: TrafficEnv, plan, params: EnvParams):
    """Jitted ``f(state, alive, key, cmd) -> ((state, alive), Trace row)``: one decision with
    the human car's command ``cmd`` (``HumanInput``), the body of :func:`replay`'s scan.

    The live loop (:mod:`jaxplan.play`) and the replay run this same function, so the ego's
    decisions in a replay are those made live.
    """
    one = _decision(env, plan, params, record_fan=True)

    def f(state, alive, key, cmd):
        return one((state.replace(human=cmd), alive), key)

    return jax.jit(f)


def decision_keys(seed: int, num_decisions: int) -> jax.Array:
    """The per-decision keys of a drive, ``(T, 2)`` (as ``rollout.rollout`` splits them)."""
    return jax.random.split(jax.random.PRNGKey(seed), num_decisions)


def replay(env: TrafficEnv, plan, state: EnvState, params: EnvParams, drive: Drive) -> Trace:
    """The drive's commands replayed in ``state``'s scene against ``plan``: a ``(T,)`` Trace.

    Decision by decision what :func:`decision_program` computes (a ``lax.scan`` of it); after
    a collision the scene is frozen (``alive`` False), as in ``rollout.rollout``.
    """
    one = _decision(env, plan, params, record_fan=True)

    def body(carry, xs):
        (st, alive), (k, cmd) = carry, xs
        return one((st.replace(human=cmd), alive), k)

    keys = decision_keys(drive.seed, drive.num_decisions)
    xs = (keys, drive.commands())
    run = jax.jit(lambda st, xs: jax.lax.scan(body, (st, jnp.asarray(True)), xs)[1])
    return jax.device_get(run(state, xs))


def human_states(trace: Trace, idx: int) -> dict[str, np.ndarray]:
    """The human car's ``(s, l, v, yaw)`` at each decision start of a trace, ``(T,)`` each."""
    return {
        "s": np.asarray(trace.others_s)[:, idx],
        "l": np.asarray(trace.others_l)[:, idx],
        "v": np.asarray(trace.others_v)[:, idx],
        "yaw": np.asarray(trace.others_yaw)[:, idx],
    }


def human_deviation(trace: Trace, drive: Drive, ring: float) -> float:
    """Largest difference between the trace's human car and the record over the decisions the
    trace ran (``s`` on the ring, ``l``, ``v``, ``yaw``) [m, m/s, rad]."""
    n = max(int(np.sum(np.asarray(trace.alive))), 1)
    got = human_states(trace, drive.human_index)
    worst = 0.0
    for k, x in got.items():
        rec = np.asarray(drive.human[k][:n], np.float64)
        d = x[:n].astype(np.float64) - rec
        if k == "s":
            d = np.mod(d + 0.5 * ring, ring) - 0.5 * ring
        worst = max(worst, float(np.max(np.abs(d))))
    return worst


def human_gaps(
    trace: Trace, idx: int, params: EnvParams, decision_period: float
) -> dict[str, float]:
    """Gaps between the ego and the human car over the decisions the trace ran.

    ``min_distance`` [m]: the smallest centre distance (Frenet, ``hypot(ds, dl)``);
    ``min_gap_shared_lane`` [m]: the smallest bumper gap along the road while both bodies
    occupy a common lane (eq. 20, ``traffic.occupied_lane_range``), or :data:`metrics.GAP_CAP`
    when they never do; ``human_ahead_s`` [s]: time the human car was ahead of the ego in a
    shared lane. The human car has the ego's size in every scene (``scenarios._vehicles``).
    """
    n = max(int(np.sum(np.asarray(trace.alive))), 1)
    ring = float(params.ring_length)
    ds = np.asarray(trace.others_s)[:n, idx] - np.asarray(trace.s)[:n]
    ds = np.mod(ds + 0.5 * ring, ring) - 0.5 * ring
    l_h, l_e = np.asarray(trace.others_l)[:n, idx], np.asarray(trace.l)[:n]
    dl = l_h - l_e
    h_lo, h_hi = (np.asarray(x) for x in occupied_lane_range(l_h, params.ego_half_width, params))
    e_lo, e_hi = (np.asarray(x) for x in occupied_lane_range(l_e, params.ego_half_width, params))
    shared = (np.maximum(h_lo, e_lo) <= np.minimum(h_hi, e_hi)) & (h_lo <= h_hi)
    gap = np.abs(ds) - float(params.ego_length)
    return {
        "min_distance": float(np.min(np.hypot(ds, dl))),
        "min_gap_shared_lane": float(np.min(np.where(shared, gap, mt.GAP_CAP))),
        "human_ahead_s": float(np.sum(shared & (ds > 0.0)) * decision_period),
    }


def compare(
    env: TrafficEnv, planners: dict, scen: sc.Scenario, idx: int, drive: Drive
) -> tuple[dict[str, Trace], dict[str, dict]]:
    """Replays ``drive`` for each planner: ``(traces, report)``.

    ``report[name]``: ``metrics.scene_metrics`` (collisions, action increment, boundary jump,
    jerk, reward terms, front gap and TTC) plus :func:`human_gaps`, the first collision's kind,
    and ``human_deviation`` (the human car against the record: 0 up to float rounding, as the
    same commands drive it against every planner).
    """
    check_drive_fits(drive, scen, idx)
    traces, report = {}, {}
    dt, p = scen.env.cfg.spec.dt, scen.params
    for name, plan in planners.items():
        tr = replay(scen.env, plan, scen.state, p, drive)
        m = mt.scene_metrics(tr, dt, p.num_lanes, p.lane_width)
        row = {k: float(v) for k, v in m.items()}
        row["collision_kind"] = COLLISION_KINDS[int(row["collision_kind"])]
        row.update(human_gaps(tr, idx, p, scen.env.cfg.decision_period))
        row["human_deviation"] = human_deviation(tr, drive, float(p.ring_length))
        row["decisions"] = float(np.sum(np.asarray(tr.alive)))
        traces[name], report[name] = tr, row
    return traces, report


REPORT_COLUMNS = (
    ("collision", "-"),
    ("collision_kind", ""),
    ("ego_at_fault", "-"),
    ("action_increment", "m/s^2"),
    ("boundary_jump", "m/s^2"),
    ("jerk", "m/s^3"),
    ("reward", "-"),
    ("safety", "-"),
    ("efficiency", "-"),
    ("comfort", "-"),
    ("mean_speed", "m/s"),
    ("min_gap", "m"),
    ("min_ttc", "s"),
    ("min_gap_shared_lane", "m"),
    ("min_distance", "m"),
    ("lane_changes", "-"),
    ("human_deviation", "m"),
)


def report_table(report: dict[str, dict], drive: Drive, path: str) -> str:
    """The comparison as a Markdown table, one row per planner."""
    head = "| planner | " + " | ".join(f"{k} [{u}]" if u else k for k, u in REPORT_COLUMNS)
    lines = [
        f"Human drive `{path}`: scenario {drive.scenario} ({drive.style}), "
        f"{drive.num_decisions} decisions ({drive.num_decisions * drive.decision_period:g} s), "
        f"recorded against {drive.planner}, ended: {drive.end}.",
        "",
        head + " |",
        "|" + "---|" * (len(REPORT_COLUMNS) + 1),
    ]
    for name, row in report.items():
        cells = [row[k] if isinstance(row[k], str) else f"{row[k]:.3g}" for k, _ in REPORT_COLUMNS]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def evaluate_drive(
    workdir: str | pathlib.Path, path: str | pathlib.Path, out: str = "eval"
) -> dict[str, Any]:
    """``eval.py --human=FILE``: replays a recorded drive to every planner; writes the results.

    Writes ``WORKDIR/OUT/human_<stem>.json`` (the report), ``human_<stem>.md`` (its table) and
    ``fig9_human_<stem>.png`` (Fig. 9's panels for the drive, without the timing panel's data).

    Returns:
        ``{"report": ..., "files": [...]}``.

    Raises:
        DriveError: a bad drive file or one from another scene; ValueError / OSError: a bad
        workdir.
    """
    from jaxplan.evaluation.run import PLANNERS, load_workdir, make_planners
    from jaxplan.io.workdir import atomic_write

    drive = load_drive(path)
    _, env, base, nets, net_params = load_workdir(workdir)
    duration = drive.num_decisions * env.cfg.decision_period
    scen, idx = human_scene(drive.scenario, env, base, drive.style, drive.seed, duration)
    every = make_planners(scen.env, nets, net_params)
    traces, report = compare(env, {k: every[k] for k in PLANNERS}, scen, idx, drive)
    stem = pathlib.Path(path).stem
    out_dir = pathlib.Path(workdir) / out
    out_dir.mkdir(exist_ok=True)
    data = {"drive": str(path), "scenario": drive.scenario, "planners": report}
    files = [f"human_{stem}.json", f"human_{stem}.md", f"fig9_human_{stem}.png"]
    atomic_write(out_dir / files[0], json.dumps(data, indent=2) + "\n")
    atomic_write(out_dir / files[1], report_table(report, drive, str(path)))
    fig = drive_figure(traces, scen, idx)
    fig.savefig(out_dir / files[2], dpi=90)
    return {"report": report, "files": files, "dir": str(out_dir)}


def drive_figure(traces: dict[str, Trace], scen: sc.Scenario, idx: int):
    """Fig. 9's panels (:func:`jaxplan.viz.figures.fig9_interaction`) for a replayed drive."""
    import matplotlib.pyplot as plt
    import numpy as np

    from jaxplan.evaluation import metrics as mt
    from jaxplan.viz import figures as vf

    inc = {k: np.asarray(mt.action_increment(tr.a_tau, tr.a_n)) for k, tr in traces.items()}
    fig = vf.fig9_interaction(traces, {}, scen, inc, human=idx)
    fig.suptitle(f"A recorded human drive replayed to each planner ({scen.name})")
    plt.close(fig)
    return fig


__all__ = [
    "Drive",
    "DriveError",
    "check_drive_fits",
    "compare",
    "decision_keys",
    "decision_program",
    "drive_figure",
    "evaluate_drive",
    "human_deviation",
    "human_gaps",
    "human_scene",
    "human_states",
    "load_drive",
    "replay",
    "report_table",
    "save_drive",
]

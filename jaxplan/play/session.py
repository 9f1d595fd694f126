"""The play loop: the project's env, one decision at a time, the human car driven by the keys.

Time runs in planning periods ``T_p`` (:meth:`Session.tick`, 0.1 s). Every ``T_d`` (a decision,
``decision_steps`` periods) the ego decides and the env steps (``evaluation.human``'s
:func:`~jaxplan.evaluation.human.decision_program`, the same program the replay scans) with the
human car's command as it stands at the decision's start; in between, each period shows the
ego on its chosen trajectory and the others interpolated linearly between the decision's two
states, the motion the env checks collisions against (``TrafficEnv._simulate``). The human
car's acceleration therefore holds over a decision, as every other car's IDM acceleration does
(the others update once per decision with the default ``env.traffic_substeps = 1``): a key
acts at the next decision, at most ``T_d`` later.

An episode ends at a collision, when the ego or the human car reaches the road's end, or when
the scene's time is up; the drive is then recorded (:class:`~jaxplan.evaluation.human.Drive`).
"""

from __future__ import annotations

import dataclasses
import pathlib

import jax
import numpy as np

from jaxplan.evaluation import human as hm
from jaxplan.evaluation import scenarios as sc
from jaxplan.play.control import Control, presses
from jaxplan.sim.collision import COLLISION_KINDS
from jaxplan.sim.types import HumanInput

ROAD_END_MARGIN = 5.0  # an episode ends this far before the road's last station [m]
DRIVE_KEYS = ("up", "down", "left", "right")  # the keys a drive records


@dataclasses.dataclass
class View:
    """What the renderer draws at one planning period (host numpy, one scene)."""

    t: float  # [s] since the episode's start
    ego: dict  # s, l, yaw, v (scalars) [m, m, rad, m/s]
    others: dict  # s, l, yaw, v, length, half_width (N,), active, parked (N,) bool
    peds: dict  # s, l, radius (M,), active (M,) bool
    fan_s: np.ndarray  # (C_p, C_s, K) the decision's candidate stations [m]
    fan_l: np.ndarray  # (C_p, C_s, K) lateral offsets [m]
    action: tuple[int, int]  # the chosen (path i, speed j)
    terms: dict  # reward, safety, efficiency, comfort of the decision [-]
    human: int  # the human car's slot
    accel_cmd: float  # the human car's commanded acceleration now [m/s^2]
    target_lane: int  # the human car's commanded lane
    status: str  # "" while driving, else "paused" or why the episode ended


class Session:
    """A drive in ``scen`` against ``plan`` (see module docstring).

    Args:
        scen: a scene with a human car (:func:`jaxplan.evaluation.human.human_scene`).
        idx: the human car's slot.
        planner: the planner's name (recorded); plan: the planner function.
        style: the scene's style (recorded); seed: of the decisions' keys (recorded).
        record: where to write each episode's drive (JSON); None: not written. The second
            episode after a restart goes to ``STEM-2.json``, and so on.
    """

    def __init__(
        self,
        scen: sc.Scenario,
        idx: int,
        planner: str,
        plan,
        style: str = "moderate",
        seed: int = 0,
        record: str | pathlib.Path | None = None,
        scenario: str = "interaction",
    ):
        self.scen, self.idx, self.planner, self.style, self.seed = scen, idx, planner, style, seed
        self.scenario = scenario
        self.record = None if record is None else pathlib.Path(record)
        self.cfg = scen.env.cfg
        self.dt, self.d = self.cfg.spec.dt, self.cfg.decision_steps
        self.program = hm.decision_program(scen.env, plan, scen.params)
        self.ring = float(scen.params.ring_length)
        self.road_end = float(scen.road.length) - ROAD_END_MARGIN
        self.has_end = scen.name in ("interaction",) or scen.name.startswith("curved")
        self.episodes = 0
        self.saved: list[pathlib.Path] = []
        self.drives: list[hm.Drive] = []
        self.quit = False
        self._before: set[str] = set()
        self.restart()

    # ------------------------------------------------------------------------------ episode
    def restart(self) -> None:
        """A fresh episode from the scene's initial state."""
        o = jax.device_get(self.scen.state.others)
        self.control = Control(
            accel=0.0,
            target_lane=int(o.lane[self.idx]),
            num_lanes=int(round(float(self.scen.params.num_lanes))),
            brake_max=float(self.scen.params.max_decel),
        )
        self.state = self.scen.state
        self.alive = True
        self.k, self.q = 0, 0
        self.paused, self.end = False, ""
        self.keys_log: list[list[str]] = []
        self.rec = {"accel": [], "target_lane": [], "ego_action": []}
        self.rec_human = {f: [] for f in hm.STATE_FIELDS}
        self.episodes += 1
        self._decide()

    def _command(self) -> HumanInput:
        h = self.state.human
        return h.replace(
            accel=np.float32(self.control.accel), target_lane=np.int32(self.control.target_lane)
        )

    def _decide(self) -> None:
        """The ego's decision ``k`` and the env's step with the human car's command now."""
        cmd = self._command()
        key = hm.decision_keys(self.seed, self.scen.num_decisions)[self.k]
        (nxt, alive), row = self.program(self.state, self.alive, key, cmd)
        self.next_state, self.next_alive = nxt, bool(alive)
        self.row = jax.device_get(row)
        self.start = jax.device_get(self.state)
        self.after = jax.device_get(nxt if bool(alive) else row_state_after(self, nxt))
        self.rec["accel"].append(float(cmd.accel))
        self.rec["target_lane"].append(int(cmd.target_lane))
        self.rec["ego_action"].append([int(a) for a in self.row.action])
        self._record_human(self.start.others)

    def _record_human(self, others) -> None:
        for f in hm.STATE_FIELDS:
            x = np.asarray(getattr(others, f))[self.idx]
            self.rec_human[f].append(int(x) if f == "lane" else float(x))

    def tick(self, held: set[str]) -> None:
        """One planning period with the keys ``held``."""
        pressed = presses(held, self._before)
        self._before = set(held)
        if "quit" in pressed:
            self._finish("quit")
            self.quit = True
            return
        if "restart" in pressed:
            self._finish("restart")
            self.restart()
            return
        if "pause" in pressed and not self.end:
            self.paused = not self.paused
        if self.paused or self.end:
            return
        self.control.update(held, pressed, self.dt)
        self.keys_log.append(sorted(held & set(DRIVE_KEYS)))
        self.q += 1
        if self.q < self.d:
            return
        # The decision is over.
        crashed = bool(self.row.crashed)
        self.q = 0
        self.k += 1
        if crashed:
            kind = COLLISION_KINDS[int(self.row.collision_kind)]
            self._finish(f"collision: {kind}", final=self.after.others)
            return
        self.state, self.alive = self.next_state, self.next_alive
        ego_s = _unwrap(float(self.state.ego.s), self.ring)
        human_s = _unwrap(float(self.state.others.s[self.idx]), self.ring)
        if self.has_end and max(ego_s, human_s) >= self.road_end:
            who = "the ego" if ego_s >= self.road_end else "the human car"
            self._finish(f"road end ({who})", final=jax.device_get(self.state.others))
        elif self.k >= self.scen.num_decisions:
            self._finish("time", final=jax.device_get(self.state.others))
        else:
            self._decide()

    def _finish(self, why: str, final=None) -> None:
        """Ends the episode and writes its drive (once; nothing when no decision ran)."""
        if self.end and why in ("quit", "restart"):
            return  # already ended and written
        if why in ("quit", "restart") and self.k == 0:
            self.end = why
            return
        self.end = why
        t = self.k  # decisions completed
        if why in ("quit", "restart"):
            # Cut to the decisions completed; the running one is dropped.
            for v in self.rec.values():
                del v[t:]
            for f in self.rec_human:
                del self.rec_human[f][t:]
            final = jax.device_get(self.state.others)
            self.keys_log = self.keys_log[: t * self.d]
        self._record_human(final)
        drive = self.drive()
        self.drives.append(drive)
        if self.record is not None:
            path = self.record
            if self.episodes > 1:
                path = path.with_name(f"{path.stem}-{self.episodes}{path.suffix}")
            path.parent.mkdir(parents=True, exist_ok=True)
            hm.save_drive(path, drive)
            self.saved.append(path)

    def drive(self) -> hm.Drive:
        """The episode's record so far (complete once the episode has ended)."""
        return hm.Drive(
            scenario=self.scenario,
            style=self.style,
            seed=self.seed,
            planner=self.planner,
            human_index=self.idx,
            decision_period=self.cfg.decision_period,
            dt=self.dt,
            accel=list(self.rec["accel"]),
            target_lane=list(self.rec["target_lane"]),
            human={k: list(v) for k, v in self.rec_human.items()},
            ego_action=[list(a) for a in self.rec["ego_action"]],
            keys=[list(k) for k in self.keys_log],
            end=self.end or "running",
        )

    # ------------------------------------------------------------------------------ picture
    def view(self) -> View:
        """The scene at the current planning period."""
        row, q, d = self.row, self.q, self.d
        i, j = (int(a) for a in row.action)
        fs, fl = np.asarray(row.fan_s), np.asarray(row.fan_l)
        s_path, l_path = fs[i, j], fl[i, j]
        nxt = min(q + 1, s_path.shape[0] - 1)
        yaw = float(np.arctan2(l_path[nxt] - l_path[q], max(s_path[nxt] - s_path[q], 1e-6)))
        v_ego = float(np.hypot(s_path[nxt] - s_path[q], l_path[nxt] - l_path[q]) / self.dt)
        if q == 0:
            v_ego = float(self.start.ego.v)
        f = q / d
        a, b = self.start.others, self.after.others
        ds = np.mod(np.asarray(b.s) - a.s + 0.5 * self.ring, self.ring) - 0.5 * self.ring
        pa, pb = self.start.peds, self.after.peds
        status = "paused" if self.paused else self.end
        return View(
            t=(self.k * d + q) * self.dt,
            ego={"s": float(s_path[q]), "l": float(l_path[q]), "yaw": yaw, "v": v_ego},
            others={
                "s": np.asarray(a.s) + f * ds,
                "l": np.asarray(a.l) + f * (np.asarray(b.l) - a.l),
                "yaw": np.asarray(b.yaw),
                "v": np.asarray(a.v) + f * (np.asarray(b.v) - a.v),
                "length": np.asarray(a.length),
                "half_width": np.asarray(a.half_width),
                "active": np.asarray(a.active),
                "parked": np.asarray(a.parked),
            },
            peds={
                "s": np.asarray(pa.s) + f * (np.asarray(pb.s) - pa.s),
                "l": np.asarray(pa.l) + f * (np.asarray(pb.l) - pa.l),
                "radius": np.asarray(pa.radius),
                "active": np.asarray(pa.active),
            },
            fan_s=fs,
            fan_l=fl,
            action=(i, j),
            terms={
                "reward": float(row.reward),
                "safety": float(row.safety),
                "efficiency": float(row.efficiency),
                "comfort": float(row.comfort),
            },
            human=self.idx,
            accel_cmd=self.control.accel,
            target_lane=self.control.target_lane,
            status=status,
        )


def row_state_after(session: Session, nxt):
    """The state the decision's frames move towards: the step's own result.

    After a collision the rollout body keeps the state before the decision (the scene is
    frozen); the frames still show the decision up to the contact, so they move towards the
    state the step reached, recomputed here without the freeze.
    """
    env, p = session.scen.env, session.scen.params
    key = hm.decision_keys(session.seed, session.scen.num_decisions)[session.k]
    _, k_step = jax.random.split(key)
    st = session.state.replace(human=session._command())
    action = np.asarray(session.row.action, np.int32)
    moved, *_ = env.step_env(k_step, st, action, p)
    return moved


def _unwrap(s: float, ring: float) -> float:
    return s - ring if s > 0.5 * ring else s

"""The table of ``EnvParams``: every field's default, unit, rule and config key, in one place.

:class:`jaxplan.sim.types.EnvParams` takes its defaults from :data:`TABLE`;
``jaxplan/configs/default.py`` builds its ``candidates``, ``env`` and ``reward`` fields for the
params from it (:func:`section`); :mod:`jaxplan.config` builds their validation rules from it
(:func:`config_rules`); :func:`jaxplan.sim.validate.check_params` checks params with the same
rules; and :func:`jaxplan.sim.distribution.env_from_config` maps a config to ``EnvParams`` by the
table's keys (:func:`values_from_config`). Nothing maps a config key to a field by hand.

A row of the table::

    name               the EnvParams field (a float32 scalar once built; batched in sweeps)
    default            its default (int for counts, bool for switches, else float)
    unit               "m", "m/s", "m/s^2", "s", "1/s", "-" (dimensionless)
    rule               what is allowed (:class:`Rule`); every value must be finite
    key                its config key ("env.idm_a"), or None for an internal field
    doc                the one-line comment of the config field (and of the EnvParams field)

Internal fields (``key`` None) are not user settings: ``road_kappa`` and ``road_ds`` are the
road-curvature table, built from ``env.ring_length`` and ``env.curve_prob`` / ``env.min_radius``
by the training distribution, or from a road by the evaluation scenarios.

The configs name some fields differently from ``EnvParams``: ``env.num_vehicles`` is
``num_active`` (it also sizes the vehicle slots), and a switch (``kind`` bool: ``env.hard``,
``env.road_curvature``, ``reward.comfort_normalise``) is true/false in a config and 1.0/0.0 in
params. Keys added after the first release (``since`` 2) are left out of the config hash while
they hold their default (:func:`hash_view`), so that workdirs written before them still resume
and their ``config.json`` still loads (a missing key means the default).

This module is plain Python (no jax): the config layer imports it before anything heavy.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

__all__ = [
    "ANY",
    "BY_KEY",
    "BY_NAME",
    "DECISION_STEPS",
    "FIT_FIELDS",
    "HORIZON_STEPS",
    "LATER_KEYS",
    "NONNEG",
    "NUM_PATH",
    "NUM_SPEED",
    "ORDERED",
    "PLANNING_PERIOD",
    "POS",
    "PROB",
    "Param",
    "RING_LENGTH",
    "ROAD_SAMPLES",
    "Rule",
    "SECTIONS",
    "STYLES",
    "SWITCH",
    "TABLE",
    "config_cross_rules",
    "config_rules",
    "default",
    "describe",
    "drop_removed",
    "hash_view",
    "later_defaults",
    "ring_needed",
    "section",
    "values_from_config",
]

# Table 2 of the paper: the driving styles as (lambda_e, lambda_c). The only definition; the
# evaluation scenarios and the figures use it.
STYLES: dict[str, tuple[float, float]] = {
    "cautious": (0.2, 0.8),
    "moderate": (0.5, 0.5),
    "agile": (0.7, 0.3),
}
SECTIONS = ("candidates", "env", "reward")  # config sections that hold EnvParams fields
# Static settings (they fix shapes, so they live in EnvConfig / CandidateSpec, not EnvParams);
# their defaults are defined here once, for those dataclasses and the default config.
NUM_PATH = 3  # C_p, path candidates [-]
NUM_SPEED = 3  # C_s, speed candidates (without the emergency one) [-]
HORIZON_STEPS = 20  # N_p, planning horizon in planning periods [-]
PLANNING_PERIOD = 0.1  # T_p [s]
DECISION_STEPS = 5  # T_d / T_p: the decision period T_d = 5 x 0.1 s = 0.5 s [-]
SPEED_PROFILE = "start_accel"  # eq. 7's reading: "start_accel" or "paper" (planning.candidates)
SPEED_GRID = "centred"  # "centred" (odd C_s holds speed) or "paper" (eq. 9) [-]
EMERGENCY = True  # one more speed candidate, braking at d_m (index 0) [-]
LANE_ACTIONS = "relative"  # path i = lane offset i - (C_p - 1) / 2, or "absolute" (lane i) [-]
EPISODE_SECONDS = 50.0  # H_d, episode length before truncation [s]
EPISODE_DECISIONS = round(EPISODE_SECONDS / (DECISION_STEPS * PLANNING_PERIOD))  # H_d / T_d [-]
REWARD_SPLIT = "modular"  # per-network rewards: paper, full, lc_full, modular (sim.reward) [-]
LANE_CHANGE_CHECK = True  # the observation's path mask hides changes without eq. 22's gaps [-]
# The masks hide candidates that run into a walker's predicted path. Off in the default: seed 2
# trained with it never changed lane in the curved and interaction scenes, without it it did
# (docs/experiments/walker_shield.md).
WALKER_SHIELD = False  # [-]
ROAD_SAMPLES = 64  # default length of the road-curvature table road_kappa [-]
RING_LENGTH = 400.0  # default period of the ring road [m]


@dataclasses.dataclass(frozen=True)
class Rule:
    """An interval rule on a finite number: ``lo < x`` (or ``<=``) and ``x < hi`` (or ``<=``).

    ``integer``: the value must also be a whole number.
    """

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False  # True: x > lo, else x >= lo
    hi_open: bool = False  # True: x < hi, else x <= hi
    integer: bool = False

    def ok(self, x: float) -> bool:
        """Whether the number ``x`` is allowed (non-finite numbers never are)."""
        if not math.isfinite(x):
            return False
        if self.integer and not float(x).is_integer():
            return False
        if self.lo is not None and (x <= self.lo if self.lo_open else x < self.lo):
            return False
        return not (self.hi is not None and (x >= self.hi if self.hi_open else x > self.hi))

    def text(self, finite: bool = True) -> str:
        """What is allowed, in words: ``a finite number > 0``, ``a number in [0, 1]``, ..."""
        if self.integer:
            noun = "an integer"
        else:
            noun = "a finite number" if finite else "a number"
        if self.lo is not None and self.hi is not None:
            left, right = "(" if self.lo_open else "[", ")" if self.hi_open else "]"
            return f"a number in {left}{_num(self.lo)}, {_num(self.hi)}{right}"
        if self.lo is not None:
            return f"{noun} {'>' if self.lo_open else '>='} {_num(self.lo)}"
        if self.hi is not None:
            return f"{noun} {'<' if self.hi_open else '<='} {_num(self.hi)}"
        return "an integer" if self.integer else "a finite number"


def _num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else str(x)


POS = Rule(lo=0.0, lo_open=True)  # > 0
NONNEG = Rule(lo=0.0)  # >= 0
PROB = Rule(lo=0.0, hi=1.0)  # in [0, 1]
ANY = Rule()  # any finite number
SWITCH = PROB  # a switch in params: 1 on, 0 off (read as > 0.5)


@dataclasses.dataclass(frozen=True)
class Param:
    """One row of the table (see the module docstring)."""

    name: str
    default: Any
    unit: str
    rule: Rule
    key: str | None
    doc: str
    since: int = 1  # config schema version that added the key (2: not hashed at its default)
    # The default config's value where its training distribution differs from a hand-built
    # scene's (None: ``default``). ``default`` stays the EnvParams default and, for ``since``
    # 2 keys, what runs made before the key existed ran with.
    train: Any = None

    @property
    def config_default(self) -> Any:
        """The value of this key in ``jaxplan/configs/default.py``."""
        return self.default if self.train is None else self.train

    @property
    def kind(self) -> type:
        """The type of the config value: bool (a switch), int (a count) or float."""
        return type(self.default) if isinstance(self.default, (bool, int)) else float

    def config_text(self) -> str:
        """What a config value may be, in words, with the unit."""
        if self.kind is bool:
            return "true or false"
        unit = "" if self.unit == "-" else f" ({self.unit})"
        return self.rule.text(finite=False) + unit

    def config_ok(self, value: Any) -> bool:
        """Whether ``value`` is allowed as this field's config value."""
        if self.kind is bool:
            return isinstance(value, bool)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return False
        if self.kind is int and not isinstance(value, int):
            return False
        return self.rule.ok(float(value))

    def comment(self) -> str:
        """The one-line comment of the field: ``doc [unit]``."""
        return f"{self.doc} [{self.unit}]"


def _p(name, default, unit, rule, key, doc, since=1, train=None) -> Param:
    return Param(name, default, unit, rule, key, doc, since, train)


_MOD = STYLES["moderate"]
# The table. Its order is the order of the EnvParams fields.
# fmt: off
TABLE: tuple[Param, ...] = (
    # Driving style and reference (eqs. 21, 24).
    _p("lambda_e", _MOD[0], "-", NONNEG, "reward.lambda_e",
       "weight on efficiency (moderate style, Table 2)"),
    _p("lambda_c", _MOD[1], "-", NONNEG, "reward.lambda_c",
       "weight on comfort (moderate style, Table 2)"),
    _p("v_ref", 13.0, "m/s", POS, "env.v_ref",
       "v_ref of eq. 24, reference speed (evaluation scenes)"),
    # Road.
    _p("num_lanes", 3, "-", Rule(lo=1, integer=True), "env.num_lanes",
       "lanes on the road (and lane slots of the lane-change input)"),
    _p("lane_width", 3.5, "m", POS, "env.lane_width",
       "L, lane width"),
    _p("ring_length", RING_LENGTH, "m", POS, "env.ring_length",
       "period of the ring road (sets the traffic density)"),
    # Candidates (eq. 8).
    _p("accel", 2.0, "m/s^2", POS, "candidates.accel",
       "a_e of eq. 8, acceleration of common driving"),
    _p("decel", -3.0, "m/s^2", Rule(hi=0.0, hi_open=True), "candidates.decel",
       "d_e of eq. 8, deceleration of common driving (< 0)"),
    _p("min_path_length", 15.0, "m", POS, "candidates.min_path_length",
       "shortest station span of a path quartic"),
    # Safety (eqs. 22-23).
    _p("reaction_time", 1.0, "s", NONNEG, "reward.reaction_time",
       "t_r of eq. 22"),
    _p("max_decel", 5.0, "m/s^2", POS, "reward.max_decel",
       "d_m of eq. 22"),
    _p("stop_gap", 0.5, "m", NONNEG, "reward.stop_gap",
       "G of eq. 22"),
    _p("safety_floor", -3.0, "-", Rule(hi=1.0, hi_open=True), "reward.safety_floor",
       "lower bound of F (eq. 23 goes to -inf as the gap closes)"),
    _p("collision_penalty", 10.0, "-", NONNEG, "reward.collision_penalty",
       "subtracted on a collision or leaving the road"),
    _p("offroad_margin", 0.0, "m", ANY, "env.offroad_margin",
       "a body may overhang the outer lane edge by this (off-road test)", 2),
    _p("comfort_normalise", True, "-", SWITCH, "reward.comfort_normalise",
       "eq. 25 per candidate span and lane width (false: in metres)", 2),
    _p("comfort_fixed_scale", True, "-", SWITCH, "reward.comfort_fixed_scale",
       "eq. 25's station scale is the at-speed span (a_e - d_e) T^2 / 2 (false: at v)", 2),
    _p("comfort_lat_accel", 2.0, "m/s^2", NONNEG, "reward.comfort_lat_accel",
       "C also drops per |a_n| above this; 0 disables"),
    _p("jump_weight", 0.0, "-", NONNEG, "reward.jump_weight",
       "lane-keep reward minus this x |a_tau_new(0) - a_tau_old(T_d)| / (a_e - d_e)", 2,
       0.25),
    _p("max_lat_accel", 4.0, "m/s^2", POS, "candidates.max_lat_accel",
       "speed candidates above this |a_n| are masked"),
    # Road curvature table (internal: built from the ring or a road, see the module docstring).
    _p("road_kappa", None, "1/m", ANY, None,
       "curvature samples kappa(s) every road_ds from s = 0 (K,)"),
    _p("road_ds", RING_LENGTH / ROAD_SAMPLES, "m", POS, None,
       "spacing of road_kappa"),
    _p("road_curvature", True, "-", SWITCH, "env.road_curvature",
       "a_n, masks and inputs see the road's curvature"),
    _p("hard", False, "-", SWITCH, "env.hard",
       "stress-test scenes: cut-ins, jaywalkers, tight spawns"),
    # Other traffic (IDM, MOBIL).
    _p("num_active", 12, "-", Rule(lo=0, integer=True), "env.num_vehicles",
       "other vehicles on the ring road (also their slots)"),
    _p("v_des_lo", 8.0, "m/s", POS, "env.v_des_lo",
       "others' desired speed, lower bound of the uniform draw"),
    _p("v_des_hi", 16.0, "m/s", POS, "env.v_des_hi",
       "others' desired speed, upper bound"),
    _p("idm_a", 1.5, "m/s^2", POS, "env.idm_a",
       "IDM maximum acceleration of the others", 2),
    _p("idm_b", 2.0, "m/s^2", POS, "env.idm_b",
       "IDM comfortable deceleration", 2),
    _p("idm_T", 1.2, "s", NONNEG, "env.idm_T",
       "IDM safe time headway", 2),
    _p("idm_s0", 2.0, "m", NONNEG, "env.idm_s0",
       "IDM jam distance", 2),
    _p("idm_b_max", 8.0, "m/s^2", POS, "env.idm_b_max",
       "hard braking limit of the others", 2),
    _p("mobil_politeness", 0.3, "-", NONNEG, "env.mobil_politeness",
       "MOBIL politeness p", 2),
    _p("mobil_threshold", 0.2, "m/s^2", ANY, "env.mobil_threshold",
       "MOBIL changing threshold a_th", 2),
    _p("mobil_b_safe", 3.0, "m/s^2", POS, "env.mobil_b_safe",
       "MOBIL safe braking of the new follower", 2),
    _p("mobil_rate", 0.2, "1/s", NONNEG, "env.mobil_rate",
       "chance per second that a driver considers a lane change", 2),
    _p("lane_change_time", 4.0, "s", POS, "env.lane_change_time",
       "duration of a lane change of the others", 2),
    _p("coop_lo", 0.0, "-", PROB, "env.coop_lo",
       "others' yielding to a merging ego, lower bound of the draw", 2),
    _p("coop_hi", 1.0, "-", PROB, "env.coop_hi",
       "others' yielding to a merging ego, upper bound", 2),
    _p("others_lat_accel", 2.0, "m/s^2", POS, "env.others_lat_accel",
       "the others slow for bends to this |a_n|", 2),
    # Ego and scene at reset (random generator).
    _p("ego_v_lo", 5.0, "m/s", NONNEG, "env.ego_v_lo",
       "initial ego speed, lower bound"),
    _p("ego_v_hi", 15.0, "m/s", NONNEG, "env.ego_v_hi",
       "initial ego speed, upper bound"),
    _p("min_spawn_gap", 12.0, "m", NONNEG, "env.min_spawn_gap",
       "minimum centre distance between vehicles at reset", 2),
    _p("parked_prob", 0.0, "-", PROB, "env.parked_prob",
       "chance that a vehicle of a random scene is parked", 1, 0.15),
    _p("obstacle_prob", 0.0, "-", PROB, "env.obstacle_prob",
       "chance that a random scene has a parked car 2-5 slots ahead in the ego's lane", 2,
       0.5),
    _p("ped_prob", 0.0, "-", PROB, "env.ped_prob",
       "chance that each pedestrian slot of a random scene walks", 1, 0.25),
    _p("ped_speed", 1.2, "m/s", NONNEG, "env.ped_speed",
       "walking speed of the pedestrians (section 4.1)", 2),
    _p("ped_cross_prob", 0.5, "-", PROB, "env.ped_cross_prob",
       "chance that a used pedestrian slot crosses (else footway)"),
    _p("ped_dwell", 6.0, "s", NONNEG, "env.ped_dwell",
       "a crossing pedestrian waits up to this long on a kerb", 2),
    _p("walker_lane_prob", 0.0, "-", PROB, "env.walker_lane_prob",
       "chance that a walking pedestrian walks in the outer lane, 0.6 m inside the edge", 2,
       0.5),
    # Vehicle size: the ego's, and the others' at a random reset (Table 2's b).
    _p("ego_length", 4.5, "m", POS, "env.vehicle_length",
       "body length of the ego and the other cars", 2),
    _p("ego_half_width", 0.95, "m", POS, "env.vehicle_half_width",
       "half body width b of the ego and the other cars (Table 2)", 2),
)
# fmt: on
BY_NAME: dict[str, Param] = {p.name: p for p in TABLE}
BY_KEY: dict[str, Param] = {p.key: p for p in TABLE if p.key is not None}
# (lower, upper) field pairs: the lower must not exceed the upper.
ORDERED: tuple[tuple[str, str], ...] = (
    ("v_des_lo", "v_des_hi"),
    ("ego_v_lo", "ego_v_hi"),
    ("coop_lo", "coop_hi"),
)


# The vehicles fit on the ring: ``num_lanes x ring_length >= (num_active + 1) x (ego_length +
# idm_s0)``: every car and the ego, bumper to bumper with IDM's standstill gap between them,
# spread over the lanes. A scene that breaks it cannot hold its cars (ring_length = 10 m with 6
# cars crashed in 85% of the steps, issue 38).
FIT_FIELDS = ("ring_length", "num_lanes", "num_active", "ego_length", "idm_s0")


def ring_needed(num_lanes, num_active, ego_length, idm_s0):
    """The shortest ring [m] that holds ``num_active`` cars and the ego on ``num_lanes`` lanes,
    each ``ego_length`` long with ``idm_s0`` between them (floats or numpy arrays)."""
    return (num_active + 1.0) * (ego_length + idm_s0) / num_lanes


def _fit_check(cfg) -> bool:
    lanes = _lookup(cfg, "env.num_lanes")
    try:  # training scenes draw down to env.min_lanes lanes
        lanes = min(lanes, cfg.env.min_lanes)
    except (AttributeError, KeyError, TypeError):
        pass
    need = ring_needed(
        lanes,
        _lookup(cfg, "env.num_vehicles"),
        _lookup(cfg, "env.vehicle_length"),
        _lookup(cfg, "env.idm_s0"),
    )
    return _lookup(cfg, "env.ring_length") >= need


def default(name: str) -> Any:
    """The default of field ``name`` as ``EnvParams`` holds it (a switch as 1.0 / 0.0)."""
    value = BY_NAME[name].default
    return float(value) if isinstance(value, bool) else value


def section(name: str) -> dict[str, Any]:
    """The config section ``name``'s EnvParams fields at their defaults, ``{leaf: value}``."""
    out = {}
    for p in TABLE:
        if p.key is not None and p.key.split(".")[0] == name:
            out[p.key.split(".", 1)[1]] = p.config_default
    return out


def config_rules() -> dict[str, tuple[Any, str]]:
    """``{config key: (predicate on the config value, what is allowed)}`` for every field."""
    return {p.key: (p.config_ok, p.config_text()) for p in TABLE if p.key is not None}


def config_cross_rules() -> list[tuple[Any, str]]:
    """The :data:`ORDERED` pairs as ``(check on the config, message)``, by config key."""
    out = []
    for lo, hi in ORDERED:
        klo, khi = BY_NAME[lo].key, BY_NAME[hi].key
        out.append((_ordered_check(klo, khi), f"{klo} must be <= {khi}"))
    out.append(
        (
            _fit_check,
            "env.ring_length is too short for its cars: env.ring_length x lanes (env.min_lanes, "
            "the fewest training draws) must hold env.num_vehicles + 1 cars (the ego too) of "
            "env.vehicle_length with env.idm_s0 between them",
        )
    )
    return out


def _ordered_check(klo: str, khi: str):
    def check(cfg) -> bool:
        return _lookup(cfg, klo) <= _lookup(cfg, khi)

    return check


def _lookup(cfg, key: str) -> Any:
    """``cfg``'s value of the dotted ``key``, or the table default where the key is missing."""
    node = cfg
    for part in key.split("."):
        try:
            node = node[part]
        except (KeyError, TypeError):
            return BY_KEY[key].default
    return node


def values_from_config(cfg) -> dict[str, Any]:
    """``{field: value}`` for ``EnvParams(**...)`` from every settable field of ``cfg``.

    A key missing from ``cfg`` (a ``config.json`` written before it existed) gives the table's
    default; a switch becomes 1.0 / 0.0.
    """
    out = {}
    for p in TABLE:
        if p.key is not None:
            v = _lookup(cfg, p.key)
            out[p.name] = float(v) if p.kind is not int else int(v)
    return out


def later_defaults() -> dict[str, Any]:
    """Config key -> the value a config written before the key existed ran with: the table's
    ``since >= 2`` keys at their table default and :data:`LATER_KEYS`."""
    later = {p.key: p.default for p in TABLE if p.key is not None and p.since >= 2}
    return {**later, **LATER_KEYS}


def hash_view(obj: Mapping[str, Any]) -> dict[str, Any]:
    """``obj`` (a config as nested dicts) without the keys of ``since >= 2`` at their default.

    The config hash is taken over this view, so that adding such keys left the hash of every
    earlier config unchanged (the same run, the same hash).
    """
    out = {k: dict(v) if isinstance(v, Mapping) else v for k, v in obj.items()}
    removed = {key: off for key, (off, _) in REMOVED_KEYS.items()}
    for key, default in {**later_defaults(), **removed}.items():
        sec, leaf = key.split(".", 1)
        node = out.get(sec)
        if isinstance(node, dict) and leaf in node and _same(node[leaf], default):
            del node[leaf]
    return out


# Config keys outside the table that were added after the first release, with their defaults:
# left out of the hash at their default like the table's ``since >= 2`` keys.
LATER_KEYS: dict[str, Any] = {
    "env.density_lo": 1.0,
    "env.lane_change_check": False,
    "env.walker_shield": False,
    "train.lc_estimator": "sampled",
    "train.lc_temperature": 0.1,
    "train.lc_branch_policy": "sample",
    "train.lc_env_steps": 0,
    "train.plateau_window": 0,
}


# Config keys of measured experiments that were not adopted and left the code, with the value
# that switched each off and the last commit that has it (docs/experiments/ says what each
# measured). A config.json that holds one at that value loads and hashes as if it were absent
# (the same run); at any other value it is refused (:func:`drop_removed`).
REMOVED_KEYS: dict[str, tuple[Any, str]] = {
    "candidates.follow": (False, "d9ea749"),
    "reward.lk_comfort_weight": (0.0, "d9ea749"),
    "reward.lk_comfort_brake": (1.0, "d9ea749"),
    "train.lc_explore": (0.0, "d9ea749"),
    "train.lc_keep_init": (0.0, "d9ea749"),
    "train.lk_comfort_ramp": ((0.0, 0.0), "d9ea749"),
    "train.lk_estimator": ("sampled", "fd1d264"),
    "train.lk_temperature": (0.1, "fd1d264"),
    "train.lk_branch_policy": ("greedy", "fd1d264"),
    "train.lk_gamma": (-1.0, "fd1d264"),
}


def drop_removed(flat: Mapping[str, Any], source: str) -> dict[str, Any]:
    """``flat`` (``{"section.key": value}``) without the :data:`REMOVED_KEYS` at their off value.

    Raises:
        ValueError: a removed key at another value, naming ``source``, the key and the commit
            that still runs it.
    """
    out = dict(flat)
    for key, (off, commit) in REMOVED_KEYS.items():
        if key not in out:
            continue
        if not _same(out[key], off):
            raise ValueError(
                f"{source}: {key}={out[key]!r} is an experiment removed from the code; "
                f"`git checkout {commit}` runs it (here only {off!r} is accepted)"
            )
        del out[key]
    return out


def _same(value: Any, default: Any) -> bool:
    if isinstance(default, (tuple, list)):
        return (
            isinstance(value, (tuple, list))
            and len(value) == len(default)
            and all(_same(v, d) for v, d in zip(value, default, strict=True))
        )
    if isinstance(default, str) or isinstance(value, str):
        return value == default
    if isinstance(default, bool) or isinstance(value, bool):
        return value is default
    return isinstance(value, (int, float)) and float(value) == float(default)


def describe() -> str:
    """The table as Markdown (``| key | field | default | unit | allowed | meaning |``)."""
    head = ("config key", "EnvParams field", "default", "default config", "unit", "allowed")
    rows = ["| " + " | ".join(head) + " | meaning |", "|---" * (len(head) + 1) + "|"]
    for p in TABLE:
        key = p.key or "(internal)"
        allowed = p.config_text() if p.key else p.rule.text()
        cells = [key, p.name, repr(p.default), repr(p.config_default), p.unit, allowed, p.doc]
        rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows)

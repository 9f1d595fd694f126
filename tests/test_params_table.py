"""The EnvParams table (jaxplan/params.py): one source for defaults, rules and config keys.

The expected keys, fields, values and messages are written out here by hand (from the paper and
the README's config section), not read from the table, so a wrong row fails.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan import config as cfglib
from jaxplan import params as table
from jaxplan.io import checkpoint as ckpt
from jaxplan.planning.candidates import CandidateSpec
from jaxplan.sim.distribution import env_from_config
from jaxplan.sim.env import EnvConfig
from jaxplan.sim.types import EnvParams
from jaxplan.sim.validate import check_params

ROOT = pathlib.Path(__file__).resolve().parents[1]

# config key -> (EnvParams field, a valid non-default value as typed, the float it must become).
SETTABLE = {
    "reward.lambda_e": ("lambda_e", "0.3", 0.3),
    "reward.lambda_c": ("lambda_c", "0.6", 0.6),
    "env.v_ref": ("v_ref", "11.5", 11.5),
    "env.num_lanes": ("num_lanes", "4", 4.0),
    "env.lane_width": ("lane_width", "3.25", 3.25),
    "env.ring_length": ("ring_length", "500", 500.0),
    "candidates.accel": ("accel", "1.5", 1.5),
    "candidates.decel": ("decel", "-2.5", -2.5),
    "candidates.min_path_length": ("min_path_length", "20", 20.0),
    "reward.reaction_time": ("reaction_time", "0.75", 0.75),
    "reward.max_decel": ("max_decel", "6", 6.0),
    "reward.stop_gap": ("stop_gap", "1.0", 1.0),
    "reward.safety_floor": ("safety_floor", "-2", -2.0),
    "reward.collision_penalty": ("collision_penalty", "5", 5.0),
    "env.offroad_margin": ("offroad_margin", "0.25", 0.25),
    "reward.comfort_normalise": ("comfort_normalise", "false", 0.0),
    "reward.comfort_fixed_scale": ("comfort_fixed_scale", "false", 0.0),
    "env.obstacle_prob": ("obstacle_prob", "0.5", 0.5),
    "env.walker_lane_prob": ("walker_lane_prob", "0.25", 0.25),
    "reward.comfort_lat_accel": ("comfort_lat_accel", "1.5", 1.5),
    "reward.jump_weight": ("jump_weight", "0.25", 0.25),
    "candidates.max_lat_accel": ("max_lat_accel", "3", 3.0),
    "env.road_curvature": ("road_curvature", "false", 0.0),
    "env.hard": ("hard", "true", 1.0),
    "env.num_vehicles": ("num_active", "7", 7.0),
    "env.v_des_lo": ("v_des_lo", "9", 9.0),
    "env.v_des_hi": ("v_des_hi", "17.5", 17.5),
    "env.idm_a": ("idm_a", "1.25", 1.25),
    "env.idm_b": ("idm_b", "2.5", 2.5),
    "env.idm_T": ("idm_T", "1.5", 1.5),
    "env.idm_s0": ("idm_s0", "3", 3.0),
    "env.idm_b_max": ("idm_b_max", "9", 9.0),
    "env.mobil_politeness": ("mobil_politeness", "0.5", 0.5),
    "env.mobil_threshold": ("mobil_threshold", "0.125", 0.125),
    "env.mobil_b_safe": ("mobil_b_safe", "2.5", 2.5),
    "env.mobil_rate": ("mobil_rate", "0.5", 0.5),
    "env.lane_change_time": ("lane_change_time", "3", 3.0),
    "env.coop_lo": ("coop_lo", "0.25", 0.25),
    "env.coop_hi": ("coop_hi", "0.75", 0.75),
    "env.others_lat_accel": ("others_lat_accel", "2.5", 2.5),
    "env.ego_v_lo": ("ego_v_lo", "4", 4.0),
    "env.ego_v_hi": ("ego_v_hi", "14", 14.0),
    "env.min_spawn_gap": ("min_spawn_gap", "10", 10.0),
    "env.parked_prob": ("parked_prob", "0.1", 0.1),
    "env.ped_prob": ("ped_prob", "0.5", 0.5),
    "env.ped_speed": ("ped_speed", "1.5", 1.5),
    "env.ped_cross_prob": ("ped_cross_prob", "0.25", 0.25),
    "env.ped_dwell": ("ped_dwell", "4", 4.0),
    "env.vehicle_length": ("ego_length", "5", 5.0),
    "env.vehicle_half_width": ("ego_half_width", "1.0", 1.0),
}
INTERNAL = {"road_kappa", "road_ds"}  # built from the ring or a road, not user settings

# The default config's values (README / paper Tables 1-3), as EnvParams holds them.
DEFAULTS = {
    "lambda_e": 0.5, "lambda_c": 0.5, "v_ref": 13.0, "num_lanes": 3.0, "lane_width": 3.5,
    "ring_length": 400.0, "accel": 2.0, "decel": -3.0, "min_path_length": 15.0,
    "reaction_time": 1.0, "max_decel": 5.0, "stop_gap": 0.5, "safety_floor": -3.0,
    "collision_penalty": 10.0, "offroad_margin": 0.0, "comfort_normalise": 1.0,
    "comfort_fixed_scale": 1.0,
    "comfort_lat_accel": 2.0, "jump_weight": 0.25,
    "max_lat_accel": 4.0, "road_ds": 400.0 / 64,
    "road_curvature": 1.0, "hard": 0.0, "num_active": 12.0, "v_des_lo": 8.0, "v_des_hi": 16.0,
    "idm_a": 1.5, "idm_b": 2.0, "idm_T": 1.2, "idm_s0": 2.0, "idm_b_max": 8.0,
    "mobil_politeness": 0.3, "mobil_threshold": 0.2, "mobil_b_safe": 3.0, "mobil_rate": 0.2,
    "lane_change_time": 4.0, "coop_lo": 0.0, "coop_hi": 1.0, "others_lat_accel": 2.0,
    "ego_v_lo": 5.0, "ego_v_hi": 15.0, "min_spawn_gap": 12.0,
    "parked_prob": 0.15, "obstacle_prob": 0.5, "ped_prob": 0.25,  # the training scenes
    "ped_speed": 1.2, "ped_cross_prob": 0.5, "ped_dwell": 6.0, "walker_lane_prob": 0.5,
    "ego_length": 4.5,
    "ego_half_width": 0.95,
}  # fmt: skip

# config key -> (a bad value as typed, words the one-line error must contain besides the key).
BAD_CONFIG = {
    "reward.lambda_e": ("-0.1", ">= 0"),
    "reward.lambda_c": ("nan", ">= 0"),
    "env.v_ref": ("0", "> 0 (m/s)"),
    "env.num_lanes": ("0", "an integer >= 1"),
    "env.lane_width": ("-3.5", "> 0 (m)"),
    "env.ring_length": ("0", "> 0 (m)"),
    "candidates.accel": ("0", "> 0 (m/s^2)"),
    "candidates.decel": ("0", "< 0 (m/s^2)"),
    "candidates.min_path_length": ("-1", "> 0 (m)"),
    "reward.reaction_time": ("-0.5", ">= 0 (s)"),
    "reward.max_decel": ("0", "> 0 (m/s^2)"),
    "reward.stop_gap": ("-1", ">= 0 (m)"),
    "reward.safety_floor": ("1", "< 1"),
    "reward.collision_penalty": ("-10", ">= 0"),
    "env.offroad_margin": ("inf", "a finite number (m)"),
    "reward.comfort_normalise": ("2", "expected bool"),
    "reward.comfort_fixed_scale": ("3", "expected bool"),
    "env.obstacle_prob": ("1.5", "[0, 1]"),
    "env.walker_lane_prob": ("-0.5", "[0, 1]"),
    "reward.comfort_lat_accel": ("-2", ">= 0 (m/s^2)"),
    "reward.jump_weight": ("-1", ">= 0"),
    "candidates.max_lat_accel": ("0", "> 0 (m/s^2)"),
    "env.road_curvature": ("maybe", "expected bool"),
    "env.hard": ("0.5", "expected bool"),
    "env.num_vehicles": ("-1", "an integer >= 0"),
    "env.v_des_lo": ("0", "> 0 (m/s)"),
    "env.v_des_hi": ("-16", "> 0 (m/s)"),
    "env.idm_a": ("0", "> 0 (m/s^2)"),
    "env.idm_b": ("-2", "> 0 (m/s^2)"),
    "env.idm_T": ("-1.2", ">= 0 (s)"),
    "env.idm_s0": ("-2", ">= 0 (m)"),
    "env.idm_b_max": ("0", "> 0 (m/s^2)"),
    "env.mobil_politeness": ("-0.3", ">= 0"),
    "env.mobil_threshold": ("nan", "a finite number (m/s^2)"),
    "env.mobil_b_safe": ("0", "> 0 (m/s^2)"),
    "env.mobil_rate": ("-0.2", ">= 0 (1/s)"),
    "env.lane_change_time": ("0", "> 0 (s)"),
    "env.coop_lo": ("-0.1", "in [0, 1]"),
    "env.coop_hi": ("1.5", "in [0, 1]"),
    "env.others_lat_accel": ("0", "> 0 (m/s^2)"),
    "env.ego_v_lo": ("-5", ">= 0 (m/s)"),
    "env.ego_v_hi": ("-1", ">= 0 (m/s)"),
    "env.min_spawn_gap": ("-12", ">= 0 (m)"),
    "env.parked_prob": ("1.05", "in [0, 1]"),
    "env.ped_prob": ("-0.25", "in [0, 1]"),
    "env.ped_speed": ("-1.2", ">= 0 (m/s)"),
    "env.ped_cross_prob": ("2", "in [0, 1]"),
    "env.ped_dwell": ("-6", ">= 0 (s)"),
    "env.vehicle_length": ("0", "> 0 (m)"),
    "env.vehicle_half_width": ("-0.95", "> 0 (m)"),
}

# EnvParams field -> (a bad value, what the error must say is allowed).
BAD_PARAMS = {
    "lambda_e": (-0.1, "a finite number >= 0"),
    "lambda_c": (np.inf, "a finite number >= 0"),
    "v_ref": (0.0, "a finite number > 0"),
    "num_lanes": (2.5, "an integer >= 1"),
    "lane_width": (0.0, "a finite number > 0"),
    "ring_length": (-400.0, "a finite number > 0"),
    "accel": (0.0, "a finite number > 0"),
    "decel": (3.0, "a finite number < 0"),
    "min_path_length": (0.0, "a finite number > 0"),
    "reaction_time": (-1.0, "a finite number >= 0"),
    "max_decel": (0.0, "a finite number > 0"),
    "stop_gap": (-0.5, "a finite number >= 0"),
    "safety_floor": (1.0, "a finite number < 1"),
    "collision_penalty": (-10.0, "a finite number >= 0"),
    "offroad_margin": (np.nan, "a finite number"),
    "comfort_normalise": (2.0, "a number in [0, 1]"),
    "comfort_fixed_scale": (-1.0, "a number in [0, 1]"),
    "obstacle_prob": (2.0, "a number in [0, 1]"),
    "walker_lane_prob": (-0.1, "a number in [0, 1]"),
    "comfort_lat_accel": (-2.0, "a finite number >= 0"),
    "jump_weight": (-1.0, "a finite number >= 0"),
    "max_lat_accel": (0.0, "a finite number > 0"),
    "road_ds": (0.0, "a finite number > 0"),
    "road_curvature": (-1.0, "a number in [0, 1]"),
    "hard": (1.5, "a number in [0, 1]"),
    "num_active": (3.5, "an integer >= 0"),
    "v_des_lo": (0.0, "a finite number > 0"),
    "v_des_hi": (-1.0, "a finite number > 0"),
    "idm_a": (0.0, "a finite number > 0"),
    "idm_b": (0.0, "a finite number > 0"),
    "idm_T": (-1.0, "a finite number >= 0"),
    "idm_s0": (-1.0, "a finite number >= 0"),
    "idm_b_max": (0.0, "a finite number > 0"),
    "mobil_politeness": (-0.1, "a finite number >= 0"),
    "mobil_threshold": (np.inf, "a finite number"),
    "mobil_b_safe": (0.0, "a finite number > 0"),
    "mobil_rate": (-0.1, "a finite number >= 0"),
    "lane_change_time": (0.0, "a finite number > 0"),
    "coop_lo": (-0.5, "a number in [0, 1]"),
    "coop_hi": (1.5, "a number in [0, 1]"),
    "others_lat_accel": (0.0, "a finite number > 0"),
    "ego_v_lo": (-1.0, "a finite number >= 0"),
    "ego_v_hi": (-1.0, "a finite number >= 0"),
    "min_spawn_gap": (-1.0, "a finite number >= 0"),
    "parked_prob": (1.5, "a number in [0, 1]"),
    "ped_prob": (-0.5, "a number in [0, 1]"),
    "ped_speed": (-1.2, "a finite number >= 0"),
    "ped_cross_prob": (1.5, "a number in [0, 1]"),
    "ped_dwell": (-6.0, "a finite number >= 0"),
    "ego_length": (0.0, "a finite number > 0"),
    "ego_half_width": (0.0, "a finite number > 0"),
}
P = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), EnvParams())


def test_table_rows_are_the_envparams_fields():
    fields = [f.name for f in dataclasses.fields(EnvParams)]
    assert fields == [p.name for p in table.TABLE]
    # Every field is either settable by the key written above or one of the internal two.
    by_field = {field: key for key, (field, _, _) in SETTABLE.items()}
    assert set(fields) == set(by_field) | INTERNAL and not set(by_field) & INTERNAL
    for p in table.TABLE:
        assert p.key == by_field.get(p.name), p.name
        assert p.unit and p.doc and "\n" not in p.doc


def test_default_config_gives_the_default_params():
    _, params = env_from_config(cfglib.load("default"))
    for name, want in DEFAULTS.items():
        got = np.asarray(getattr(params, name))
        assert got.dtype == np.float32 and got == np.float32(want), name
    np.testing.assert_array_equal(np.asarray(params.road_kappa), np.zeros(64, np.float32))
    # The EnvParams defaults (the raw simulator) differ from the config only in the training
    # scenes' parked cars, obstacles, pedestrians and walkers in the lane and in the lane-keep
    # jump cost (0: eq. 21).
    raw = EnvParams()
    raw_differs = ("parked_prob", "ped_prob", "obstacle_prob", "jump_weight", "walker_lane_prob")
    for name, want in DEFAULTS.items():
        expect = 0.0 if name in raw_differs else want
        assert float(getattr(raw, name)) == pytest.approx(expect), name


def test_every_settable_field_round_trips_config_to_params():
    args = [f"--config.{key}={text}" for key, (_, text, _) in SETTABLE.items()]
    cfg = cfglib.parse_args(args)[0]
    env, params = env_from_config(cfg)
    for key, (field, _, want) in SETTABLE.items():
        got = np.asarray(getattr(params, field))
        assert got.dtype == np.float32 and got == np.float32(want), (key, float(got))
    assert float(params.road_ds) == pytest.approx(500.0 / 64)  # from env.ring_length
    # The counts also size the static slots.
    assert env.cfg.max_lanes == 4 and env.cfg.max_vehicles == 7


@pytest.mark.parametrize("key", sorted(BAD_CONFIG))
def test_bad_config_value_of_every_field_is_refused(key):
    text, words = BAD_CONFIG[key]
    with pytest.raises(cfglib.ConfigError) as e:
        cfglib.parse_args([f"--config.{key}={text}"])
    msg = str(e.value)
    assert "\n" not in msg and f"config.{key}=" in msg and words in msg, msg


def test_bad_config_covers_every_settable_key():
    assert set(BAD_CONFIG) == set(SETTABLE)


@pytest.mark.parametrize("field", sorted(BAD_PARAMS))
def test_bad_params_value_of_every_field_is_refused(field):
    value, allowed = BAD_PARAMS[field]
    with pytest.raises(ValueError) as e:
        check_params(P.replace(**{field: jnp.float32(value)}))
    msg = str(e.value)
    want = f"EnvParams.{field}={float(np.float32(value))!r} is invalid: must be {allowed}"
    assert msg == want


def test_bad_road_table_element_is_refused():
    kappa = P.road_kappa.at[5].set(jnp.nan)
    with pytest.raises(ValueError, match=r"EnvParams.road_kappa=nan \(an element of a \(64,\)"):
        check_params(P.replace(road_kappa=kappa))
    assert set(BAD_PARAMS) | {"road_kappa"} == {f.name for f in dataclasses.fields(EnvParams)}


@pytest.mark.parametrize("lo, hi", [("v_des", "v_des"), ("ego_v", "ego_v"), ("coop", "coop")])
def test_lower_bound_above_upper_bound_is_refused(lo, hi):
    values = {"v_des": ("12", "10"), "ego_v": ("9", "3"), "coop": ("0.75", "0.25")}[lo]
    with pytest.raises(cfglib.ConfigError, match=f"^env.{lo}_lo must be <= env.{hi}_hi$"):
        cfglib.parse_args(
            [f"--config.env.{lo}_lo={values[0]}", f"--config.env.{hi}_hi={values[1]}"]
        )
    bad = P.replace(**{f"{lo}_lo": jnp.float32(values[0]), f"{hi}_hi": jnp.float32(values[1])})
    with pytest.raises(ValueError, match=rf"^EnvParams.{lo}_lo={float(values[0])!r} is invalid"):
        check_params(bad)


def test_config_json_without_the_new_keys_loads_and_keeps_its_hash(tmp_path):
    """A workdir written before the table (no env.idm_a, ...) loads, resumes and evaluates.

    The paper config: its later keys are at the values the first builds ran with (the default
    config now trains on obstacle scenes and sparse traffic, a different run)."""
    cfg = cfglib.load("paper")
    old = cfg.to_dict()
    added = [
        "offroad_margin", "idm_a", "idm_b", "idm_T", "idm_s0", "idm_b_max", "mobil_politeness",
        "mobil_threshold", "mobil_b_safe", "mobil_rate", "lane_change_time", "coop_lo", "coop_hi",
        "others_lat_accel", "min_spawn_gap", "ped_speed", "ped_dwell", "vehicle_length",
        "vehicle_half_width",
    ]  # fmt: skip
    for leaf in added:
        del old["env"][leaf]
    del old["reward"]["comfort_normalise"]
    del old["reward"]["comfort_fixed_scale"]
    del old["reward"]["jump_weight"]
    del old["env"]["obstacle_prob"]
    del old["env"]["density_lo"]  # config keys outside the table (params.LATER_KEYS)
    for leaf in ("lc_estimator", "lc_temperature", "lc_branch_policy", "lc_env_steps"):
        del old["train"][leaf]
    path = tmp_path / "config.json"
    path.write_text(json.dumps(old, sort_keys=True, indent=2, default=list))
    back = cfglib.read_json(path)
    assert ckpt.config_hash(cfglib.to_json(back)) == ckpt.config_hash(cfglib.to_json(cfg))
    _, p_old = env_from_config(back)
    _, p_new = env_from_config(cfg)
    jax.tree.map(np.testing.assert_array_equal, p_old, p_new)
    # A new key away from its default does change the hash (a different run).
    changed = cfglib.parse_args(["--config.env.idm_a=1.25"])[0]
    assert ckpt.config_hash(cfglib.to_json(changed)) != ckpt.config_hash(cfglib.to_json(cfg))
    # A removed experiment's key at its off value (an old config.json; a pair reads back as a
    # list) keeps the hash of a file without it, so an old workdir resumes; on, it does not.
    default = cfglib.load("default")
    listed = json.loads(cfglib.to_json(default))
    listed["train"]["lk_comfort_ramp"] = [0.0, 0.0]
    listed["train"]["lc_explore"] = 0.0
    assert ckpt.config_hash(listed) == ckpt.config_hash(cfglib.to_json(default))
    listed["train"]["lc_explore"] = 0.1
    assert ckpt.config_hash(listed) != ckpt.config_hash(cfglib.to_json(default))


def test_removed_experiment_keys_in_an_old_config_json(tmp_path):
    """A workdir trained before an unadopted experiment left the code evaluates when the file
    holds its key switched off, and is refused in one line naming the key and the commit that
    still runs it when the experiment was on."""
    from jaxplan.evaluation.run import workdir_config

    old = cfglib.load("default").to_dict()
    old["train"]["lc_explore"] = 0.0
    old["train"]["lk_comfort_ramp"] = (0.0, 0.0)
    old["candidates"]["follow"] = False
    path = tmp_path / "config.json"
    path.write_text(json.dumps(old, sort_keys=True, indent=2, default=list))
    assert cfglib.to_json(workdir_config(path)) == cfglib.to_json(cfglib.load("default"))
    old["train"]["lc_explore"] = 0.1
    path.write_text(json.dumps(old, sort_keys=True, indent=2, default=list))
    with pytest.raises(cfglib.ConfigError) as e:
        workdir_config(path)
    msg = str(e.value)
    assert "\n" not in msg and "train.lc_explore=0.1" in msg and "git checkout d9ea749" in msg
    assert str(path) in msg


def test_every_default_config_key_has_a_comment_with_a_unit():
    notes = cfglib.comments()
    for key in cfglib._flatten(cfglib.load("default")):
        assert key in notes, key
        assert notes[key].endswith("]") and "[" in notes[key], (key, notes[key])
    text = cfglib.describe(cfglib.load("smoke"))
    assert "--config.env.idm_a=1.5  # IDM maximum acceleration of the others [m/s^2]" in text
    assert "--config.env.ring_length=240.0  # period of the ring road" in text


# ---------------------------------------------------------------------------------------------
# Constants that used to be copied between modules: one definition each
# ---------------------------------------------------------------------------------------------
def test_table2_styles_defined_once_and_used_by_the_scenarios():
    from jaxplan.evaluation import scenarios as sc
    from jaxplan.viz import figures

    paper = {"cautious": (0.2, 0.8), "moderate": (0.5, 0.5), "agile": (0.7, 0.3)}  # Table 2
    assert table.STYLES == paper
    assert sc.STYLES is table.STYLES and figures.STYLE_WEIGHTS is table.STYLES
    env, base = env_from_config(cfglib.load("smoke"))
    for style, (lam_e, lam_c) in paper.items():
        scen = sc.curved_overtaking(env, base, style, duration=1.0)
        assert float(scen.params.lambda_e) == pytest.approx(lam_e)
        assert float(scen.params.lambda_c) == pytest.approx(lam_c)
    inter = sc.interaction(env, base, style="agile", duration=1.0)
    assert (float(inter.params.lambda_e), float(inter.params.lambda_c)) == pytest.approx(
        paper["agile"]
    )


def test_vehicle_size_is_one_setting_for_ego_scenarios_and_random_traffic():
    from jaxplan.evaluation import scenarios as sc

    cfg = cfglib.parse_args(
        ["--config=smoke", "--config.env.vehicle_length=5.0", "--config.env.vehicle_half_width=1.1"]
    )[0]
    env, base = env_from_config(cfg)
    assert float(base.ego_length) == 5.0 and float(base.ego_half_width) == pytest.approx(1.1)
    scen = sc.curved_overtaking(env, base, "moderate", duration=1.0)  # two parked cars
    np.testing.assert_allclose(np.asarray(scen.state.others.length), [5.0, 5.0])
    np.testing.assert_allclose(np.asarray(scen.state.others.half_width), [1.1, 1.1], rtol=1e-6)
    _, state = env.reset(jax.random.key(0), base)
    np.testing.assert_allclose(np.asarray(state.others.length), 5.0)
    np.testing.assert_allclose(np.asarray(state.others.half_width), 1.1, rtol=1e-6)


def test_decision_period_and_static_defaults_defined_once():
    cfg = cfglib.load("default")
    spec, env_cfg = CandidateSpec(), EnvConfig()
    # T_d = 5 x T_p = 5 x 0.1 s = 0.5 s (Table 1).
    assert env_cfg.decision_period == pytest.approx(0.5)
    assert cfg.env.decision_steps * cfg.candidates.dt == pytest.approx(0.5)
    for leaf in ("num_path", "num_speed", "horizon_steps", "dt"):
        assert cfg.candidates[leaf] == getattr(spec, leaf), leaf
    assert (cfg.candidates.num_path, cfg.candidates.num_speed, spec.horizon_steps) == (3, 3, 20)
    assert (env_cfg.max_lanes, env_cfg.max_vehicles) == (cfg.env.num_lanes, cfg.env.num_vehicles)


def test_env_config_defaults_are_the_default_configs():
    """``EnvConfig()`` is the static part of the default config's env, field by field (both
    read jaxplan/params.py): the split, the gap check, the grid's profile and the horizon
    (50 s / 0.5 s = 100 decisions) included."""
    from jaxplan.sim.distribution import env_from_config

    env, _ = env_from_config(cfglib.load("default"))
    assert env.cfg == EnvConfig(), (env.cfg, EnvConfig())
    assert (EnvConfig().reward_split, EnvConfig().lane_change_check) == ("modular", True)
    assert EnvConfig().horizon == 100 and CandidateSpec().speed_profile == "start_accel"


@pytest.mark.parametrize(
    "literal",
    ["(0.2, 0.8)", "(0.7, 0.3)", "4.5)", "0.95)", "decision_steps: int = 5", "dt: float = 0.1"],
)
def test_copied_literals_are_gone_from_the_package(literal):
    """Only jaxplan/params.py writes these values (tests and docs may quote them)."""
    hits = [
        str(p.relative_to(ROOT))
        for p in (ROOT / "jaxplan").rglob("*.py")
        if p.name != "params.py" and literal in p.read_text()
    ]
    assert hits == []


def test_workdir_config_fills_missing_later_keys_with_what_old_runs_ran_with(tmp_path):
    """A config.json written before the later keys existed is read with the values those runs
    ran with (no obstacle scenes, no jump cost, dense scenes, the sampled lane-change
    gradient), not with today's defaults (0.5, 0.25, 0.25, "branch"); overrides come last."""
    from jaxplan.evaluation.run import workdir_config

    old = cfglib.load("default").to_dict()
    del old["env"]["obstacle_prob"], old["env"]["density_lo"], old["reward"]["jump_weight"]
    for leaf in ("lc_estimator", "lc_temperature", "lc_branch_policy"):
        del old["train"][leaf]
    del old["train"]["lc_env_steps"]
    path = tmp_path / "config.json"
    path.write_text(json.dumps(old, sort_keys=True, indent=2, default=list))
    cfg = workdir_config(path, {"env.obstacle_prob": "0.25"})
    assert cfg.env.density_lo == 1.0 and cfg.reward.jump_weight == 0.0
    assert cfg.train.lc_estimator == "sampled" and cfg.train.lc_branch_policy == "sample"
    assert cfg.train.lc_env_steps == 0
    assert cfg.env.obstacle_prob == 0.25  # the override
    assert workdir_config(path).env.obstacle_prob == 0.0
    # Keys the file has keep the file's values.
    assert cfg.reward.split == "modular" and cfg.train.algo == "ppo"

"""Config loading, overrides and validation: each bad input is a one-line error naming the key."""

import pytest

from jaxplan import config as cfglib

CONFIGS = cfglib.DEFAULT_CONFIG.parent


def parse(*args):
    return cfglib.parse_args(list(args))[0]


def test_default_config_is_valid_and_locked():
    cfg = parse()
    assert cfg.candidates.num_path == 3 and cfg.train.gamma == 0.9
    with pytest.raises(AttributeError):
        cfg.new_key = 1


def test_override_types():
    cfg = parse(
        "--config.candidates.num_speed=5",
        "--config.train.actor_lr=3e-4",
        "--config.reward.split=full",
        "--config.train.phases=('lane_keep',)",
    )
    assert cfg.candidates.num_speed == 5 and isinstance(cfg.candidates.num_speed, int)
    assert cfg.train.actor_lr == pytest.approx(3e-4)
    assert cfg.reward.split == "full"
    assert cfg.train.phases == ("lane_keep",)
    # An integer given for a float field is fine.
    assert parse("--config.candidates.dt=1").candidates.dt == 1.0


@pytest.mark.parametrize(
    "arg, words",
    [
        ("--config.candidates.num_path=0", ["candidates.num_path=0", ">= 1"]),
        ("--config.candidates.horizon_steps=1", ["candidates.horizon_steps=1", ">= 2"]),
        ("--config.candidates.dt=0", ["candidates.dt=0.0", "> 0"]),
        ("--config.candidates.dt=-0.1", ["candidates.dt=-0.1", "> 0"]),
        ("--config.train.actor_lr=-1e-3", ["train.actor_lr=-0.001", "> 0"]),
        ("--config.train.critic_lr=0", ["train.critic_lr=0.0", "> 0"]),
        ("--config.env.lane_width=0", ["env.lane_width=0.0", "> 0"]),
        ("--config.env.lane_width=-3.5", ["env.lane_width=-3.5", "> 0"]),
        ("--config.train.gamma=1.0", ["train.gamma=1.0", "[0, 1)"]),
        ("--config.train.lc_gamma=1.0", ["train.lc_gamma=1.0", "[0, 1)", "-1"]),
        ("--config.train.lc_gamma=-0.5", ["train.lc_gamma=-0.5", "-1 (train.gamma)"]),
        ("--config.reward.split=half", ["reward.split='half'", "'paper', 'full', 'lc_full'"]),
        ("--config.candidates.decel=3", ["candidates.decel=3.0", "< 0"]),
        ("--config.candidates.dt=nan", ["candidates.dt=nan"]),
        ("--config.env.density_lo=0", ["env.density_lo=0.0", "(0, 1]"]),
        ("--config.env.density_lo=1.5", ["env.density_lo=1.5", "(0, 1]"]),
    ],
)
def test_invalid_values(arg, words):
    with pytest.raises(cfglib.ConfigError) as e:
        parse(arg)
    msg = str(e.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg


def test_unknown_key_suggests_the_closest():
    with pytest.raises(cfglib.ConfigError) as e:
        parse("--config.candidates.num_speeds=5")
    assert str(e.value) == (
        "unknown config key --config.candidates.num_speeds; "
        "did you mean --config.candidates.num_speed?"
    )
    with pytest.raises(cfglib.ConfigError, match="unknown config key --config.zzz$"):
        parse("--config.zzz=1")


def test_wrong_types():
    with pytest.raises(cfglib.ConfigError, match=r"candidates.num_path='three'.*expected int"):
        parse("--config.candidates.num_path=three")
    with pytest.raises(cfglib.ConfigError, match=r"num_path='2.5'.*expected int"):
        parse("--config.candidates.num_path=2.5")
    with pytest.raises(cfglib.ConfigError, match=r"reward.sample_styles='maybe'.*expected bool"):
        parse("--config.reward.sample_styles=maybe")


def test_cross_field_rule():
    with pytest.raises(cfglib.ConfigError, match="v_des_lo must be <= env.v_des_hi"):
        parse("--config.env.v_des_lo=20", "--config.env.v_des_hi=10")


def test_bad_files_and_arguments(tmp_path):
    with pytest.raises(cfglib.ConfigError, match="no such file"):
        parse(f"--config={tmp_path / 'nope.py'}")
    bad = tmp_path / "bad.py"
    bad.write_text("x = 1\n")
    with pytest.raises(cfglib.ConfigError, match="defines no get_config"):
        parse(f"--config={bad}")
    with pytest.raises(cfglib.ConfigError, match="unexpected argument"):
        parse("train")


def test_workdir_and_rest_and_json_round_trip():
    cfg, workdir, rest = cfglib.parse_args(["--workdir=runs/x", "--only=sweep"], "runs/default")
    assert workdir == "runs/x" and rest == {"only": "sweep"}
    back = cfglib.from_json(cfglib.to_json(cfg))
    assert back.to_dict() == cfg.to_dict()


@pytest.mark.parametrize(
    "key, close",
    [
        ("train.actor_l", "train.actor_lr"),
        ("candidates.num_speeds", "candidates.num_speed"),
        ("train.hiden", "train.hidden"),
        ("trian.gamma", "train.gamma"),  # a typo in the section
        ("env.gamma", "train.gamma"),  # the right leaf in another section
        ("env.foo", None),
        ("train.lr", None),  # actor_lr or critic_lr: no guess
        ("zzz", None),
    ],
)
def test_did_you_mean_only_close_keys(key, close):
    with pytest.raises(cfglib.ConfigError) as e:
        parse(f"--config.{key}=1")
    msg = str(e.value)
    assert msg.startswith(f"unknown config key --config.{key}")
    if close is None:
        assert "did you mean" not in msg
    else:
        assert msg.endswith(f"did you mean --config.{close}?")


@pytest.mark.parametrize(
    "args, name",
    [
        (["--config.train.num_envs=64", "--config.train.num_envs=32"], "--config.train.num_envs"),
        (["--config.train.num_envs=64", "--config.train.num_envs=64"], "--config.train.num_envs"),
        (["--workdir=a", "--workdir=b"], "--workdir"),
        ([f"--config={CONFIGS / 'smoke.py'}", f"--config={CONFIGS / 'default.py'}"], "--config"),
    ],
)
def test_duplicated_options(args, name):
    with pytest.raises(cfglib.ConfigError) as e:
        parse(*args)
    assert str(e.value).startswith(f"{name} is given twice")


def test_seed_is_32_bit():
    assert parse(f"--config.seed={2**32 - 1}").seed == 2**32 - 1
    for bad in (-1, 2**32, 2**64):
        with pytest.raises(cfglib.ConfigError, match=rf"config.seed={bad} .*\[0, 2\*\*32 - 1\]"):
            parse(f"--config.seed={bad}")
    # Seed s of a multi-seed run is seed + s: the last one must fit too.
    with pytest.raises(cfglib.ConfigError, match="seed \\+ train.num_seeds - 1"):
        parse(f"--config.seed={2**32 - 1}", "--config.train.num_seeds=2")


def test_lc_gamma_is_the_lane_change_heads_discount_only():
    """train.lc_gamma = -1 (the paper config) falls back to train.gamma; set (0.97 in the
    default), it changes the lane-change head's discount and leaves the lane-keep head's at
    train.gamma."""
    from jaxplan.agents import state as state_lib

    cfg = parse("--config=paper")
    assert cfg.train.lc_gamma == -1.0
    assert state_lib.head_gamma(cfg.train, "lc") == state_lib.head_gamma(cfg.train, "lk") == 0.9
    cfg = parse()
    assert state_lib.head_gamma(cfg.train, "lc") == pytest.approx(0.97)
    assert state_lib.head_gamma(cfg.train, "lk") == pytest.approx(0.9)
    cfg = parse("--config.train.lc_gamma=0.97", "--config.train.gamma=0.8")
    assert state_lib.head_gamma(cfg.train, "lc") == pytest.approx(0.97)
    assert state_lib.head_gamma(cfg.train, "lk") == pytest.approx(0.8)
    cfg = parse("--config.train.lc_gamma=0")
    assert state_lib.head_gamma(cfg.train, "lc") == 0.0

"""Configuration: load a config file, apply command-line overrides, validate once.

The flax-examples convention: ``--config=configs/X.py`` names a file whose ``get_config()``
returns an ``ml_collections.ConfigDict``. The configs ship inside the package
(``jaxplan/configs/``), so ``--config=X`` (a bare name) works anywhere, and
``--config=configs/X.py`` falls back to the packaged ``X`` where no such file exists (an
installed wheel run outside a checkout); ``--config.a.b=VALUE`` overrides one field;
``--workdir=DIR`` picks the run directory. The config is locked (no new keys) and every bad input
is a :class:`ConfigError` with a one-line message that names the key and what is allowed.

The rules and comments of the keys that set ``EnvParams`` fields come from the table in
:mod:`jaxplan.params`; ``python -m jaxplan.config [--config=NAME]`` prints every key with its
value and its one-line comment (:func:`describe`).

Why not ``ml_collections.config_flags`` with absl (the flax examples' pattern; tried for issue
11 with ml_collections 1.x): it loses guarantees the tests hold. A duplicated option
(``--config.train.num_envs=64 --config.train.num_envs=32``, or ``--workdir`` twice) silently
takes the last value; an unknown key is a multi-line ``AttributeError`` / ``KeyError`` ("Did
you mean ...") that does not name the ``--config.`` option; ``--config=smoke`` (a packaged
name) is a multi-line ``OSError`` because it loads paths only; and it validates no value
(``--config.env.lane_width=-1`` passes). Wrapping it to restore each of these would be more code
than this module's parser. Why not ``flax.traverse_util.flatten_dict`` for :func:`_flatten`: a
``ConfigDict`` is not a ``dict`` (it would need a ``to_dict()`` copy first), and importing flax
pulls in jax (about 1.7 s here) into the layer that ``train.py`` / ``eval.py`` import first so
that a bad option fails at once; the checkpoint code (:mod:`jaxplan.io.checkpoint`), which
imports jax anyway, does use ``traverse_util``.
"""

from __future__ import annotations

import ast
import difflib
import importlib.util
import json
import math
import pathlib
import re
from collections.abc import Callable, Sequence
from typing import Any

import ml_collections

from jaxplan import params as table

__all__ = [
    "CROSS_RULES",
    "DEFAULT_CONFIG",
    "PACKAGED_CONFIGS",
    "RULES",
    "apply_overrides",
    "comments",
    "ConfigError",
    "describe",
    "from_json",
    "load",
    "load_base",
    "main",
    "packaged_configs",
    "parse_args",
    "read_json",
    "resolve",
    "suggest_key",
    "to_json",
    "validate",
]

PACKAGED_CONFIGS = pathlib.Path(__file__).resolve().parent / "configs"  # jaxplan/configs/
DEFAULT_CONFIG = PACKAGED_CONFIGS / "default.py"


class ConfigError(ValueError):
    """A bad config file, key or value. The message is one line."""


# ---------------------------------------------------------------------------------------------
# Validation rules: key -> (predicate, what is allowed). One place, used by train.py and eval.py.
# The rules of the keys that set EnvParams fields come from the table (jaxplan/params.py), the
# one place that states them; these are the rest (static sizes, the learner, the distribution).
# ---------------------------------------------------------------------------------------------
def _pos(x):
    return x > 0


def _nonneg(x):
    return x >= 0


def _ge(n):
    return lambda x: x >= n


RULES: dict[str, tuple[Callable[[Any], bool], str]] = {
    "seed": (
        lambda x: isinstance(x, int) and not isinstance(x, bool) and 0 <= x <= 2**32 - 1,
        "an integer in [0, 2**32 - 1]",
    ),
    **table.config_rules(),
    "candidates.num_path": (_ge(1), "an integer >= 1 (C_p)"),
    "candidates.num_speed": (_ge(1), "an integer >= 1 (C_s)"),
    "candidates.horizon_steps": (_ge(2), "an integer >= 2 (N_p)"),
    "candidates.dt": (_pos, "a number > 0 (T_p, seconds)"),
    "candidates.speed_profile": (
        lambda x: x in ("paper", "start_accel"),
        "one of 'start_accel', 'paper'",
    ),
    "candidates.speed_grid": (lambda x: x in ("paper", "centred"), "one of 'centred', 'paper'"),
    "candidates.emergency": (lambda x: isinstance(x, bool), "true or false"),
    "env.lane_change_check": (lambda x: isinstance(x, bool), "true or false"),
    "env.walker_shield": (lambda x: isinstance(x, bool), "true or false"),
    "candidates.lane_actions": (
        lambda x: x in ("relative", "absolute"),
        "one of 'relative', 'absolute'",
    ),
    "env.curve_prob": (lambda x: 0 <= x <= 1, "a number in [0, 1]"),
    "env.min_radius": (_pos, "a number > 0 (metres)"),
    "env.min_lanes": (_ge(1), "an integer >= 1"),
    "env.density_lo": (lambda x: 0 < x <= 1, "a number in (0, 1]"),
    "env.decision_steps": (_ge(1), "an integer >= 1"),
    "env.horizon": (_pos, "a number > 0 (seconds)"),
    "env.v_ref_lo": (_pos, "a number > 0 (m/s)"),
    "env.v_ref_hi": (_pos, "a number > 0 (m/s)"),
    "reward.style_lo": (_nonneg, "a number >= 0"),
    "reward.style_hi": (_nonneg, "a number >= 0"),
    "reward.split": (
        lambda x: x in ("paper", "full", "lc_full", "modular"),
        "one of 'paper', 'full', 'lc_full', 'modular'",
    ),
    "train.num_envs": (_ge(1), "an integer >= 1"),
    "train.num_steps": (_ge(1), "an integer >= 1 (N_d)"),
    "train.total_env_steps": (_ge(1), "an integer >= 1"),
    "train.lc_env_steps": (_ge(0), "an integer >= 0 (0: train.total_env_steps)"),
    "train.plateau_window": (_ge(0), "an integer >= 0 (chunks; 0: no early stop)"),
    "train.actor_lr": (_pos, "a number > 0"),
    "train.critic_lr": (_pos, "a number > 0"),
    "train.gamma": (lambda x: 0 <= x < 1, "a number in [0, 1)"),
    "train.lc_gamma": (
        lambda x: x < 1 and (x >= 0 or x == -1),
        "a number in [0, 1), or -1 (train.gamma)",
    ),
    "train.entropy_coef": (_nonneg, "a number >= 0"),
    "train.max_grad_norm": (_nonneg, "a number >= 0 (0 disables clipping)"),
    "train.hidden": (
        lambda x: len(x) >= 1 and all(isinstance(h, int) and h >= 1 for h in x),
        "a non-empty tuple of integers >= 1",
    ),
    "train.phases": (
        lambda x: len(x) >= 1 and all(p in ("lane_keep", "lane_change", "joint") for p in x),
        "a non-empty tuple of 'lane_keep' / 'lane_change' / 'joint'",
    ),
    "train.algo": (lambda x: x in ("a2c", "ppo"), "one of 'a2c', 'ppo'"),
    "train.lr_schedule": (lambda x: x in ("constant", "linear"), "one of 'constant', 'linear'"),
    "train.gae_lambda": (lambda x: 0 <= x <= 1, "a number in [0, 1]"),
    "train.clip_eps": (_pos, "a number > 0"),
    "train.num_epochs": (_ge(1), "an integer >= 1"),
    "train.num_minibatches": (_ge(1), "an integer >= 1"),
    "train.normalize_advantages": (lambda x: isinstance(x, bool), "true or false"),
    "train.entropy_coef_end": (_nonneg, "a number >= 0"),
    "train.entropy_floor": (lambda x: 0 <= x < 1, "a number in [0, 1)"),
    "train.updates_per_chunk": (_ge(1), "an integer >= 1"),
    "train.lc_estimator": (
        lambda x: x in ("sampled", "branch"),
        "one of 'sampled' (Algorithm 1), 'branch' (every path simulated)",
    ),
    "train.lc_temperature": (_pos, "a number > 0 (return units)"),
    "train.lc_branch_policy": (lambda x: x in ("sample", "greedy"), "one of 'sample', 'greedy'"),
    "train.num_seeds": (_ge(1), "an integer >= 1"),
    "train.keep_checkpoints": (_ge(1), "an integer >= 1"),
    "train.init_params": (lambda x: isinstance(x, str), "a path to a params.msgpack, or ''"),
}

# Relations between fields: (check, message).
CROSS_RULES: list[tuple[Callable[[ml_collections.ConfigDict], bool], str]] = [
    (
        lambda c: c.env.v_ref_lo <= c.env.v_ref_hi,
        "env.v_ref_lo must be <= env.v_ref_hi",
    ),
    (
        lambda c: c.env.min_lanes <= c.env.num_lanes,
        "env.min_lanes must be <= env.num_lanes",
    ),
    (
        lambda c: c.reward.style_lo <= c.reward.style_hi,
        "reward.style_lo must be <= reward.style_hi",
    ),
    (
        lambda c: c.env.decision_steps <= c.candidates.horizon_steps,
        "env.decision_steps must be <= candidates.horizon_steps (a decision executes part of "
        "one planned trajectory)",
    ),
    (
        lambda c: c.candidates.lane_actions != "relative" or c.candidates.num_path % 2 == 1,
        "candidates.num_path must be odd with candidates.lane_actions='relative' (the own lane "
        "in the middle; Table 2's C_p = 2 on a 2-lane road is C_p = 3 with one side masked)",
    ),
    (
        lambda c: (
            c.train.algo != "ppo"
            or (c.train.num_envs * c.train.num_steps) % c.train.num_minibatches == 0
        ),
        "train.num_minibatches must divide train.num_envs * train.num_steps (algo='ppo')",
    ),
    (
        lambda c: (
            c.train.lc_estimator != "branch"
            or "lane_change" not in c.train.phases
            or c.train.num_envs % c.train.num_minibatches == 0
        ),
        "train.num_minibatches must divide train.num_envs (train.lc_estimator='branch' splits "
        "the batch's states into minibatches)",
    ),
    (
        lambda c: c.train.phases[0] != "lane_change" or c.train.init_params != "",
        "train.phases cannot start with 'lane_change': the lane-change phase drives with the "
        "trained lane-keep network's speeds, so 'lane_keep' (or 'joint') comes first, or "
        "train.init_params names the networks to start from",
    ),
    (
        lambda c: c.seed + c.train.num_seeds - 1 <= 2**32 - 1,
        "seed + train.num_seeds - 1 must be <= 2**32 - 1 (seed s of a multi-seed run is "
        "seed + s, and PRNG seeds are 32-bit)",
    ),
    *table.config_cross_rules(),  # v_des_lo <= v_des_hi, ... (jaxplan/params.py: ORDERED)
]


def _flatten(cfg: ml_collections.ConfigDict, prefix: str = "") -> dict[str, Any]:
    """``{"section.key": value}`` of a nested config (see the module docstring for why not flax)."""
    out = {}
    for k, v in cfg.items():
        key = f"{prefix}{k}"
        if isinstance(v, ml_collections.ConfigDict):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def validate(cfg: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
    """Checks every value against :data:`RULES` and :data:`CROSS_RULES`; returns ``cfg``.

    Raises:
        ConfigError: naming the first bad key, its value and what is allowed.
    """
    flat = _flatten(cfg)
    for key, (ok, allowed) in RULES.items():
        if key not in flat:
            continue
        value = flat[key]
        try:
            good = bool(ok(value))
        except TypeError:
            good = False
        if isinstance(value, float) and not math.isfinite(value):
            good = False
        if not good:
            raise ConfigError(f"config.{key}={value!r} is invalid: must be {allowed}")
    for ok, message in CROSS_RULES:
        if not ok(cfg):
            raise ConfigError(message)
    return cfg


def packaged_configs() -> tuple[str, ...]:
    """Names of the configs shipped in ``jaxplan/configs/`` (``default``, ``smoke``, ...)."""
    return tuple(sorted(p.stem for p in PACKAGED_CONFIGS.glob("*.py") if p.stem != "__init__"))


def resolve(path: str | pathlib.Path | None) -> pathlib.Path:
    """The file a ``--config=`` value names.

    ``None`` is the default config; an existing file is itself; a bare name (``smoke``) is the
    packaged ``jaxplan/configs/smoke.py``; ``configs/NAME.py`` that does not exist (outside a
    checkout) is the packaged ``NAME``.

    Raises:
        ConfigError: no such file or packaged config, listing the packaged names.
    """
    if path is None:
        return DEFAULT_CONFIG
    p = pathlib.Path(path)
    if p.is_file():
        return p
    text = str(path)
    bare = "/" not in text and "\\" not in text and p.suffix == ""
    in_configs = len(p.parts) == 2 and p.parts[0] == "configs" and p.suffix == ".py"
    if (bare or in_configs) and (PACKAGED_CONFIGS / f"{p.stem}.py").is_file():
        return PACKAGED_CONFIGS / f"{p.stem}.py"
    names = ", ".join(packaged_configs())
    raise ConfigError(
        f"--config={path}: no such file or packaged config (packaged: {names}; or a path to a "
        "file with get_config())"
    )


def load(path: str | pathlib.Path | None = None) -> ml_collections.ConfigDict:
    """Imports a config file (see :func:`resolve`) and returns its ``get_config()``, unlocked."""
    path = resolve(path)
    spec = importlib.util.spec_from_file_location(f"jaxplan_config_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except Exception as e:  # noqa: BLE001 - reported as one line
        raise ConfigError(f"--config={path}: failed to import: {e}") from e
    if not hasattr(module, "get_config"):
        raise ConfigError(f"--config={path}: the file defines no get_config()")
    try:
        cfg = module.get_config()
    except Exception as e:  # noqa: BLE001 - a wrong-type field is a TypeError in there: one line
        reason = f"{type(e).__name__}: {e}".replace("\n", " ")
        raise ConfigError(f"--config={path}: get_config() failed: {reason}") from e
    if not isinstance(cfg, ml_collections.ConfigDict):
        raise ConfigError(f"--config={path}: get_config() must return an ml_collections.ConfigDict")
    return cfg


def load_base(name: str) -> ml_collections.ConfigDict:
    """Loads the packaged config ``name`` (``jaxplan/configs/<name>.py``), to build on it."""
    path = PACKAGED_CONFIGS / f"{name}.py"
    if not path.is_file():
        raise ConfigError(
            f"load_base({name!r}): no packaged config of that name; "
            f"one of {', '.join(packaged_configs())}"
        )
    return load(path)


def _parse_value(key: str, text: str, current: Any) -> Any:
    """Parses ``text`` as the type of the field's current value."""
    kind = type(current)
    try:
        if isinstance(current, bool):
            low = text.strip().lower()
            if low in ("true", "1", "yes"):
                return True
            if low in ("false", "0", "no"):
                return False
            raise ValueError
        if isinstance(current, int):
            value = ast.literal_eval(text)
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            if not isinstance(value, int) or isinstance(value, bool):
                raise ValueError
            return value
        if isinstance(current, float):
            return float(text)  # accepts 1, 1e-3, nan, inf; validate() rejects non-finite
        if isinstance(current, str):
            return text
        if isinstance(current, (tuple, list)):
            value = ast.literal_eval(text)
            if isinstance(value, (str, int, float)):
                value = (value,)
            if not isinstance(value, (tuple, list)):
                raise ValueError
            return tuple(value)
    except (ValueError, SyntaxError):
        pass
    raise ConfigError(
        f"--config.{key}={text!r}: wrong type, expected {kind.__name__} like {current!r}"
    )


def _ratio(a: str, b: str) -> float:
    return difflib.SequenceMatcher(None, a, b).ratio()


def suggest_key(key: str, known: Sequence[str]) -> str | None:
    """The known dotted key that ``key`` is most likely a typo of, or ``None``.

    Leaf names are compared with leaf names (``SequenceMatcher`` ratio), never whole dotted
    keys, whose shared section prefix makes unrelated leaves look alike. In order of preference:
    a close leaf (ratio >= 0.8) in the same section or in a section that is a close typo of it,
    then the same or a nearly identical leaf (ratio >= 0.9) in another section. No suggestion
    is better than a wrong one.
    """
    section, _, leaf = key.rpartition(".")
    best, best_score = None, 0.0
    for cand in known:
        c_section, _, c_leaf = cand.rpartition(".")
        typo = bool(section and c_section) and _ratio(section, c_section) >= 0.8
        same = c_section == section or typo
        score = _ratio(leaf, c_leaf)
        if score < (0.8 if same else 0.9):
            continue
        score += 1.0 if same else 0.0  # a same-section match beats any other
        if score > best_score:
            best, best_score = cand, score
    return best


def apply_overrides(
    cfg: ml_collections.ConfigDict, overrides: dict[str, str]
) -> ml_collections.ConfigDict:
    """Sets ``{"a.b": "text"}`` overrides, each parsed as the type of the existing field.

    Raises:
        ConfigError: for an unknown key (with the closest known key as a suggestion) or a value
            that does not parse as the field's type.
    """
    flat = _flatten(cfg)
    for key, text in overrides.items():
        if key not in flat:
            close = suggest_key(key, list(flat))
            hint = f"; did you mean --config.{close}?" if close else ""
            raise ConfigError(f"unknown config key --config.{key}{hint}")
        value = _parse_value(key, text, flat[key])
        node = cfg
        *parents, leaf = key.split(".")
        for p in parents:
            node = node[p]
        with node.unlocked():
            node[leaf] = value
    return cfg


def parse_args(
    argv: Sequence[str], default_workdir: str | None = None
) -> tuple[ml_collections.ConfigDict, str | None, dict[str, str]]:
    """Parses ``--config=``, ``--config.KEY=VALUE`` and ``--workdir=``.

    Returns:
        (validated and locked config, workdir or ``default_workdir``, remaining ``--flag=value``
        options that the script handles itself, without their leading dashes).
    """
    config_path = None
    overrides: dict[str, str] = {}
    rest: dict[str, str] = {}
    workdir = default_workdir
    seen: dict[str, str] = {}
    for arg in argv:
        if not arg.startswith("--"):
            raise ConfigError(f"unexpected argument {arg!r}: options look like --name=value")
        name, eq, value = arg[2:].partition("=")
        if name in seen:
            raise ConfigError(
                f"--{name} is given twice ({seen[name]!r} and {arg!r}): give each option once"
            )
        seen[name] = arg
        if name == "config":
            if not eq:
                raise ConfigError(
                    "--config needs a file or name: --config=configs/default.py, --config=smoke"
                )
            config_path = value
        elif name.startswith("config."):
            if not eq:
                raise ConfigError(f"--{name} needs a value: --{name}=VALUE")
            overrides[name[len("config.") :]] = value
        elif name == "workdir":
            if not value:
                raise ConfigError("--workdir needs a directory: --workdir=runs/NAME")
            workdir = value
        else:
            rest[name] = value if eq else "true"
    cfg = load(config_path)
    apply_overrides(cfg, overrides)
    try:
        validate(cfg)
    except ConfigError as e:  # a bad value the file set (not one of the overrides): name the file
        if config_path is None or any(k in str(e) for k in overrides):
            raise
        raise ConfigError(f"--config={resolve(config_path)}: {e}") from None
    cfg.lock()
    return cfg, workdir, rest


def comments() -> dict[str, str]:
    """``{dotted key: one-line comment with its unit}`` for every key of the default config.

    A key set in ``jaxplan/configs/default.py`` has the comment of its ``c.KEY = VALUE  #
    comment`` line there (read from the file here); the other keys that set ``EnvParams``
    fields have theirs in the table (``jaxplan/params.py``).
    """
    out = {}
    for line in DEFAULT_CONFIG.read_text().splitlines():
        m = re.match(r"\s*c\.([\w.]+)\s*=\s*([^#]*)#\s*(.+)$", line)
        if m and not m.group(2).startswith("ml_collections"):  # not a section's line
            out[m.group(1)] = m.group(3).strip()
    for p in table.TABLE:
        if p.key is not None:
            out.setdefault(p.key, p.comment())
    return out


def describe(cfg: ml_collections.ConfigDict) -> str:
    """Every key of ``cfg`` as ``--config.KEY=VALUE  # comment [unit]``, one per line."""
    notes = comments()
    lines = []
    for key, value in _flatten(cfg).items():
        note = notes.get(key)
        lines.append(f"--config.{key}={value!r}" + (f"  # {note}" if note else ""))
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m jaxplan.config [--config=NAME] [--config.KEY=VALUE ...]``: print the keys.

    Prints every key of the (overridden, validated) config with its value and comment; a bad
    input is a one-line error and exit code 2.
    """
    import os
    import sys

    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        cfg, _, rest = parse_args(argv)
        if rest:
            raise ConfigError(
                f"unknown option --{sorted(rest)[0]}; this takes --config=, --config.KEY="
            )
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    try:
        print(describe(cfg), flush=True)
    except BrokenPipeError:  # `python -m jaxplan.config | head`: the reader has what it wanted
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no error at exit
    return 0


def to_json(cfg: ml_collections.ConfigDict) -> str:
    """A canonical JSON text of the config (sorted keys), used for hashing and the workdir."""
    return json.dumps(cfg.to_dict(), sort_keys=True, indent=2, default=list)


def read_json(path: str | pathlib.Path) -> ml_collections.ConfigDict:
    """Reads a workdir's ``config.json`` (see :func:`to_json`).

    Raises:
        ConfigError: the file cannot be read or is not a JSON object, naming the file.
    """
    path = pathlib.Path(path)
    try:
        obj = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ConfigError(
            f"{path} is damaged: not valid JSON ({e.msg} at line {e.lineno} column {e.colno})"
        ) from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path} cannot be read: {e}") from None
    if not isinstance(obj, dict):
        raise ConfigError(f"{path} is damaged: not a JSON object of config sections")
    return from_json(json.dumps(_as_today(obj, path)))


def _as_today(obj: dict, path: pathlib.Path) -> dict:
    """A workdir's config sections with the keys added since it was written at the values it
    ran with (:func:`jaxplan.params.later_defaults`) and the removed experiments' keys, switched
    off, dropped (:func:`jaxplan.params.drop_removed`; switched on: an error)."""
    flat = {}
    for sec, body in obj.items():
        if isinstance(body, dict):
            flat.update({f"{sec}.{k}": v for k, v in body.items()})
        else:
            flat[sec] = body
    try:
        flat = table.drop_removed(flat, str(path))
    except ValueError as e:
        raise ConfigError(str(e)) from None
    for key, value in table.later_defaults().items():
        flat.setdefault(key, value)
    out: dict = {}
    for key, value in flat.items():
        sec, dot, leaf = key.partition(".")
        if dot:
            out.setdefault(sec, {})[leaf] = value
        else:
            out[sec] = value
    return out


def from_json(text: str) -> ml_collections.ConfigDict:
    """The inverse of :func:`to_json` (lists become tuples, as configs use tuples)."""

    def fix(x):
        if isinstance(x, dict):
            return {k: fix(v) for k, v in x.items()}
        if isinstance(x, list):
            return tuple(fix(v) for v in x)
        return x

    return ml_collections.ConfigDict(fix(json.loads(text)))


if __name__ == "__main__":
    raise SystemExit(main())

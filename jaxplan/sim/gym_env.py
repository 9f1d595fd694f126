"""Gymnasium environments around :class:`~jaxplan.sim.env.TrafficEnv`: one scene, or N at once.

For trainers that bring their own learner (Stable-Baselines3, CleanRL, torch). Both classes are
registered as ``"jaxplan/Traffic-v0"`` when ``jaxplan`` is imported (with gymnasium installed):
``gymnasium.make("jaxplan/Traffic-v0")`` gives :class:`GymTrafficEnv`, and
``gymnasium.make_vec("jaxplan/Traffic-v0", num_envs=N, vectorization_mode="vector_entry_point")``
gives :class:`VectorTrafficEnv`, which steps all N scenes in one call of the jitted, vmapped
:meth:`TrafficEnv.step <jaxplan.sim.env.TrafficEnv.step>`. Everything returned is numpy / Python:

* action: ``MultiDiscrete([C_p, C_s_total])``, the pair ``(i, j)`` of path and speed candidate
  (``C_s_total`` counts the emergency candidate at ``j = 0``; :mod:`jaxplan.sim.actions` maps
  the pair to one integer). A masked, out-of-range, non-integer or misshapen action is a
  ``ValueError`` (the functional env only flags it, in ``info["invalid_action"]``, and so does
  the wrapper with ``invalid_actions="flag"``);
  ``action_masks()`` gives the allowed components, flat (sb3-contrib's MaskablePPO shape);
* observation: a ``Dict`` of ``"lc"`` and ``"lk"`` (the two network inputs, float32 ``Box``es
  whose entries are named, with their ranges, by :func:`features.lc_layout
  <jaxplan.sim.features.lc_layout>` and :data:`features.LK_LAYOUT
  <jaxplan.sim.features.LK_LAYOUT>`; entries are clipped to those ranges, which only the
  physical bounds of unclipped entries could ever bite), ``"lk_paths"`` (``(C_p, LK_DIM)``:
  the lane-keep input for each path candidate, ``"lk"`` being the lane-keeping one's; a
  client that decides the path first picks its row), ``"path_mask"`` and ``"speed_mask"``
  (``MultiBinary``, 1 where allowed), ``"lane"`` (the lane the ego is nearest to, 0 = leftmost)
  and ``"target_lane"`` (the lane its last decision heads for; relative lane actions count from
  it);
* reward: eq. 21 (what ``TrafficEnv.step`` returns); info: the per-network rewards
  (``reward_lane_keep``, ``reward_lane_change``), the terms of eqs. 23-25, ``crashed``,
  ``collision_kind`` (an index into ``COLLISION_KINDS``), the masks and the decision count.

Scene parameters: by default every reset draws them from the training distribution of a config
(:func:`~jaxplan.sim.distribution.sample_training_params`; the default config unless
``config=`` names another), so a client trains on what ``train.py`` trains on. ``params=`` fixes
them; ``style=(lambda_e, lambda_c)`` fixes the style weights of either. The vector env draws
one scene's params per slot at ``reset()`` and keeps them through its auto-resets, as training
does.

Gymnasium is an optional dependency (``pip install 'jaxplan[gym]'``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from jaxplan import config as cfglib
from jaxplan.registration import ENV_ID, register
from jaxplan.sim import features
from jaxplan.sim.distribution import env_from_config, sample_training_params
from jaxplan.sim.env import TrafficEnv
from jaxplan.sim.types import EnvParams, nearest_lane
from jaxplan.sim.validate import check_params

try:
    import gymnasium as gym
    from gymnasium import spaces
    from gymnasium.vector import AutoresetMode, VectorEnv
    from gymnasium.vector.utils import batch_space
except ImportError as err:  # pragma: no cover - exercised only without the extra
    raise ImportError("jaxplan.sim.gym_env needs gymnasium: pip install 'jaxplan[gym]'") from err

__all__ = ["ENV_ID", "GymTrafficEnv", "VectorTrafficEnv", "check_actions", "as_arrays"]
# Info keys of a step, all scalars per scene.
INFO_KEYS = (
    "reward_lane_keep",
    "reward_lane_change",
    "safety",
    "efficiency",
    "comfort",
    "crashed",
    "collision_kind",
    "ego_at_fault",
    "invalid_action",
    "lane_change",
    "speed",
    "a_tau",
    "a_n",
)


def as_arrays(params: EnvParams) -> EnvParams:
    """User-given params checked (``validate.check_params``: a one-line error names a bad field)
    and with every field a float32 array (as training has them), so calls never retrace."""
    check_params(params)
    return EnvParams(
        **{
            f.name: jnp.asarray(getattr(params, f.name), jnp.float32)
            for f in dataclasses.fields(params)
        }
    )


def _config(config: str | ml_collections.ConfigDict | None) -> ml_collections.ConfigDict:
    """A validated copy of ``config`` (a ConfigDict, a config name or file, or the default)."""
    if isinstance(config, ml_collections.ConfigDict):
        cfg = ml_collections.ConfigDict(config.to_dict())
    elif config is None or isinstance(config, str):
        cfg = cfglib.load(config)
    else:
        raise TypeError(
            f"config={config!r}: expected an ml_collections.ConfigDict, a config name or file"
        )
    return cfglib.validate(cfg)


def _style(style) -> tuple[float, float] | None:
    if style is None:
        return None
    try:
        lam = tuple(float(x) for x in style)
    except (TypeError, ValueError):
        lam = ()
    if len(lam) != 2 or not all(math.isfinite(x) and x >= 0 for x in lam):
        raise ValueError(
            f"style={style!r} is invalid: must be (lambda_e, lambda_c), two numbers >= 0"
        )
    return lam


@dataclasses.dataclass(frozen=True)
class _Compiled:
    env: TrafficEnv
    base: EnvParams
    sample: Any  # (key, n) -> (n, ...) params
    reset: Any  # (key, params) -> (gym obs, state); vmapped over a leading scene axis
    step: Any  # one scene, no reset: (key, state, action, params) -> (obs, state, r, te, tr, info)
    vstep: Any  # N scenes, TrafficEnv.step vmapped: (keys, state, action, params) -> ...


def _gym_obs(env: TrafficEnv, obs: features.Observation, state, params: EnvParams) -> dict:
    lc_lo, lc_hi, lk_lo, lk_hi = _bounds(env)
    ego = state.ego
    return {
        "lc": jnp.clip(obs.lc, lc_lo, lc_hi),
        "lk": jnp.clip(obs.lk, lk_lo, lk_hi),
        "lk_paths": jnp.clip(obs.lk_paths, lk_lo, lk_hi),
        "path_mask": obs.path_mask.astype(jnp.int8),
        "speed_mask": obs.speed_mask.astype(jnp.int8),
        "lane": nearest_lane(ego.l, params.num_lanes, params.lane_width).astype(jnp.int32),
        "target_lane": env.ref_lane(ego, params),
    }


def _host(obs: dict) -> dict[str, np.ndarray]:
    """Numpy copies of a gym observation, lane indices as int64 (what ``Discrete`` holds)."""
    out = {k: np.asarray(v) for k, v in obs.items()}
    for k in ("lane", "target_lane"):
        out[k] = out[k].astype(np.int64)[()]  # one scene: an np.int64 scalar
    return out


def _info(info: dict) -> dict:
    terms = info["reward"]
    out = {
        "reward_lane_keep": terms.lane_keep,
        "reward_lane_change": terms.lane_change,
        "safety": terms.safety,
        "efficiency": terms.efficiency,
        "comfort": terms.comfort,
    }
    out.update({k: info[k] for k in INFO_KEYS if k not in out})
    return out


def _bounds(env: TrafficEnv) -> tuple[np.ndarray, ...]:
    lc = features.lc_layout(env.lc_rows)
    lk = features.LK_LAYOUT
    f32 = np.float32
    return (
        np.array([f.low for f in lc], f32),
        np.array([f.high for f in lc], f32),
        np.array([f.low for f in lk], f32),
        np.array([f.high for f in lk], f32),
    )


@functools.lru_cache(maxsize=8)
def _compiled(config_json: str) -> _Compiled:
    """The jitted functions of one config (shared by every instance with that config)."""
    cfg = cfglib.from_json(config_json)
    env, base = env_from_config(cfg)

    def reset(key, params):
        obs, state = env.reset(key, params)
        return _gym_obs(env, obs, state, params), state

    def step(key, state, action, params):
        state, rew, terminated, info = env.step_env(key, state, action, params)
        truncated = (state.t >= env.cfg.horizon) & ~terminated
        obs = _gym_obs(env, env.observe(state, params), state, params)
        return obs, state, rew, terminated, truncated, _info(info)

    def vstep(keys, state, action, params):
        obs, state, rew, terminated, truncated, info = jax.vmap(env.step)(
            keys, state, action, params
        )
        final = jax.vmap(functools.partial(_gym_obs, env))(
            info["final_obs"], info["final_state"], params
        )
        obs = jax.vmap(functools.partial(_gym_obs, env))(obs, state, params)
        return obs, state, rew, terminated, truncated, _info(info), final

    return _Compiled(
        env=env,
        base=base,
        sample=jax.jit(lambda k, n: sample_training_params(k, cfg, n, base), static_argnums=1),
        reset=jax.jit(jax.vmap(reset)),
        step=jax.jit(step),
        vstep=jax.jit(vstep),
    )


def _spaces(env: TrafficEnv) -> tuple[spaces.MultiDiscrete, spaces.Dict]:
    num_path, num_speed = env.num_actions
    lc_lo, lc_hi, lk_lo, lk_hi = _bounds(env)
    lanes = env.cfg.max_lanes
    obs = spaces.Dict(
        {
            "lc": spaces.Box(lc_lo, lc_hi, dtype=np.float32),
            "lk": spaces.Box(lk_lo, lk_hi, dtype=np.float32),
            "lk_paths": spaces.Box(
                np.broadcast_to(lk_lo, (num_path, lk_lo.shape[-1])).astype(np.float32),
                np.broadcast_to(lk_hi, (num_path, lk_hi.shape[-1])).astype(np.float32),
                dtype=np.float32,
            ),
            "path_mask": spaces.MultiBinary(num_path),
            "speed_mask": spaces.MultiBinary(num_speed),
            "lane": spaces.Discrete(lanes),
            "target_lane": spaces.Discrete(lanes),
        }
    )
    return spaces.MultiDiscrete([num_path, num_speed]), obs


INVALID_ACTIONS = ("raise", "flag")


def check_actions(
    action, path_mask: np.ndarray, speed_mask: np.ndarray, invalid_actions: str = "raise"
) -> np.ndarray:
    """``action`` as int32 ``(..., 2)`` pairs, or a one-line ``ValueError`` saying what is wrong.

    Args:
        action: ``(i, j)`` pairs, shape ``path_mask.shape[:-1] + (2,)``.
        path_mask: ``(..., C_p)`` bool, allowed path candidates (of each scene).
        speed_mask: ``(..., C_s_total)`` bool, allowed speed candidates.
        invalid_actions: ``"raise"``: out-of-range and masked pairs are errors too; ``"flag"``:
            they pass (the env clips them and sets ``info["invalid_action"]``).
    """
    lead = path_mask.shape[:-1]
    cp, cs = path_mask.shape[-1], speed_mask.shape[-1]
    where = "" if not lead else "scene {}: "
    a = np.asarray(action)
    allowed = f"i in [0, {cp}) and j in [0, {cs})"
    if a.shape != lead + (2,):
        raise ValueError(
            f"action of shape {a.shape} is invalid: expected {lead + (2,)}, "
            f"(path i, speed j) pairs with {allowed}"
        )
    if a.dtype.kind not in "iu":
        bad = ~np.isfinite(a) | (np.round(a) != a) if a.dtype.kind == "f" else np.ones(a.shape)
        if np.any(bad):
            k = tuple(np.argwhere(bad)[0][:-1])
            raise ValueError(
                where.format(k[0] if len(k) == 1 else k)
                + f"action {a[k].tolist()} is not a pair of integers: must be {allowed}"
            )
    a = a.astype(np.int64)
    if invalid_actions == "flag":
        return np.clip(a, np.iinfo(np.int32).min, np.iinfo(np.int32).max).astype(np.int32)
    out = (a[..., 0] < 0) | (a[..., 0] >= cp) | (a[..., 1] < 0) | (a[..., 1] >= cs)
    if np.any(out):
        k = tuple(np.argwhere(out)[0])
        raise ValueError(
            where.format(k[0] if len(k) == 1 else k)
            + f"action (i, j) = {tuple(a[k].tolist())} is out of range: must be {allowed}"
        )
    i, j = a[..., 0], a[..., 1]
    ok_i = np.take_along_axis(path_mask, i[..., None], -1)[..., 0]
    ok_j = np.take_along_axis(speed_mask, j[..., None], -1)[..., 0]
    masked = ~(ok_i & ok_j)
    if np.any(masked):
        k = tuple(np.argwhere(masked)[0])
        raise ValueError(
            where.format(k[0] if len(k) == 1 else k)
            + f"action (i, j) = {tuple(a[k].tolist())} is masked: allowed paths i in "
            f"{np.flatnonzero(path_mask[k]).tolist()}, speeds j in "
            f"{np.flatnonzero(speed_mask[k]).tolist()} (see action_masks())"
        )
    return a.astype(np.int32)


def _invalid_actions(mode: str) -> str:
    if mode not in INVALID_ACTIONS:
        raise ValueError(f"invalid_actions={mode!r} is invalid: must be one of {INVALID_ACTIONS}")
    return mode


class _ParamSource:
    """Where a reset's params come from: the config's training distribution, or fixed params."""

    def __init__(self, compiled: _Compiled, params, style):
        self.compiled = compiled
        self.fixed = None if params is None else as_arrays(params)
        self.style = _style(style)

    def draw(self, key: jax.Array, n: int) -> EnvParams:
        """``(n, ...)`` params: fixed ones broadcast, else ``n`` draws of the distribution."""
        if self.fixed is not None:
            p = jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), self.fixed)
        else:
            p = self.compiled.sample(key, n)
        if self.style is not None:
            p = p.replace(
                lambda_e=jnp.full((n,), self.style[0], jnp.float32),
                lambda_c=jnp.full((n,), self.style[1], jnp.float32),
            )
        return p


class GymTrafficEnv(gym.Env):
    """One traffic scene as a Gymnasium environment (see the module docstring).

    Args:
        config: the config whose environment and training distribution to use: an
            ``ml_collections.ConfigDict``, a packaged config name (``"smoke"``) or a file;
            default: the default config.
        params: fixed scene parameters for every episode instead of a draw per reset;
            ``reset(options={"params": p})`` fixes them from that episode on.
        style: ``(lambda_e, lambda_c)``: fixed style weights (of the draws or of ``params``).
        invalid_actions: ``"raise"`` (default): a masked or out-of-range action is a
            ``ValueError``; ``"flag"``: it runs as the functional env runs it (clipped into
            range, a missing lane kept to the nearest one) with ``info["invalid_action"]`` set,
            for tools that step random actions (gymnasium's ``check_env``). A non-integer, NaN
            or misshapen action is an error either way.

    There is no auto-reset: after ``terminated`` or ``truncated`` the caller resets, as
    Gymnasium expects.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        config: str | ml_collections.ConfigDict | None = None,
        params: EnvParams | None = None,
        style: tuple[float, float] | None = None,
        invalid_actions: str = "raise",
    ):
        super().__init__()
        self.invalid_actions = _invalid_actions(invalid_actions)
        self.config = _config(config)
        self._fn = _compiled(cfglib.to_json(self.config))
        self.env = self._fn.env
        self._source = _ParamSource(self._fn, params, style)
        self.action_space, self.observation_space = _spaces(self.env)
        self.params: EnvParams | None = None  # the current episode's params
        self._key = None
        self._state = None
        self._obs = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if options and options.get("params") is not None:
            self._source.fixed = as_arrays(options["params"])
        # The JAX key is drawn from the Gymnasium generator, so seeding is Gymnasium's.
        key = jax.random.key(int(self.np_random.integers(0, 2**31 - 1)))
        self._key, k_params, k_reset = jax.random.split(key, 3)
        params = self._source.draw(k_params, 1)
        obs, state = self._fn.reset(k_reset[None], params)
        self.params, self._state = jax.tree.map(lambda x: x[0], (params, state))
        self._obs = _host(jax.tree.map(lambda x: x[0], obs))
        return self._obs, self._masks_info(int(self._state.t))

    def action_masks(self) -> np.ndarray:
        """``(C_p + C_s_total,)`` bool: allowed path candidates, then allowed speed candidates."""
        if self._obs is None:
            raise RuntimeError("GymTrafficEnv.action_masks() called before reset()")
        return np.concatenate([self._obs["path_mask"], self._obs["speed_mask"]]).astype(bool)

    def _masks_info(self, t: int) -> dict[str, Any]:
        return {
            "path_mask": self._obs["path_mask"].astype(bool),
            "speed_mask": self._obs["speed_mask"].astype(bool),
            "t": t,
        }

    def step(self, action):
        if self._state is None:
            raise RuntimeError("GymTrafficEnv.step() called before reset()")
        action = check_actions(
            action,
            self._obs["path_mask"].astype(bool),
            self._obs["speed_mask"].astype(bool),
            self.invalid_actions,
        )
        self._key, sub = jax.random.split(self._key)
        obs, self._state, rew, terminated, truncated, info = self._fn.step(
            sub, self._state, jnp.asarray(action), self.params
        )
        obs, t, rew, terminated, truncated, info = jax.device_get(
            (obs, self._state.t, rew, terminated, truncated, info)
        )
        self._obs = _host(obs)
        out = self._masks_info(int(t))
        out.update({k: v.item() for k, v in info.items()})
        return self._obs, float(rew), bool(terminated), bool(truncated), out


class VectorTrafficEnv(VectorEnv):
    """``num_envs`` scenes stepped at once by the jitted, vmapped ``TrafficEnv.step``.

    Spaces, actions and info as :class:`GymTrafficEnv`, batched over a leading scene axis
    (info values are ``(num_envs,)`` arrays, each with its ``_key`` mask). Auto-reset happens
    inside JAX in the same step (``AutoresetMode.SAME_STEP``): where an episode ends, the
    returned observation is the new episode's first and ``info["final_obs"]`` (an object array,
    ``None`` elsewhere, with ``info["_final_obs"]``) and ``info["final_info"]`` hold the ended
    one's, as gymnasium's own vector envs do in that mode.

    Args:
        num_envs: scenes N.
        config, params, style, invalid_actions: as :class:`GymTrafficEnv`. ``reset()`` draws
            the N scenes' params (one per slot, kept through the auto-resets, as training does).
            ``reset(options={"params": p})`` sets them: one scene's params, or ``(N, ...)``.
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self,
        num_envs: int = 8,
        config: str | ml_collections.ConfigDict | None = None,
        params: EnvParams | None = None,
        style: tuple[float, float] | None = None,
        invalid_actions: str = "raise",
    ):
        self.invalid_actions = _invalid_actions(invalid_actions)
        if isinstance(num_envs, bool) or not isinstance(num_envs, int) or num_envs < 1:
            raise ValueError(f"num_envs={num_envs!r} is invalid: must be an integer >= 1")
        self.num_envs = num_envs
        self.config = _config(config)
        self._fn = _compiled(cfglib.to_json(self.config))
        self.env = self._fn.env
        self._source = _ParamSource(self._fn, params, style)
        self.single_action_space, self.single_observation_space = _spaces(self.env)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self.params: EnvParams | None = None  # (N, ...) params of the scenes
        self.state = None  # (N, ...) EnvState
        self._key = None
        self._obs = None
        self._rng = np.random.default_rng()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
                raise ValueError(f"seed={seed!r} is invalid: must be one integer (or None)")
            self._rng = np.random.default_rng(int(seed))
        n = self.num_envs
        key = jax.random.key(int(self._rng.integers(0, 2**31 - 1)))
        self._key, k_params, k_reset = jax.random.split(key, 3)
        given = (options or {}).get("params")
        if given is not None:
            given = as_arrays(given)
            if given.lambda_e.ndim == 0:
                self._source.fixed = given
            else:
                if given.lambda_e.shape != (n,):
                    raise ValueError(
                        f"options['params'] has {given.lambda_e.shape} scenes: expected one "
                        f"scene or ({n},)"
                    )
                self.params = given
        if given is None or given.lambda_e.ndim == 0:
            self.params = self._source.draw(k_params, n)
        obs, self.state = self._fn.reset(jax.random.split(k_reset, n), self.params)
        self._obs = _host(obs)
        return self._obs, self._masks_info()

    def _masks_info(self) -> dict[str, Any]:
        ones = np.ones(self.num_envs, bool)
        return {
            "path_mask": self._obs["path_mask"].astype(bool),
            "speed_mask": self._obs["speed_mask"].astype(bool),
            "_path_mask": ones,
            "_speed_mask": ones,
        }

    def action_masks(self) -> np.ndarray:
        """``(N, C_p + C_s_total)`` bool: each scene's allowed paths, then allowed speeds."""
        if self._obs is None:
            raise RuntimeError("VectorTrafficEnv.action_masks() called before reset()")
        return np.concatenate([self._obs["path_mask"], self._obs["speed_mask"]], -1).astype(bool)

    def step(self, actions):
        if self.state is None:
            raise RuntimeError("VectorTrafficEnv.step() called before reset()")
        actions = check_actions(
            actions,
            self._obs["path_mask"].astype(bool),
            self._obs["speed_mask"].astype(bool),
            self.invalid_actions,
        )
        self._key, sub = jax.random.split(self._key)
        keys = jax.random.split(sub, self.num_envs)
        obs, self.state, rew, terminated, truncated, info, final = self._fn.vstep(
            keys, self.state, jnp.asarray(actions), self.params
        )
        obs, rew, terminated, truncated, info = jax.device_get(
            (obs, rew, terminated, truncated, info)
        )
        self._obs = obs = _host(obs)
        infos = self._masks_info()
        ones = np.ones(self.num_envs, bool)
        for k, v in info.items():
            infos[k], infos["_" + k] = v, ones
        done = terminated | truncated
        if np.any(done):
            final = _host(jax.device_get(final))
            final_obs = np.full(self.num_envs, None, dtype=object)
            for e in np.flatnonzero(done):
                final_obs[e] = {k: v[e] for k, v in final.items()}
            infos["final_obs"], infos["_final_obs"] = final_obs, done
            final_info = {k: np.where(done, v, np.zeros_like(v)) for k, v in info.items()}
            final_info.update({"_" + k: done for k in info})
            infos["final_info"], infos["_final_info"] = final_info, done
        return obs, rew.astype(np.float32), terminated, truncated, infos


register()  # import jaxplan did it already; kept for a direct import of this module

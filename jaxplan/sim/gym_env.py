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
  (``MultiBinary``, 1 where allowed), ``"walker_clear"`` (``(C_p, C_s)``, 1 where a candidate
  keeps clear of the walkers: ``env.walker_shield``, all 1 when off; the path mask already
  leaves out the paths without a clear speed, and a client that decides the path first takes
  the speeds of its row), ``"lane"`` (the lane the ego is nearest to, 0 = leftmost)
  and ``"target_lane"`` (the lane relative lane actions count from, ``TrafficEnv.ref_lane``: the
  one its last decision heads for, held within one lane of ``"lane"``);
* reward: eq. 21 (what ``TrafficEnv.step`` returns) as ``np.float32`` from every form (the
  single env, the vector env, :class:`SB3VecEnv`; gymnasium's own ``SyncVectorEnv`` around the
  single env stores float64); observations are writable numpy arrays; info: the per-network rewards
  (``reward_lane_keep``, ``reward_lane_change``), the terms of eqs. 23-25, ``crashed``,
  ``collision_kind`` (an index into ``COLLISION_KINDS``), the masks and the decision count.

Scene parameters: by default every reset draws them from the training distribution of a config
(:func:`~jaxplan.sim.distribution.sample_training_params`; the default config unless
``config=`` names another), so a client trains on what ``train.py`` trains on. ``params=`` fixes
them; ``style=(lambda_e, lambda_c)`` fixes the style weights of either. The vector env draws
one scene's params per slot at ``reset()`` and keeps them through its auto-resets, as training
does.

:class:`SB3VecEnv` is the vector env as a Stable-Baselines3 ``VecEnv``. The first environment
of a process turns on the persistent compilation cache (:func:`use_compilation_cache`), so a
second process loads the compiled programs instead of compiling them again.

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

__all__ = [
    "ENV_ID",
    "GymTrafficEnv",
    "SB3VecEnv",
    "VectorTrafficEnv",
    "as_arrays",
    "broadcast_scenes",
    "check_actions",
    "scene_axis",
    "use_compilation_cache",
]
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


def _leading(params: EnvParams, what: str) -> dict[str, tuple[int, ...]]:
    """Each field's leading (scene) shape: its shape without its own (``road_kappa``: (K,))."""
    lead = {}
    for f in dataclasses.fields(params):
        shape = np.shape(getattr(params, f.name))
        own = 1 if f.name == "road_kappa" else 0
        if len(shape) < own:
            raise ValueError(f"{what}: EnvParams.{f.name} has shape {shape}: must be (K,) samples")
        lead[f.name] = shape[: len(shape) - own]
    return lead


def scene_axis(params: EnvParams, n: int | None, what: str = "params") -> tuple[int, ...]:
    """The scene axis of ``params``: ``()`` (one scene) or ``(n,)`` (one row per scene).

    A field's own shape is ``()`` (``road_kappa``: ``(K,)``); a batch of scenes puts a leading
    axis in front of a field, and fields without one are shared by every scene (see
    :func:`broadcast_scenes`). Checked before anything is vmapped, so that a mismatch is a
    one-line error naming the fields and their shapes (not JAX's ``vmap got inconsistent
    sizes``).

    Args:
        params: the user's params (floats or arrays).
        n: the scenes expected (None: one scene only).
        what: how the message names the params.

    Raises:
        ValueError: two fields with different leading shapes, or one that is not ``(n,)``.
    """
    allowed = "() (one scene)" if n is None else f"() (shared by every scene) or ({n},)"
    lead = {k: v for k, v in _leading(params, what).items() if v != ()}
    if not lead:
        return ()
    (first, shape), *rest = lead.items()
    for name, other in rest:
        if other != shape:
            raise ValueError(
                f"{what}: EnvParams.{name} has leading shape {other} but EnvParams.{first} has "
                f"{shape}: each field's scene axis must be {allowed}"
            )
    if n is None or shape != (n,):
        raise ValueError(
            f"{what}: EnvParams.{first} has leading shape {shape}: each field's scene axis must "
            f"be {allowed}"
        )
    return shape


def broadcast_scenes(params: EnvParams, n: int) -> EnvParams:
    """``params`` with every field given one leading axis of ``n`` scenes (shared fields
    repeated; fields that have it already kept). Check with :func:`scene_axis` first."""
    lead = _leading(params, "params")
    return params.replace(
        **{
            k: jnp.broadcast_to(v, (n,) + jnp.shape(v)) if lead[k] == () else v
            for k, v in dataclasses.asdict(params).items()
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
        "walker_clear": obs.walker_clear.astype(jnp.int8),
        "lane": nearest_lane(ego.l, params.num_lanes, params.lane_width).astype(jnp.int32),
        "target_lane": env.ref_lane(ego, params),
    }


def _host(obs: dict) -> dict[str, np.ndarray]:
    """Numpy copies of a gym observation, lane indices as int64 (what ``Discrete`` holds).

    Copies, so that they are writable (``jax.device_get`` gives read-only views of the device
    buffers, and torch warns on those)."""
    out = {k: np.array(v) for k, v in obs.items()}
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


@functools.lru_cache(maxsize=1)
def use_compilation_cache() -> str | None:
    """Turns on JAX's persistent compilation cache for the gym path, as ``train.py`` does.

    ``jaxplan.runtime.use_compilation_cache`` (``$JAXPLAN_CACHE_DIR``, default
    ``~/.cache/jaxplan/xla``; ``JAXPLAN_CACHE_DIR=off`` disables it), once per process, when
    the first environment is made, so that a second process loads the env's programs instead
    of compiling them again. A cache directory the caller set already (``jax.config``) is kept.

    Returns:
        The cache directory in use (None: disabled).
    """
    from jaxplan import runtime

    current = jax.config.jax_compilation_cache_dir
    if current:
        return current
    return runtime.use_compilation_cache()


@functools.lru_cache(maxsize=8)
def _compiled(config_json: str) -> _Compiled:
    """The jitted functions of one config (shared by every instance with that config)."""
    use_compilation_cache()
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
            "walker_clear": spaces.MultiBinary([num_path, num_speed]),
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
    if a.dtype == object or not np.can_cast(a.dtype, np.int64):
        # The action space's own rule (MultiDiscrete.contains: np.can_cast to its int64): a
        # float array is no action, even with whole values.
        what = f"action {a.tolist()}" if not lead else f"actions of dtype {a.dtype}"
        raise ValueError(
            f"{what} is not a pair of integers ({a.dtype} is not in action_space): must be an "
            f"integer array with {allowed}"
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
        if params is not None:
            scene_axis(params, None, "params")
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
            scene_axis(options["params"], None, "options['params']")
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
        return self._obs, np.float32(rew), bool(terminated), bool(truncated), out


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
        self._batched = None  # (N, ...) params given at construction, one row per scene
        if params is not None and scene_axis(params, num_envs, "params") == (num_envs,):
            self._batched, params = broadcast_scenes(as_arrays(params), num_envs), None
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
        if given is not None and scene_axis(given, n, "options['params']") == (n,):
            self.params = broadcast_scenes(as_arrays(given), n)  # this reset's scenes
        elif given is not None:
            self._source.fixed, self._batched = as_arrays(given), None  # from now on
            self.params = self._source.draw(k_params, n)
        elif self._batched is not None:
            self.params = self._batched
        else:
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


try:  # Stable-Baselines3 is optional: with it the adapter is one of its VecEnvs
    from stable_baselines3.common.vec_env import VecEnv as _SB3Base
except ImportError:  # pragma: no cover - depends on the environment
    _SB3Base = object


class SB3VecEnv(_SB3Base):
    """The JAX vector env as a Stable-Baselines3 ``VecEnv`` (all N scenes in one jitted call).

    SB3's interface (``reset``, ``step_async`` / ``step_wait``, ``close``, ``get_attr``,
    ``set_attr``, ``env_method``, ``env_is_wrapped``, ``seed``, ``num_envs``,
    ``observation_space``, ``action_space``), duck-typed when stable-baselines3 is not
    installed and a subclass of its ``VecEnv`` when it is. Through it SB3's PPO stepped ~1,440
    decisions/s where ``DummyVecEnv`` over N single envs stepped 234 (issue 38).

    SB3 conventions: ``step_wait`` returns ``(obs, rewards float32 (N,), dones (N,), infos)``
    with ``dones = terminated | truncated``, the episode already reset where done and
    ``infos[e]["terminal_observation"]`` / ``infos[e]["TimeLimit.truncated"]`` there;
    ``seed(s)`` applies at the next ``reset()``. sb3-contrib's MaskablePPO reads the masks
    through ``env_method("action_masks")``: one ``(C_p + C_s_total,)`` bool row per scene.

    Args:
        num_envs, config, params, style: as :class:`VectorTrafficEnv`.
        invalid_actions: ``"flag"`` (default here: a plain PPO samples masked actions, which run
            clipped and flagged in ``info["invalid_action"]``) or ``"raise"``.
    """

    def __init__(
        self,
        num_envs: int = 8,
        config: str | ml_collections.ConfigDict | None = None,
        params: EnvParams | None = None,
        style: tuple[float, float] | None = None,
        invalid_actions: str = "flag",
    ):
        self.venv = VectorTrafficEnv(num_envs, config, params, style, invalid_actions)
        obs_space, act_space = self.venv.single_observation_space, self.venv.single_action_space
        if _SB3Base is object:
            self.num_envs = num_envs
            self.observation_space, self.action_space = obs_space, act_space
            self.render_mode = None
            self.metadata = {"render_modes": []}
            self.reset_infos = [{} for _ in range(num_envs)]
        else:  # pragma: no cover - with stable-baselines3 installed
            super().__init__(num_envs, obs_space, act_space)
        self._seed: int | None = None
        self._actions = None

    # -- the VecEnv interface ------------------------------------------------------------
    def reset(self) -> dict[str, np.ndarray]:
        """Resets every scene (with the seed of the last :meth:`seed`, then forgets it)."""
        obs, _ = self.venv.reset(seed=self._seed)
        self._seed = None
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return obs

    def step_async(self, actions) -> None:
        """Keeps ``(N, 2)`` (or ``(N, 2)``-shaped) actions for :meth:`step_wait`."""
        self._actions = actions

    def step_wait(self):
        """``(obs, rewards (N,) float32, dones (N,) bool, infos: list of N dicts)``."""
        if self._actions is None:
            raise RuntimeError("SB3VecEnv.step_wait() called without step_async(actions)")
        actions, self._actions = self._actions, None
        obs, rew, terminated, truncated, info = self.venv.step(np.asarray(actions))
        dones = terminated | truncated
        keys = [k for k in info if not k.startswith("_") and k not in ("final_obs", "final_info")]
        infos = [{k: info[k][e] for k in keys} for e in range(self.num_envs)]
        for e in np.flatnonzero(dones):
            infos[e]["terminal_observation"] = info["final_obs"][e]
            infos[e]["TimeLimit.truncated"] = bool(truncated[e] and not terminated[e])
        return obs, rew.astype(np.float32), dones, infos

    def step(self, actions):
        """:meth:`step_async` then :meth:`step_wait` (what SB3's ``VecEnv.step`` does)."""
        self.step_async(actions)
        return self.step_wait()

    def close(self) -> None:
        """Nothing to release (the compiled programs are shared per config)."""
        self.venv.close()

    def seed(self, seed: int | None = None) -> list[int | None]:
        """Seeds the next :meth:`reset`; returns each scene's seed (``seed + e``) as SB3 does."""
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))):
            raise ValueError(f"seed={seed!r} is invalid: must be one integer (or None)")
        self._seed = None if seed is None else int(seed)
        return [None if seed is None else int(seed) + e for e in range(self.num_envs)]

    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        idx = [indices] if isinstance(indices, (int, np.integer)) else list(indices)
        bad = [i for i in idx if not 0 <= int(i) < self.num_envs]
        if bad:
            raise ValueError(f"indices={indices!r} is invalid: scenes are [0, {self.num_envs})")
        return [int(i) for i in idx]

    def get_attr(self, attr_name: str, indices=None) -> list:
        """The vector env's attribute ``attr_name``, once per scene asked for (one env holds
        every scene: its attributes are shared)."""
        value = getattr(self.venv, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value, indices=None) -> None:
        """Sets the shared attribute; only for all scenes at once (one env holds them all)."""
        if len(set(self._indices(indices))) != self.num_envs:
            raise ValueError(
                f"set_attr({attr_name!r}) for some scenes only: the {self.num_envs} scenes share "
                "one JAX vector env, set it for all (indices=None)"
            )
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list:
        """``action_masks``: each scene's row (sb3-contrib's MaskablePPO); another method runs
        once on the vector env and its result is given for every scene asked for."""
        idx = self._indices(indices)
        if method_name == "action_masks":
            masks = self.venv.action_masks()
            return [masks[i] for i in idx]
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in idx]

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        """False for every scene: no Gymnasium wrapper sits inside the JAX vector env."""
        return [False for _ in self._indices(indices)]

    def action_masks(self) -> np.ndarray:
        """``(N, C_p + C_s_total)`` bool, as :meth:`VectorTrafficEnv.action_masks`."""
        return self.venv.action_masks()

    def get_images(self) -> list:
        """No rendering: an empty list (SB3's ``render`` then does nothing)."""
        return []


register()  # import jaxplan did it already; kept for a direct import of this module

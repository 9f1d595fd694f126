"""A thin ``gymnasium.Env`` around one scenario of :class:`~jaxplan.sim.env.TrafficEnv`.

For users of Gymnasium tooling (checkers, wrappers, other RL libraries); training in this project
uses the batched JAX environment directly. Everything returned is plain numpy / Python:

* action: ``MultiDiscrete([C_p, C_s])``, the pair ``(i, j)`` of path and speed candidate;
* observation: a ``Dict`` with ``"lc"`` (the lane-change network input) and ``"lk"`` (the
  lane-keep network input), float32 ``Box``es without bounds (speeds and gaps are not bounded);
* info: the action masks (``"path_mask"``, ``"speed_mask"``), the decision count ``"t"`` and,
  after a step, the reward terms of eqs. 21-25 and the step diagnostics as Python scalars.

``reset`` and ``step`` call a jitted ``reset`` and ``step_env`` of the JAX environment (compiled
once per :class:`~jaxplan.sim.env.EnvConfig` and shared between instances). There is no
auto-reset: after ``terminated`` or ``truncated`` the caller resets, as Gymnasium expects; a
step after that keeps simulating the same (crashed or finished) scenario.

Gymnasium is an optional dependency (``pip install 'jaxplan[gym]'``); nothing else in
``jaxplan`` imports this module.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxplan.sim.env import EnvConfig, TrafficEnv
from jaxplan.sim.types import EnvParams

try:
    import gymnasium as gym
    from gymnasium import spaces
except ImportError as err:  # pragma: no cover - exercised only without the extra
    raise ImportError("jaxplan.sim.gym_env needs gymnasium: pip install 'jaxplan[gym]'") from err

_INT_FIELDS = ("num_lanes", "num_active")


def as_arrays(params: EnvParams) -> EnvParams:
    """Params with every field a concrete array of a fixed dtype, so jitted calls never retrace."""
    return EnvParams(
        **{
            f.name: jnp.asarray(
                getattr(params, f.name), jnp.int32 if f.name in _INT_FIELDS else jnp.float32
            )
            for f in dataclasses.fields(params)
        }
    )


@functools.lru_cache(maxsize=8)
def _compiled(cfg: EnvConfig):
    """Jitted ``reset`` and ``step`` (step_env + observe + truncation) for one config."""
    env = TrafficEnv(cfg)

    def step(key, state, action, params):
        state, rew, terminated, info = env.step_env(key, state, action, params)
        truncated = (state.t >= cfg.horizon) & ~terminated
        return env.observe(state, params), state, rew, terminated, truncated, info

    return jax.jit(env.reset), jax.jit(step)


def _obs(obs) -> dict[str, np.ndarray]:
    return {"lc": np.array(obs.lc, np.float32), "lk": np.array(obs.lk, np.float32)}


def _masks(obs, t) -> dict[str, Any]:
    return {
        "path_mask": np.array(obs.path_mask, bool),
        "speed_mask": np.array(obs.speed_mask, bool),
        "t": int(t),
    }


class GymTrafficEnv(gym.Env):
    """One traffic scenario as a Gymnasium environment (see the module docstring).

    Args:
        env_cfg: static settings of the JAX environment (default ``EnvConfig()``).
        params: scenario parameters (default ``EnvParams()``); ``reset(options={"params": p})``
            replaces them for that and the following episodes.
    """

    metadata = {"render_modes": []}

    def __init__(self, env_cfg: EnvConfig | None = None, params: EnvParams | None = None):
        super().__init__()
        self.env = TrafficEnv(env_cfg if env_cfg is not None else EnvConfig())
        self.params = as_arrays(params if params is not None else self.env.default_params())
        self._reset_fn, self._step_fn = _compiled(self.env.cfg)
        num_path, num_speed = self.env.num_actions
        lc_dim, lk_dim = self.env.obs_dims
        self.action_space = spaces.MultiDiscrete([num_path, num_speed])
        self.observation_space = spaces.Dict(
            {
                "lc": spaces.Box(-np.inf, np.inf, (lc_dim,), np.float32),
                "lk": spaces.Box(-np.inf, np.inf, (lk_dim,), np.float32),
            }
        )
        self._key = None
        self._state = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if options and options.get("params") is not None:
            self.params = as_arrays(options["params"])
        # The JAX key is drawn from the Gymnasium generator, so seeding is Gymnasium's.
        self._key = jax.random.key(int(self.np_random.integers(0, 2**31 - 1)))
        self._key, sub = jax.random.split(self._key)
        obs, self._state = self._reset_fn(sub, self.params)
        obs, t = jax.device_get((obs, self._state.t))
        return _obs(obs), _masks(obs, t)

    def step(self, action):
        if self._state is None:
            raise RuntimeError("GymTrafficEnv.step() called before reset()")
        self._key, sub = jax.random.split(self._key)
        action = jnp.asarray(np.asarray(action).reshape(2), jnp.int32)
        obs, self._state, rew, terminated, truncated, info = self._step_fn(
            sub, self._state, action, self.params
        )
        obs, t, rew, terminated, truncated, info = jax.device_get(
            (obs, self._state.t, rew, terminated, truncated, info)
        )
        terms = info["reward"]
        out = _masks(obs, t)
        out.update(
            crashed=bool(info["crashed"]),
            lane_change=bool(info["lane_change"]),
            speed=float(info["speed"]),
            a_tau=float(info["a_tau"]),
            a_n=float(info["a_n"]),
            safety=float(terms.safety),
            efficiency=float(terms.efficiency),
            comfort=float(terms.comfort),
            reward_lane_keep=float(terms.lane_keep),
            reward_lane_change=float(terms.lane_change),
        )
        return _obs(obs), float(rew), bool(terminated), bool(truncated), out

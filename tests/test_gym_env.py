"""Tests of the Gymnasium wrapper jaxplan.sim.gym_env (skipped without gymnasium)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from jaxplan.sim.env import EnvConfig  # noqa: E402
from jaxplan.sim.gym_env import GymTrafficEnv  # noqa: E402
from jaxplan.sim.types import EnvParams  # noqa: E402

# One small config for the whole file (the jitted functions are cached per config).
CFG = EnvConfig(horizon=8)


@pytest.fixture(scope="module")
def env():
    return GymTrafficEnv(CFG, EnvParams(num_active=6))


def test_check_env_passes(env):
    # Unbounded Box observations are deliberate (speeds and gaps have no natural bound); every
    # other checker warning is turned into an error.
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", message=".*infinity.*")
        check_env(env.unwrapped, skip_render_check=True)


def test_spaces(env):
    lc_dim, lk_dim = env.env.obs_dims
    assert isinstance(env.action_space, gym.spaces.MultiDiscrete)
    # C_p = 3 paths; C_s = 3 speeds plus the emergency candidate.
    np.testing.assert_array_equal(env.action_space.nvec, [3, 4])
    # 3 relative lane rows of 17 (9 TH bins, 3 speeds, occupied, exists, nearest ahead x 3),
    # 4 ego numbers, 2 style weights, 4 curvatures ahead and the lateral ratio.
    assert env.observation_space["lc"].shape == (lc_dim,) == (3 * 17 + 11,)
    assert env.observation_space["lk"].shape == (lk_dim,) == (16 + 5,)
    assert env.observation_space["lc"].dtype == np.float32


def test_random_rollout(env):
    obs, info = env.reset(seed=7)
    assert obs in env.observation_space
    assert info["t"] == 0 and info["path_mask"].dtype == bool
    env.action_space.seed(7)
    steps = ends = 0
    while steps < 20:
        obs, rew, terminated, truncated, info = env.step(env.action_space.sample())
        steps += 1
        assert obs in env.observation_space
        assert type(rew) is float and np.isfinite(rew)
        assert type(terminated) is bool and type(truncated) is bool
        assert not (terminated and truncated)
        assert rew <= 1.5 + 1e-5  # eq. 21: F <= 1, E <= 1, C <= 0, lambdas 0.5 each
        for value in info.values():
            assert isinstance(value, (bool, int, float, np.ndarray))
        if terminated or truncated:
            ends += 1
            assert truncated == (info["t"] == CFG.horizon and not info["crashed"])
            assert terminated == info["crashed"]
            obs, info = env.reset()
            assert info["t"] == 0
    assert ends >= 1  # horizon 8 and 20 steps: at least two episodes ended


def test_same_seed_same_episode(env):
    def episode(seed):
        obs, _ = env.reset(seed=seed)
        out = [obs["lc"]]
        for a in ([1, 1], [0, 2], [2, 0]):
            obs, rew, *_ = env.step(np.array(a))
            out += [obs["lc"], obs["lk"], np.array([rew])]
        return np.concatenate(out)

    np.testing.assert_array_equal(episode(3), episode(3))
    assert not np.array_equal(episode(3), episode(4))


def test_step_before_reset_raises():
    with pytest.raises(RuntimeError, match="before reset"):
        GymTrafficEnv(CFG).step(np.array([1, 1]))

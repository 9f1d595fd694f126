"""The Gymnasium wrapper and vector env of jaxplan.sim.gym_env (skipped without gymnasium)."""

from __future__ import annotations

import os
import pathlib
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from jaxplan import config as cfglib  # noqa: E402
from jaxplan.sim import features  # noqa: E402
from jaxplan.sim.gym_env import (  # noqa: E402
    ENV_ID,
    GymTrafficEnv,
    SB3VecEnv,
    VectorTrafficEnv,
)
from jaxplan.sim.types import EnvParams  # noqa: E402

# One small config for the whole file (the jitted functions are cached per config): 2 s
# episodes (4 decisions of 0.5 s), so that episodes end within a few steps.
CFG = cfglib.parse_args(["--config=smoke", "--config.env.horizon=2.0"])[0]
HORIZON = 4
ROOT = pathlib.Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def env():
    return GymTrafficEnv(CFG)


def valid_action(rng, masks):
    """A random allowed (i, j) from the flat (C_p + C_s_total,) mask."""
    path, speed = masks[:3], masks[3:]
    return np.array([rng.choice(np.flatnonzero(path)), rng.choice(np.flatnonzero(speed))])


def test_check_env_passes_without_warnings():
    # check_env steps unmasked random actions, so the env flags invalid ones instead of raising.
    flagging = GymTrafficEnv(CFG, invalid_actions="flag")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(flagging, skip_render_check=True)


def test_spaces_are_bounded_by_the_layouts(env):
    assert isinstance(env.action_space, gym.spaces.MultiDiscrete)
    # C_p = 3 paths; C_s = 3 speeds plus the emergency candidate.
    np.testing.assert_array_equal(env.action_space.nvec, [3, 4])
    lc, lk = env.observation_space["lc"], env.observation_space["lk"]
    # 3 relative lane rows of 17 (9 TH bins, 3 speeds, occupied, exists, nearest ahead x 3),
    # 4 ego numbers, 2 style weights, 4 curvatures ahead and the lateral ratio.
    assert lc.shape == (3 * 17 + 11,) and lk.shape == (16 + 5,)
    assert np.all(np.isfinite(lc.low)) and np.all(np.isfinite(lk.high))
    # Entries clipped in features.observe have exactly the clip's range.
    names = [f.name for f in features.lc_layout(3)]
    k = names.index("row1.ahead_gap")
    assert (lc.low[k], lc.high[k]) == (-1.0, 2.0)
    assert (lk.low[2], lk.high[2]) == (-0.2, 1.0)  # front.th: clip(th, -1, 5) / 5
    assert env.observation_space["path_mask"].n == 3
    assert env.observation_space["lane"].n == 3


def test_random_rollout_and_masks(env):
    rng = np.random.default_rng(0)
    obs, info = env.reset(seed=7)
    assert obs in env.observation_space
    assert info["t"] == 0
    steps = ends = 0
    while steps < 12:
        masks = env.action_masks()
        assert masks.dtype == bool and masks.shape == (3 + 4,)
        np.testing.assert_array_equal(masks, np.concatenate([obs["path_mask"], obs["speed_mask"]]))
        obs, rew, terminated, truncated, info = env.step(valid_action(rng, masks))
        steps += 1
        assert obs in env.observation_space
        assert type(rew) is np.float32 and np.isfinite(rew)
        assert not (terminated and truncated)
        # eq. 21: F <= 1, E <= 1, C <= 0 and the reward is F + lambda_e E + lambda_c C.
        assert rew <= 1.0 + env.params.lambda_e + 1e-5
        assert terminated == info["crashed"]
        if terminated or truncated:
            ends += 1
            assert truncated == (info["t"] == HORIZON and not info["crashed"])
            obs, info = env.reset()
    assert ends >= 2  # 12 steps of 4-decision episodes


def test_same_seed_same_episode(env):
    def episode(seed):
        obs, _ = env.reset(seed=seed)
        out = [obs["lc"]]
        rng = np.random.default_rng(0)
        for _ in range(3):
            obs, rew, *_ = env.step(valid_action(rng, env.action_masks()))
            out += [obs["lc"], obs["lk"], np.array([rew])]
        return np.concatenate(out)

    np.testing.assert_array_equal(episode(3), episode(3))
    assert not np.array_equal(episode(3), episode(4))


def test_resets_draw_the_training_distribution(env):
    """Styles, lane counts and v_ref vary over resets within the config's ranges (float32)."""
    draws = []
    for seed in range(12):
        obs, _ = env.reset(seed=seed)
        p = env.params
        assert all(jnp.asarray(x).dtype == jnp.float32 for x in jax.tree.leaves(p))
        lc = features.named(obs["lc"], features.lc_layout(3))
        assert lc["lambda_e"] == pytest.approx(float(p.lambda_e))  # the input sees the style
        draws.append((float(p.lambda_e), float(p.lambda_c), float(p.v_ref), float(p.num_lanes)))
    lam_e, lam_c, v_ref, lanes = np.array(draws).T
    r, e = CFG.reward, CFG.env
    assert np.all((lam_e >= r.style_lo) & (lam_e <= r.style_hi)) and len(set(lam_e)) == 12
    assert np.all((v_ref >= e.v_ref_lo) & (v_ref <= e.v_ref_hi)) and len(set(v_ref)) == 12
    assert set(lanes) == {2.0, 3.0}  # [min_lanes, num_lanes] = [2, 3]; 12 draws see both
    assert len(set(lam_c)) == 12


def test_fixed_params_and_fixed_style():
    fixed = GymTrafficEnv(CFG, params=EnvParams(v_ref=11.0, num_lanes=2, lambda_e=0.3))
    styled = GymTrafficEnv(CFG, style=(0.2, 0.7))
    v_refs = set()
    for seed in range(4):
        fixed.reset(seed=seed)
        assert float(fixed.params.v_ref) == 11.0 and float(fixed.params.num_lanes) == 2.0
        assert float(fixed.params.lambda_e) == pytest.approx(0.3)
        styled.reset(seed=seed)
        assert float(styled.params.lambda_e) == pytest.approx(0.2)
        assert float(styled.params.lambda_c) == pytest.approx(0.7)
        v_refs.add(float(styled.params.v_ref))
    assert len(v_refs) == 4  # the style is fixed, the rest is still drawn
    with pytest.raises(ValueError, match=r"style=\(1, -1\) is invalid: .*>= 0"):
        GymTrafficEnv(CFG, style=(1, -1))


def test_invalid_actions_are_errors_naming_the_action():
    # A one-lane road: both lane changes lead off the road, so paths 0 and 2 are masked.
    one_lane = GymTrafficEnv(CFG, params=EnvParams(num_lanes=1))
    one_lane.reset(seed=0)
    masks = one_lane.action_masks()
    np.testing.assert_array_equal(masks[:3], [False, True, False])
    cases = [
        (np.array([0, 1]), r"action \(i, j\) = \(0, 1\) is masked: allowed paths i in \[1\]"),
        (np.array([3, 1]), r"\(3, 1\) is out of range: must be i in \[0, 3\) and j in \[0, 4\)"),
        (np.array([1, -1]), r"\(1, -1\) is out of range"),
        (np.array([1.5, 1.0]), r"action \[1.5, 1.0\] is not a pair of integers"),
        (np.array([np.nan, 1.0]), r"action \[nan, 1.0\] is not a pair of integers"),
        (np.array([1, 1, 1]), r"action of shape \(3,\) is invalid: expected \(2,\)"),
        (np.array([[1, 1]]), r"action of shape \(1, 2\) is invalid"),
    ]
    for action, pattern in cases:
        with pytest.raises(ValueError, match=pattern) as e:
            one_lane.step(action)
        assert "\n" not in str(e.value)
    assert int(one_lane._state.t) == 0  # nothing was stepped
    # Not in action_space (MultiDiscrete.contains: no float dtype), so not an action either,
    # even with whole values (accepted on d9ea749).
    for floats in (np.array([1.0, 1.0], np.float32), np.array([1.0, 1.0]), [1.0, 1.0]):
        assert not one_lane.action_space.contains(floats)
        with pytest.raises(ValueError, match=r"action \[1.0, 1.0\] is not a pair of integers"):
            one_lane.step(floats)
    assert int(one_lane._state.t) == 0
    for ints in (np.array([1, 1], np.int32), [1, 1], np.array([1, 1], np.uint8)):
        assert one_lane.action_space.contains(ints)
    _, _, _, _, info = one_lane.step(np.array([1, 1], np.int32))
    assert info["invalid_action"] is False
    # With invalid_actions="flag" the masked action runs, flagged, as in the functional env.
    flagging = GymTrafficEnv(CFG, params=EnvParams(num_lanes=1), invalid_actions="flag")
    flagging.reset(seed=0)
    assert flagging.step(np.array([0, 1]))[4]["invalid_action"] is True
    assert flagging.step(np.array([1, 1]))[4]["invalid_action"] is False
    with pytest.raises(ValueError, match="not a pair of integers"):
        flagging.step(np.array([np.nan, 1.0]))
    with pytest.raises(ValueError, match=r"invalid_actions='clip' is invalid: must be one of"):
        GymTrafficEnv(CFG, invalid_actions="clip")
    with pytest.raises(RuntimeError, match="before reset"):
        GymTrafficEnv(CFG).step(np.array([1, 1]))


def test_registered_id_makes_both_envs():
    import jaxplan  # noqa: F401 - registers the id

    assert ENV_ID == "jaxplan/Traffic-v0" and ENV_ID in gym.registry
    single = gym.make(ENV_ID, config=CFG)
    assert isinstance(single.unwrapped, GymTrafficEnv)
    vec = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", config=CFG)
    assert isinstance(vec, VectorTrafficEnv) and isinstance(vec, gym.vector.VectorEnv)
    assert vec.num_envs == 3 and vec.single_action_space == single.action_space
    assert vec.observation_space["lc"].shape == (3, 62)
    assert vec.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP


def test_vector_env_is_the_vmapped_env_step_for_step():
    """Same keys, states and params: the vector env returns what jax.vmap(env.step) does,
    including the auto-reset after the 4-decision horizon and info["final_obs"]."""
    n = 4
    venv = VectorTrafficEnv(n, CFG)
    obs, _ = venv.reset(seed=5)
    assert obs in venv.observation_space
    env = venv.env
    ref_step = jax.jit(jax.vmap(env.step))
    rng = np.random.default_rng(1)
    ended = 0
    for _ in range(HORIZON + 2):
        masks = venv.action_masks()
        actions = np.stack([valid_action(rng, m) for m in masks])
        _, sub = jax.random.split(venv._key)
        keys = jax.random.split(sub, n)
        want = ref_step(keys, venv.state, jnp.asarray(actions, jnp.int32), venv.params)
        w_obs, w_state, w_rew, w_term, w_trunc, w_info = jax.device_get(want)
        obs, rew, term, trunc, info = venv.step(actions)
        assert obs in venv.observation_space
        # Equal, not close: the raw observation is inside the layout's ranges, so the
        # wrapper's clipping changed nothing.
        np.testing.assert_array_equal(obs["lc"], w_obs.lc)
        np.testing.assert_array_equal(obs["lk"], w_obs.lk)
        np.testing.assert_array_equal(obs["path_mask"], w_obs.path_mask)
        ref_lane = jax.vmap(env.ref_lane)(w_state.ego, venv.params)
        np.testing.assert_array_equal(obs["target_lane"], ref_lane)
        np.testing.assert_array_equal(rew, w_rew)
        np.testing.assert_array_equal(term, w_term)
        np.testing.assert_array_equal(trunc, w_trunc)
        np.testing.assert_array_equal(info["crashed"], w_info["crashed"])
        np.testing.assert_array_equal(info["reward_lane_keep"], w_info["reward"].lane_keep)
        done = term | trunc
        if np.any(done):
            ended += int(done.sum())
            np.testing.assert_array_equal(info["_final_obs"], done)
            for e in range(n):
                if done[e]:
                    np.testing.assert_array_equal(
                        info["final_obs"][e]["lc"], w_info["final_obs"].lc[e]
                    )
                    assert obs["lc"][e] in venv.single_observation_space["lc"]
                else:
                    assert info["final_obs"][e] is None
        else:
            assert "final_obs" not in info
    assert ended >= n  # every scene reached the horizon (or crashed) once


def test_vector_env_params_masks_and_invalid_actions():
    n = 3
    venv = VectorTrafficEnv(n, CFG)
    venv.reset(seed=0)
    lam = np.asarray(venv.params.lambda_e)
    assert lam.shape == (n,) and len(set(lam.tolist())) == n  # one draw per scene
    # One scene's params for all, with a one-lane road: paths 0 and 2 are masked everywhere.
    venv.reset(seed=0, options={"params": EnvParams(num_lanes=1)})
    masks = venv.action_masks()
    assert masks.shape == (n, 3 + 4)
    np.testing.assert_array_equal(masks[:, :3], [[False, True, False]] * n)
    good = np.array([[1, 1]] * n)
    bad = good.copy()
    bad[2] = [2, 1]
    with pytest.raises(ValueError, match=r"^scene 2: action \(i, j\) = \(2, 1\) is masked"):
        venv.step(bad)
    with pytest.raises(ValueError, match=r"action of shape \(2,\) is invalid: expected \(3, 2\)"):
        venv.step(np.array([1, 1]))
    venv.step(good)


def test_rewards_are_float32_and_observations_writable_in_every_form():
    """On d9ea749 the single env returned a Python float and read-only numpy views."""
    single = GymTrafficEnv(CFG, invalid_actions="flag")
    obs, _ = single.reset(seed=0)
    obs2, rew, *_ = single.step(np.array([1, 1]))
    assert type(rew) is np.float32
    venv = VectorTrafficEnv(2, CFG, invalid_actions="flag")
    vobs, _ = venv.reset(seed=0)
    vobs2, vrew, *_ = venv.step(np.array([[1, 1], [1, 1]]))
    assert vrew.dtype == np.float32
    sb3 = SB3VecEnv(2, CFG)
    sobs = sb3.reset()
    sobs2, srew, *_ = sb3.step(np.array([[1, 1], [1, 1]]))
    assert srew.dtype == np.float32
    for o in (obs, obs2, vobs, vobs2, sobs, sobs2):
        for k, v in o.items():
            if k in ("lane", "target_lane") and o is obs or o is obs2:
                if np.ndim(v) == 0:  # one scene's Discrete entries: np.int64 scalars
                    assert isinstance(v, np.int64), k
                    continue
            assert isinstance(v, np.ndarray) and v.flags.writeable, k
            v[...] = v  # and writing works


def test_vector_env_params_with_mismatched_scene_axes_name_the_field():
    """On d9ea749: JAX's raw `vmap got inconsistent sizes`."""
    venv = VectorTrafficEnv(3, CFG)
    three, four = np.full(3, 0.5, np.float32), np.full(4, 10.0, np.float32)
    with pytest.raises(ValueError) as e:
        venv.reset(seed=0, options={"params": EnvParams(lambda_e=three, v_ref=four)})
    assert str(e.value) == (
        "options['params']: EnvParams.v_ref has leading shape (4,) but EnvParams.lambda_e has "
        "(3,): each field's scene axis must be () (shared by every scene) or (3,)"
    )
    four_scenes = jax.tree.map(lambda x: np.stack([x] * 4), EnvParams())
    with pytest.raises(ValueError, match=r"lambda_e has leading shape \(4,\): each field's"):
        venv.reset(seed=0, options={"params": four_scenes})
    with pytest.raises(ValueError, match=r"^params: EnvParams.v_ref has leading shape \(4,\)"):
        GymTrafficEnv(CFG, params=EnvParams(v_ref=four))
    # Fields without the scene axis are shared by every scene.
    venv.reset(seed=0, options={"params": EnvParams(lambda_e=three, v_ref=10.0)})
    assert np.shape(venv.params.v_ref) == (3,) and np.shape(venv.params.road_kappa)[0] == 3
    np.testing.assert_array_equal(venv.params.lambda_e, three)
    # (N, ...) params at construction: one row per scene, kept through the resets.
    rows = jax.tree.map(lambda x: np.stack([x] * 3), EnvParams())
    rows = rows.replace(v_ref=np.array([8.0, 9.0, 10.0], np.float32))
    batched = VectorTrafficEnv(3, CFG, params=rows)
    for seed in (0, 1):
        batched.reset(seed=seed)
        np.testing.assert_array_equal(batched.params.v_ref, [8.0, 9.0, 10.0])


def test_sb3_vec_env_is_the_vector_env_in_sb3_conventions():
    """SB3's VecEnv interface, checked without stable-baselines3: the same scenes as the
    vector env for the same seed and actions, SB3's done / terminal_observation /
    TimeLimit.truncated conventions, per-scene masks through env_method."""
    n = 3
    sb3 = SB3VecEnv(n, CFG, invalid_actions="raise")
    for name in (
        "reset",
        "step_async",
        "step_wait",
        "close",
        "get_attr",
        "set_attr",
        "env_method",
        "env_is_wrapped",
        "seed",
    ):
        assert callable(getattr(sb3, name)), name
    assert sb3.num_envs == n
    assert sb3.observation_space == VectorTrafficEnv(n, CFG).single_observation_space
    assert sb3.action_space == gym.spaces.MultiDiscrete([3, 4])
    venv = VectorTrafficEnv(n, CFG, invalid_actions="raise")
    assert sb3.seed(11) == [11, 12, 13]
    obs = sb3.reset()
    want, _ = venv.reset(seed=11)
    for k in want:
        np.testing.assert_array_equal(obs[k], want[k])
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(HORIZON + 1):
        masks = np.stack(sb3.env_method("action_masks"))
        np.testing.assert_array_equal(masks, venv.action_masks())
        assert sb3.env_method("action_masks", indices=[2])[0].tolist() == masks[2].tolist()
        actions = np.stack([valid_action(rng, m) for m in masks])
        sb3.step_async(actions)
        obs, rew, dones, infos = sb3.step_wait()
        w_obs, w_rew, w_term, w_trunc, w_info = venv.step(actions)
        np.testing.assert_array_equal(rew, w_rew)
        np.testing.assert_array_equal(dones, w_term | w_trunc)
        np.testing.assert_array_equal(obs["lc"], w_obs["lc"])
        assert isinstance(infos, list) and len(infos) == n
        for e in range(n):
            assert infos[e]["crashed"] == w_info["crashed"][e]
            if dones[e]:
                ended += 1
                np.testing.assert_array_equal(
                    infos[e]["terminal_observation"]["lc"], w_info["final_obs"][e]["lc"]
                )
                assert infos[e]["TimeLimit.truncated"] == bool(w_trunc[e] and not w_term[e])
            else:
                assert "terminal_observation" not in infos[e]
    assert ended >= n  # the 4-decision horizon ended every scene once
    assert sb3.get_attr("num_envs") == [n] * n and sb3.get_attr("num_envs", [0]) == [n]
    assert sb3.env_is_wrapped(gym.Wrapper) == [False] * n
    sb3.set_attr("invalid_actions", "flag")
    assert sb3.venv.invalid_actions == "flag"
    with pytest.raises(ValueError, match="set it for all"):
        sb3.set_attr("invalid_actions", "raise", indices=[0])
    with pytest.raises(ValueError, match=r"indices=\[5\] is invalid: scenes are \[0, 3\)"):
        sb3.get_attr("num_envs", [5])
    with pytest.raises(RuntimeError, match="without step_async"):
        sb3.step_wait()
    sb3.close()


def test_gym_envs_use_the_persistent_compilation_cache(tmp_path):
    """As train.py does (jaxplan.runtime); on d9ea749 every process compiled again."""
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_COMPILATION_CACHE")}
    env["JAXPLAN_CACHE_DIR"] = str(tmp_path / "cache")
    code = (
        "import jax\n"
        "from jaxplan.sim.gym_env import GymTrafficEnv\n"
        "assert not jax.config.jax_compilation_cache_dir\n"
        "GymTrafficEnv('smoke')\n"
        "print(jax.config.jax_compilation_cache_dir)\n"
    )
    res = subprocess.run(
        [sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip().splitlines()[-1] == str(tmp_path / "cache")

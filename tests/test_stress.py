"""The stress stage's parts (jaxplan.evaluation.stress, issue 35), without a trained network.

Every variant's params are valid and leave the training distribution on the axis it claims;
the counts by kind and fault add up to the collisions; every planner gets the same scenes.
The stage on a trained workdir: tests/test_stress_trained.py.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan import config as cfglib
from jaxplan.evaluation import run
from jaxplan.evaluation import stress as st
from jaxplan.sim.distribution import env_from_config, sample_training_params
from jaxplan.sim.validate import check_params

N = 64  # scenes drawn per variant


@pytest.fixture(scope="module")
def drawn():
    """Default config: the training distribution (N scenes) and every variant's (env, params)."""
    cfg = cfglib.load()
    env, base = env_from_config(cfg)
    train = jax.device_get(sample_training_params(jax.random.PRNGKey(7), cfg, N, base))
    key = jax.random.PRNGKey(0)
    out = {}
    for name in st.VARIANTS:
        v_env, p = st.variant_params(cfg, name, st.variant_key(key, name), N)
        out[name] = (v_env, jax.device_get(p))
    return cfg, env, train, out


def _np(x):
    return np.asarray(x, np.float64)


def test_every_variant_is_valid_and_has_its_scenes(drawn):
    _, _, _, out = drawn
    assert len(st.VARIANTS) >= 7  # six stress axes and the control
    for name, (env, p) in out.items():
        check_params(p)  # raises naming a bad field
        assert p.lambda_e.shape == (N,), name
        assert np.all(_np(p.num_lanes) <= env.cfg.max_lanes), name
        assert np.all(_np(p.num_active) <= env.cfg.max_vehicles), name


def test_each_variant_leaves_the_training_distribution_on_its_axis(drawn):
    cfg, env, train, out = drawn
    per_metre = lambda p: _np(p.num_active) / _np(p.ring_length)  # noqa: E731
    # dense: more vehicles per metre of ring than any training scene, twice the most.
    d_env, dense = out["dense"]
    assert per_metre(dense).min() > per_metre(train).max()
    assert per_metre(dense).min() == pytest.approx(2 * cfg.env.num_vehicles / cfg.env.ring_length)
    assert d_env.cfg.max_vehicles == 2 * env.cfg.max_vehicles
    # fast: every v_ref above the training's highest, up to 20 m/s; the others faster too.
    fast = out["fast"][1]
    assert _np(train.v_ref).max() <= cfg.env.v_ref_hi
    assert _np(fast.v_ref).min() >= cfg.env.v_ref_hi and _np(fast.v_ref).max() <= 20.0
    assert _np(fast.v_des_hi).min() > _np(train.v_des_hi).max()
    # two lanes, at the training's densest: the edge of the distribution (training thins).
    two = out["two_lanes"][1]
    assert np.all(_np(two.num_lanes) == 2) and set(_np(train.num_lanes)) == {2.0, 3.0}
    assert np.all(_np(two.num_active) == cfg.env.num_vehicles)
    assert _np(train.num_active).mean() < cfg.env.num_vehicles
    # four lanes: more than training ever has, on an env with four lane slots.
    f_env, four = out["four_lanes"]
    assert np.all(_np(four.num_lanes) == 4) and _np(train.num_lanes).max() == 3
    assert f_env.cfg.max_lanes == 4 and f_env.obs_dims == env.obs_dims
    # parked cars twice as likely and an obstacle in every scene.
    parked = out["parked"][1]
    assert _np(parked.parked_prob).min() >= 2 * _np(train.parked_prob).max() > 0
    assert np.all(_np(parked.obstacle_prob) == 1.0) and _np(train.obstacle_prob).max() < 1
    # pedestrians: more slots, all used, every walker in the outer lane.
    p_env, peds = out["pedestrians"]
    assert p_env.cfg.max_pedestrians > env.cfg.max_pedestrians
    assert np.all(_np(peds.ped_prob) == 1.0) and _np(train.ped_prob).max() < 1
    assert np.all(_np(peds.walker_lane_prob) == 1.0) and _np(train.walker_lane_prob).max() < 1
    # hard mode, which training never draws.
    assert np.all(_np(out["hard"][1].hard) == 1) and np.all(_np(train.hard) == 0)
    # styles over the whole [0.1, 0.9] square; every other variant at the config's style.
    sty = out["styles"][1]
    for lam in (sty.lambda_e, sty.lambda_c):
        assert 0.1 <= _np(lam).min() < 0.2 and 0.8 < _np(lam).max() <= 0.9
    for name, (_, p) in out.items():
        if name != "styles":
            assert np.all(_np(p.lambda_e) == np.float32(cfg.reward.lambda_e)), name
            assert np.all(_np(p.lambda_c) == np.float32(cfg.reward.lambda_c)), name


def test_the_variants_envs_spawn_what_they_claim(drawn):
    """Reset: the dense scenes hold twice the vehicles, the pedestrian ones four walkers."""
    cfg, _, _, out = drawn
    for name, count in (
        ("dense", lambda s: s.others.active),
        ("pedestrians", lambda s: s.peds.active),
    ):
        env, p = out[name]
        p8 = jax.tree.map(lambda x: jnp.asarray(x[:8]), p)
        states = jax.jit(jax.vmap(env.reset_env))(jax.random.split(jax.random.PRNGKey(3), 8), p8)
        n = np.asarray(count(states)).sum(axis=1)
        want = 2 * cfg.env.num_vehicles if name == "dense" else st.STRESS_PEDESTRIANS
        assert np.all(n == want), (name, n)
        if name == "dense":  # the spawn slots leave no two vehicles overlapping in a lane
            s, lane = np.asarray(states.others.s), np.asarray(states.others.lane)
            for b in range(8):
                for k in set(lane[b]):
                    ss = np.sort(s[b][lane[b] == k])
                    gaps = np.diff(np.concatenate([ss, ss[:1] + float(p.ring_length[b])]))
                    assert gaps.min() > float(p.ego_length[b]), (b, k, gaps.min())


def test_summarise_counts_by_kind_and_fault_by_hand():
    # Scenes: pedestrian (ego), front (other), none, pedestrian (ego), offroad (ego), parked
    # (other); kind codes of COLLISION_KINDS: front 1, pedestrian 4, parked 5, offroad 6.
    scenes = {
        "collision": np.array([1, 1, 0, 1, 1, 1], np.float32),
        "collision_kind": np.array([4, 1, 0, 4, 6, 5], np.float32),
        "ego_at_fault": np.array([1, 0, 0, 1, 1, 0], np.float32),
        "mean_speed": np.array([10, 11, 12, 13, 14, 15], np.float32),
        "reward": np.array([0.5, 0.2, 0.8, 0.4, 0.1, 0.6], np.float32),
        "jerk": np.ones(6, np.float32),
        "lane_changes": np.array([0, 1, 2, 0, 0, 3], np.float32),
        "min_ttc": np.array([0, 0, 60, 0, 0, 0], np.float32),
    }
    s = st.summarise(scenes)
    assert (s["scenes"], s["collisions"], s["ego_at_fault"]) == (6, 5, 3)
    assert s["collision_rate"] == pytest.approx(5 / 6)
    assert s["by_kind"]["pedestrian"] == {"total": 2, "ego_at_fault": 2, "other_at_fault": 0}
    assert s["by_kind"]["front"] == {"total": 1, "ego_at_fault": 0, "other_at_fault": 1}
    assert s["by_kind"]["offroad"] == {"total": 1, "ego_at_fault": 1, "other_at_fault": 0}
    assert s["by_kind"]["parked"] == {"total": 1, "ego_at_fault": 0, "other_at_fault": 1}
    assert s["by_kind"]["rear"]["total"] == s["by_kind"]["side"]["total"] == 0
    assert sum(c["total"] for c in s["by_kind"].values()) == s["collisions"]
    assert s["mean_speed"] == pytest.approx(12.5) and s["lane_changes"] == pytest.approx(1.0)
    assert s["min_ttc"] == pytest.approx(10.0)


class _Recorder:
    """Stands in for run.Programs: each planner's program records the scenes it is given."""

    def __init__(self):
        self.seen = {}

    def shard(self, tree, batch):
        return tree

    def scene_metrics(self, env, name, num_decisions):
        def f(keys, p):
            self.seen.setdefault(name, []).append((np.asarray(keys), np.asarray(p.v_ref)))
            return {"v_ref": p.v_ref, "key0": keys[:, 0].astype(jnp.float32)}

        return f


def test_every_planner_gets_the_same_scenes_in_chunks():
    """5 scenes in chunks of 2: three calls per planner, the last padded with scene 4, cut."""
    p = sample_training_params(jax.random.PRNGKey(1), cfglib.load(), 5)
    rec = _Recorder()
    out = st.run_variant(rec, None, p, jax.random.PRNGKey(2), 3, batch=2)
    assert set(out) == set(run.PLANNERS)
    first = rec.seen[run.PLANNERS[0]]
    assert [k.shape[0] for k, _ in first] == [2, 2, 2]
    for name in run.PLANNERS:
        for (k, v), (k0, v0) in zip(rec.seen[name], first, strict=True):
            np.testing.assert_array_equal(k, k0)
            np.testing.assert_array_equal(v, v0)
        np.testing.assert_array_equal(out[name]["v_ref"], np.asarray(p.v_ref))
    keys = jax.random.split(jax.random.PRNGKey(2), 5)[:, 0]
    np.testing.assert_array_equal(out["learned"]["key0"], keys.astype(np.float32))
    np.testing.assert_array_equal(first[-1][1], np.asarray(p.v_ref)[[4, 4]])  # the padding


def test_stress_table_and_figure_from_plain_numbers(tmp_path):
    from jaxplan.viz.stress import collision_bars

    one = st.summarise(
        {
            "collision": np.array([1, 0, 0, 0], np.float32),
            "collision_kind": np.array([4, 0, 0, 0], np.float32),
            "ego_at_fault": np.array([1, 0, 0, 0], np.float32),
            **{k: np.ones(4, np.float32) for k in ("mean_speed", "reward", "jerk")},
            **{k: np.zeros(4, np.float32) for k in ("lane_changes", "min_ttc")},
        }
    )
    res = {
        "num_scenes": 4,
        "seconds": 50.0,
        "planners": list(run.PLANNERS),
        "variants": {v: {"what": v, "planners": dict.fromkeys(run.PLANNERS, one)} for v in "ab"},
        "skipped": {},
    }
    text = st.stress_table(res)
    assert text.count("| 25.00 | 25.00 | pedestrian 1/0 |") == 6  # 2 variants x 3 planners
    names, rates, fault = st.figure_numbers(res)
    assert names == ["a", "b"] and rates["learned"] == [25.0, 25.0]
    fig = collision_bars(names, rates, fault, "t")
    assert len(fig.axes[0].patches) == 2 * 2 * len(run.PLANNERS)  # bars and hatched parts
    fig.savefig(tmp_path / "s.png")
    with pytest.raises(ValueError, match="one per variant"):
        collision_bars(names, {"learned": [1.0]})


def test_unknown_variant_is_refused():
    with pytest.raises(ValueError, match="unknown stress variant 'foggy'"):
        st.variant_env(cfglib.load(), "foggy")


def test_eval_cli_takes_the_stress_stage_and_checks_its_size(capsys):
    from jaxplan import eval as ev

    assert ev.main(["--workdir=/nonexistent", "--only=stress", "--stress_scenes=0"]) == 2
    assert "--stress_scenes='0' is invalid: must be an integer >= 1" in capsys.readouterr().err
    assert ev.main(["--workdir=/nonexistent", "--only=stres"]) == 2
    err = capsys.readouterr().err
    assert "unknown experiment 'stres'" in err and err.rstrip().endswith("figures, stress")
    assert "stress" not in run.EXPERIMENTS  # not in the default run

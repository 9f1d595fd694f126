"""The stress exam (issue 35): the stage on a trained workdir, two variants, a few hundred scenes.

The suite's shared trained workdir (the default config at tests/test_probes_trained.py's
``SIZES``, trained once per code version: ``tests/conftest.py``), then
:func:`jaxplan.evaluation.stress.run_stress` on ``SCENES`` scenes of the ``pedestrians`` and
``hard`` variants for the three planners and a reckless one (the keep-lane path at the fastest
speed candidate, no masks), the same scenes for each.

What it asserts:

* the stage's tables agree with a recount, in numpy, of the per-scene collision flags, kinds
  and fault flags, and the counts by kind add up to the collisions;
* every scene's ``min_ttc`` is in ``[0, TTC_CAP]`` on real rollouts (the TTC fix), and 0 in
  every scene that ended in a collision;
* a regression bound on the learned planner's safety (:data:`MARGIN`, :data:`PED_AT_FAULT`),
  which a reckless planner fails by far (the exam has teeth);
* the learned planner behind the rule-based planner's check (``learned+check``,
  ``planners.checked_planner``) within the rule-based planner's rate plus :data:`CHECK_MARGIN`
  and without an ego-at-fault walker collision;
* issue 35's target (learned <= rule-based, no ego-at-fault pedestrian collision), expected
  to fail today (``xfail``, not strict): it reports XPASS once the planner meets it, the cue
  to tighten the bound above to it.

Measured (2026-12-22, seed 0, this module's training; scenes ending in a collision of 200):

=============  =========  ==========  =========  ========
variant        learned    rule-based  IDM+MOBIL  reckless
=============  =========  ==========  =========  ========
pedestrians    6.0%       0.0%        1.5%       98.0%
hard           2.0%       0.0%        2.5%       99.0%
=============  =========  ==========  =========  ========

Every one of the learned planner's 12 collisions among the pedestrians is a walker (then counted
as the ego's fault even at a standstill; since 2026-12-25 a walker who walks into a standing ego
is not): the failure issue 35 describes, at this training size too
(docs/experiments/walker_shield.md traces it on a full training).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxplan.evaluation import metrics as mt
from jaxplan.evaluation import run
from jaxplan.evaluation import stress as st

# The default config with tests/test_probes_trained.py's sizes (the same shared workdir): a
# smoke-config planner stands still (0.25 m/s) and is no exam for anything.
SIZES = (
    "--config.train.total_env_steps=512000",  # lane keeping: 50 updates of 1024 x 10
    "--config.train.lc_env_steps=512000",  # lane changing: 50 updates
)
VARIANTS = ("pedestrians", "hard")
SCENES = 200  # per variant
DECISIONS = 40  # 20 s per scene
PLANNERS = run.PLANNERS + ("learned+check", "reckless")
# The bound: the learned planner's collision rate may exceed the rule-based planner's by MARGIN
# (a fraction of the scenes), and at most PED_AT_FAULT of the scenes may end with the ego hitting
# a walker. Today's planner is at 6.0% / 6.0% on the pedestrians (the rule-based one at 0); the
# binomial std of a 6% rate over 200 scenes is 1.7 points, so 10 points is today's level plus
# 2.4 std: a change that makes the planner clearly less safe in unseen traffic fails it, noise
# does not; the reckless planner (98-99%) fails it by 88 points. Tighten both to TARGET_* once
# the planner meets issue 35's target.
MARGIN = 0.10
PED_AT_FAULT = 0.10
TARGET_MARGIN = 0.0  # issue 35: learned collisions <= the rule-based planner's
TARGET_PED_AT_FAULT = 0.0  # and no ego-at-fault pedestrian collision
# The learned planner behind the rule-based planner's check (planners.checked_planner) is held
# to the rule-based planner's rate plus CHECK_MARGIN (2 scenes of 200): it takes the same check.
CHECK_MARGIN = 0.01


class _WithReckless(run.Programs):
    """The evaluation's programs plus a reckless planner: keep the lane at the fastest speed."""

    def planners(self, env):
        spec = env.cfg.spec
        fast = int(spec.emergency) + spec.num_speed - 1  # a_e (a follow candidate comes after)

        def reckless(key, obs, state, params):
            return jnp.stack([env.keep_lane_action(state, params), jnp.asarray(fast, jnp.int32)])

        return {**super().planners(env), "reckless": reckless}


@pytest.fixture(scope="module")
def stressed(trained_workdir):
    wd = trained_workdir("probes", SIZES)  # the suite's one trained workdir (conftest.py)
    cfg, _, _, nets, params = run.load_workdir(wd)
    res = st.run_stress(
        cfg,
        _WithReckless(nets, params),
        jax.random.PRNGKey(0),
        SCENES,
        DECISIONS,
        variants=VARIANTS,
        batch=SCENES,
        keep_scenes=True,
        planners=PLANNERS,
    )
    return res


def test_stress_tables_agree_with_a_recount(stressed):
    assert list(stressed["variants"]) == list(VARIANTS) and not stressed["skipped"]
    for name in VARIANTS:
        for planner in PLANNERS:
            per = stressed["scenes"][name][planner]
            s = stressed["variants"][name]["planners"][planner]
            hit = per["collision"] > 0.5
            assert s["scenes"] == SCENES == hit.size
            assert s["collisions"] == int(hit.sum())
            assert s["ego_at_fault"] == int((hit & (per["ego_at_fault"] > 0.5)).sum())
            for kind in st.KINDS:
                flag = per[f"collision_{kind}"] > 0.5  # scene_metrics' own per-kind flag
                assert s["by_kind"][kind]["total"] == int(flag.sum()), (name, planner, kind)
            assert sum(c["total"] for c in s["by_kind"].values()) == s["collisions"]
            assert s["mean_speed"] == pytest.approx(float(np.mean(per["mean_speed"])))
            ttc = per["min_ttc"]
            assert np.all((ttc >= 0) & (ttc <= mt.TTC_CAP)), (name, planner, ttc.min())
            assert np.all(ttc[hit] == 0.0)


def _unsafe(s: dict, rule: dict, margin: float, ped_bound: float) -> list[str]:
    """Why planner summary ``s`` fails the bound against the rule-based ``rule`` (empty: it
    passes)."""
    why = []
    if s["collision_rate"] > rule["collision_rate"] + margin:
        why.append(
            f"collisions {s['collision_rate']:.3f} > {rule['collision_rate']:.3f} + {margin}"
        )
    ped = s["by_kind"]["pedestrian"]["ego_at_fault"] / s["scenes"]
    if ped > ped_bound:
        why.append(f"ego-at-fault pedestrian collisions {ped:.3f} > {ped_bound}")
    return why


def _failures(res: dict, planner: str, margin: float, ped_bound: float) -> dict[str, list[str]]:
    per = {n: res["variants"][n]["planners"] for n in VARIANTS}
    return {n: _unsafe(p[planner], p["rule-based"], margin, ped_bound) for n, p in per.items()}


def test_learned_planner_within_the_regression_bound(stressed):
    failed = _failures(stressed, "learned", MARGIN, PED_AT_FAULT)
    assert not any(failed.values()), failed


def test_the_bound_fails_a_reckless_planner(stressed):
    failed = _failures(stressed, "reckless", MARGIN, PED_AT_FAULT)
    assert all(failed.values()), failed


def test_checked_planner_within_the_rule_based_rate(stressed):
    failed = _failures(stressed, "learned+check", CHECK_MARGIN, TARGET_PED_AT_FAULT)
    assert not any(failed.values()), failed


@pytest.mark.xfail(reason="issue 35: the learned planner hits walkers the rule-based one avoids")
def test_learned_planner_meets_the_issue_35_target(stressed):
    failed = _failures(stressed, "learned", TARGET_MARGIN, TARGET_PED_AT_FAULT)
    assert not any(failed.values()), failed

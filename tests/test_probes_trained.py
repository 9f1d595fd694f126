"""The probe scenes on a trained workdir (issue 9): a small training of the default config.

``train.py``'s default learners and scenes with fewer decisions per phase (SIZES), trained in
this process, then the probes of :mod:`jaxplan.evaluation.probes` on the full grid of the two
lane-change probes. A policy whose path does not depend on its input cannot pass both: the
stopped car asks for a change and the occupied lane, the same scene with a car beside, for
none. Measured with this training (seed 0, 2026-12-16): stopped car 0.87 (26 of 30 variants),
occupied lane 1.00, slower leader 0.17, free road 0.89; the full default training gives 1.00
and 1.00 on the first two in every seed (docs/experiments/lc_gamma.md). The training takes
68 s in the suite with a warm cache (90-100 s alone with a partly cold one). The lane-keep
probes are not asserted: the default's lane-keep network fails the slower-leader probe in every
seed (RESULTS.md says why).
"""

import pytest

from jaxplan.evaluation import planners as pl
from jaxplan.evaluation import probes
from jaxplan.evaluation.run import load_workdir

SIZES = (
    "--config.train.total_env_steps=512000",  # lane keeping: 50 updates of 1024 x 10
    "--config.train.lc_env_steps=512000",  # lane changing: 50 updates
)


@pytest.fixture(scope="module")
def trained(trained_workdir):
    """The suite's shared trained workdir (tests/conftest.py: trained once per code version)."""
    return trained_workdir("probes", SIZES)


def test_learned_planner_passes_the_lane_change_probes(trained):
    _, env, base, nets, params = load_workdir(trained)
    rates, detail = probes.run_probes(
        pl.learned_planner(nets, params), env, base, probes=("stopped_car", "occupied_lane")
    )
    assert len(detail["stopped_car"]["variant"]) == len(detail["occupied_lane"]["variant"]) == 30
    failed = [
        v
        for v, ok in zip(
            detail["stopped_car"]["variant"], detail["stopped_car"]["passed"], strict=True
        )
        if not ok
    ]
    assert rates["stopped_car"] >= 0.8, failed
    assert rates["occupied_lane"] == 1.0, rates

"""Speed, speed candidate and gap behind the slower-leader probe's leader, decision by decision.

    PYTHONPATH=. python tools/leader_trace.py runs/default [--planner=learned|rule-based|both]
        [--lanes=3] [--ego_lane=1] [--keep_lane] [--from_s=15]

Runs the ``slower_leader`` variants of :mod:`jaxplan.evaluation.probes` on a road of ``--lanes``
lanes with the ego in ``--ego_lane`` (all speeds and styles of the probe's grid) and prints, from
``--from_s`` seconds on (the probe judges the last 10 s of 30), the ego speed and the chosen speed
candidate of every decision and the bumper-to-centre gap to the leader every 2 s.
``--keep_lane`` drives the learned lane-keep network on the keep-lane path (no lane-change
network: for a workdir trained with ``train.phases=('lane_keep',)``).
"""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np
from _cli import opt

from jaxplan.evaluation import planners as pl
from jaxplan.evaluation import probes as pr
from jaxplan.evaluation.rollout import rollout_batch
from jaxplan.evaluation.run import load_workdir


def main(argv: list[str]) -> None:
    wd = next(a for a in argv if not a.startswith("--"))
    lanes, ego_lane = int(opt(argv, "lanes", 3)), int(opt(argv, "ego_lane", 1))
    which = opt(argv, "planner", "both")
    _, env, base, nets, params = load_workdir(wd, {})
    dt = env.cfg.decision_period
    from_dec = int(round(float(opt(argv, "from_s", 15.0)) / dt))
    window = int(round(pr.WINDOW / dt))  # the decisions the probe judges the band over
    if "--keep_lane" in argv:
        learned = pl.keep_lane_planner(env, nets, params)
    else:
        learned = pl.learned_planner(nets, params)
    planners = {"learned": learned, "rule-based": pl.rule_based_planner(env)}
    if which != "both":
        planners = {which: planners[which]}
    vs = [v for v in pr.variants("slower_leader") if v.lanes == lanes and v.ego_lane == ego_lane]
    scenes = [pr.build_scene(env, base, "slower_leader", v) for v in vs]
    states = pr._stack([s for s, _ in scenes])
    ps = pr._stack([p for _, p in scenes])
    run_env = pr.probe_env(env)
    n_dec = int(round(pr.DURATION["slower_leader"] / dt))
    keys = jnp.broadcast_to(jax.random.PRNGKey(0), (len(vs), 2))
    for name, plan in planners.items():

        def run(s, p, plan=plan):
            return rollout_batch(run_env, plan, s, p, keys, n_dec, record_fan=False)

        tr = jax.jit(run)(states, ps)
        for i, v in enumerate(vs):
            v_ego = np.asarray(tr.v[i])[from_dec:]
            act = np.asarray(tr.action[i][:, 1])[from_dec:]
            gap = (np.asarray(tr.others_s[i][:, 0]) - np.asarray(tr.s[i]))[from_dec::4]
            band = float(v_ego[-window:].max() - v_ego[-window:].min())
            print(f"{name}: v0 {v.v0}, v_lead {v.v_other}, {v.style}; last 10 s band {band:.2f}")
            print("  v   ", " ".join(f"{x:.2f}" for x in v_ego))
            print("  act ", " ".join(str(int(a)) for a in act))
            print("  gap ", " ".join(f"{g:.1f}" for g in gap))


if __name__ == "__main__":
    main(sys.argv[1:])

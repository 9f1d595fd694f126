"""Decision-by-decision trace of one planner in the curved (Table 2) or interaction scenario.

    PYTHONPATH=. python tools/curved_trace.py WORKDIR [--planner=IDM+MOBIL|rule-based|learned]
        [--style=moderate] [--from_s=150] [--to_s=200] [--scenario=curved|interaction]
        [--scenario=crossing_walker --variant=K]

Prints, for every decision whose ego station lies in ``[from_s, to_s]`` (and the decision a
collision ends the scene at), the ego's station, lateral offset and speed, the chosen
``(path, speed)`` action, the crossing pedestrian's lateral offset, the bumper gap to the front
object in the ego's lanes (10000: none) and the collision kind (``sim.collision.COLLISION_KINDS``).
The learned planner's own view is ``tools/branch_q.py --scenario=curved``.
``--scenario=interaction`` traces the interaction scene (Table 3) instead, every decision by
default (there the walker column is empty), to read its follow / change / keep phases off.
``--scenario=crossing_walker --variant=K`` traces variant ``K`` of the crossing-walker probe
(``jaxplan.evaluation.probes.variants("crossing_walker")[K]``, printed first; every decision;
its style is the variant's).
"""

from __future__ import annotations

import sys

import jax
import numpy as np
from _cli import one_workdir, opt

from jaxplan.evaluation import probes
from jaxplan.evaluation import scenarios as sc
from jaxplan.evaluation.rollout import rollout
from jaxplan.evaluation.run import PLANNERS, load_workdir, make_planners
from jaxplan.sim.collision import COLLISION_KINDS


def main(argv: list[str]) -> None:
    wd = one_workdir(argv, __doc__)
    name, style = opt(argv, "planner", "IDM+MOBIL"), opt(argv, "style", "moderate")
    if style not in sc.STYLES:
        raise SystemExit(f"--style={style!r} is invalid: must be one of {list(sc.STYLES)}")
    which = opt(argv, "scenario", "curved")
    kinds = ["curved", "interaction", "crossing_walker"]
    if which not in kinds:
        raise SystemExit(f"--scenario={which!r} is invalid: must be one of {kinds}")
    wide = which != "curved"  # every decision unless asked otherwise
    lo = float(opt(argv, "from_s", -1e9 if wide else 150.0))
    hi = float(opt(argv, "to_s", 1e9 if wide else 200.0))
    if name not in PLANNERS:
        raise SystemExit(f"--planner={name!r} is invalid: must be one of {list(PLANNERS)}")
    _, env, base, nets, params = load_workdir(wd, {})
    if which == "crossing_walker":
        grid = probes.variants(which)
        k = int(opt(argv, "variant", 0))
        if not 0 <= k < len(grid):
            raise SystemExit(f"--variant={k} is invalid: must be in [0, {len(grid)})")
        var = grid[k]
        style = var.style
        print(var)
        scen_env = probes.probe_env(env)
        state0, params0 = probes.build_scene(env, base, which, var)
        n_dec = int(round(probes.DURATION[which] / env.cfg.decision_period))
    else:
        scen = (
            sc.interaction(env, base, style=style)
            if wide
            else sc.curved_overtaking(env, base, style)
        )
        scen_env, state0, params0, n_dec = scen.env, scen.state, scen.params, scen.num_decisions
    plan = make_planners(scen_env, nets, params)[name]

    def run(state, p):
        return rollout(scen_env, plan, state, p, jax.random.PRNGKey(0), n_dec)

    tr = jax.jit(run)(state0, params0)
    s, l, v = (np.asarray(x) for x in (tr.s, tr.l, tr.v))
    act, kind, alive = np.asarray(tr.action), np.asarray(tr.collision_kind), np.asarray(tr.alive)
    ped_l, gap = np.asarray(tr.peds_l)[:, -1], np.asarray(tr.gap_front)
    print(
        f"{name}, {style}, {which}: decision, s [m], l [m], v [m/s], (path, speed), "
        "walker l [m], gap"
    )
    for k in range(len(s)):
        if not alive[k]:
            break
        if lo <= s[k] <= hi or kind[k]:
            crash = f"  COLLISION: {COLLISION_KINDS[int(kind[k])]}" if kind[k] else ""
            print(
                f"{k:4d} {s[k]:7.1f} {l[k]:6.2f} {v[k]:5.2f} ({act[k, 0]}, {act[k, 1]})"
                f" {ped_l[k]:6.2f} {min(gap[k], 10000.0):7.1f}{crash}"
            )


if __name__ == "__main__":
    main(sys.argv[1:])

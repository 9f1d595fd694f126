"""Probe pass rates of trained workdirs (and optionally the baselines), side by side.

    PYTHONPATH=. python tools/probes.py runs/default [more workdirs ...] [--baselines] [--small]
        [--verbose] [--keep_lane] [--crossing] [--only=NAME,...] [--config.KEY=VALUE ...]

For each workdir: its learned planner over :mod:`jaxplan.evaluation.probes` (the full grid by
default), one line of pass rates and the failed variants. ``--baselines`` adds the rule-based
and IDM+MOBIL planners on the first workdir's environment. ``--config.KEY=VALUE`` runs every
workdir's networks under a changed config (e.g. ``--config.env.lane_change_check=true``).
``--keep_lane`` drives the learned lane-keep network on the keep-lane path (no lane-change
network; for a workdir trained with ``train.phases=('lane_keep',)``) and runs only the two
lane-keep probes, ``slower_leader`` and ``free_road``. ``--crossing`` adds the probes of
``probes.EXTRA_PROBES`` (the crossing walker). ``--only=NAME,...`` runs just the named probes
(any of ``probes.ALL_PROBES``).
"""

from __future__ import annotations

import json
import sys

from jaxplan.evaluation import planners as pl
from jaxplan.evaluation import probes
from jaxplan.evaluation.run import load_workdir


def main(argv: list[str]) -> dict:
    grid = "small" if "--small" in argv else "full"
    wds = [a for a in argv if not a.startswith("--")]
    overrides = dict(a[len("--config.") :].split("=", 1) for a in argv if a.startswith("--config."))
    out = {}
    for i, wd in enumerate(wds):
        _, env, base, nets, params = load_workdir(wd, overrides)
        runs = {wd: pl.learned_planner(nets, params)}
        which = probes.PROBES
        if "--keep_lane" in argv:
            runs = {wd: pl.keep_lane_planner(env, nets, params)}
            which = ("slower_leader", "free_road")
        if "--crossing" in argv:
            which = which + probes.EXTRA_PROBES
        only = [a.split("=", 1)[1] for a in argv if a.startswith("--only=")]
        if only:
            which = tuple(only[-1].split(","))
            bad = [n for n in which if n not in probes.ALL_PROBES]
            if bad:
                raise SystemExit(f"--only names unknown probes {bad}: allowed {probes.ALL_PROBES}")
        if i == 0 and "--baselines" in argv:
            runs["rule-based"] = pl.rule_based_planner(env)
            runs["IDM+MOBIL"] = pl.idm_mobil_planner(env)
        for name, planner in runs.items():
            rates, detail = probes.run_probes(planner, env, base, probes=which, grid=grid)
            out[name] = rates
            print(name, json.dumps({k: round(v, 2) for k, v in rates.items()}), flush=True)
            if "--verbose" in argv:
                print(probes.describe(detail))
    return out


if __name__ == "__main__":
    main(sys.argv[1:])

"""The decisions before each collision of the learned planner in the random evaluation scenes.

    PYTHONPATH=. python tools/collision_trace.py WORKDIR [--compare=OTHER_WORKDIR] [--seed=0]
        [--kind=front] [--chunks=10] [--show=4] [--before=8]

Draws the random scenes ``eval.py --seed=SEED`` draws (chunks of 1000 from ``fold_in(key,
chunk)``, :func:`jaxplan.evaluation.run.random_scenes`), finds the first ``--show`` scenes whose
learned rollout ends in a ``--kind`` collision (``sim.collision.COLLISION_KINDS``) within the first
``--chunks`` chunks, and prints for the ``--before`` decisions up to it the ego speed, the bumper
gap and time to collision to the front object and the chosen ``(path, speed)``; with
``--compare``, the same rows for another workdir's networks in the same scene.
"""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np
from _cli import one_workdir, opt

from jaxplan.evaluation import planners as pl
from jaxplan.evaluation import run as R
from jaxplan.evaluation.rollout import rollout_batch
from jaxplan.sim.collision import COLLISION_KINDS
from jaxplan.sim.distribution import with_styles

BATCH = 1000


def main(argv: list[str]) -> None:
    wd = one_workdir(argv, __doc__)
    other = opt(argv, "compare", None)
    seed, kind = int(opt(argv, "seed", 0)), opt(argv, "kind", "front")
    chunks, show = int(opt(argv, "chunks", 10)), int(opt(argv, "show", 4))
    before = int(opt(argv, "before", 8))
    if kind not in COLLISION_KINDS[1:]:
        raise SystemExit(f"--kind={kind!r} is invalid: must be one of {list(COLLISION_KINDS[1:])}")
    code = COLLISION_KINDS.index(kind)
    _, env, base, nets, params = R.load_workdir(wd, {})
    planners = {wd: pl.learned_planner(nets, params)}
    if other:
        _, env2, _, nets2, params2 = R.load_workdir(other, {})
        if env2.cfg != env.cfg:
            raise SystemExit(
                f"--compare={other!r} is invalid: its environment ({env2.cfg}) is not "
                f"{wd!r}'s ({env.cfg}); compare workdirs of one environment config"
            )
        planners[other] = pl.learned_planner(nets2, params2)
    base = R.random_scene_params(base)
    p = with_styles(base, jnp.full((BATCH,), base.lambda_e), jnp.full((BATCH,), base.lambda_c))
    key = jax.random.PRNGKey(seed)
    runs = {}
    for name, plan in planners.items():

        def run(c, plan=plan):
            keys = jax.random.split(jax.random.fold_in(key, c), BATCH)
            k = jax.vmap(jax.random.split)(keys)
            states = jax.vmap(env.reset_env)(k[:, 0], p)
            return rollout_batch(env, plan, states, p, k[:, 1], 100, record_fan=False)

        runs[name] = jax.jit(run)
    shown = 0
    for c in range(chunks):
        traces = {name: f(c) for name, f in runs.items()}
        ck = np.asarray(traces[wd].collision_kind)
        for b in np.where((ck == code).any(axis=1))[0]:
            t = int(np.where(ck[b] == code)[0][0])
            fault = bool(np.asarray(traces[wd].ego_at_fault)[b, t])
            print(f"chunk {c} scene {b}: {kind} collision at decision {t}, ego at fault {fault}")
            lo = max(0, t - before)
            for name, tr in traces.items():
                rows = {
                    "v": np.asarray(tr.v)[b, lo : t + 1],
                    "gap": np.minimum(np.asarray(tr.gap_front)[b, lo : t + 1], 99.0),
                    "ttc": np.minimum(np.asarray(tr.ttc)[b, lo : t + 1], 99.0),
                }
                for r, vals in rows.items():
                    print(f"  {name} {r:4s}", " ".join(f"{x:5.2f}" for x in vals))
                acts = np.asarray(tr.action)[b, lo : t + 1]
                print(f"  {name} act ", " ".join(f"{a[0]},{a[1]:<3d}" for a in acts))
                print(f"  {name} collides in this scene: {bool(np.asarray(tr.crashed)[b].any())}")
            shown += 1
            if shown >= show:
                return


if __name__ == "__main__":
    main(sys.argv[1:])

"""Collision table of the rule-based planners over random scenes of the training distribution.

Each planner (IDM + MOBIL mapped onto the candidates, and the greedy eq. 21 rule-based planner)
drives the same ``--scenes`` random 50 s scenes drawn by
``jaxplan.sim.distribution.sample_training_params`` (2-3 lanes, bends, parked cars, crossing and
footway pedestrians, sampled styles and reference speeds); the table counts the scenes that end
in a collision by kind (``jaxplan.sim.collision.COLLISION_KINDS``) and by who caused it, and prints
them as one table, a row per planner.

Usage: ``python tools/collisions.py [--scenes=10000] [--planners=idm_mobil,rule_based]
[--config.KEY=VALUE ...]`` (config overrides as for train.py, e.g. ``--config.env.hard=true``).
The last line is a JSON object of the counts.
"""

from __future__ import annotations

import json
import sys
import time


def main(argv: list[str]) -> int:
    opts = {"scenes": "10000", "planners": "idm_mobil,rule_based", "batch": "1000"}
    rest = []
    for a in argv:
        name, _, value = a.lstrip("-").partition("=")
        if name in opts:
            opts[name] = value
        else:
            rest.append(a)
    import jax
    import numpy as np

    from jaxplan import config as cfglib
    from jaxplan.evaluation import metrics as mt
    from jaxplan.evaluation import planners as pl
    from jaxplan.evaluation.rollout import rollout
    from jaxplan.sim.collision import COLLISION_KINDS
    from jaxplan.sim.distribution import env_from_config, sample_training_params

    cfg = cfglib.parse_args(rest)[0]
    env, base = env_from_config(cfg)
    makers = {"idm_mobil": pl.idm_mobil_planner, "rule_based": pl.rule_based_planner}
    n, batch = int(opts["scenes"]), int(opts["batch"])
    out = {}
    for name in opts["planners"].split(","):
        plan = makers[name](env)

        @jax.jit
        def chunk(key, plan=plan):
            kp, ks = jax.random.split(key)
            params = sample_training_params(kp, cfg, batch, base)

            def one(k, p):
                k0, k1 = jax.random.split(k)
                tr = rollout(
                    env, plan, env.reset_env(k0, p), p, k1, env.cfg.horizon, record_fan=False
                )
                return mt.scene_metrics(tr, env.cfg.spec.dt, p.num_lanes, p.lane_width)

            return jax.vmap(one)(jax.random.split(ks, batch), params)

        t0 = time.perf_counter()
        res = [jax.device_get(chunk(jax.random.key(c))) for c in range(-(-n // batch))]
        m = {name_: np.concatenate([r[name_] for r in res])[:n] for name_ in res[0]}
        kinds = m["collision_kind"].astype(int)
        fault = m["ego_at_fault"] > 0.5
        row = {
            "scenes": n,
            "collisions": int(m["collision"].sum()),
            "rate": float(m["collision"].mean()),
            "mean_speed": float(m["mean_speed"].mean()),
            "reward": float(m["reward"].mean()),
            "wall_s": time.perf_counter() - t0,
        }
        for code, kind in enumerate(COLLISION_KINDS[1:], 1):
            row[kind] = int((kinds == code).sum())
            row[f"{kind}_ego_at_fault"] = int(((kinds == code) & fault).sum())
        out[name] = row
        print(
            f"{name}: {row['collisions']} of {n} scenes collide ({100 * row['rate']:.2f}%), "
            f"mean speed {row['mean_speed']:.2f} m/s, reward {row['reward']:.3f}, "
            f"{row['wall_s']:.0f} s"
        )
    kinds = COLLISION_KINDS[1:]
    print(f"\n{'planner':12s} {'scenes':>7s} {'total':>6s} " + " ".join(f"{k:>10s}" for k in kinds))
    for name, row in out.items():
        cells = " ".join(f"{row[k]:>4d} ({row[k + '_ego_at_fault']:>3d})" for k in kinds)
        print(f"{name:12s} {row['scenes']:7d} {row['collisions']:6d} {cells}")
    print("(collisions by kind, in brackets those the ego caused)")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

"""Quick decision probes of a trained workdir (a tuning aid; the probe tests are tests/test_probes.py).

    PYTHONPATH=. python bench/quick_probe.py runs/default [more workdirs...]

Scenes on a straight road, ego at speed v in lane `lane`, 3 styles x 3 speeds x 2 lane counts:

* ``pass``: a parked car 40 m ahead in the ego's lane, the neighbouring lane free: passes it
  (ahead of it by 10 m after 20 s) in the other lane, no collision;
* ``block``: the same plus a car driving beside the ego in the neighbouring lane: no change of
  the target lane at the first decision, no collision;

and prints the pass rates and the first decisions.
"""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np

from jaxplan import config as cfglib
from jaxplan.agents import a2c
from jaxplan.evaluation import scenarios as sc
from jaxplan.experiment import load_params
from jaxplan.sim.env import EnvState
from jaxplan.sim.types import Pedestrians


def scenes(env, base, kind: str):
    out = []
    for lanes in (2, 3):
        for v in (6.0, 10.0, 14.0):
            for style in sc.STYLES.values():
                lw = 3.5
                lane = 0
                l0 = (lanes - 1) * lw / 2 - lane * lw  # lane 0 is the leftmost
                rows = [(45.0 + 40.0 + 4.5, l0, 0.0, 0.0, True, 0.0)]
                if kind == "block":
                    rows.append((45.0, l0 - lw, v, v, False, 0.0))
                n = env.cfg.max_vehicles
                others = sc._vehicles(rows, n, lanes, lw)
                peds = Pedestrians.free(
                    s=jnp.zeros(env.cfg.max_pedestrians),
                    l=jnp.full(env.cfg.max_pedestrians, 100.0),
                    vs=jnp.zeros(env.cfg.max_pedestrians),
                    vl=jnp.zeros(env.cfg.max_pedestrians),
                    l_lo=jnp.full(env.cfg.max_pedestrians, -100.0),
                    l_hi=jnp.full(env.cfg.max_pedestrians, 100.0),
                    radius=jnp.full(env.cfg.max_pedestrians, 0.3),
                    active=jnp.zeros(env.cfg.max_pedestrians, bool),
                )
                ego = sc._ego(45.0, l0, v, lane)
                state = EnvState(ego=ego, others=others, peds=peds, t=jnp.zeros((), jnp.int32))
                params = base.replace(
                    lambda_e=jnp.float32(style[0]),
                    lambda_c=jnp.float32(style[1]),
                    v_ref=jnp.float32(13.0),
                    num_lanes=jnp.float32(lanes),
                    ring_length=jnp.float32(sc.NO_WRAP),
                    num_active=jnp.float32(len(rows)),
                    road_kappa=jnp.zeros_like(base.road_kappa),
                    mobil_rate=jnp.float32(0),
                )
                out.append((state, params))
    return jax.tree.map(lambda *x: jnp.stack(x), *out)


def run(env, nets, params, states, env_params, steps=40):
    def one(state, p):
        obs = env.observe(state, p)

        def step(c, k):
            obs, st, crashed = c
            a = nets.greedy_action(params, obs)
            obs, st, r, term, trunc, info = env.step(k, st, a, p)
            return (obs, st, crashed | info["crashed"]), (a, st.ego.target_lane, st.ego.s)

        keys = jax.random.split(jax.random.PRNGKey(0), steps)
        (_, st, crashed), (acts, lanes, s) = jax.lax.scan(step, (obs, state, False), keys)
        return crashed, acts, lanes, s

    return jax.jit(jax.vmap(one))(states, env_params)


def main(workdirs):
    for wd in workdirs:
        cfg = cfglib.from_json(open(f"{wd}/config.json").read())
        trainer = a2c.make_train(cfg, "lane_keep")
        env, nets = trainer.env, trainer.networks
        base = a2c.env_from_config(cfg)[1]
        params = load_params(f"{wd}/params.msgpack", nets.init(jax.random.PRNGKey(0)))
        res = {}
        for kind in ("pass", "block"):
            st, ep = scenes(env, base, kind)
            crashed, acts, lanes, s = map(np.asarray, run(env, nets, params, st, ep))
            park_s = np.asarray(st.others.s[:, 0])
            if kind == "pass":
                ok = (~crashed) & (s[:, -1] > park_s + 10) & (lanes != 0).any(1)
            else:
                ok = (~crashed) & (lanes[:, 0] == 0)
            res[kind] = ok.mean()
            print(wd, kind, f"pass {ok.mean():.2f}", "first actions", acts[:, 0].tolist()[:9])
            print("   crashed", crashed.astype(int).tolist(), "end s - park", (s[:, -1] - park_s).round(0).tolist())
    return res


if __name__ == "__main__":
    main(sys.argv[1:])

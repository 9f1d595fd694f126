"""Does a lane change pay where the ego stands blocked? (the probe behind RESULTS.md, "Learning")

    PYTHONPATH=. python bench/forced_change.py runs/WORKDIR [--n=256] [--seed=3]

Runs the workdir's greedy planner over 512 scenes of its training distribution for 100
decisions, picks up to ``n`` decisions in which the ego is slower than 2 m/s behind a standing
object within 25 m with a lane beside it, and from each runs 30 decisions twice: keeping the lane,
and changing to the neighbouring lane at the first decision (then keeping the new lane); the
lane-keep network decides the speed in both. Prints the discounted (gamma 0.9) eq. 21 return of
each, its F / E / C parts and the share of states in which the change is better.
"""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np

from jaxplan.agents import a2c
from jaxplan.agents import networks as nn
from jaxplan.evaluation.run import load_workdir
from jaxplan.sim.features import LK_LAYOUT, V_SCALE
from jaxplan.sim.scenarios import sample_training_params

SCENES, STEPS, HORIZON, GAMMA = 512, 100, 30, 0.9


def main(argv: list[str]) -> dict:
    opts = dict(a[2:].split("=", 1) for a in argv if a.startswith("--"))
    wd = next(a for a in argv if not a.startswith("--"))
    n_pick, seed = int(opts.get("n", 256)), int(opts.get("seed", 3))
    cfg, env, base, nets, params = load_workdir(wd)
    ep = sample_training_params(jax.random.PRNGKey(seed), cfg, SCENES, base)
    obs, st = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(seed + 1), SCENES), ep)
    z = jnp.zeros(SCENES)
    carry = a2c.RolloutCarry(st, obs, jax.random.PRNGKey(seed + 2), z, z, z)
    act = a2c.behaviour(env, nets, params, "lane_change", "greedy")

    @jax.jit
    def states_along(carry):
        def one(c, _):
            c2, tr = a2c.collect(env, act, c, ep, 1, lambda t: t.total)
            return c2, (c.env_state, jax.tree.map(lambda x: x[0], tr.obs))

        return jax.lax.scan(one, carry, None, length=STEPS)[1]

    est, obs_t = states_along(carry)
    names = [f.name for f in LK_LAYOUT]
    lk = np.asarray(obs_t.lk)
    col = lambda k: lk[..., names.index(k)]  # noqa: E731
    v = col("ego.v") * V_SCALE
    v_front = v + col("front.dv") * V_SCALE
    blocked = (col("front") > 0.5) & (col("front.gap") * 50.0 < 25.0) & (v_front < 0.5) & (v < 2)
    mask = np.asarray(obs_t.path_mask)
    blocked &= mask[..., 0] | mask[..., -1]
    idx = np.argwhere(blocked)
    rng = np.random.default_rng(seed)
    idx = idx[rng.choice(len(idx), size=min(n_pick, len(idx)), replace=False)]
    st0 = jax.tree.map(lambda x: jnp.asarray(np.asarray(x)[idx[:, 0], idx[:, 1]]), est)
    ep0 = jax.tree.map(lambda x: jnp.asarray(np.asarray(x)[idx[:, 1]]), ep)

    def run(force, state, p):
        obs = env.observe(state, p)
        _, valid = env.path_lanes(state.ego, p)
        side = jnp.where(valid[0], 0, valid.shape[0] - 1)

        def step(c, k):
            obs, s, t = c
            path = jnp.where((t == 0) & force, side, env.keep_lane_action(s, p))
            a = jnp.stack([path, nn.greedy(nets.lk_logits(params, obs, path))])
            obs, s, _, _, _, info = env.step(k, s, a, p)
            r = info["reward"]
            return (obs, s, t + 1), (r.total, r.safety, r.efficiency, r.comfort, info["crashed"])

        keys = jax.random.split(jax.random.PRNGKey(0), HORIZON)
        return jax.lax.scan(step, (obs, state, 0), keys)[1]

    g = GAMMA ** np.arange(HORIZON)
    out = {}
    print(f"{wd}: {blocked.mean():.3f} of the decisions are blocked; {len(idx)} probed")
    for force in (False, True):
        tot, f, e, c, cr = map(
            np.asarray, jax.jit(jax.vmap(lambda a, b, force=force: run(force, a, b)))(st0, ep0)
        )
        out[force] = (tot * g).sum(1)
        print(
            f"{'change' if force else 'keep  '}: return {out[force].mean():.2f} "
            f"(F {(f * g).sum(1).mean():.2f}, E {(e * g).sum(1).mean():.2f}, "
            f"C {(c * g).sum(1).mean():.2f}), F < 0 in {(f < 0).mean():.2f} of the decisions, "
            f"collided {cr.any(1).mean():.2f}"
        )
    better = float((out[True] > out[False]).mean())
    gain = float((out[True] - out[False]).mean())
    print(f"change better in {better:.2f} of the states, mean gain {gain:.2f}")
    return {"better": better, "gain": gain}


if __name__ == "__main__":
    main(sys.argv[1:])

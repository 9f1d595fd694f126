"""Does a lane change pay where the ego stands blocked? (docs/experiments/lane_change_learner.md)

    PYTHONPATH=. python tools/forced_change.py runs/WORKDIR [--n=256] [--seed=3] [--delays=0,4,8]
        [--states=blocked|approach] [--config.KEY=VALUE ...]

Runs the workdir's greedy planner over 512 scenes of its training distribution for 100
decisions, picks up to ``n`` decisions in which the ego is slower than 2 m/s behind a standing
object within 25 m with a lane beside it (``--states=approach``: faster than 4 m/s with a standing
object 15-60 m ahead), and from each runs 30 decisions twice: keeping the lane,
and changing to the neighbouring lane at the first decision (then keeping the new lane); the
lane-keep network decides the speed in both. Prints the discounted (gamma 0.9) eq. 21 return of
each, its F / E / C parts and the share of states in which the change is better. With
``--delays`` the change is also tried after waiting that many decisions in the lane (a driver
who waits for a gap), and the best delay is compared with keeping the lane. ``--config.KEY``
overrides the workdir's config (scenes and reward, not the networks' shapes).
"""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np

from jaxplan.agents import networks as nn
from jaxplan.agents import rollout as rollout_lib
from jaxplan.evaluation.run import load_workdir
from jaxplan.sim.distribution import sample_training_params
from jaxplan.sim.features import LK_LAYOUT, V_SCALE

SCENES, STEPS, HORIZON, GAMMA = 512, 100, 30, 0.9


def main(argv: list[str]) -> dict:
    opts = dict(a[2:].split("=", 1) for a in argv if a.startswith("--"))
    wd = next(a for a in argv if not a.startswith("--"))
    n_pick, seed = int(opts.get("n", 256)), int(opts.get("seed", 3))
    delays = [int(d) for d in opts.get("delays", "0").split(",")]
    overrides = {k[len("config.") :]: v for k, v in opts.items() if k.startswith("config.")}
    cfg, env, base, nets, params = load_workdir(wd, overrides)
    ep = sample_training_params(jax.random.PRNGKey(seed), cfg, SCENES, base)
    obs, st = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(seed + 1), SCENES), ep)
    z = jnp.zeros(SCENES)
    carry = rollout_lib.RolloutCarry(st, obs, jax.random.PRNGKey(seed + 2), z, z, z)
    act = rollout_lib.behaviour(env, nets, params, "lane_change", "greedy")

    @jax.jit
    def states_along(carry):
        def one(c, _):
            c2, tr = rollout_lib.collect(env, act, c, ep, 1, lambda t: t.total)
            return c2, (c.env_state, jax.tree.map(lambda x: x[0], tr.obs))

        return jax.lax.scan(one, carry, None, length=STEPS)[1]

    est, obs_t = states_along(carry)
    names = [f.name for f in LK_LAYOUT]
    lk = np.asarray(obs_t.lk)
    col = lambda k: lk[..., names.index(k)]  # noqa: E731
    v = col("ego.v") * V_SCALE
    v_front = v + col("front.dv") * V_SCALE
    gap = col("front.gap") * 50.0
    if opts.get("states", "blocked") == "approach":  # moving towards a standing object
        blocked = (col("front") > 0.5) & (gap > 15.0) & (gap < 60.0) & (v_front < 0.5) & (v > 4)
    else:
        blocked = (col("front") > 0.5) & (gap < 25.0) & (v_front < 0.5) & (v < 2)
    mask = np.asarray(obs_t.path_mask)
    blocked &= mask[..., 0] | mask[..., -1]
    idx = np.argwhere(blocked)
    rng = np.random.default_rng(seed)
    idx = idx[rng.choice(len(idx), size=min(n_pick, len(idx)), replace=False)]
    st0 = jax.tree.map(lambda x: jnp.asarray(np.asarray(x)[idx[:, 0], idx[:, 1]]), est)
    ep0 = jax.tree.map(lambda x: jnp.asarray(np.asarray(x)[idx[:, 1]]), ep)

    def run(delay, state, p):
        obs = env.observe(state, p)
        _, valid = env.path_lanes(state.ego, p)
        side = jnp.where(valid[0], 0, valid.shape[0] - 1)

        def step(c, k):
            obs, s, t = c
            path = jnp.where(t == delay, side, env.keep_lane_action(s, p))
            a = jnp.stack([path, nn.greedy(nets.lk_logits(params, obs, path))])
            obs, s, _, _, _, info = env.step(k, s, a, p)
            r = info["reward"]
            out = (r.total, r.safety, r.efficiency, r.comfort, info["crashed"], r.lane_change)
            return (obs, s, t + 1), out

        keys = jax.random.split(jax.random.PRNGKey(0), HORIZON)
        return jax.lax.scan(step, (obs, state, 0), keys)[1]

    g = GAMMA ** np.arange(HORIZON)
    out, lc_ret = {}, {}
    print(f"{wd}: {blocked.mean():.3f} of the decisions are blocked; {len(idx)} probed")
    for delay in [-1, *delays]:
        tot, f, e, c, cr, lc = map(
            np.asarray, jax.jit(jax.vmap(lambda a, b, d=delay: run(d, a, b)))(st0, ep0)
        )
        out[delay] = (tot * g).sum(1)
        lc_ret[delay] = (lc * g).sum(1)
        name = "keep     " if delay < 0 else f"change@{delay:<2d}"
        print(
            f"{name}: return {out[delay].mean():.2f} "
            f"(F {(f * g).sum(1).mean():.2f}, E {(e * g).sum(1).mean():.2f}, "
            f"C {(c * g).sum(1).mean():.2f}), F < 0 in {(f < 0).mean():.2f} of the decisions, "
            f"collided {cr.any(1).mean():.2f}; lane-change reward {lc_ret[delay].mean():.2f}"
        )
    better = float((out[delays[0]] > out[-1]).mean())
    gain = float((out[delays[0]] - out[-1]).mean())
    best = np.max([out[d] for d in delays], axis=0)
    better_any = float((best > out[-1]).mean())
    print(f"change@{delays[0]} better in {better:.2f} of the states, mean gain {gain:.2f}")
    lc_better = float((lc_ret[delays[0]] > lc_ret[-1]).mean())
    print(f"by the lane-change network's own reward ({cfg.reward.split}): {lc_better:.2f}")
    if len(delays) > 1:
        print(f"the best of the delays {delays} is better in {better_any:.2f} of the states")
    return {"better": better, "gain": gain, "better_any_delay": better_any}


if __name__ == "__main__":
    main(sys.argv[1:])

"""The decisions before each of the learned planner's collisions in a stress variant.

    PYTHONPATH=. python tools/stress_trace.py WORKDIR [--variant=pedestrians] [--kind=pedestrian]
        [--scenes=200] [--decisions=40] [--seed=0] [--show=6] [--before=6] [--planner=learned]
        [--config.KEY=VALUE]

Draws the stage's scenes of ``--variant`` (``jaxplan.evaluation.stress.variant_scenes`` with
``PRNGKey(seed)``: the scenes ``eval.py --only=stress --seed=SEED`` and the suite's exam run),
rolls the learned planner (``--planner``: any of ``run.make_planners``) out over them, and
for the first ``--show`` scenes that end in a ``--kind`` collision prints, for the ``--before``
decisions up to it: the ego's speed, lateral offset and lane, its ``(path, speed)`` and the
rule-based planner's in the same state, whether the rule-based check
(``planners.candidate_scores``: every candidate followed over its horizon against
``predict_others``) finds the planner's choice colliding and when, how many
allowed candidates it finds collision-free, the nearest walker (station ahead of the ego's
centre, lateral offset, whether it occupies or claims a lane the ego is in), and what the
lane-keep input says of the front object (flag, bumper gap). ``--config.KEY=VALUE`` changes
the workdir's config as ``eval.py``'s overrides do (scenes, reward, masks: for example
``--config.env.walker_shield=true`` on a workdir trained before the shield).
"""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np
from _cli import one_workdir, opt

from jaxplan.evaluation import planners as pl
from jaxplan.evaluation import run as R
from jaxplan.evaluation import stress as st
from jaxplan.evaluation.rollout import rollout_batch
from jaxplan.sim import features
from jaxplan.sim.collision import COLLISION_KINDS, wrap_ds


def _scene_states(env, plan, state, params, key, n):
    """The states at every decision of one scene under ``plan`` (``rollout``'s keys)."""

    def one(st_, k):
        k_plan, k_step = jax.random.split(k)
        obs = env.observe(st_, params)
        action = plan(k_plan, obs, st_, params)
        nxt, _, _, _ = env.step_env(k_step, st_, action, params)
        return nxt, (st_, obs, action)

    _, out = jax.lax.scan(one, state, jax.random.split(key, n))
    return out


def _probe(env, state, obs, action, params):
    """Per decision: the rule-based view of the state and the learned choice (a dict)."""
    sc = pl.candidate_scores(env, state, params)
    rule = pl.rule_based_planner(env)(None, obs, state, params)
    ok = jnp.isfinite(sc["total"])
    i, j = action[0], action[1]
    peds, ego = state.peds, state.ego
    ds = jnp.where(peds.active, wrap_ds(peds.s - ego.s, params.ring_length), 1e3)
    near = jnp.argmin(jnp.where(ds > -5.0, ds, 1e3))
    claimed = features.claimed_lanes(peds, params, env.cfg.max_lanes, ego)[near]
    _, own = features.ego_lanes(ego, params, env.cfg.max_lanes)
    return {
        "rule": rule,
        "collides": sc["collides"][i, j],
        "t_hit": sc["t_collide"][i, j],
        "n_free": jnp.sum(ok & ~sc["collides"]),
        "ped_ds": ds[near],
        "ped_l": peds.l[near],
        "ped_in": jnp.any(claimed & own),
        "front": obs.lk[0],
        "front_gap": obs.lk[1] * features.GAP_SCALE,
        "lane": jnp.argmax(own),
    }


def main(argv: list[str]) -> None:
    wd = one_workdir([a for a in argv if not a.startswith("--config.")], __doc__)
    variant, kind = opt(argv, "variant", "pedestrians"), opt(argv, "kind", "pedestrian")
    n, dec = int(opt(argv, "scenes", 200)), int(opt(argv, "decisions", 40))
    seed, show, before = (
        int(opt(argv, "seed", 0)),
        int(opt(argv, "show", 6)),
        int(opt(argv, "before", 6)),
    )
    if kind not in COLLISION_KINDS[1:]:
        raise SystemExit(f"--kind={kind!r} is invalid: must be one of {list(COLLISION_KINDS[1:])}")
    over = dict(a[len("--config.") :].split("=", 1) for a in argv if a.startswith("--config."))
    cfg, _, _, nets, net_params = R.load_workdir(wd, over)
    env, p, k_scenes = st.variant_scenes(cfg, variant, jax.random.PRNGKey(seed), n)
    name = opt(argv, "planner", "learned")
    every = R.make_planners(env, nets, net_params)
    if name not in every:
        raise SystemExit(f"--planner={name!r} is invalid: must be one of {list(every)}")
    plan = every[name]
    keys = jax.vmap(jax.random.split)(jax.random.split(k_scenes, n))

    @jax.jit
    def all_scenes(keys, p):
        states = jax.vmap(env.reset_env)(keys[:, 0], p)
        return rollout_batch(env, plan, states, p, keys[:, 1], dec, record_fan=False)

    tr = all_scenes(keys, p)
    ck = np.asarray(tr.collision_kind)
    code = COLLISION_KINDS.index(kind)
    hits = np.where((ck == code).any(axis=1))[0]
    print(f"{variant}: {len(hits)} of {n} {name} scenes end in a {kind} collision")

    @jax.jit
    def trace_one(k, pb):
        state = env.reset_env(k[0], pb)
        states, obs, actions = _scene_states(env, plan, state, pb, k[1], dec)
        probe = jax.vmap(lambda s, o, a: _probe(env, s, o, a, pb))(states, obs, actions)
        return states.ego, actions, probe

    for b in hits[:show]:
        t = int(np.where(ck[b] == code)[0][0])
        pb = jax.tree.map(lambda x, b=b: x[b], p)
        ego, actions, probe = jax.tree.map(np.asarray, trace_one(keys[b], pb))
        fault = bool(np.asarray(tr.ego_at_fault)[b, t])
        print(
            f"scene {b}: {kind} collision in decision {t}, ego at fault {fault}; "
            f"lanes {int(pb.num_lanes)}, v_ref {float(pb.v_ref):.1f}, hard {float(pb.hard):.0f}"
        )
        print("   t     v      l lane  act  rule coll t_hit free  ped_ds  ped_l in  front gap")
        for k in range(max(0, t - before), t + 1):
            print(
                f"  {k:2d} {ego.v[k]:5.2f} {ego.l[k]:6.2f} {probe['lane'][k]:4d} "
                f" {actions[k][0]},{actions[k][1]}  {probe['rule'][k][0]},{probe['rule'][k][1]}"
                f" {int(probe['collides'][k]):4d} {probe['t_hit'][k]:5.1f} {probe['n_free'][k]:4d}"
                f" {probe['ped_ds'][k]:7.2f} {probe['ped_l'][k]:6.2f} {int(probe['ped_in'][k]):2d}"
                f" {probe['front'][k]:6.0f} {min(probe['front_gap'][k], 99.0):5.1f}"
            )


if __name__ == "__main__":
    main(sys.argv[1:])

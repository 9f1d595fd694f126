"""What the lane-change network decides in the probe scenes, beside what simulation says it should.

    PYTHONPATH=. python tools/branch_q.py runs/WORKDIR [--probe=stopped_car] [--steps=10]
        [--decisions=0,2,4,6,8] [--later=greedy|sample] [--small] [--trace] [--config.KEY=VALUE ...]
    PYTHONPATH=. python tools/branch_q.py runs/WORKDIR --scenario=curved|interaction
        [--decisions=...]

Runs the workdir's greedy planner through each variant of a probe scene
(:mod:`jaxplan.evaluation.probes`) and, at the listed decisions, prints the lane-change
policy ``pi(p | s)`` beside ``Q(s, p)``: each path candidate taken at that decision and the
policy after it (``--later``) for ``--steps`` decisions, the lane-change reward's return
bootstrapped from the critic (:func:`jaxplan.agents.branch_lib.branch_values`, the branch
estimator's targets). ``--scenario=curved`` does the same along the curved overtaking scene
(Table 2) and ``--scenario=interaction`` along the interaction scene (Table 3), each for its
three styles instead of the probe's variants. A network that keeps the lane
where ``Q`` says a change is better has a learning problem; one whose ``Q`` says keep has a
reward or horizon problem.
"""

from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np

from jaxplan.agents import branch as branch_lib
from jaxplan.agents import rollout as rollout_lib
from jaxplan.agents import state as state_lib
from jaxplan.evaluation import probes
from jaxplan.evaluation import scenarios as sc
from jaxplan.evaluation.run import load_workdir


def main(argv: list[str]) -> dict:
    opts = dict(
        a[2:].split("=", 1) if "=" in a else (a[2:], "") for a in argv if a.startswith("--")
    )
    wd = next(a for a in argv if not a.startswith("--"))
    probe = opts.get("probe", "stopped_car")
    steps = int(opts.get("steps", 10))
    at = [int(d) for d in opts.get("decisions", "0,2,4,6,8").split(",")]
    overrides = {k[len("config.") :]: v for k, v in opts.items() if k.startswith("config.")}
    cfg, env, base, nets, params = load_workdir(wd, overrides)
    if opts.get("scenario", "") == "curved":
        curved = [sc.curved_overtaking(env, base, style) for style in sc.STYLES]
        run_env = curved[0].env
        labels = [c.name for c in curved]
        scenes = [(c.state, c.params) for c in curved]
    elif opts.get("scenario", "") == "interaction":
        inter = [sc.interaction(env, base, style=style) for style in sc.STYLES]
        run_env = inter[0].env
        labels = [f"interaction, {style:8s}" for style in sc.STYLES]
        scenes = [(c.state, c.params) for c in inter]
    elif "scenario" in opts:
        raise SystemExit(
            f"--scenario={opts['scenario']!r} is invalid: must be 'curved' or 'interaction'"
        )
    else:
        run_env = probes.probe_env(env)
        var = probes.small_variants(probe) if "small" in opts else probes.variants(probe)
        scenes = [probes.build_scene(run_env, base, probe, v) for v in var]
        labels = [
            f"{vv.lanes} lanes, ego lane {vv.ego_lane}, v0 {vv.v0:4.1f}, {vv.style:8s}"
            for vv in var
        ]
    st = jax.tree.map(lambda *x: jnp.stack(x), *[s for s, _ in scenes])
    ep = jax.tree.map(lambda *x: jnp.stack(x), *[p for _, p in scenes])
    n = len(scenes)
    obs = jax.vmap(run_env.observe)(st, ep)
    z = jnp.zeros(n)
    carry = rollout_lib.RolloutCarry(st, obs, jax.random.PRNGKey(0), z, z, z)
    act = rollout_lib.behaviour(run_env, nets, params, "both", "greedy")
    reward_of = rollout_lib.phase_reward("lane_change")
    gamma = state_lib.head_gamma(cfg.train, "lc")

    @jax.jit
    def at_state(carry):
        q, _, _, traj, _ = branch_lib.branch_values(
            run_env,
            nets,
            params,
            carry,
            ep,
            steps,
            gamma,
            reward_of,
            later=opts.get("later", "greedy"),
        )
        pi = jax.nn.softmax(nets.lc_logits(params, carry.obs), -1)
        ego = carry.env_state.ego
        return q, pi, carry.obs.path_mask, ego.s, ego.l, ego.v, traj

    @jax.jit
    def advance(carry):
        return rollout_lib.collect(run_env, act, carry, ep, 1, reward_of)[0]

    out = {}
    t = 0
    for d in sorted(at):
        while t < d:
            carry = advance(carry)
            t += 1
        q, pi, mask, s, l, v, traj = jax.device_get(at_state(carry))
        q = np.where(mask, q, np.nan)
        best = np.nanargmax(q, -1)
        print(
            f"decision {d}: pi(greedy) agrees with argmax Q in {np.mean(pi.argmax(-1) == best):.2f}"
        )
        for i, label in enumerate(labels):
            print(
                f"  {label} s={s[i]:6.1f} l={l[i]:5.2f} v={v[i]:5.2f}  pi={np.round(pi[i], 3)}  "
                f"Q={np.round(q[i], 3)}"
            )
            if "trace" in opts:  # every copy's decisions: path, speed candidate, F, E, C, reward, v
                for p in range(q.shape[1]):
                    r = p * n + i
                    if not mask[i, p]:
                        continue
                    rows = [
                        f"{a[0]}{a[1]} F{f:+.2f} E{e:+.2f} C{c:+.2f} r{rw:+.2f} v{sp:4.1f}"
                        + (" X" if x else "")
                        for a, f, e, c, rw, sp, x in zip(
                            traj.action[:, r],
                            traj.info.safety[:, r],
                            traj.info.efficiency[:, r],
                            traj.info.comfort[:, r],
                            traj.reward[:, r, 0],
                            traj.info.speed[:, r],
                            traj.info.crashed[:, r],
                            strict=True,
                        )
                    ]
                    print(f"    path {p}: " + " | ".join(rows))
        out[d] = {"q": q.tolist(), "pi": pi.tolist()}
    return out


if __name__ == "__main__":
    main(sys.argv[1:])

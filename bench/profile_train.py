"""Where one training update's time goes: rollout vs loss/gradient vs optimiser, and its FLOPs.

Builds the trainer of one phase (default: the default config's ``lane_keep`` phase, B =
``train.num_envs`` scenarios x N_d = ``train.num_steps`` decisions per update), then jits and
times, each as the median of ``--repeats`` calls after a warm-up, in one process:

* ``rollout``: ``rollout.collect`` of N_d decisions with the sampling policy (the env steps and the
  actor forward passes that choose the actions);
* ``targets + loss + grad``: the critics on the rollout (N-step returns) and the gradient of
  the actor and critic losses;
* ``optimiser``: clipping and Adam on the trained networks' gradients;
* ``update``: one whole update as the trainer runs it (all of the above, fused);
* ``chunk / updates_per_chunk``: the host loop's jitted chunk, per update.

FLOPs of each piece are counted on its jaxpr (:func:`jaxpr_flops`: matmuls exactly, one per
output element for every other op, ``lax.scan`` bodies times their length), beside what XLA's
``cost_analysis()`` reports (which counts a loop body once). The peak is measured with a
``--matmul`` x ``--matmul`` float32 matmul on the same devices. The roofline estimate of a piece
is ``FLOPs / peak``; the ratio ``x`` of the measured time to it says how far from compute-bound
it runs.

Usage: ``python bench/profile_train.py [--config=NAME] [--config.KEY=VALUE ...] [--phase=P]
[--repeats=5] [--matmul=2048] [--devices=N] [--json]``
"""

from __future__ import annotations

import json
import os
import statistics
import sys
import time


def _timeit(fn, *args, repeats: int) -> float:
    """Median wall time of ``fn(*args)`` [s] after one warm-up call."""
    import jax

    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def _xla_flops(jitted, *args) -> float:
    """FLOPs XLA's cost analysis counts in the compiled program. It counts a loop's body once
    (not times its trip count), so for a program with ``lax.scan`` it is a lower bound."""
    cost = jitted.lower(*args).compile().cost_analysis()
    if isinstance(cost, list | tuple):
        cost = cost[0] if cost else {}
    return float((cost or {}).get("flops", 0.0))


def jaxpr_flops(fn, *args) -> tuple[float, float]:
    """``(matmul FLOPs, all FLOPs)`` of ``fn(*args)`` counted on its jaxpr, loops included.

    ``dot_general`` counts ``2 x`` (output size) x (contracted size); every other primitive one
    FLOP per output element (comparisons, selects and gathers included: an upper bound on the
    arithmetic). ``scan`` multiplies its body by its length, ``cond`` takes its costliest branch,
    ``while`` counts its body once (none in the training update), ``shard_map`` its
    per-device body times the devices.
    """
    import math

    import jax

    def size(aval) -> int:
        return math.prod(getattr(aval, "shape", ()) or (1,))

    def count(jaxpr) -> tuple[float, float]:
        mm = tot = 0.0
        for eqn in jaxpr.eqns:
            name, p = eqn.primitive.name, eqn.params
            subs = [v for v in p.values() if hasattr(v, "jaxpr") or hasattr(v, "eqns")]
            if name == "dot_general":
                (lc, _), _ = p["dimension_numbers"]
                k = math.prod(eqn.invars[0].aval.shape[d] for d in lc)
                f = 2.0 * size(eqn.outvars[0].aval) * k
                mm, tot = mm + f, tot + f
            elif name == "scan":
                a, b = count(p["jaxpr"].jaxpr)
                mm, tot = mm + p["length"] * a, tot + p["length"] * b
            elif name == "cond":
                a, b = max(count(br.jaxpr) for br in p["branches"])
                mm, tot = mm + a, tot + b
            elif subs:  # pjit, custom_jvp/vjp, shard_map (its body is per device), while
                times = p["mesh"].size if name == "shard_map" else 1
                for v in subs:
                    a, b = count(getattr(v, "jaxpr", v))
                    mm, tot = mm + times * a, tot + times * b
            else:
                tot += sum(size(v.aval) for v in eqn.outvars)
        return mm, tot

    return count(jax.make_jaxpr(fn)(*args).jaxpr)


def peak_flops(n: int, repeats: int) -> float:
    """FLOP/s of an ``n x n`` float32 matmul on the default device (both cores on CPU)."""
    import jax
    import jax.numpy as jnp

    a = jax.random.normal(jax.random.key(0), (n, n), jnp.float32)
    b = jax.random.normal(jax.random.key(1), (n, n), jnp.float32)
    mm = jax.jit(jnp.matmul)
    return 2.0 * n**3 / _timeit(mm, a, b, repeats=repeats)


def main(argv: list[str]) -> int:
    opts = {a.split("=", 1)[0]: a.split("=", 1)[1] for a in argv if "=" in a}
    phase = opts.get("--phase", "lane_keep")
    repeats = int(opts.get("--repeats", 5))
    n_mm = int(opts.get("--matmul", 2048))
    devices = int(opts.get("--devices", 1))
    only_json = "--json" in argv
    ours = ("--phase", "--repeats", "--matmul", "--devices")
    argv = [a for a in argv if a.split("=", 1)[0] not in ours and a != "--json"]
    os.environ["XLA_FLAGS"] = " ".join(
        [
            f
            for f in os.environ.get("XLA_FLAGS", "").split()
            if not f.startswith("--xla_force_host_platform_device_count")
        ]
        + [f"--xla_force_host_platform_device_count={devices}"]
    )
    import jax
    import optax

    from jaxplan import config as cfglib
    from jaxplan import runtime
    from jaxplan.agents import networks as agent_nets
    from jaxplan.agents import rollout as rollout_lib
    from jaxplan.agents import state as state_lib
    from jaxplan.agents import trainer as trainer_lib

    say = (lambda *a, **k: None) if only_json else print
    cfg, _, _ = cfglib.parse_args(argv)
    mesh = runtime.make_mesh() if len(jax.devices()) > 1 else None
    tr = trainer_lib.make_train(cfg, phase, mesh)
    tc = cfg.train
    runner = state_lib.shard_runner(jax.jit(tr.init)(jax.random.PRNGKey(0)), mesh)
    env, nets = tr.env, tr.networks
    reward_of = rollout_lib.phase_reward(phase)
    n_steps = tc.num_steps

    def rollout(r):
        act = rollout_lib.behaviour(env, nets, r.params, phase, "sample")
        return rollout_lib.collect(env, act, r.carry, r.env_params, n_steps, reward_of, mesh)

    rollout_j = jax.jit(rollout)
    carry, traj = rollout_j(runner)

    from jaxplan.agents import losses
    from jaxplan.agents import networks as netmod
    from jaxplan.agents.returns import n_step_returns

    heads = tr.heads

    def loss_grad(params, traj, last_obs):  # the trainer's A2C loss (make_train's loss_fn)
        def loss(train_params):
            full = dict(params, **train_params)
            total = 0.0
            for h in heads:
                i = agent_nets.HEADS.index(h)
                v = nets.value(full, traj.obs, h)
                boot = jax.lax.stop_gradient(nets.value(full, traj.final_obs, h))
                last = jax.lax.stop_gradient(nets.value(full, last_obs, h))
                ret = n_step_returns(
                    traj.reward[..., i],
                    boot,
                    traj.term,
                    traj.trunc,
                    last,
                    state_lib.head_gamma(tc, h),
                )
                adv = jax.lax.stop_gradient(ret - v)
                logits = nets.logits(full, traj.obs, h, path=traj.action[..., 0])
                logp = netmod.log_prob(logits, traj.action[..., i])
                pl, _ = losses.policy_loss(
                    logp,
                    traj.logp[..., i],
                    adv,
                    netmod.entropy(logits),
                    algo="a2c",
                    clip_eps=tc.clip_eps,
                    entropy_coef=tc.entropy_coef,
                )
                total = total + pl + losses.value_loss(v, jax.lax.stop_gradient(ret))
            return total

        trained = {k: params[k] for k in runner.states}
        return jax.grad(loss)(trained)

    loss_j = jax.jit(loss_grad)
    params = runner.params
    grads = loss_j(params, traj, carry.obs)

    def opt_step(states, grads):
        return {k: s.apply_gradients(grads=grads[k]) for k, s in states.items()}

    opt_j = jax.jit(opt_step)
    chunk_j = jax.jit(tr.update_chunk)

    # One update alone: the chunk of a trainer with updates_per_chunk = 1 (the same update).
    cfg1 = cfglib.parse_args(argv + ["--config.train.updates_per_chunk=1"])[0]
    tr1 = trainer_lib.make_train(cfg1, phase, mesh)
    update_j = jax.jit(tr1.update_chunk)

    per_chunk = tr.chunk_env_steps // (tc.num_envs * n_steps)  # updates in one chunk
    rows = []
    for name, fn, args, scale in (
        ("rollout", rollout_j, (runner,), 1),
        ("targets + loss + grad", loss_j, (params, traj, carry.obs), 1),
        ("optimiser", opt_j, (runner.states, grads), 1),
        ("update", update_j, (runner,), 1),
        (f"chunk / {per_chunk}", chunk_j, (runner,), 1 / per_chunk),
    ):
        t = _timeit(fn, *args, repeats=repeats) * scale
        mm, tot = jaxpr_flops(fn, *args)
        rows.append(
            {
                "part": name,
                "s": t,
                "matmul_flops": mm * scale,
                "flops": tot * scale,
                "xla_flops": _xla_flops(fn, *args) * scale,
            }
        )
    peak = peak_flops(n_mm, repeats)
    decisions = tc.num_envs * n_steps
    out = {
        "devices": len(jax.devices()),
        "phase": phase,
        "decisions_per_update": decisions,
        "peak_flops_per_s": peak,
        "parts": rows,
        "optax": optax.__version__,
    }
    say(
        f"jax {jax.__version__}, {len(jax.devices())} device(s), phase {phase}, "
        f"B={tc.num_envs} x N_d={n_steps} = {decisions} decisions per update"
    )
    say(f"peak (float32 matmul {n_mm}^3): {peak / 1e9:.1f} GFLOP/s")
    say(
        f"{'part':<26}{'ms/update':>10}{'GFLOP mm':>9}{'GFLOP all':>10}{'GFLOP/s':>8}"
        f"{'roofline ms':>12}{'x':>7}{'XLA GFLOP':>10}"
    )
    for r in rows:
        roof = r["flops"] / peak
        say(
            f"{r['part']:<26}{1e3 * r['s']:>10.2f}{r['matmul_flops'] / 1e9:>9.3f}"
            f"{r['flops'] / 1e9:>10.3f}{r['flops'] / r['s'] / 1e9:>8.2f}{1e3 * roof:>12.3f}"
            f"{(r['s'] / roof if roof else float('inf')):>7.0f}{r['xla_flops'] / 1e9:>10.3f}"
        )
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

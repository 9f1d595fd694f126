"""What one chunk of eval.py's random scenes costs, per planner, and on how many devices.

    PYTHONPATH=. python bench/planner_cost.py [--planners=rule-based,learned,IDM+MOBIL]
        [--batch=1000] [--decisions=100] [--repeats=2] [--devices=N] [--cache] [--json]

For each planner: the jitted program of ``eval.py``'s random scenes
(``Programs.scene_metrics``: ``--batch`` scenes from ``reset_env``, ``--decisions`` decisions,
the scene metrics), timed as the median of ``--repeats`` chunks after the first (which
compiles; split into ``trace_s``, ``lower_s``, ``compile_s`` and its run), and the batched
decision alone (``Programs.decide_batch``: observation and planner, no step) on ``--batch``
reset scenes. Untrained networks of the default config stand in for the
learned planner (its cost does not depend on the weights). With ``--devices=N`` (N >= 2) the
process runs on N host devices and the batch is sharded over them as ``eval.py`` shards it
(``Programs.shard``); the default is one. Run the same command with ``PYTHONPATH`` on another
checkout to compare two versions side by side (BENCHMARKS.md). ``--cache`` turns on the
persistent compilation cache as ``eval.py`` does (``jaxplan.runtime``), so that ``compile_s`` is
what a warm ``eval.py`` pays: tracing and lowering are paid on every run.
"""

from __future__ import annotations

import json
import os
import pathlib
import statistics
import sys
import time

# The command-line helpers the diagnostic tools share (tools/_cli.py), not a copy of them.
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent.parent / "tools"))
from _cli import opt  # noqa: E402


def main(argv: list[str]) -> dict:
    planners = opt(argv, "planners", "rule-based,learned,IDM+MOBIL").split(",")
    batch = int(opt(argv, "batch", "1000"))
    decisions = int(opt(argv, "decisions", "100"))
    repeats = int(opt(argv, "repeats", "2"))
    devices = int(opt(argv, "devices", "1"))
    if batch < 1 or decisions < 1 or repeats < 1 or devices < 1:
        raise SystemExit("--batch, --decisions, --repeats and --devices must be >= 1")
    os.environ["XLA_FLAGS"] = " ".join(
        [f for f in os.environ.get("XLA_FLAGS", "").split() if "device_count" not in f]
        + [f"--xla_force_host_platform_device_count={devices}"]
    )
    import jax
    import jax.numpy as jnp

    if "--cache" in argv:
        from jaxplan import runtime

        runtime.use_compilation_cache()
    from jaxplan import config as cfglib
    from jaxplan.agents.networks import Networks
    from jaxplan.evaluation import run
    from jaxplan.sim.distribution import env_from_config

    cfg = cfglib.validate(cfglib.load())
    env, base = env_from_config(cfg)
    nets = Networks(env, cfg.train.hidden)
    prog = run.Programs(nets, nets.init(jax.random.PRNGKey(0)))
    # A checkout from before Programs.shard (2026-12-17) runs unsharded, on one device only.
    shard = getattr(prog, "shard", None)
    if shard is None and devices > 1:
        raise SystemExit("this checkout's Programs cannot shard: run it with --devices=1")
    shard = shard or (lambda tree, b: tree)
    base = run.random_scene_params(base)
    lam = jnp.full((batch,), base.lambda_e), jnp.full((batch,), base.lambda_c)
    params = shard(run.with_styles(base, *lam), batch)
    states = jax.jit(jax.vmap(env.reset_env))(
        shard(jax.random.split(jax.random.PRNGKey(1), batch), batch), params
    )

    def timed(f, *args):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*args))
        return time.perf_counter() - t0

    out = {"batch": batch, "decisions": decisions, "devices": len(jax.devices()), "planners": {}}
    for name in planners:
        f = prog.scene_metrics(env, name, decisions)
        keys = [
            shard(jax.random.split(jax.random.fold_in(jax.random.PRNGKey(0), c), batch), batch)
            for c in range(repeats + 1)
        ]
        t0 = time.perf_counter()
        traced = f.trace(keys[0], params)
        t1 = time.perf_counter()
        lowered = traced.lower()
        t2 = time.perf_counter()
        compiled = lowered.compile()
        t3 = time.perf_counter()
        bound = (f.first,) if hasattr(f, "first") else ()  # the learned one's network weights
        first = (t3 - t0) + timed(compiled, *bound, keys[0], params)
        chunk = statistics.median(timed(f, k, params) for k in keys[1:])
        dec = prog.decide_batch(env, name)
        timed(dec, states, params)
        decide = statistics.median(timed(dec, states, params) for _ in range(5))
        out["planners"][name] = {
            "first_chunk_s": round(first, 2),
            "trace_s": round(t1 - t0, 2),
            "lower_s": round(t2 - t1, 2),
            "compile_s": round(t3 - t2, 2),
            "chunk_s": round(chunk, 3),
            "us_per_scene_decision": round(1e6 * chunk / (batch * decisions), 2),
            "decide_batch_ms": round(1e3 * decide, 2),
        }
        if "--json" not in argv:
            print(name, out["planners"][name], flush=True)
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main(sys.argv[1:])

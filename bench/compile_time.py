"""Compile time of the batched environment step, cold and warm persistent cache.

Jits one decision of B scenarios (``jax.vmap(TrafficEnv.step)`` or ``TrafficEnv.step_batch``)
in a fresh process with the compilation cache of :mod:`jaxplan.runtime` in ``--cache_dir`` and
prints one JSON line: seconds to trace + lower, to compile (a cache hit when warm), and whether
the directory held entries before. Run it twice with the same ``--cache_dir`` for cold then
warm (``--cache_dir=off``: no cache).

Usage: ``python bench/compile_time.py [--batch=4096] [--step=batch|vmap] [--cache_dir=DIR]``
"""

from __future__ import annotations

import argparse
import json
import os
import time


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--step", choices=("batch", "vmap"), default="batch")
    ap.add_argument("--cache_dir", default=None, help="default: jaxplan.runtime.cache_dir()")
    args = ap.parse_args(argv)
    t_start = time.perf_counter()
    import jax
    import jax.numpy as jnp

    from jaxplan import runtime
    from jaxplan.sim.env import TrafficEnv

    if args.cache_dir is not None:
        os.environ[runtime.CACHE_VAR] = args.cache_dir
    path = runtime.use_compilation_cache()
    had = bool(path) and os.path.isdir(path) and bool(os.listdir(path))
    env = TrafficEnv()
    params = jax.tree.map(jnp.asarray, env.default_params())
    keys = jax.random.split(jax.random.key(0), args.batch)
    state = jax.jit(jax.vmap(env.reset_env, in_axes=(0, None)))(keys, params)
    action = jnp.zeros((args.batch, 2), jnp.int32)
    if args.step == "vmap":
        fn = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
    else:
        fn = jax.jit(env.step_batch)
    t0 = time.perf_counter()
    lowered = fn.lower(keys, state, action, params)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    jax.block_until_ready(compiled(keys, state, action, params))
    out = {
        "step": args.step,
        "batch": args.batch,
        "cache_dir": path,
        "cache_had_entries": had,
        "trace_lower_s": round(t1 - t0, 2),
        "compile_s": round(t2 - t1, 2),
        "process_s": round(time.perf_counter() - t_start, 2),
    }
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()

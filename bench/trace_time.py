"""Tracing cost of the environment: seconds to trace (``jax.make_jaxpr``) and equation counts.

Tracing is paid by every new program, cache or no cache: the persistent compilation cache
(``jaxplan.runtime``) skips XLA's compile, never Python's trace. In the test suite and in
``eval.py`` most programs are small and new, so tracing is most of their time.

Traces, in one process, each ``--repeats`` times as a new function (the median is printed; the
first trace also fills the caches of the jitted helpers inside, so it is reported apart):

* ``step``: ``TrafficEnv.step`` of one scene;
* ``vmap_step``: ``jax.vmap(step)`` over ``--batch`` scenes (what the evaluation's and the gym
  wrapper's programs trace);
* ``vmap_reset``: ``jax.vmap(reset)``;
* ``step_batch``: ``TrafficEnv.step_batch`` over the batch (what training and
  ``bench/env_throughput.py`` trace), with the size of its lowered program
  (``step_batch_hlo_chars``, the StableHLO text of ``jax.jit(...).lower``).

The environment is the default config's (``configs/default.py``). One JSON line per run.

Usage: ``python bench/trace_time.py [--batch=64] [--repeats=3]``
"""

from __future__ import annotations

import argparse
import functools
import json
import statistics
import time


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    if args.batch < 1 or args.repeats < 1:
        ap.error(f"--batch={args.batch} and --repeats={args.repeats} must be >= 1")
    import jax
    import jax.numpy as jnp

    from jaxplan import config as cfglib
    from jaxplan.sim.distribution import env_from_config

    env, params = env_from_config(cfglib.parse_args([])[0])
    key = jax.random.PRNGKey(0)
    _, state = env.reset(key, params)
    action = jnp.array([1, 1], jnp.int32)
    b = args.batch
    batch = lambda x: jnp.broadcast_to(x, (b,) + jnp.shape(x))  # noqa: E731
    keys, p_b = jax.random.split(key, b), jax.tree.map(batch, params)
    s_b, a_b = jax.tree.map(batch, state), jnp.ones((b, 2), jnp.int32)
    cases = {
        "step": (env.step, (key, state, action, params)),
        "vmap_step": (jax.vmap(env.step), (keys, s_b, a_b, p_b)),
        "vmap_reset": (jax.vmap(env.reset), (keys, p_b)),
        "step_batch": (functools.partial(env.step_batch, params_axis=0), (keys, s_b, a_b, p_b)),
    }
    out: dict = {"batch": b, "backend": jax.default_backend()}
    for name, (fn, fargs) in cases.items():
        times = []
        for _ in range(1 + args.repeats):
            t0 = time.perf_counter()
            # A new function object each time: make_jaxpr caches traces per function.
            jaxpr = jax.make_jaxpr(lambda *a, fn=fn: fn(*a))(*fargs)
            times.append(time.perf_counter() - t0)
        out[f"{name}_first_s"] = round(times[0], 3)
        out[f"{name}_s"] = round(statistics.median(times[1:]), 3)
        out[f"{name}_eqns"] = len(jaxpr.jaxpr.eqns)
    lowered = jax.jit(cases["step_batch"][0]).lower(*cases["step_batch"][1])
    out["step_batch_hlo_chars"] = len(lowered.as_text())
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()

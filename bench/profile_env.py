"""Per-part cost of one batched environment decision: what bounds ``TrafficEnv.step``.

Each part is ``jax.jit(jax.vmap(part))`` at batch B (default 4096) on states taken from a random
rollout (so that lane changes, parked cars and pedestrians are present), timed as the median of
``--repeats`` calls after a warm-up. The table gives, per part, the time of one call [ms], how
many times one decision calls it, and that total as a share of the full ``step`` (the parts
overlap: ``step_env`` contains ``traffic_step`` and the collision checks, ``step`` contains
everything, so the shares do not add up to 100 %). A ``scan`` row times 20 steps inside one
``lax.scan`` (as in ``bench/env_throughput.py`` and training), per step.

Usage: ``python bench/profile_env.py [--batch=4096] [--repeats=7] [--devices=N]``
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=4096, help="scenarios per call")
    ap.add_argument("--repeats", type=int, default=7, help="timed calls per part")
    ap.add_argument(
        "--devices",
        type=int,
        default=0,
        help="force N host (CPU) devices via XLA_FLAGS (0: leave as is)",
    )
    return ap.parse_args(argv)


def timeit(fn, *args, repeats: int = 7) -> float:
    """Median wall time of ``fn(*args)`` [ms] after one warm-up call."""
    import jax

    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def parts(env, batch: int, key):
    """``[(name, jitted fn, args, calls per decision)]`` of the environment's pieces."""
    import jax
    import jax.numpy as jnp

    from jaxplan.planning.candidates import couple
    from jaxplan.sim import features, reward
    from jaxplan.sim.collision import ego_collision, off_road
    from jaxplan.sim.traffic import pedestrians_step, traffic_step

    cfg = env.cfg
    params = jax.tree.map(jnp.asarray, env.default_params()).replace(
        parked_prob=jnp.float32(0.1), ped_prob=jnp.float32(0.5)
    )
    k_reset, k_roll, k_act, k_step = jax.random.split(key, 4)
    v = lambda f: jax.jit(jax.vmap(f, in_axes=(0, 0, 0, None)))  # noqa: E731
    step = v(env.step)
    _, state = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(
        jax.random.split(k_reset, batch), params
    )

    def act(k):
        kp, ks = jax.random.split(k)
        return jnp.stack(
            [
                jax.random.randint(kp, (batch,), 0, cfg.spec.num_path),
                jax.random.randint(ks, (batch,), 0, cfg.spec.num_speed_total),
            ],
            axis=-1,
        )

    for k in jax.random.split(k_roll, 30):  # a mixed scene: some lane changes under way
        ka, ks = jax.random.split(k)
        _, state, *_ = step(jax.random.split(ks, batch), state, act(ka), params)
    action = act(k_act)
    keys = jax.random.split(k_step, batch)
    dt = cfg.decision_steps * cfg.spec.dt

    def traffic(k, s, a, p):
        return traffic_step(k, s.others, s.ego, p, dt, s.peds)

    def collision(k, s, a, p):
        hit, _, _ = ego_collision(s.ego, s.others, s.peds, p)
        out = off_road(s.ego.l, s.ego.yaw, p.ego_length, p.ego_half_width, p)
        return hit | out

    def trajectory(k, s, a, p):
        e = s.ego
        l_end = env.path_ends(e, p)[a[0]]
        plans = jax.tree.map(lambda x: x[a[1]], env.speed_plans(e, p))
        return couple(
            e.s,
            e.l,
            e.v,
            e.yaw,
            l_end,
            plans.span,
            cfg.spec,
            p.min_path_length,
            v_end=plans.v_end,
            t_stop=plans.t_stop,
            road_kappa=env.road_kappa(p),
        )

    def rew(k, s, a, p):
        sur = features.surroundings(s.ego, s.others, s.peds, p, cfg.max_lanes)
        _, own = features.ego_lanes(s.ego, p, cfg.max_lanes)
        fr = features.front_rear(sur, own, p.ego_length)
        return reward.safety(fr, s.ego.v, p)

    def scan20(keys, state, action, params):
        def body(st, k):
            _, st, r, *_ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(k, st, action, params)
            return st, r

        ks = jax.vmap(lambda kk: jax.random.split(kk, 20), out_axes=1)(keys)
        return jax.lax.scan(body, state, ks)

    def scan20_batch(keys, state, action, params):
        def body(st, k):
            _, st, r, *_ = env.step_batch(k, st, action, params)
            return st, r

        ks = jax.vmap(lambda kk: jax.random.split(kk, 20), out_axes=1)(keys)
        return jax.lax.scan(body, state, ks)

    def masks(k, s, a, p):
        return env.action_masks(s.ego, p)

    def crossing(k, s, a, p):
        from jaxplan.sim.traffic import crossing_clear

        return crossing_clear(s.peds, s.others, s.ego, p)

    per = cfg.decision_steps // cfg.traffic_substeps
    rows = [
        ("step (auto-reset)", step, 1),
        ("step, 20 in a scan", jax.jit(scan20), 1 / 20),
        ("step_batch", jax.jit(env.step_batch), 1),
        ("step_batch, 20 in a scan", jax.jit(scan20_batch), 1 / 20),
        ("step_env", v(env.step_env), 1),
        ("reset_env", v(lambda k, s, a, p: env.reset_env(k, p)), 1),
        ("observe", v(lambda k, s, a, p: env.observe(s, p)), 2),
        ("traffic_step", v(traffic), cfg.traffic_substeps),
        ("ego_collision + off_road", v(collision), cfg.decision_steps),
        (
            "pedestrians_step",
            v(lambda k, s, a, p: pedestrians_step(s.peds, dt)),
            cfg.traffic_substeps * per,
        ),
        ("couple (one trajectory)", v(trajectory), 1),
        ("action_masks", v(masks), 1),
        ("crossing_clear", v(crossing), cfg.traffic_substeps),
        ("reward safety (features)", v(rew), 1),
    ]
    return [(name, fn, (keys, state, action, params), calls) for name, fn, calls in rows]


def main(argv=None):
    args = parse_args(argv)
    if args.devices:
        if "jax" in sys.modules:
            raise RuntimeError("--devices must be applied before JAX is imported")
        flags = [
            f
            for f in os.environ.get("XLA_FLAGS", "").split()
            if not f.startswith("--xla_force_host_platform_device_count")
        ]
        os.environ["XLA_FLAGS"] = " ".join(
            flags + [f"--xla_force_host_platform_device_count={args.devices}"]
        )
    import jax

    from jaxplan.sim.env import TrafficEnv

    env = TrafficEnv()
    print(
        f"jax {jax.__version__}, {jax.default_backend()}, B = {args.batch}, "
        f"median of {args.repeats}; load average {os.getloadavg()[0]:.2f}"
    )
    table = []
    for name, fn, fargs, calls in parts(env, args.batch, jax.random.key(0)):
        ms = timeit(fn, *fargs, repeats=args.repeats)
        if ", 20 in a scan" in name:
            ms /= 20
        table.append((name, ms, calls))
    step_ms = table[0][1]
    print(f"{'part':<28} {'ms/call':>8} {'calls':>6} {'ms/step':>8} {'share':>6}")
    for name, ms, calls in table:
        c = 1 if ", 20 in a scan" in name else calls
        tot = ms * c
        print(f"{name:<28} {ms:>8.3f} {c:>6g} {tot:>8.3f} {100 * tot / step_ms:>5.0f}%")
    print(
        f"step: {args.batch / step_ms * 1e3:.3g} env steps/s alone, "
        f"{args.batch / table[1][1] * 1e3:.3g} in a scan; step_batch "
        f"{args.batch / table[3][1] * 1e3:.3g} in a scan"
    )


if __name__ == "__main__":
    main()

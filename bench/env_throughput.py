"""Throughput of the batched traffic environment (random actions, auto-reset included).

For each batch size B one jitted ``lax.scan`` steps B independent scenarios for ``--steps``
decisions (default 100), drawing the random actions inside the scan. The first call compiles
and warms up; the figure is the median wall time of ``--repeats`` (3) further calls.

Reported per batch:

* ``env_steps_per_s``: scenario-decisions per wall second, ``B x steps / time``; one step is one
  decision of ``T_d = 0.5 s`` (5 planning periods of IDM + MOBIL + collision checks);
* ``vehicle_seconds_per_s``: simulated seconds of traffic per wall second times the number of
  simulated vehicles including the ego, ``env_steps_per_s x T_d x (num_active + 1)`` (13 with the
  default 12 others; pedestrians are inactive by default and not counted).

The step is ``TrafficEnv.step_batch`` (the reset drawn only for the scenes that ended, ``K`` at
a time: ``--refill``, a fraction of the batch or an int, default 1/16;
``--step=vmap``: ``jax.vmap(TrafficEnv.step)``, a full reset every step, as before issue 10).

Devices: by default ``jaxplan.runtime.use_host_devices()`` asks for 2 host devices on a
CPU-only machine (``JAXPLAN_HOST_DEVICES=1`` or an ``XLA_FLAGS`` with
``--xla_force_host_platform_device_count`` overrides it; ``--devices=N`` sets N). With several
devices the batch is sharded over ``jax.devices()`` with
``NamedSharding(Mesh(devices, ("batch",)), PartitionSpec("batch"))`` on the states and keys, the
params replicated, and ``step_batch`` runs per device under ``jax.shard_map``; a batch that does
not divide evenly runs on one device.

If ``highway_env`` is importable (the optional ``bench`` extra), ``highway-fast-v0`` is timed for
about 200 random-action steps in the same run and both figures and their ratio are printed
(one highway-env step is one policy step of ``1 / policy_frequency`` seconds); otherwise a line
says it was skipped.

The last line printed is one JSON object for B = 4096 (or the largest batch run if 4096 was not
requested) with keys ``batch``, ``env_steps_per_s``, ``vehicle_seconds_per_s``, ``devices``,
``step``, ``lane_change_check``, ``walker_shield``, ``refill``; ``--json`` prints only that
line.

``--lane_change_check`` turns on the observation's lane-change gap check (``configs/default.py``
and ``EnvConfig()`` have it on; this benchmark steps it off unless asked), ``--walker_shield``
the masks' walker shield (the same).

Usage: ``python bench/env_throughput.py [--batches=1,256,4096,16384] [--devices=N]
[--step=batch|vmap] [--refill=K] [--lane_change_check] [--walker_shield] [--json]``
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import sys
import time


def parse_args(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batches", default="1,256,4096,16384", help="comma-separated batch sizes")
    ap.add_argument("--steps", type=int, default=100, help="decisions per timed scan")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs after the warm-up")
    ap.add_argument(
        "--devices",
        type=int,
        default=0,
        help="N host (CPU) devices via XLA_FLAGS (0: jaxplan.runtime.use_host_devices(), which "
        "asks for 2 unless XLA_FLAGS or JAXPLAN_HOST_DEVICES say otherwise)",
    )
    ap.add_argument(
        "--step",
        choices=("batch", "vmap"),
        default="batch",
        help="batch: TrafficEnv.step_batch (reset only the scenes that ended); "
        "vmap: jax.vmap(TrafficEnv.step) (a full reset every step)",
    )
    ap.add_argument(
        "--lane_change_check",
        action="store_true",
        help="the observation's lane-change gap check on (EnvConfig.lane_change_check, as in "
        "configs/default.py; off here unless this flag asks for it)",
    )
    ap.add_argument(
        "--walker_shield",
        action="store_true",
        help="the masks' walker shield on (EnvConfig.walker_shield, as in configs/default.py; "
        "off here unless this flag asks for it)",
    )
    ap.add_argument(
        "--refill",
        default="0.0625",
        help="step_batch's K: scenes reset per round, a fraction of B (< 1) or an int (>= 1)",
    )
    ap.add_argument("--highway_steps", type=int, default=200, help="highway-fast-v0 steps")
    ap.add_argument("--json", action="store_true", help="print only the final JSON line")
    args = ap.parse_args(argv)
    args.batches = [int(b) for b in args.batches.split(",") if b.strip()]
    try:
        r = float(args.refill)
    except ValueError:
        r = -1.0
    if not (0 < r < 1 or (r >= 1 and r == int(r))):
        ap.error(f"--refill={args.refill!r} is invalid: a fraction in (0, 1) or an int >= 1")
    args.refill = r if r < 1 else int(r)
    if not args.batches or min(args.batches) < 1:
        ap.error(f"--batches={args.batches!r} is invalid: positive integers, comma-separated")
    return args


def set_host_devices(n: int) -> None:
    """Must run before ``import jax``."""
    if "jax" in sys.modules:
        raise RuntimeError("--devices must be applied before JAX is imported")
    flags = [
        f
        for f in os.environ.get("XLA_FLAGS", "").split()
        if not f.startswith("--xla_force_host_platform_device_count")
    ]
    flags.append(f"--xla_force_host_platform_device_count={n}")
    os.environ["XLA_FLAGS"] = " ".join(flags)


def bench_jaxplan(
    batch: int,
    steps: int,
    repeats: int,
    mode: str = "batch",
    lane_change_check: bool = False,
    refill: int | float = 1 / 16,
    walker_shield: bool = False,
) -> dict:
    import jax
    import jax.numpy as jnp
    import numpy as np
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    from jaxplan.planning.candidates import CandidateSpec
    from jaxplan.sim.env import EnvConfig, TrafficEnv

    env = TrafficEnv(
        EnvConfig(
            spec=CandidateSpec(),
            lane_change_check=lane_change_check,
            walker_shield=walker_shield,
        )
    )
    num_path, num_speed = env.num_actions
    params = jax.tree.map(jnp.asarray, env.default_params())
    devices = jax.devices()
    if batch % len(devices):
        devices = devices[:1]
    mesh = Mesh(np.array(devices), ("batch",))
    sharded = NamedSharding(mesh, PartitionSpec("batch"))
    replicated = NamedSharding(mesh, PartitionSpec())

    if mode == "vmap":
        step = jax.vmap(env.step, in_axes=(0, 0, 0, None))
    else:  # each device resets its own ended scenes (shard_map over the batch)
        spec = PartitionSpec("batch")
        step = jax.shard_map(
            functools.partial(env.step_batch, refill=refill),
            mesh=mesh,
            in_specs=(spec, spec, spec, PartitionSpec()),
            out_specs=spec,
            check_vma=False,
        )

    @jax.jit
    def run(keys, state, params):
        def body(carry, _):
            keys, state, ret = carry
            k = jax.vmap(lambda key: jax.random.split(key, 4))(keys)
            keys, k_path, k_speed, k_step = k[:, 0], k[:, 1], k[:, 2], k[:, 3]
            action = jnp.stack(
                [
                    jax.vmap(lambda key: jax.random.randint(key, (), 0, num_path))(k_path),
                    jax.vmap(lambda key: jax.random.randint(key, (), 0, num_speed))(k_speed),
                ],
                axis=-1,
            )
            _, state, rew, _, _, _ = step(k_step, state, action, params)
            return (keys, state, ret + rew), None

        ret = jnp.zeros(keys.shape, jnp.float32)
        (keys, state, ret), _ = jax.lax.scan(body, (keys, state, ret), None, length=steps)
        return state, ret

    reset = jax.jit(jax.vmap(env.reset_env, in_axes=(0, None)), out_shardings=sharded)
    keys = jax.device_put(jax.random.split(jax.random.key(0), batch), sharded)
    params = jax.device_put(params, replicated)
    state = reset(jax.device_put(jax.random.split(jax.random.key(1), batch), sharded), params)

    t0 = time.perf_counter()
    jax.block_until_ready(run(keys, state, params))  # compile + warm-up
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(run(keys, state, params))
        times.append(time.perf_counter() - t0)
    wall = statistics.median(times)
    steps_per_s = batch * steps / wall
    vehicles = int(params.num_active) + 1
    return {
        "batch": batch,
        "env_steps_per_s": steps_per_s,
        "vehicle_seconds_per_s": steps_per_s * env.cfg.decision_period * vehicles,
        "devices": len(devices),
        "step": mode,
        "lane_change_check": lane_change_check,
        "walker_shield": walker_shield,
        "refill": refill,
        "wall_s": wall,
        "compile_s": compile_s,
    }


def bench_highway(num_steps: int) -> dict | None:
    """highway-fast-v0 with random actions, or None when highway-env is not installed."""
    try:
        import gymnasium as gym
        import highway_env  # noqa: F401 - registers the environments
    except ImportError:
        return None
    env = gym.make("highway-fast-v0")
    env.reset(seed=0)
    env.action_space.seed(0)
    t0 = time.perf_counter()
    for _ in range(num_steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    wall = time.perf_counter() - t0
    cfg = env.unwrapped.config
    vehicles = int(cfg.get("vehicles_count", 0)) + int(cfg.get("controlled_vehicles", 1))
    steps_per_s = num_steps / wall
    env.close()
    return {
        "env_steps_per_s": steps_per_s,
        "vehicle_seconds_per_s": steps_per_s / float(cfg.get("policy_frequency", 1)) * vehicles,
        "vehicles": vehicles,
    }


def main(argv=None) -> dict:
    args = parse_args(argv)
    if args.devices:
        set_host_devices(args.devices)
    else:
        from jaxplan import runtime

        runtime.use_host_devices()
    import jax

    say = (lambda *a, **k: None) if args.json else print
    say(
        f"jax {jax.__version__}, backend {jax.default_backend()}, "
        f"{len(jax.devices())} device(s): {jax.devices()[0].device_kind}"
    )
    say(
        f"{'batch':>7} {'devices':>7} {'env_steps_per_s':>16} {'vehicle_seconds_per_s':>22} "
        f"{'wall_s':>8} {'compile_s':>9}"
    )
    rows = []
    for batch in args.batches:
        r = bench_jaxplan(
            batch,
            args.steps,
            args.repeats,
            args.step,
            args.lane_change_check,
            args.refill,
            args.walker_shield,
        )
        rows.append(r)
        say(
            f"{r['batch']:>7} {r['devices']:>7} {r['env_steps_per_s']:>16.4g} "
            f"{r['vehicle_seconds_per_s']:>22.4g} {r['wall_s']:>8.3f} {r['compile_s']:>9.2f}"
        )
    pick = next((r for r in rows if r["batch"] == 4096), max(rows, key=lambda r: r["batch"]))
    if not args.json:
        hw = bench_highway(args.highway_steps)
        if hw is None:
            print(
                "highway-fast-v0: skipped (highway_env is not installed; "
                "pip install 'jaxplan[bench]')"
            )
        else:
            print(
                f"highway-fast-v0: {hw['env_steps_per_s']:.4g} env_steps_per_s, "
                f"{hw['vehicle_seconds_per_s']:.4g} vehicle_seconds_per_s "
                f"({hw['vehicles']} vehicles, {args.highway_steps} random steps)"
            )
            print(
                f"ratio jaxplan B={pick['batch']} / highway-fast-v0: "
                f"{pick['env_steps_per_s'] / hw['env_steps_per_s']:.4g}x env_steps_per_s, "
                f"{pick['vehicle_seconds_per_s'] / hw['vehicle_seconds_per_s']:.4g}x "
                f"vehicle_seconds_per_s"
            )
    keys = (
        "batch",
        "env_steps_per_s",
        "vehicle_seconds_per_s",
        "devices",
        "step",
        "lane_change_check",
        "refill",
    )
    summary = {k: pick[k] for k in keys}
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()

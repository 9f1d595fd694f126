"""Steps per second through the Gymnasium wrapper and the vector env (random valid actions).

``GymTrafficEnv`` steps one scene per call (what Stable-Baselines3's ``DummyVecEnv`` does for
each of its environments); ``VectorTrafficEnv`` steps N scenes per call with the jitted, vmapped
``TrafficEnv.step``. Each is warmed up (compile and first steps), then timed over ``--steps``
calls; a scene-step is one decision (T_d = 0.5 s). Actions are drawn on the host from the
action masks, as a client would, and the time includes that and the host transfers.

Usage: ``python bench/gym_throughput.py [--config=default] [--batches=8,256,4096] [--steps=200]``
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from jaxplan.sim.gym_env import GymTrafficEnv, VectorTrafficEnv


def random_actions(rng: np.random.Generator, masks: np.ndarray, num_path: int) -> np.ndarray:
    """One allowed (i, j) per row of the (N, C_p + C_s_total) masks, uniformly at random."""
    out = []
    for part in (masks[:, :num_path], masks[:, num_path:]):
        u = rng.random(part.shape) * part  # masked entries score 0, allowed ones in (0, 1)
        out.append(np.argmax(u, axis=1))
    return np.stack(out, axis=1)


def time_single(config: str, steps: int, rng) -> float:
    env = GymTrafficEnv(config)
    env.reset(seed=0)
    num_path = env.action_space.nvec[0]

    def run(n):
        for _ in range(n):
            a = random_actions(rng, env.action_masks()[None], num_path)[0]
            _, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                env.reset()

    run(20)
    t0 = time.perf_counter()
    run(steps)
    return steps / (time.perf_counter() - t0)


def time_vector(config: str, n: int, steps: int, rng) -> float:
    venv = VectorTrafficEnv(n, config)
    venv.reset(seed=0)
    num_path = venv.single_action_space.nvec[0]

    def run(k):
        for _ in range(k):
            venv.step(random_actions(rng, venv.action_masks(), num_path))

    run(5)
    t0 = time.perf_counter()
    run(steps)
    return n * steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="default")
    ap.add_argument("--batches", default="8,256,4096")
    ap.add_argument("--steps", type=int, default=200)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    rows = [("GymTrafficEnv (one scene per call)", 1, time_single(args.config, args.steps, rng))]
    for n in (int(b) for b in args.batches.split(",")):
        rows.append(
            (f"VectorTrafficEnv, {n} scenes", n, time_vector(args.config, n, args.steps, rng))
        )
    print("| env | scenes per call | scene-steps/s |\n|---|---|---|")
    for name, n, sps in rows:
        print(f"| {name} | {n} | {sps:,.0f} |")
    print(json.dumps({name: round(sps) for name, _, sps in rows}))


if __name__ == "__main__":
    main()

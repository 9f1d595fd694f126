"""What the MOBIL neighbour searches cost in the traffic step: with them, and without.

    python bench/search_cost.py [--batch=4096] [--repeats=9] [--rounds=2]

Times ``traffic_step`` and 20 steps of ``step_batch`` in a scan (per step) at batch B on
states from a random rollout (``bench/profile_env.py``'s harness), first as it is, then with
``traffic._nearest_bodies`` computing only the longitudinal leader search (``"own"``) and
returning it for the six MOBIL searches too, alternating ``--rounds`` times (this machine's
figures move by 2x between calls; compare within a round). The second is not a model (every
MOBIL decision then sees the wrong neighbours); it bounds what a faster MOBIL search could save.
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=4096)
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--rounds", type=int, default=2)
    args = ap.parse_args(argv)

    import jax
    import profile_env as pe

    from jaxplan.sim import traffic
    from jaxplan.sim.env import TrafficEnv

    env = TrafficEnv()
    real = traffic._nearest_bodies

    def leader_only(s, bodies, ring, searches):
        own = real(s, bodies, ring, {"own": searches["own"]})["own"]
        return {name: own for name in searches}

    variants = (("all searches", real), ("leader search only", leader_only))
    for rnd in range(args.rounds):
        out = {}
        for label, search in variants:
            traffic._nearest_bodies = search
            jax.clear_caches()  # the env's functions keep their traces (env.traced_once)
            try:
                rows = {n: (f, a) for n, f, a, _ in pe.parts(env, args.batch, jax.random.key(0))}
                f, a = rows["traffic_step"]
                ts = pe.timeit(f, *a, repeats=args.repeats)
                f, a = rows["step_batch, 20 in a scan"]
                sc = pe.timeit(f, *a, repeats=max(3, args.repeats // 2)) / 20
            finally:
                traffic._nearest_bodies = real
            out[label] = (ts, sc)
            print(
                f"round {rnd + 1}: {label:<20} traffic_step {ts:6.2f} ms, "
                f"step_batch in a scan {sc:6.2f} ms/step"
            )
        (t0, s0), (t1, s1) = out["all searches"], out["leader search only"]
        print(f"MOBIL searches: {t0 - t1:.2f} ms of traffic_step, {s0 - s1:.2f} ms of a step")


if __name__ == "__main__":
    main()

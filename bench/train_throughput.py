"""End-to-end training throughput and time to plateau (issue 4's benchmark; not a test).

    python bench/train_throughput.py [--config=configs/X.py] [--config.KEY=VALUE ...]
                                     [--devices=N] [--json]

Trains every phase of the config in a temporary workdir with the real host loop
(``jaxplan.experiment.train``: jitted chunks, metrics, checkpoints), then reads its metrics:

* ``env_steps_per_s``: decisions per second over the whole run, compile included, and the
  steady-state rate (median of the chunks after the first, which includes compilation);
* ``seconds_to_plateau`` per network: wall time from the start of the run (compile included)
  until the chunk at which the mean reward per decision first reaches 95% of the way from its
  first-chunk value to its plateau (the mean of the last 20% of chunks);
* ``env_steps_to_plateau`` per network: the same point in decisions of that network;
* ``phase_start_s`` per network: wall time from the start of the run to the end of the previous
  phase's last chunk (0 for the first phase), and ``seconds_into_phase_to_plateau``: the
  plateau time counted from there (the phase's own compile included).

Devices: by default as ``train.py``, ``jaxplan.runtime.use_host_devices(1)``: one, unless
``JAXPLAN_HOST_DEVICES=N`` or an ``XLA_FLAGS`` with ``--xla_force_host_platform_device_count``
asks for more (two measured slower for training on 2 cores, BENCHMARKS.md); ``--devices=N``
sets N.

The last line is one JSON object; ``--json`` prints only that line.
"""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time


def main(argv: list[str]) -> int:
    devices = next((int(a.split("=", 1)[1]) for a in argv if a.startswith("--devices=")), 0)
    only_json = "--json" in argv
    argv = [a for a in argv if not a.startswith("--devices=") and a != "--json"]
    if devices:
        flags = [
            f
            for f in os.environ.get("XLA_FLAGS", "").split()
            if not f.startswith("--xla_force_host_platform_device_count")
        ]
        flags.append(f"--xla_force_host_platform_device_count={devices}")
        os.environ["XLA_FLAGS"] = " ".join(flags)
    else:
        from jaxplan import runtime

        runtime.use_host_devices(1)
    import jax
    import numpy as np

    from jaxplan import config as cfglib
    from jaxplan import experiment
    from jaxplan.io.metrics import read

    cfg, _, _ = cfglib.parse_args(argv)
    with tempfile.TemporaryDirectory() as wd:
        t0 = time.perf_counter()
        experiment.train(cfg, wd, progress=not only_json)
        wall = time.perf_counter() - t0
        rows = read(os.path.join(wd, "metrics.jsonl"))
    out = {
        "devices": len(jax.devices()),
        "num_envs": cfg.train.num_envs,
        "wall_s": wall,
        "seconds_to_plateau": {},
        "env_steps_to_plateau": {},
        "phase_start_s": {},
        "seconds_into_phase_to_plateau": {},
        "final_reward": {},
    }
    total_steps = 0
    steady = []
    phase_start = 0.0
    for net in cfg.train.phases:
        rs = [r for r in rows if r["network"] == net]
        total_steps += rs[-1]["env_steps"]
        steady += [r["env_steps_per_s"] for r in rs[1:]]
        y = np.array([r["reward"] for r in rs])
        tail = max(1, len(y) // 5)
        plateau = float(np.mean(y[-tail:]))
        target = y[0] + 0.95 * (plateau - y[0])
        idx = int(np.argmax(y >= target)) if plateau >= y[0] else int(np.argmax(y <= target))
        out["seconds_to_plateau"][net] = rs[idx]["wall_s"]
        out["env_steps_to_plateau"][net] = rs[idx]["env_steps"]
        out["phase_start_s"][net] = phase_start
        out["seconds_into_phase_to_plateau"][net] = rs[idx]["wall_s"] - phase_start
        out["final_reward"][net] = plateau
        if not only_json:
            print(
                f"{net}: reward {y[0]:.3f} -> plateau {plateau:.3f}; 95% at chunk {idx} "
                f"({rs[idx]['env_steps']} decisions, {rs[idx]['wall_s']:.1f} s after start, "
                f"{rs[idx]['wall_s'] - phase_start:.1f} s into the phase)"
            )
        phase_start = rs[-1]["wall_s"]
    out["env_steps_per_s"] = total_steps / wall
    out["steady_env_steps_per_s"] = float(np.median(steady)) if steady else None
    if not only_json:
        print(
            f"{total_steps} decisions in {wall:.1f} s (compile included): "
            f"{out['env_steps_per_s']:.0f} steps/s; steady {out['steady_env_steps_per_s']:.0f}"
        )
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

"""Train the lane-change and lane-keep networks (paper section 3.3; Algorithm 1; Table 1).

    jaxplan-train [--config=NAME|configs/X.py] [--config.KEY=VALUE ...] [--workdir=DIR]
    python -m jaxplan.train ...    python train.py ...    (the same main)

The workdir defaults to runs/<config name>; an existing workdir is resumed from its last
checkpoint. This file is intentionally kept short: everything else is in jaxplan.experiment.

Process settings (:mod:`jaxplan.runtime`), applied before JAX initialises its backends: host
devices (one by default: two measured slower for training on the 2-core machine, BENCHMARKS.md;
``JAXPLAN_HOST_DEVICES=N`` or an ``XLA_FLAGS`` with ``--xla_force_host_platform_device_count``
asks for N), the persistent compilation cache, and for a run of several processes
``--coordinator=HOST:PORT --num_processes=N --process_id=I`` (or ``JAX_COORDINATOR_ADDRESS`` /
``JAX_NUM_PROCESSES`` / ``JAX_PROCESS_ID``): start one process per id with the same config and
workdir; the scenario batch is sharded over every process's devices and only process 0 writes
the workdir. ``--distributed_timeout=SECONDS`` (default 300): how long each process waits for
the others to join before it gives up with a one-line error.
"""

import pathlib
import sys

from jaxplan import config as cfglib
from jaxplan import runtime

__all__ = ["main"]


def _kill_after(n: int):
    """Testing hook (``--kill_after_chunks=N``): SIGKILL this process after N saved chunks."""
    import os
    import signal

    def on_chunk(event):
        if event.chunks_this_run >= n:
            os.kill(os.getpid(), signal.SIGKILL)

    return on_chunk


_PROCESS_FLAGS = ("coordinator", "num_processes", "process_id", "distributed_timeout")


def _setup_process(argv: list[str]) -> None:
    """Host devices and jax.distributed, before anything initialises JAX's backends."""
    flags = {}
    for a in argv:
        name, eq, value = a[2:].partition("=")
        if a.startswith("--") and eq and name in _PROCESS_FLAGS:
            flags["timeout_s" if name == "distributed_timeout" else name] = value
    if runtime.backends_initialised():  # an in-process caller: its devices are fixed already
        if flags:
            raise cfglib.ConfigError(
                "--coordinator/--num_processes/--process_id/--distributed_timeout must be given "
                "before JAX starts "
                "(run train.py as its own process)"
            )
        return
    runtime.use_host_devices(1)  # one, unless JAXPLAN_HOST_DEVICES says more (BENCHMARKS.md)
    try:
        runtime.use_distributed(**flags)
    except ValueError as e:
        raise cfglib.ConfigError(f"{e}") from None


def main(argv: list[str] | None = None) -> int:
    """Runs training on ``argv`` (default ``sys.argv[1:]``); returns the exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        _setup_process(argv)
    except ValueError as e:
        print(f"error: {e}".replace("\n", " "), file=sys.stderr)
        return 2
    runtime.use_compilation_cache()  # persistent XLA cache, see jaxplan.runtime (issue 10)
    config_arg = next((a.split("=", 1)[1] for a in argv if a.startswith("--config=")), None)
    name = pathlib.Path(config_arg).stem if config_arg else "default"
    try:
        cfg, workdir, rest = cfglib.parse_args(argv, default_workdir=f"runs/{name}")
        unknown = set(rest) - {"no_progress", "kill_after_chunks", *_PROCESS_FLAGS}
        if unknown:
            raise cfglib.ConfigError(
                f"unknown option --{sorted(unknown)[0]}; train.py takes --config=, "
                "--config.KEY=VALUE, --workdir=, --no_progress, --coordinator=, "
                "--num_processes=, --process_id=, --distributed_timeout="
            )
        from jaxplan import experiment

        kill = rest.get("kill_after_chunks")
        if kill is not None and not kill.isdigit():
            raise cfglib.ConfigError(f"--kill_after_chunks={kill!r}: must be an integer >= 0")
        callbacks = () if kill is None else (_kill_after(int(kill)),)
        summary = experiment.train(
            cfg, workdir, progress="no_progress" not in rest, on_chunk=callbacks
        )
    except (ValueError, OSError) as e:  # ConfigError, WorkdirError, CheckpointError, ...
        print(f"error: {e}".replace("\n", " "), file=sys.stderr)
        return 2
    if summary.get("process_index", 0):
        print(f"process {summary['process_index']}: done (process 0 wrote {workdir})")
        return 0
    for phase, s in summary["phases"].items():
        print(
            f"{phase}: reward/decision {s['reward']:.3f}, collisions/decision "
            f"{s['collision_rate']:.4f}, after {s['env_steps']} decisions"
        )
    print(f"workdir: {workdir} ({summary['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

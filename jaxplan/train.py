"""Train the lane-change and lane-keep networks (paper section 3.3; Algorithm 1; Table 1).

    jaxplan-train [--config=NAME|configs/X.py] [--config.KEY=VALUE ...] [--workdir=DIR]
    python -m jaxplan.train ...    python train.py ...    (the same main)

The workdir defaults to runs/<config name>; an existing workdir is resumed from its last
checkpoint. This file is intentionally kept short: everything else is in jaxplan.experiment.
"""

import pathlib
import sys

from jaxplan import config as cfglib
from jaxplan import runtime


def _kill_after(n: int):
    """Testing hook (``--kill_after_chunks=N``): SIGKILL this process after N saved chunks."""
    import os
    import signal

    def on_chunk(event):
        if event.chunks_this_run >= n:
            os.kill(os.getpid(), signal.SIGKILL)

    return on_chunk


def main(argv: list[str] | None = None) -> int:
    """Runs training on ``argv`` (default ``sys.argv[1:]``); returns the exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    runtime.use_compilation_cache()  # persistent XLA cache, see jaxplan.runtime (issue 10)
    config_arg = next((a.split("=", 1)[1] for a in argv if a.startswith("--config=")), None)
    name = pathlib.Path(config_arg).stem if config_arg else "default"
    try:
        cfg, workdir, rest = cfglib.parse_args(argv, default_workdir=f"runs/{name}")
        unknown = set(rest) - {"no_progress", "kill_after_chunks"}
        if unknown:
            raise cfglib.ConfigError(
                f"unknown option --{sorted(unknown)[0]}; train.py takes --config=, "
                "--config.KEY=VALUE, --workdir=, --no_progress"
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
    for phase, s in summary["phases"].items():
        print(
            f"{phase}: reward/decision {s['reward']:.3f}, collisions/decision "
            f"{s['collision_rate']:.4f}, after {s['env_steps']} decisions"
        )
    print(f"workdir: {workdir} ({summary['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

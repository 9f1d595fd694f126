"""Evaluate a trained workdir on the paper's experiments (section 4) and write DIR/eval/.

    jaxplan-eval --workdir=DIR [--only=curved,interaction,random,sweep,figures,stress]
                 [--num_scenes=10000] [--sweep_scenes=1000] [--stress_scenes=10000]
                 [--stress_decisions=N] [--stress_variants=pedestrians,hard,...]
                 [--stress_planners=learned,learned+check,rule-based,IDM+MOBIL]
                 [--no_gif] [--gif_frames=N]
                 [--no_progress] [--random_decisions=N] [--sweep_grid=10] [--sweep_decisions=40]
                 [--curved_decisions=N] [--sweep_planners=learned[,rule-based,IDM+MOBIL]]
                 [--seed=0] [--out=eval] [--config.KEY=VALUE ...]

Writes metrics.json, metrics.md and the figures (Fig. 3, 6, 7, 9, the style Pareto plot and
GIFs of both paper scenarios), reporting each stage on stderr (``--no_progress``: silent).
``--random_decisions`` (default: the training horizon), ``--sweep_grid``, ``--sweep_decisions``
and ``--curved_decisions`` (default: the whole 80 s curved scene) shrink the random-scene,
sweep and curved experiments for quick checks;
``--sweep_planners`` runs the style sweep for each planner listed, on the same scenes (default:
the learned one; ``learned,rule-based`` adds the greedy eq. 21 planner as a reference, and
``sweep_speed.png`` plots each one's mean speed against lambda_e);
``--gif_frames=N`` keeps each GIF's first N frames (default: every decision of the scene).
``--only=stress`` runs the stress stage (jaxplan.evaluation.stress: nine traffic variants beyond
the training distribution, ``--stress_scenes`` each, ``--stress_decisions`` long, default 50 s;
``--stress_variants`` picks some of them, ``--stress_planners`` the planners: the three, or
``learned+check`` as well, the learned planner behind the rule-based planner's safety check),
which the default run leaves out; ``stress.png`` and a table in metrics.md show it.
``--config.KEY=VALUE`` evaluates the trained networks under a changed config (scenes, reward,
``env.lane_change_check``; not the networks' shapes), best with ``--out=NAME`` so the results go
to DIR/NAME/ instead of DIR/eval/. The
persistent compilation cache is on (``jaxplan.runtime``), so a second evaluation of the same
workdir compiles little. On a CPU-only machine it runs on two host devices, the random scenes
and the style sweep sharded over them (``JAXPLAN_HOST_DEVICES=N`` asks for N, ``1`` for one).
``--human=FILE`` replays a drive recorded by ``python -m jaxplan.play`` to every planner instead
(``jaxplan.evaluation.human.evaluate_drive``). ``python -m jaxplan.eval`` and ``python eval.py``
run the same main. This file is intentionally
kept short.
"""

import sys

__all__ = ["INTS", "OPTIONS", "USAGE", "main"]

USAGE = (
    "usage: python eval.py --workdir=DIR [--only=curved,interaction,random,sweep,figures,stress] "
    "[--num_scenes=N] [--sweep_scenes=N] [--stress_scenes=N] [--stress_decisions=N] "
    "[--stress_variants=V,...] [--stress_planners=P,...] "
    "[--no_gif] [--gif_frames=N] [--no_progress] "
    "[--random_decisions=N] [--sweep_grid=N] [--sweep_decisions=N] [--curved_decisions=N] "
    "[--sweep_planners=learned,rule-based,IDM+MOBIL] [--seed=N] [--out=NAME] "
    "[--config.KEY=VALUE ...] | --workdir=DIR --human=FILE [--out=NAME]"
)


OPTIONS = (
    "workdir",
    "only",
    "num_scenes",
    "sweep_scenes",
    "no_gif",
    "gif_frames",
    "no_progress",
    "seed",
    "random_decisions",
    "sweep_grid",
    "sweep_decisions",
    "curved_decisions",
    "sweep_planners",
    "out",
    "human",
    "stress_scenes",
    "stress_decisions",
    "stress_variants",
    "stress_planners",
)
# Integer options: (smallest, largest) allowed value and how the message says it.
INTS = {
    "num_scenes": (1, None, "an integer >= 1"),
    "sweep_scenes": (1, None, "an integer >= 1"),
    "seed": (0, 2**32 - 1, "an integer in [0, 2**32 - 1]"),
    "random_decisions": (1, None, "an integer >= 1"),
    "sweep_grid": (1, None, "an integer >= 1"),
    "sweep_decisions": (1, None, "an integer >= 1"),
    "curved_decisions": (1, None, "an integer >= 1"),
    "gif_frames": (1, None, "an integer >= 1"),
    "stress_scenes": (1, None, "an integer >= 1"),
    "stress_decisions": (1, None, "an integer >= 1"),
}


def _ints(opts: dict[str, str]) -> dict[str, int]:
    out = {}
    for k, (lo, hi, allowed) in INTS.items():
        if k not in opts:
            continue
        try:
            v = int(opts[k])
        except ValueError:
            v = None
        if v is None or v < lo or (hi is not None and v > hi):
            raise ValueError(f"--{k}={opts[k]!r} is invalid: must be {allowed}")
        out[k] = v
    return out


def main(argv: list[str] | None = None) -> int:
    """Runs the evaluation on ``argv`` (default ``sys.argv[1:]``); returns the exit code."""
    argv = sys.argv[1:] if argv is None else list(argv)
    opts = {}
    for arg in argv:
        name, eq, value = arg.lstrip("-").partition("=")
        if not arg.startswith("--") or (name not in OPTIONS and not name.startswith("config.")):
            print(f"error: unexpected argument {arg!r}\n{USAGE}", file=sys.stderr)
            return 2
        if name in opts:
            print(f"error: --{name} is given twice: give each option once", file=sys.stderr)
            return 2
        opts[name] = value if eq else "true"
    if not opts.get("workdir"):
        print(f"error: --workdir is required\n{USAGE}", file=sys.stderr)
        return 2
    from jaxplan import runtime

    # Two host devices on a CPU-only machine: the random scenes and the sweep are sharded over
    # them (JAXPLAN_HOST_DEVICES=N asks for N; docs/experiments/perf_history.md, "Two host devices
    # gain little").
    runtime.use_host_devices(2)
    runtime.use_compilation_cache()  # persistent XLA cache, as for train.py (jaxplan.runtime)
    if "human" in opts:  # a recorded drive (jaxplan.play) replayed to every planner
        from jaxplan.evaluation import human

        try:
            res = human.evaluate_drive(opts["workdir"], opts["human"], out=opts.get("out", "eval"))
        except (ValueError, OSError) as e:
            print(f"error: {e}".replace("\n", " "), file=sys.stderr)
            return 2
        print(f"wrote {res['dir']}/: {', '.join(res['files'])}")
        return 0
    from jaxplan.evaluation import run

    only = tuple(opts["only"].split(",")) if "only" in opts else run.EXPERIMENTS
    try:
        ints = _ints(opts)
        overrides = {k[len("config.") :]: v for k, v in opts.items() if k.startswith("config.")}
        if "sweep_planners" in opts:
            ints["sweep_planners"] = tuple(opts["sweep_planners"].split(","))
        for name in ("stress_variants", "stress_planners"):
            if name in opts:
                ints[name] = tuple(opts[name].split(","))
        res = run.evaluate(
            opts["workdir"],
            only=only,
            gif="no_gif" not in opts,
            progress="no_progress" not in opts,
            overrides=overrides,
            out=opts.get("out", "eval"),
            **ints,
        )
    except (ValueError, OSError) as e:  # ConfigError, WorkdirError, FileNotFoundError, ...
        print(f"error: {e}".replace("\n", " "), file=sys.stderr)
        return 2
    print(f"wrote {opts['workdir']}/{opts.get('out', 'eval')}/: {', '.join(res['files'])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Evaluate a trained workdir on the paper's experiments (section 4) and write DIR/eval/.

    python eval.py --workdir=DIR [--only=curved,interaction,random,sweep,figures]
                   [--num_scenes=10000] [--sweep_scenes=1000] [--no_gif]

Writes metrics.json, metrics.md and the figures (Fig. 3, 6, 7, 9, the style Pareto plot and
GIFs of both paper scenarios). This file is intentionally kept short.
"""

import sys

USAGE = (
    "usage: python eval.py --workdir=DIR [--only=curved,interaction,random,sweep,figures] "
    "[--num_scenes=N] [--sweep_scenes=N] [--no_gif]"
)


def main(argv: list[str]) -> int:
    opts = {}
    for arg in argv:
        name, eq, value = arg.lstrip("-").partition("=")
        if not arg.startswith("--") or name not in (
            "workdir",
            "only",
            "num_scenes",
            "sweep_scenes",
            "no_gif",
            "seed",
        ):
            print(f"error: unexpected argument {arg!r}\n{USAGE}", file=sys.stderr)
            return 2
        opts[name] = value if eq else "true"
    if "workdir" not in opts:
        print(f"error: --workdir is required\n{USAGE}", file=sys.stderr)
        return 2
    from jaxplan.evaluation import run

    only = tuple(opts["only"].split(",")) if "only" in opts else run.EXPERIMENTS
    try:
        ints = {k: int(opts[k]) for k in ("num_scenes", "sweep_scenes", "seed") if k in opts}
        for k, v in ints.items():
            if v < 1 and k != "seed":
                raise ValueError(f"--{k}={v} is invalid: must be an integer >= 1")
        res = run.evaluate(opts["workdir"], only=only, gif="no_gif" not in opts, **ints)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {opts['workdir']}/eval/: {', '.join(res['files'])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

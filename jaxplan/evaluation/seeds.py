"""Section-4 results over several seeds: the mean and spread of every number of ``eval.py``.

    python -m jaxplan.evaluation.seeds runs/s0 runs/s1 runs/s2 [--out=FILE.md]

Each workdir must have been evaluated (``DIR/eval/metrics.json``, written by ``eval.py``). For
every scene, planner and metric the table gives ``mean (min..max)`` over the workdirs; the random
scenes' entries, which ``eval.py`` stores as ``{"mean", "std"}`` over scenes, contribute their
mean. Prints the Markdown table (or writes it to ``--out``); :func:`aggregate` returns the numbers.
"""

from __future__ import annotations

import json
import math
import pathlib
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = [
    "COLUMNS",
    "aggregate",
    "load",
    "main",
    "speed_by_lambda_e",
    "speed_lines",
    "sweep_rise",
    "table",
]

# The columns of the printed table (every metric is in the returned dict).
COLUMNS = (
    "collision",
    "final_s",
    "mean_speed",
    "reward",
    "lane_changes",
    "action_increment",
    "boundary_jump",
    "jerk",
)


def speed_by_lambda_e(sweep: dict) -> tuple[np.ndarray, list[np.ndarray]]:
    """A style sweep's grid of lambda_e values and, for each, the mean speeds of its pairs (one
    per lambda_c). ``sweep`` holds 1-D ``lambda_e`` and ``mean_speed`` over the grid points."""
    le, sp = np.asarray(sweep["lambda_e"], float), np.asarray(sweep["mean_speed"], float)
    grid = np.unique(le)
    return grid, [sp[le == e] for e in grid]


def sweep_rise(sweep: dict) -> tuple[np.ndarray, bool, float]:
    """A sweep's mean speed per lambda_e (the mean over lambda_c), whether it never falls, and
    its rise from the smallest to the largest lambda_e (NaN when the first mean is 0)."""
    means = np.array([p.mean() for p in speed_by_lambda_e(sweep)[1]])
    rise = float(means[-1] / means[0] - 1.0) if means[0] > 0 else float("nan")
    return means, bool(np.all(np.diff(means) >= 0)), rise


def speed_lines(sweep: dict) -> tuple[np.ndarray, list[np.ndarray], np.ndarray, float]:
    """What ``viz.figures.sweep_speed`` draws of one sweep: ``(grid, per, mean, rise)`` of
    :func:`speed_by_lambda_e` and :func:`sweep_rise`."""
    grid, per = speed_by_lambda_e(sweep)
    mean, _, rise = sweep_rise(sweep)
    return grid, per, mean, rise


def load(workdirs: Sequence[str | pathlib.Path]) -> list[dict[str, Any]]:
    """The ``metrics`` section of each workdir's ``eval/metrics.json``.

    Raises:
        FileNotFoundError: a workdir has not been evaluated, naming it.
    """
    out = []
    for wd in workdirs:
        path = pathlib.Path(wd) / "eval" / "metrics.json"
        if not path.is_file():
            raise FileNotFoundError(f"{path} does not exist: run eval.py --workdir={wd} first")
        out.append(json.loads(path.read_text())["metrics"])
    return out


def _value(v: Any) -> float | None:
    if isinstance(v, dict):
        v = v.get("mean")
    if isinstance(v, (int, float)) and math.isfinite(float(v)):
        return float(v)
    return None


def aggregate(runs: Sequence[dict[str, Any]]) -> dict[str, dict[str, dict[str, dict]]]:
    """``{scene: {planner: {metric: {"mean", "min", "max", "std", "n"}}}}`` over ``runs``.

    Only the (scene, planner, metric) entries present with a finite number in every run are
    kept, so that each statistic is over the same seeds.
    """
    if not runs:
        raise ValueError("aggregate needs at least one run")
    out: dict[str, dict[str, dict[str, dict]]] = {}
    for scene, planners in runs[0].items():
        for planner, metrics in planners.items():
            for name in metrics:
                vals = [_value(r.get(scene, {}).get(planner, {}).get(name)) for r in runs]
                if any(v is None for v in vals):
                    continue
                n = len(vals)
                mean = sum(vals) / n
                std = math.sqrt(sum((v - mean) ** 2 for v in vals) / n)
                out.setdefault(scene, {}).setdefault(planner, {})[name] = {
                    "mean": mean,
                    "min": min(vals),
                    "max": max(vals),
                    "std": std,
                    "n": n,
                }
    return out


def table(agg: dict, columns: Sequence[str] = COLUMNS) -> str:
    """A Markdown table of ``mean (min..max)`` per scene and planner."""
    lines = ["| scene | planner | " + " | ".join(columns) + " |"]
    lines.append("|---|---|" + "---:|" * len(columns))
    for scene, planners in agg.items():
        for planner, metrics in planners.items():
            cells = []
            for c in columns:
                m = metrics.get(c)
                if m is None:
                    cells.append("-")
                elif m["n"] == 1 or m["min"] == m["max"]:
                    cells.append(f"{m['mean']:.3g}")
                else:
                    cells.append(f"{m['mean']:.3g} ({m['min']:.3g}..{m['max']:.3g})")
            lines.append(f"| {scene} | {planner} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    out = next((a.split("=", 1)[1] for a in argv if a.startswith("--out=")), None)
    dirs = [a for a in argv if not a.startswith("--")]
    bad = [a for a in argv if a.startswith("--") and not a.startswith("--out=")]
    if bad or not dirs:
        print(
            f"error: unexpected argument {bad[0]!r}" if bad else "error: give the workdirs",
            "\nusage: python -m jaxplan.evaluation.seeds DIR [DIR ...] [--out=FILE.md]",
            file=sys.stderr,
        )
        return 2
    try:
        text = table(aggregate(load(dirs)))
    except FileNotFoundError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if out:
        pathlib.Path(out).write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

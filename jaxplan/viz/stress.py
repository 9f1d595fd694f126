"""The stress stage's figure: collision rate per traffic variant and planner (plain numbers in).

Host-only, and independent of ``jaxplan.evaluation``: it takes lists of numbers, so a reader
can redraw it from ``metrics.json["stress"]``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def collision_bars(
    variants: Sequence[str],
    rates: Mapping[str, Sequence[float]],
    at_fault: Mapping[str, Sequence[float]] | None = None,
    title: str = "",
) -> plt.Figure:
    """Grouped bars: one group per variant, one bar per planner.

    Args:
        variants: (V,) names of the traffic variants, in the order of the groups.
        rates: ``{planner: (V,) collision rate [%]}``, in the order of the bars.
        at_fault: ``{planner: (V,) rate of collisions the ego caused [%]}``, drawn hatched
            inside each bar (None: not drawn).
        title: the figure's title (e.g. the scene count).

    Returns:
        The figure.

    Raises:
        ValueError: when a planner's list does not have one number per variant.
    """
    n = len(variants)
    for planner, r in {**rates, **(at_fault or {})}.items():
        if len(r) != n:
            raise ValueError(
                f"rates of {planner!r} have {len(r)} numbers: must have one per variant ({n})"
            )
    planners = list(rates)
    width = 0.8 / max(len(planners), 1)
    x = np.arange(n)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * n + 2.0), 4.0))
    for k, planner in enumerate(planners):
        pos = x - 0.4 + (k + 0.5) * width
        bars = ax.bar(pos, rates[planner], width, label=planner, color=f"C{k}")
        if at_fault is not None:
            ax.bar(
                pos,
                at_fault[planner],
                width,
                fill=False,
                hatch="///",
                edgecolor="black",
                linewidth=0.0,
                label="ego at fault" if k == 0 else None,
            )
        for b, r in zip(bars, rates[planner], strict=True):
            ax.annotate(
                f"{r:.2g}",
                (b.get_x() + b.get_width() / 2, b.get_height()),
                ha="center",
                va="bottom",
                fontsize=7,
            )
    ax.set_xticks(x, list(variants), rotation=30, ha="right")
    ax.set_ylabel("scenes ending in a collision [%]")
    ax.set_title(title or "Collision rate per traffic variant")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    return fig


__all__ = [
    "collision_bars",
]

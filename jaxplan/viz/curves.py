"""Fig. 6: learning curves of the lane-change and lane-keep networks from ``metrics.jsonl``."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

TITLES = {"lane_change": "(a) lane-changing network", "lane_keep": "(b) lane-keeping network"}


def learning_curves(rows: list[dict]):
    """Mean reward per decision and collision rate against env steps, one panel per network."""
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    for ax, net in zip(axes, ("lane_change", "lane_keep"), strict=True):
        rs = [r for r in rows if r.get("network") == net]
        ax.set_title(TITLES[net])
        ax.set_xlabel("env steps (decisions) of this network")
        ax.set_ylabel("mean reward per decision [-]")
        if not rs:
            ax.text(
                0.5,
                0.5,
                "not trained in this run",
                ha="center",
                va="center",
                transform=ax.transAxes,
            )
            continue
        x = np.array([r["env_steps"] for r in rs], float)
        y = np.array([r["reward"] for r in rs], float)
        ax.plot(x, y, color="tab:blue", label="reward of this network")
        ax.grid(alpha=0.3)
        ax2 = ax.twinx()
        ax2.plot(
            x,
            [r["collision_rate"] for r in rs],
            color="tab:red",
            alpha=0.7,
            label="collisions per decision",
        )
        ax2.set_ylabel("collisions per decision [-]", color="tab:red")
        lines = ax.get_lines() + ax2.get_lines()
        ax.legend(lines, [ln.get_label() for ln in lines], loc="lower right", fontsize=8)
    fig.tight_layout()
    return fig

"""Fig. 6 and the learning diagnostics of each network from ``metrics.jsonl``.

One row per network (lane-change, lane-keep), three panels each, against the decisions the
network has trained on (its modular phase, then the joint phase if any, shaded):

* the network's reward per decision and the collisions per decision (Fig. 6);
* the entropy of its policy as a fraction of the maximum ``log(valid actions)``, the
  explained variance of its critic, and the entropy floor of the warning;
* the histogram of the actions executed (stacked fractions per candidate index), which shows a
  collapse onto one action at a glance.
"""

from __future__ import annotations

import matplotlib

__all__ = ["ACTION_NAMES", "OWN_PHASE", "TITLES", "learning_curves"]

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

TITLES = {"lc": "lane-change network", "lk": "lane-keep network"}
OWN_PHASE = {"lc": "lane_change", "lk": "lane_keep"}
ACTION_NAMES = {  # the default grid's names (C_p = 3 relative paths; emergency + C_s = 3)
    "lc": ["right", "keep", "left"],
    "lk": ["emergency", "d_e", "hold", "a_e"],
}


def _rows_of(rows: list[dict], head: str) -> tuple[list[dict], np.ndarray, float | None]:
    """The rows in which ``head`` was trained, their x (decisions), and where joint starts."""
    own = [r for r in rows if r.get("network") == OWN_PHASE[head]]
    joint = [r for r in rows if r.get("network") == "joint"]
    x_own = [float(r["env_steps"]) for r in own]
    offset = x_own[-1] if x_own else 0.0
    x_joint = [offset + float(r["env_steps"]) for r in joint]
    return own + joint, np.asarray(x_own + x_joint), (offset if joint else None)


def _get(rows, key):
    return np.array([np.nan if r.get(key) is None else r[key] for r in rows], float)


def learning_curves(
    rows: list[dict], entropy_floor: float | None = 0.05, names: dict | None = None
):
    """The diagnostics figure (see the module docstring); returns the matplotlib figure.

    ``names``: ``planning.candidates.action_names`` of the run's grid for the histogram
    legends (when None: the default grid's names where they fit, else the indices).
    """
    fig, axes = plt.subplots(2, 3, figsize=(15, 7.0))
    for row_axes, head in zip(axes, ("lc", "lk"), strict=True):
        rs, x, joint_at = _rows_of(rows, head)
        ax_r, ax_e, ax_h = row_axes
        ax_r.set_title(f"({'a' if head == 'lc' else 'b'}) {TITLES[head]}: reward")
        ax_e.set_title(f"{TITLES[head]}: entropy, critic")
        ax_h.set_title(f"{TITLES[head]}: actions executed")
        for ax in row_axes:
            ax.set_xlabel("decisions this network trained on")
            ax.grid(alpha=0.3)
            if joint_at is not None:
                ax.axvspan(joint_at, x[-1], color="0.9", zorder=0, label="joint phase")
        if not rs:
            for ax in row_axes:
                ax.text(0.5, 0.5, "not trained in this run", ha="center", va="center",
                        transform=ax.transAxes)  # fmt: skip
            continue
        reward = _get(rs, f"{head}_reward")
        reward = np.where(np.isnan(reward), _get(rs, "reward"), reward)
        ax_r.plot(x, reward, color="tab:blue", label="reward of this network")
        ax_r.set_ylabel("mean reward per decision [-]")
        ax2 = ax_r.twinx()
        ax2.plot(x, _get(rs, "collision_rate"), color="tab:red", alpha=0.7,
                 label="collisions per decision")  # fmt: skip
        ax2.set_ylabel("collisions per decision [-]", color="tab:red")
        lines = ax_r.get_lines() + ax2.get_lines()
        ax_r.legend(lines, [ln.get_label() for ln in lines], loc="lower right", fontsize=8)

        ax_e.plot(x, _get(rs, f"{head}_entropy_norm"), color="tab:purple",
                  label="entropy / log(valid actions)")  # fmt: skip
        ax_e.plot(x, _get(rs, f"{head}_explained_var"), color="tab:green",
                  label="explained variance of the critic")  # fmt: skip
        if entropy_floor:
            ax_e.axhline(entropy_floor, color="tab:purple", ls=":", lw=1, label="entropy floor")
        ax_e.set_ylim(-0.5, 1.05)
        ax_e.legend(loc="lower right", fontsize=8)

        n = 0
        while any(f"{head}_hist_{n}" in r for r in rs):
            n += 1
        if n == 0:  # a workdir from before the histograms were logged
            ax_h.text(0.5, 0.5, "no action histogram in this log", ha="center",
                      transform=ax_h.transAxes)  # fmt: skip
            continue
        fracs = np.stack([np.nan_to_num(_get(rs, f"{head}_hist_{i}")) for i in range(n)])
        given = (names or {}).get(head) or ACTION_NAMES[head]
        head_names = given if len(given) == n else [str(i) for i in range(n)]
        ax_h.stackplot(x, fracs, labels=[f"{i}: {head_names[i]}" for i in range(n)], alpha=0.85)
        ax_h.set_ylim(0, 1)
        ax_h.set_ylabel("fraction of decisions [-]")
        ax_h.legend(loc="lower right", fontsize=7, ncol=2)
    fig.tight_layout()
    return fig

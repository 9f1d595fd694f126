"""Fig. 3: the traversal trajectories on a straight road, an S-curve and an intersection turn.

``python -m jaxplan.viz.traversal --workdir=runs/fig3`` writes ``fig3_traversal.png`` there.
Host-only: nothing jitted imports this module.
"""

from __future__ import annotations

import functools
import pathlib
import sys

import matplotlib

__all__ = [
    "draw_road",
    "global_pose",
    "main",
    "traversal_figure",
]

matplotlib.use("Agg")
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from jaxplan.geometry import road as rd  # noqa: E402
from jaxplan.planning.candidates import CandidateSpec, candidate_grid  # noqa: E402

# Jitted as a whole: eagerly, each of their few dozen jnp operations compiles a program of its
# own, which made the figures of eval.py take seconds (docs/experiments/perf_history.md, "the eager
# work of eval.py").
_frenet_to_cartesian = jax.jit(rd.frenet_to_cartesian)


def global_pose(road: rd.Road, s, l, phi=None):
    """:func:`jaxplan.geometry.road.frenet_to_cartesian` for the host: numpy in, numpy out.

    ``s``, ``l`` (and ``phi``) any shape (``l`` and ``phi`` broadcast to ``s``'s). Returns x, y
    [m] and the global heading [rad] (``psi(s) + phi``) as float64 arrays of ``s``'s shape.
    """
    s = np.asarray(s, np.float32)
    l = np.broadcast_to(np.asarray(l, np.float32), s.shape)
    phi = None if phi is None else np.broadcast_to(np.asarray(phi, np.float32), s.shape)
    return tuple(np.asarray(a, np.float64) for a in _frenet_to_cartesian(road, s, l, phi))


@functools.partial(jax.jit, static_argnames="spec")
def _candidates_global(road, s0, l0, v0, yaw0, l_min, l_max, spec):
    """Global x, y [m] of every candidate of the grid and its speeds [m/s]."""
    tr = candidate_grid(s0, l0, v0, yaw0, l_min, l_max, spec)
    x, y, _ = rd.frenet_to_cartesian(road, tr.s, tr.l, tr.yaw)
    return x, y, tr.v


def draw_road(ax, road: rd.Road, num_lanes: int, lane_width: float, s_max: float | None = None):
    """Lane edges (solid) and lane dividers (dashed) of ``road`` up to station ``s_max``."""
    s = np.arange(0.0, float(road.length if s_max is None else s_max), 0.5)
    half = 0.5 * num_lanes * lane_width
    offsets = half - lane_width * np.arange(num_lanes + 1)
    # Every line in one (jitted) call: (lines, stations).
    grid_s, grid_l = np.broadcast_arrays(s[None, :], offsets[:, None])
    xs, ys, _ = _frenet_to_cartesian(road, jnp.asarray(grid_s), jnp.asarray(grid_l))
    xs, ys = np.asarray(xs), np.asarray(ys)
    for k in range(num_lanes + 1):
        edge = k in (0, num_lanes)
        ax.plot(
            xs[k],
            ys[k],
            color="0.3" if edge else "0.6",
            lw=1.2 if edge else 0.8,
            ls="-" if edge else "--",
            zorder=1,
        )


def traversal_figure(num_path: int = 5, num_speed: int = 5, v0: float = 10.0):
    """The three panels of Fig. 3; returns the matplotlib figure.

    The normal candidates of the default speed grid (``[d_e, a_e]``; the emergency candidate at
    ``-d_m`` is not drawn: Fig. 3 shows the region of common driving).
    """
    spec = CandidateSpec(num_path=num_path, num_speed=num_speed, emergency=False)
    lanes, width = 3, 3.5
    cases = [
        ("(a) straight road", rd.straight(120.0), 20.0, 0.0, 0.0),
        ("(b) curved road", rd.s_curve(lead_in=10.0), 45.0, -3.5, 0.0),
        ("(c) turning intersection", rd.turn(lead_in=20.0, radius=15.0), 12.0, 0.0, 0.0),
    ]
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.4))
    cmap = plt.get_cmap("viridis")
    for ax, (title, road, s0, l0, yaw0) in zip(axes, cases, strict=True):
        draw_road(ax, road, lanes, width, s_max=s0 + 60.0)
        half = 0.5 * (lanes - 1) * width
        x, y, v = _candidates_global(road, s0, l0, v0, yaw0, -half, half, spec=spec)
        x, y, v = np.asarray(x), np.asarray(y), np.asarray(v)
        for j in range(num_speed):
            color = cmap(j / max(num_speed - 1, 1))
            for i in range(num_path):
                ax.plot(x[i, j], y[i, j], color=color, lw=0.9, zorder=2)
            ax.scatter(
                x[:, j, -1],
                y[:, j, -1],
                color=color,
                s=14,
                zorder=3,
                label=f"end speed {float(v[0, j, -1]) if num_path else 0:.1f} m/s",
            )
        x0, y0, _ = _frenet_to_cartesian(road, jnp.float32(s0), jnp.float32(l0))
        ax.scatter([x0], [y0], marker="s", color="crimson", s=40, zorder=4, label="ego")
        ax.set_title(title)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_aspect("equal", adjustable="datalim")
    axes[0].legend(fontsize=7, loc="upper left")
    fig.suptitle(
        f"Traversal trajectories: {num_path} path x {num_speed} speed candidates, v0 = {v0} m/s,"
        f" horizon {spec.horizon:.1f} s (end-points form a 2-D feasible region)"
    )
    fig.tight_layout()
    return fig


def main(argv: list[str]) -> int:
    workdir = "runs/fig3"
    for arg in argv:
        if arg.startswith("--workdir="):
            workdir = arg.split("=", 1)[1]
        else:
            print(f"error: unexpected argument {arg!r}; usage: --workdir=DIR", file=sys.stderr)
            return 2
    out = pathlib.Path(workdir)
    out.mkdir(parents=True, exist_ok=True)
    fig = traversal_figure()
    path = out / "fig3_traversal.png"
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

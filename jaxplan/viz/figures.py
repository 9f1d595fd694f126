"""Section 4 figures: Fig. 7 (styles on the S-road), Fig. 9 (interaction), a Pareto plot, a table.

All take host-side traces (:class:`jaxplan.evaluation.rollout.Trace`, numpy or jax arrays, one
scenario each, leading axis T = decisions) and return a matplotlib figure (or a Markdown string).
Host-only: nothing jitted imports this module.
"""

from __future__ import annotations

import math

import matplotlib

__all__ = [
    "DECISION_PERIOD",
    "FALLBACK_COLORS",
    "LINESTYLES",
    "METRIC_UNITS",
    "PLANNER_COLORS",
    "STYLE_COLORS",
    "STYLE_WEIGHTS",
    "alive_count",
    "box_corners",
    "fig7_styles",
    "fig9_interaction",
    "metrics_table",
    "pareto",
    "pareto_front",
    "sweep_speed",
    "unwrap_s",
]

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

from jaxplan.params import STYLES  # noqa: E402
from jaxplan.viz.traversal import draw_road, global_pose  # noqa: E402

DECISION_PERIOD = 0.5  # T_d [s]: time between two decisions of a trace
STYLE_COLORS = {"cautious": "tab:blue", "moderate": "tab:green", "agile": "tab:red"}
STYLE_WEIGHTS = STYLES  # Table 2's (lambda_e, lambda_c), defined once in jaxplan.params
PLANNER_COLORS = {"learned": "tab:blue", "rule-based": "tab:orange", "IDM+MOBIL": "tab:green"}
FALLBACK_COLORS = ("tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray")
LINESTYLES = ("-", "--", "-.", ":")
# Column order and units of metrics.scene_metrics.
METRIC_UNITS = {
    "collision": "-",
    "min_ttc": "s",
    "min_gap": "m",
    "mean_speed": "m/s",
    "efficiency": "-",
    "comfort": "-",
    "safety": "-",
    "reward": "-",
    "lane_changes": "-",
    "action_increment": "m/s^2",
    "boundary_jump": "m/s^2",
    "endpoint_increment": "-",
    "jerk": "m/s^3",
    "collision_front": "-",
    "collision_rear": "-",
    "collision_side": "-",
    "collision_pedestrian": "-",
    "collision_parked": "-",
    "collision_offroad": "-",
}


# ----------------------------------------------------------------------------------- helpers


def _np(x) -> np.ndarray:
    return np.asarray(x)


def _color(name: str, k: int, table: dict[str, str]) -> str:
    return table.get(name, FALLBACK_COLORS[k % len(FALLBACK_COLORS)])


def unwrap_s(s, ring: float) -> np.ndarray:
    """Stations stored modulo the ring period, back to the open road (``-18`` not ``9982``)."""
    s = np.asarray(s, np.float64)
    ring = float(ring)
    return np.where(s > 0.5 * ring, s - ring, s)


def box_corners(x, y, heading, length, half_width) -> np.ndarray:
    """Corners (..., 4, 2) of rectangles centred at (x, y), rotated by ``heading``."""
    x, y, heading, length, half_width = np.broadcast_arrays(
        *(np.asarray(a, np.float64) for a in (x, y, heading, length, half_width))
    )
    u = np.array([1.0, 1.0, -1.0, -1.0])
    w = np.array([1.0, -1.0, -1.0, 1.0])
    du = 0.5 * length[..., None] * u
    dw = half_width[..., None] * w
    c, s = np.cos(heading)[..., None], np.sin(heading)[..., None]
    cx = x[..., None] + du * c - dw * s
    cy = y[..., None] + du * s + dw * c
    return np.stack([cx, cy], axis=-1)


def alive_count(trace) -> int:
    """Number of leading decisions where the scene was running."""
    alive = _np(trace.alive).astype(bool)
    return int(np.argmin(alive)) if not alive.all() else int(alive.size)


def _lane_lines(ax, num_lanes: int, lane_width: float, s_lo: float, s_hi: float):
    """Lane edges (solid) and dividers (dashed) in the (s, l) plane."""
    half = 0.5 * num_lanes * lane_width
    for k in range(num_lanes + 1):
        edge = k in (0, num_lanes)
        ax.axhline(
            half - k * lane_width,
            color="0.3" if edge else "0.6",
            lw=1.2 if edge else 0.8,
            ls="-" if edge else "--",
            zorder=1,
        )
    ax.set_xlim(s_lo, s_hi)


# ------------------------------------------------------------------------------------ Fig. 7


def _fig7_extent(traces: dict, scenario, n_ref: int) -> float:
    """The last station panel (a) shows: past every ego, vehicle and pedestrian by 15 m [m]."""
    ring = float(scenario.params.ring_length)
    ref = next(iter(traces.values()))
    st = scenario.state
    s_hi = max(float(np.max(_np(t.s)[: max(alive_count(t), 1)])) for t in traces.values())
    o_act = _np(st.others.active).astype(bool)
    o_s = unwrap_s(_np(ref.others_s)[:n_ref], ring)
    p_act = _np(st.peds.active).astype(bool)
    p_s = _np(ref.peds_s)[:n_ref]
    s_objects = [s_hi]
    if o_act.any():
        s_objects.append(float(o_s[:, o_act].max()))
    if p_act.any():
        s_objects.append(float(p_s[:, p_act].max()))
    return min(max(s_objects) + 15.0, float(scenario.road.length))


def _fig7_axes(road, lanes: int, width: float, s_max: float):
    """The figure, sized so that the equal-aspect road fills panel (a): ``(fig, ax, axv,
    x_lim, y_lim)``, the road drawn in ``ax``."""
    s_grid = np.linspace(0.0, s_max, 200)
    half = 0.5 * lanes * width
    ex, ey, _ = global_pose(
        road,
        np.concatenate([s_grid, s_grid]),
        np.concatenate([np.full(200, half), np.full(200, -half)]),
    )
    pad = 4.0
    x_lim = (float(ex.min()) - pad, float(ex.max()) + pad)
    y_lim = (float(ey.min()) - pad, float(ey.max()) + pad)
    aspect = (y_lim[1] - y_lim[0]) / max(x_lim[1] - x_lim[0], 1e-6)
    h_a = float(np.clip(8.6 * aspect, 2.5, 8.0))
    fig = plt.figure(figsize=(10, h_a + 3.6))
    gs = fig.add_gridspec(2, 1, height_ratios=[h_a, 2.6])
    ax = fig.add_subplot(gs[0])
    axv = fig.add_subplot(gs[1])
    draw_road(ax, road, lanes, width, s_max=s_max)
    return fig, ax, axv, x_lim, y_lim


def _draw_others(ax, road, ref, state, n_ref: int, ring: float) -> None:
    """Parked cars (rectangles at their first position) and moving vehicles (tracks)."""
    o_act = _np(state.others.active).astype(bool)
    o_park = _np(state.others.parked).astype(bool)
    o_s = unwrap_s(_np(ref.others_s)[:n_ref], ring)
    o_l = _np(ref.others_l)[:n_ref]
    o_yaw = _np(ref.others_yaw)[:n_ref]
    length = _np(state.others.length)
    half_w = _np(state.others.half_width)
    first_park, first_move = True, True
    for k in np.flatnonzero(o_act):
        if o_park[k]:
            x, y, h = global_pose(road, o_s[0, k], o_l[0, k], o_yaw[0, k])
            ax.add_patch(
                Polygon(
                    box_corners(x, y, h, length[k], half_w[k]),
                    closed=True,
                    fc="0.35",
                    ec="k",
                    lw=0.8,
                    zorder=3,
                    label="parked car" if first_park else None,
                )
            )
            first_park = False
        else:
            x, y, _ = global_pose(road, o_s[:, k], o_l[:, k])
            ax.plot(
                x, y, color="0.5", lw=1.0, zorder=2, label="other vehicle" if first_move else None
            )
            first_move = False


def _draw_pedestrians(ax, road, ref, state, n_ref: int, step: int, peds_every: float) -> None:
    """Pedestrians: track (thin) and positions every ``step`` decisions."""
    p_act = _np(state.peds.active).astype(bool)
    p_s = _np(ref.peds_s)[:n_ref]
    p_l = _np(ref.peds_l)[:n_ref]
    t_marks = np.arange(0, n_ref, step)
    first = True
    for m in np.flatnonzero(p_act):
        x, y, _ = global_pose(road, p_s[:, m], p_l[:, m])
        ax.plot(x, y, color="darkorange", lw=0.8, alpha=0.7, zorder=2)
        ax.scatter(
            x[t_marks],
            y[t_marks],
            s=18,
            color="darkorange",
            ec="k",
            lw=0.4,
            zorder=4,
            label=f"pedestrian (every {peds_every:g} s)" if first else None,
        )
        first = False


def _draw_ego_paths(ax, road, traces: dict, step: int) -> None:
    """Each style's ego path, a marker every ``step`` decisions, an X where it crashed, and the
    ego's start."""
    for k, (name, tr) in enumerate(traces.items()):
        n = max(alive_count(tr), 1)
        x, y, _ = global_pose(road, _np(tr.s)[:n], _np(tr.l)[:n])
        col = _color(name, k, STYLE_COLORS)
        crashed = bool(np.any(_np(tr.crashed)[:n]))
        ax.plot(
            x,
            y,
            color=col,
            lw=2.6 - 0.6 * k,
            ls=LINESTYLES[k % 4],
            zorder=5 + k,
            label=f"{name}" + (" (collision)" if crashed else ""),
        )
        marks = np.arange(0, n, step)
        ax.scatter(x[marks], y[marks], s=14, color=col, zorder=5 + k)
        if crashed:
            ax.scatter(x[-1:], y[-1:], marker="X", s=80, color=col, ec="k", zorder=9)
    ref = next(iter(traces.values()))
    x0, y0, _ = global_pose(road, _np(ref.s)[0], _np(ref.l)[0])
    ax.scatter([x0], [y0], marker="s", s=40, color="crimson", ec="k", zorder=10, label="ego start")


def _draw_style_speeds(axv, traces: dict, v_ref: float) -> None:
    """Panel (b): each style's speed over time and the reference speed."""
    for k, (name, tr) in enumerate(traces.items()):
        n = max(alive_count(tr), 1)
        t = np.arange(n) * DECISION_PERIOD
        axv.plot(
            t,
            _np(tr.v)[:n],
            color=_color(name, k, STYLE_COLORS),
            lw=2.2 - 0.5 * k,
            ls=LINESTYLES[k % 4],
            label=name,
        )
    axv.axhline(v_ref, color="0.4", lw=0.9, ls=":", label=f"reference speed {v_ref:g} m/s")
    axv.set_xlabel("time [s]")
    axv.set_ylabel("speed [m/s]")
    axv.set_title("(b) speed profiles")
    v_top = max(
        [v_ref] + [float(np.max(_np(tr.v)[: max(alive_count(tr), 1)])) for tr in traces.values()]
    )
    axv.set_ylim(-0.03 * v_top, 1.35 * v_top)  # headroom for the legend above the curves
    axv.grid(alpha=0.3)
    axv.legend(loc="upper center", fontsize=9, ncol=len(traces) + 1)


def fig7_styles(traces: dict, scenario, peds_every: float = 5.0):
    """Fig. 7: (a) the styles' ego paths on the S-road in the global frame, (b) their speeds.

    Args:
        traces: style name ("cautious", "moderate", "agile", ...) -> Trace of
            ``curved_overtaking`` (only the alive decisions are drawn).
        scenario: the :class:`~jaxplan.evaluation.scenarios.Scenario` (road, params, state).
        peds_every: pedestrians (and the egos) are marked every this many seconds [s].
    """
    road = scenario.road
    params = scenario.params
    lanes, width = int(round(float(params.num_lanes))), float(params.lane_width)
    ring = float(params.ring_length)
    ref = next(iter(traces.values()))
    n_ref = max(alive_count(t) for t in traces.values())
    s_max = _fig7_extent(traces, scenario, n_ref)
    fig, ax, axv, x_lim, y_lim = _fig7_axes(road, lanes, width, s_max)
    _draw_others(ax, road, ref, scenario.state, n_ref, ring)
    step = max(int(round(peds_every / DECISION_PERIOD)), 1)
    _draw_pedestrians(ax, road, ref, scenario.state, n_ref, step, peds_every)
    _draw_ego_paths(ax, road, traces, step)
    ax.set_xlim(*x_lim)
    ax.set_ylim(*y_lim)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(
        f"(a) decided trajectories of the styles (global frame; dots every {peds_every:g} s)"
    )
    ax.grid(alpha=0.25)
    ax.legend(loc="best", fontsize=9, framealpha=0.9)
    _draw_style_speeds(axv, traces, float(params.v_ref))
    fig.tight_layout()
    return fig


# ------------------------------------------------------------------------------------ Fig. 9


def _fig9_planners(axes, traces: dict, increments: dict, human: int):
    """Panels (a)-(d), one line per planner: ``(legend handles, s_lo, s_hi, t_max)``."""
    ax_h, ax_hl, ax_p, ax_v, ax_i = axes
    handles = []
    s_lo, s_hi = np.inf, -np.inf
    t_max = 0.0
    for k, (name, tr) in enumerate(traces.items()):
        col = _color(name, k, PLANNER_COLORS)
        n = max(alive_count(tr), 1)
        t = np.arange(n) * DECISION_PERIOD
        t_max = max(t_max, float(t[-1]))
        hv = _np(tr.others_v)[:n, human]
        hl = _np(tr.others_l)[:n, human]
        ax_h.plot(t, hv, color=col, lw=1.8)
        ax_hl.plot(t, hl, color=col, lw=1.2, ls="--")
        s = _np(tr.s)[:n]
        ax_p.plot(s, _np(tr.l)[:n], color=col, lw=1.8, marker=".", ms=4)
        s_lo, s_hi = min(s_lo, float(s.min())), max(s_hi, float(s.max()))
        ax_v.plot(t, _np(tr.v)[:n], color=col, lw=1.8, marker=".", ms=4)
        inc = np.asarray(increments[name])[: n - 1]
        ax_i.plot(t[1:], inc, color=col, lw=1.5, marker=".", ms=5)
        crashed = bool(np.any(_np(tr.crashed)[:n]))
        handles.append(
            Line2D([], [], color=col, lw=2.0, label=name + (" (collision)" if crashed else ""))
        )
    return handles, s_lo, s_hi, t_max


def _fig9_human_path(ax_p, traces: dict, human: int, ring: float, s_lo, s_hi, handles):
    """The human driver's path in (b) for context (first planner's trace): ``(s_lo, s_hi)``."""
    if traces:
        tr = next(iter(traces.values()))
        n = max(alive_count(tr), 1)
        hs = unwrap_s(_np(tr.others_s)[:n, human], ring)
        ax_p.plot(hs, _np(tr.others_l)[:n, human], color="0.35", lw=1.6, ls=":", zorder=2)
        s_lo, s_hi = min(s_lo, float(hs.min())), max(s_hi, float(hs.max()))
        handles.append(
            Line2D(
                [],
                [],
                color="0.35",
                lw=1.6,
                ls=":",
                label=f"human driver No. 2 path (with {next(iter(traces))})",
            )
        )
    return s_lo, s_hi


def _fig9_label(axes, lanes: int, width: float, s_lo, s_hi, v_ref: float) -> None:
    """Titles, labels, lane lines and grids of panels (a)-(d)."""
    ax_h, ax_hl, ax_p, ax_v, ax_i = axes
    ax_h.set_title("(a) human driver (No. 2): speed (solid), lateral offset (dashed)", fontsize=10)
    ax_h.set_xlabel("time [s]")
    ax_h.set_ylabel("speed [m/s]")
    ax_hl.set_ylabel("lateral offset l [m]")
    half = 0.5 * lanes * width
    ax_hl.set_ylim(-half, half)
    ax_h.grid(alpha=0.3)
    ax_h.legend(
        handles=[
            Line2D([], [], color="0.3", lw=1.8, label="speed"),
            Line2D([], [], color="0.3", lw=1.2, ls="--", label="lateral offset"),
        ],
        loc="lower right",
        fontsize=8,
    )

    if np.isfinite(s_lo):
        _lane_lines(ax_p, lanes, width, s_lo - 5.0, s_hi + 5.0)
    ax_p.set_ylim(-half - 0.5, half + 0.5)
    ax_p.set_title("(b) ego path in the road frame", fontsize=10)
    ax_p.set_xlabel("station s [m]")
    ax_p.set_ylabel("lateral offset l [m]")
    ax_p.grid(alpha=0.3)

    ax_v.set_title("(c) ego speed", fontsize=10)
    ax_v.set_xlabel("time [s]")
    ax_v.set_ylabel("speed [m/s]")
    ax_v.axhline(v_ref, color="0.4", lw=0.9, ls=":")
    ax_v.grid(alpha=0.3)

    ax_i.set_title(r"(d) action increment $|\Delta \bar a_\tau| + |\Delta \bar a_n|$", fontsize=10)
    ax_i.set_xlabel("time [s]")
    ax_i.set_ylabel("action increment [m/s$^2$]")
    ax_i.grid(alpha=0.3)


def _fig9_times(ax_t, traces: dict, times: dict) -> None:
    """Panel (e): the decision computing time of each planner ``times`` has [ms]."""
    ax_t.set_title("(e) decision computing time", fontsize=10)
    ax_t.set_xlabel("time [s]")
    ax_t.set_ylabel("computing time [ms]")
    ax_t.grid(alpha=0.3)
    drawn = []
    for k, (name, tr) in enumerate(traces.items()):
        if name not in times:
            continue
        ms = 1e3 * np.asarray(times[name], np.float64).reshape(-1)
        n = min(max(alive_count(tr), 1), ms.size)
        t = np.arange(n) * DECISION_PERIOD
        ax_t.plot(t, ms[:n], color=_color(name, k, PLANNER_COLORS), lw=1.5, marker=".", ms=5)
        drawn.append(ms[:n])
    if drawn:
        allv = np.concatenate(drawn)
        pos = allv[allv > 0]
        if pos.size and pos.max() / pos.min() > 30.0:
            ax_t.set_yscale("log")
        else:
            ax_t.set_ylim(bottom=0.0)
    else:
        ax_t.text(
            0.5,
            0.5,
            "no timings given",
            ha="center",
            va="center",
            transform=ax_t.transAxes,
            color="0.4",
        )


def fig9_interaction(traces: dict, times: dict, scenario, increments: dict, human: int = 0):
    """Fig. 9: the interaction with the human driver, per planner.

    Panels: (a) the human driver's (``others_*[:, human]``, the paper's vehicle No. 2) speed and
    lateral offset; (b) the ego path (s, l) with the lane lines; (c) the ego speed; (d) the action
    increment per decision (``increments``); (e) the decision computing time.

    Args:
        traces: planner name ("learned", "rule-based", "IDM+MOBIL", ...) -> Trace.
        times: planner name -> (T,) seconds per decision; planners missing here are skipped in
            (e).
        scenario: the interaction :class:`~jaxplan.evaluation.scenarios.Scenario`.
        increments: planner name -> (T - 1,) action increment per decision pair [m/s^2]
            (``jaxplan.evaluation.metrics.action_increment``).
    """
    params = scenario.params
    lanes, width = int(round(float(params.num_lanes))), float(params.lane_width)
    ring = float(params.ring_length)
    fig, axes = plt.subplots(3, 2, figsize=(11, 10.5))
    ax_h, ax_p, ax_v, ax_i, ax_t, ax_leg = axes.ravel()
    ax_hl = ax_h.twinx()
    panels = (ax_h, ax_hl, ax_p, ax_v, ax_i)
    handles, s_lo, s_hi, t_max = _fig9_planners(panels, traces, increments, human)
    s_lo, s_hi = _fig9_human_path(ax_p, traces, human, ring, s_lo, s_hi, handles)
    _fig9_label(panels, lanes, width, s_lo, s_hi, float(params.v_ref))
    _fig9_times(ax_t, traces, times)
    for a in (ax_h, ax_v, ax_i, ax_t):
        a.set_xlim(0.0, max(t_max, DECISION_PERIOD))
    top = max(ax_i.get_ylim()[1], 0.1)
    ax_i.set_ylim(-0.03 * top, top)  # a constant-zero increment stays visible

    ax_leg.axis("off")
    ax_leg.legend(
        handles=handles,
        loc="center",
        fontsize=11,
        title="planner",
        title_fontsize=11,
        frameon=False,
    )
    fig.suptitle("Interaction with the human driver (vehicle No. 2)")
    fig.tight_layout()
    return fig


# ------------------------------------------------------------------------------------ Pareto


def pareto_front(x, y) -> np.ndarray:
    """Indices of the non-dominated points (maximising both x and y), sorted by x."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    ok = np.flatnonzero(np.isfinite(x) & np.isfinite(y))
    keep = []
    for i in ok:
        dominated = np.any((x[ok] >= x[i]) & (y[ok] >= y[i]) & ((x[ok] > x[i]) | (y[ok] > y[i])))
        if not dominated:
            keep.append(i)
    keep = np.asarray(keep, int)
    return keep[np.argsort(x[keep], kind="stable")]


def _annotate_styles(ax, lam_e, lam_c, eff, com, tol: float) -> None:
    """The paper's styles at the nearest grid point within ``tol`` in (lambda_e, lambda_c)."""
    for name, (we, wc) in STYLE_WEIGHTS.items():
        if lam_e.size == 0:
            break
        d = np.hypot(lam_e - we, lam_c - wc)
        i = int(np.argmin(d))
        if d[i] > tol or not (np.isfinite(eff[i]) and np.isfinite(com[i])):
            continue
        ax.annotate(
            f"{name}\n({lam_e[i]:.2g}/{lam_c[i]:.2g})",
            (eff[i], com[i]),
            xytext=(12, 12),
            textcoords="offset points",
            fontsize=9,
            color=STYLE_COLORS[name],
            fontweight="bold",
            bbox=dict(boxstyle="round,pad=0.2", fc="white", ec=STYLE_COLORS[name], alpha=0.85),
            arrowprops=dict(arrowstyle="-", color=STYLE_COLORS[name], lw=1.2),
            zorder=6,
        )
        ax.scatter(
            eff[i : i + 1],
            com[i : i + 1],
            marker="*",
            s=120,
            color=STYLE_COLORS[name],
            ec="k",
            lw=0.6,
            zorder=5,
        )


def _pareto_legend(lo: float, hi: float, col: np.ndarray) -> list:
    """Legend handles: the front, the smallest and largest safety marker, the collision edge."""
    return [
        Line2D(
            [],
            [],
            color="k",
            ls="--",
            marker="o",
            mfc="none",
            ms=10,
            label="Pareto front (max. both)",
        ),
        Line2D(
            [],
            [],
            ls="",
            marker="o",
            color="0.6",
            mec="0.2",
            ms=5,
            label=f"safety F = {lo:.3g} (small)",
        ),
        Line2D(
            [],
            [],
            ls="",
            marker="o",
            color="0.6",
            mec="0.2",
            ms=12,
            label=f"safety F = {hi:.3g} (large)",
        ),
        Line2D(
            [],
            [],
            ls="",
            marker="o",
            color="0.6",
            mec=(0.85, 0.1, 0.1),
            mew=2.5,
            ms=9,
            label=f"collisions (max rate {np.nanmax(col) if col.size else 0:.2g})",
        ),
    ]


def pareto(
    lam_e, lam_c, efficiency, comfort, safety, collision, tol: float = 0.15, planner: str = ""
):
    """Efficiency vs comfort over a (lambda_e, lambda_c) grid, with the Pareto front.

    All arguments are 1-D arrays over the grid points (means over scenes). Colour: the weight
    share ``lambda_e / (lambda_e + lambda_c)``; marker area: the mean safety F; a red edge whose
    width grows with the collision rate. The paper's styles are annotated at the nearest grid
    point when one lies within ``tol`` of it in (lambda_e, lambda_c). ``planner`` names the
    planner in the title.
    """
    lam_e, lam_c, eff, com, saf, col = (
        np.asarray(a, np.float64).reshape(-1)
        for a in (lam_e, lam_c, efficiency, comfort, safety, collision)
    )
    share = lam_e / np.maximum(lam_e + lam_c, 1e-12)
    fin = np.isfinite(saf)
    lo, hi = (float(saf[fin].min()), float(saf[fin].max())) if fin.any() else (0.0, 1.0)
    size = 40.0 + 160.0 * (np.nan_to_num(saf, nan=lo) - lo) / max(hi - lo, 1e-9)
    crash = np.nan_to_num(col) > 0
    edge = np.where(
        crash[:, None], np.array([[0.85, 0.1, 0.1, 1.0]]), np.array([[0.2, 0.2, 0.2, 1.0]])
    )
    lw = np.where(crash, 1.0 + 3.0 * np.clip(np.nan_to_num(col), 0.0, 1.0), 0.5)

    fig, ax = plt.subplots(figsize=(8, 6))
    sc = ax.scatter(
        eff,
        com,
        c=share,
        cmap="viridis",
        vmin=0.0,
        vmax=1.0,
        s=size,
        edgecolors=edge,
        linewidths=lw,
        zorder=3,
    )
    cb = fig.colorbar(sc, ax=ax)
    cb.set_label(r"$\lambda_e / (\lambda_e + \lambda_c)$ [-]")
    front = pareto_front(eff, com)
    if front.size:
        ax.plot(eff[front], com[front], color="k", lw=1.2, ls="--", zorder=2)
        ax.scatter(
            eff[front],
            com[front],
            s=size[front] + 90.0,
            facecolors="none",
            edgecolors="k",
            linewidths=1.4,
            zorder=4,
        )
    _annotate_styles(ax, lam_e, lam_c, eff, com, tol)
    handles = _pareto_legend(lo, hi, col)
    ax.legend(handles=handles, loc="best", fontsize=8, framealpha=0.9)
    ax.set_xlabel("efficiency E (mean per decision) [-]")
    ax.set_ylabel("comfort C (mean per decision) [-]")
    who = f"{planner}: " if planner else ""
    ax.set_title(who + r"style sweep over ($\lambda_e$, $\lambda_c$): efficiency vs comfort")
    ax.grid(alpha=0.3)
    ax.margins(0.12)
    fig.tight_layout()
    return fig


def sweep_speed(lines: dict) -> plt.Figure:
    """Mean speed against lambda_e, one line per planner: the style sweep's target quantity.

    ``lines`` maps a planner's name to ``(grid, per, mean, rise)``
    (``jaxplan.evaluation.seeds.speed_lines`` of its sweep): the lambda_e values, for each the
    mean speeds over the grid's lambda_c values [m/s], their mean, and the rise of the mean from
    the smallest to the largest lambda_e [-]. Each line is the mean; the band spans the smallest
    to the largest; the legend gives the rise.
    """
    fig, ax = plt.subplots(figsize=(7.0, 4.4))
    for k, (name, (grid, per, mean, rise)) in enumerate(lines.items()):
        colour = _color(name, k, PLANNER_COLORS)
        label = f"{name} ({100.0 * rise:+.1f}%)"
        ax.plot(grid, mean, "o-", color=colour, lw=1.6, ms=4, label=label)
        lo, hi = np.array([p.min() for p in per]), np.array([p.max() for p in per])
        ax.fill_between(grid, lo, hi, color=colour, alpha=0.15, lw=0)
    ax.set_xlabel(r"$\lambda_e$ [-]")
    ax.set_ylabel("mean speed [m/s]")
    ax.set_title(r"Style sweep: mean speed (mean and range over $\lambda_c$)")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=9)
    fig.tight_layout()
    return fig


# ------------------------------------------------------------------------------------- table


def _fmt(x) -> str:
    if x is None:
        return "–"
    if isinstance(x, dict) and "mean" in x:
        m = _fmt(x["mean"])
        return m if x.get("std") is None else f"{m} ± {_fmt(x['std'])}"
    try:
        v = float(x)
    except (TypeError, ValueError):
        return str(x)
    if math.isnan(v):
        return "nan"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return f"{v:.3g}"


def metrics_table(metrics: dict) -> str:
    """Markdown table of ``scenario -> planner -> metric -> value`` (value: float or mean/std).

    Rows are (scenario, planner); columns the metric names of ``metrics.scene_metrics`` in its
    order (with units), then any other names in order of appearance. 3 significant digits;
    ``mean ± std`` for a dict value with "mean" and "std".
    """
    names: list[str] = []
    for per_planner in metrics.values():
        for row in per_planner.values():
            for key in row:
                if key not in names:
                    names.append(key)
    order = [k for k in METRIC_UNITS if k in names] + [k for k in names if k not in METRIC_UNITS]
    head = ["scenario", "planner"] + [
        f"{k} [{METRIC_UNITS[k]}]" if k in METRIC_UNITS else k for k in order
    ]
    lines = [
        "| " + " | ".join(head) + " |",
        "|" + "|".join(["---"] * 2 + ["---:"] * len(order)) + "|",
    ]
    for scen, per_planner in metrics.items():
        for planner, row in per_planner.items():
            cells = [str(scen), str(planner)] + [_fmt(row.get(k)) for k in order]
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"

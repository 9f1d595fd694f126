"""An animated GIF of one scenario's trace in the global frame, the camera following the ego.

Each frame is one decision: the road and lanes, the ego (red, oriented by the road heading plus
its yaw), the other vehicles (grey; parked darker), the pedestrians (dots), the candidate fan
(thin) and the chosen trajectory (thick) of that decision, and a time label.
Host-only: nothing jitted imports this module.
"""

from __future__ import annotations

import dataclasses
import pathlib

import matplotlib

__all__ = ["LOOK_AHEAD", "WINDOW", "animate"]

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection, PolyCollection  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402
from PIL import Image  # noqa: E402

from jaxplan.viz.figures import DECISION_PERIOD, alive_count, box_corners, unwrap_s  # noqa: E402
from jaxplan.viz.traversal import global_pose  # noqa: E402

WINDOW = (60.0, 30.0)  # camera window, width x height [m]
LOOK_AHEAD = 5.0  # camera centre ahead of the ego along its heading [m]


def _road_lines(road, num_lanes: int, lane_width: float, s_lo: float, s_hi: float):
    """Lane edges and dividers as polylines (extended beyond the road's ends if needed)."""
    s = np.arange(s_lo, s_hi + 0.5, 0.5)
    half = 0.5 * num_lanes * lane_width
    edges, dividers = [], []
    for k in range(num_lanes + 1):
        x, y, _ = global_pose(road, s, np.full(s.shape, half - k * lane_width))
        (edges if k in (0, num_lanes) else dividers).append(np.stack([x, y], -1))
    return edges, dividers


def _global_scene(scenario, tr: dict, n: int) -> dict:
    """The first ``n`` decisions of trace ``tr`` (field -> array) in global coordinates: the
    ego's pose and box, the others' boxes, the pedestrians, and the candidate fan if traced."""
    road, params, st = scenario.road, scenario.params, scenario.state
    lanes, width = int(round(float(params.num_lanes))), float(params.lane_width)
    ring = float(params.ring_length)
    g = {}
    ex, ey, eh = global_pose(road, tr["s"][:n], tr["l"][:n], tr["yaw"][:n])
    g["ego"] = (ex, ey, eh)
    g["ego_box"] = box_corners(ex, ey, eh, float(params.ego_length), float(params.ego_half_width))
    g["o_act"] = np.asarray(st.others.active).astype(bool)
    g["o_park"] = np.asarray(st.others.parked).astype(bool)
    o_s = unwrap_s(tr["others_s"][:n], ring)
    ox, oy, oh = global_pose(road, o_s, tr["others_l"][:n], tr["others_yaw"][:n])
    g["o_box"] = box_corners(
        ox, oy, oh, np.asarray(st.others.length), np.asarray(st.others.half_width)
    )  # (n, N, 4, 2)
    g["p_act"] = np.asarray(st.peds.active).astype(bool)
    g["peds"] = global_pose(road, tr["peds_s"][:n], tr["peds_l"][:n])[:2]
    g["has_fan"] = tr["fan_s"].ndim == 4 and tr["fan_s"].shape[-1] > 1
    if g["has_fan"]:
        fx, fy, _ = global_pose(road, tr["fan_s"][:n], tr["fan_l"][:n])  # (n, Cp, Cs, K)
        fan = np.stack([fx, fy], -1)
        act = tr["action"][:n].astype(int)
        g["chosen"] = fan[np.arange(n), act[:, 0], act[:, 1]]  # (n, K, 2)
        g["fan"] = fan.reshape(n, -1, fan.shape[-2], 2)
        # Candidates ending outside the road (e.g. the masked third lane of a two-lane road).
        half = 0.5 * lanes * width
        g["off"] = np.abs(tr["fan_l"][:n, ..., -1].reshape(n, -1)) > half + 0.25
    return g


def _artists(ax, scenario, tr: dict, n: int, g: dict) -> dict:
    """The road (static) and the artists each frame updates, drawn into ``ax``."""
    road, params = scenario.road, scenario.params
    lanes, width = int(round(float(params.num_lanes))), float(params.lane_width)
    s_all = tr["s"][:n]
    s_lo = float(s_all.min()) - WINDOW[0]
    s_hi = min(float(s_all.max()) + WINDOW[0], float(road.length) + WINDOW[0])
    edges, dividers = _road_lines(road, lanes, width, s_lo, s_hi)
    ax.add_collection(LineCollection(edges, colors="0.25", linewidths=1.2, zorder=1))
    ax.add_collection(
        LineCollection(dividers, colors="0.6", linewidths=0.8, linestyles="--", zorder=1)
    )
    a = {"others": PolyCollection([], closed=True, edgecolors="k", linewidths=0.5, zorder=3)}
    ax.add_collection(a["others"])
    a["colours"] = np.where(
        g["o_park"][:, None], np.array([[0.3, 0.3, 0.3, 1.0]]), np.array([[0.7, 0.7, 0.7, 1.0]])
    )
    a["fan"] = LineCollection([], colors="tab:blue", linewidths=0.6, alpha=0.5, zorder=2)
    ax.add_collection(a["fan"])
    a["fan_off"] = LineCollection(
        [], colors="0.6", linewidths=0.5, linestyles=":", alpha=0.6, zorder=2
    )
    ax.add_collection(a["fan_off"])
    (a["chosen"],) = ax.plot([], [], color="tab:green", lw=2.2, zorder=4)
    a["ego"] = Polygon(g["ego_box"][0], closed=True, fc="red", ec="k", lw=0.6, zorder=5)
    ax.add_patch(a["ego"])
    a["peds"] = ax.scatter([], [], s=18, color="darkorange", ec="k", lw=0.3, zorder=5)
    a["label"] = ax.text(
        0.02,
        0.95,
        "",
        transform=ax.transAxes,
        ha="left",
        va="top",
        fontsize=8,
        bbox=dict(boxstyle="round,pad=0.2", fc="white", ec="0.7", alpha=0.85),
        zorder=6,
    )
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]", fontsize=8)
    ax.set_ylabel("y [m]", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.set_title(f"{scenario.name}: ego (red), chosen (green), candidates (blue)", fontsize=8)
    return a


def _draw_frame(ax, a: dict, g: dict, tr: dict, t: int, alive: int) -> None:
    """Moves the artists to decision ``t`` and the camera to the ego."""
    a["ego"].set_xy(g["ego_box"][t])
    o_act, p_act = g["o_act"], g["p_act"]
    a["others"].set_verts(list(g["o_box"][t, o_act]))
    a["others"].set_facecolors(a["colours"][o_act])
    if p_act.any():
        px, py = g["peds"]
        a["peds"].set_offsets(np.stack([px[t, p_act], py[t, p_act]], -1))
    if g["has_fan"]:
        fan, off, chosen = g["fan"], g["off"], g["chosen"]
        a["fan"].set_segments(list(fan[t][~off[t]]))
        a["fan_off"].set_segments(list(fan[t][off[t]]))
        a["chosen"].set_data(chosen[t, :, 0], chosen[t, :, 1])
    crashed_at = np.flatnonzero(tr["crashed"][: g["ego_box"].shape[0]])
    note = ""
    if crashed_at.size and t >= crashed_at[0]:
        note = "  COLLISION"
    elif t >= alive:
        note = "  (ended)"
    a["label"].set_text(f"t = {t * DECISION_PERIOD:4.1f} s   v = {tr['v'][t]:4.1f} m/s{note}")
    ex, ey, eh = g["ego"]
    cx = ex[t] + LOOK_AHEAD * np.cos(eh[t])
    cy = ey[t] + LOOK_AHEAD * np.sin(eh[t])
    ax.set_xlim(cx - 0.5 * WINDOW[0], cx + 0.5 * WINDOW[0])
    ax.set_ylim(cy - 0.5 * WINDOW[1], cy + 0.5 * WINDOW[1])


def animate(
    scenario,
    trace,
    path,
    fps: int = 6,
    max_frames: int | None = None,
    dpi: int = 70,
    figsize: tuple[float, float] = (6.0, 3.5),
):
    """Writes an animated GIF of ``trace`` (one scenario) to ``path``; returns the path.

    Frames: the alive decisions plus one (the frozen scene after a collision), at most
    ``max_frames``.
    """
    tr = {f.name: np.asarray(getattr(trace, f.name)) for f in dataclasses.fields(trace)}
    T = tr["s"].shape[0]
    alive = alive_count(trace)
    n = min(T, alive + 1)
    if max_frames is not None:
        n = max(1, min(n, int(max_frames)))
    g = _global_scene(scenario, tr, n)  # everything in global coordinates up front
    fig, ax = plt.subplots(figsize=figsize, dpi=dpi)
    fig.subplots_adjust(left=0.1, right=0.98, bottom=0.14, top=0.9)
    a = _artists(ax, scenario, tr, n, g)

    # One draw per frame, read straight from the canvas: FuncAnimation + PillowWriter drew every
    # frame twice (its draw_idle, then savefig's own draw), half of the GIF's time
    # (docs/experiments/perf_history.md, "The GIFs").
    images = []
    for t in range(n):
        _draw_frame(ax, a, g, tr, t, alive)
        fig.canvas.draw()
        rgba = np.asarray(fig.canvas.buffer_rgba())
        images.append(Image.fromarray(rgba[..., :3].copy(), "RGB"))  # opaque: as PillowWriter
    plt.close(fig)
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images[0].save(
        path,
        format="GIF",
        save_all=True,
        append_images=images[1:],
        duration=int(1000 / fps),
        loop=0,
    )
    return path

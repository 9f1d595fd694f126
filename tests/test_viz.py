"""Section 4 figures and the GIF animation, on short real traces of the IDM+MOBIL planner."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")

import jax  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from jaxplan import config as cfglib  # noqa: E402
from jaxplan.evaluation import metrics as mt  # noqa: E402
from jaxplan.evaluation import planners as pl  # noqa: E402
from jaxplan.evaluation import rollout as ro  # noqa: E402
from jaxplan.evaluation import scenarios as sc  # noqa: E402
from jaxplan.geometry import road as rd  # noqa: E402
from jaxplan.sim.distribution import env_from_config  # noqa: E402
from jaxplan.viz import figures as fg  # noqa: E402
from jaxplan.viz.animate import animate  # noqa: E402
from jaxplan.viz.traversal import global_pose  # noqa: E402

T = 6  # decisions per test trace


def _trace(scen):
    plan = pl.idm_mobil_planner(scen.env)
    run = jax.jit(lambda st, k: ro.rollout(scen.env, plan, st, scen.params, k, T))
    return jax.tree.map(np.asarray, run(scen.state, jax.random.PRNGKey(0)))


@pytest.fixture(scope="module")
def runs():
    cfg = cfglib.parse_args([])[0]
    env, base = env_from_config(cfg)
    curved = sc.curved_overtaking(env, base, "moderate")
    inter = sc.interaction(env, base)
    return {"curved": (curved, _trace(curved)), "interaction": (inter, _trace(inter))}


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _has_unit(label: str) -> bool:
    return "[" in label and "]" in label


def test_fig7_styles(runs):
    scen, tr = runs["curved"]
    fig = fg.fig7_styles({"cautious": tr, "moderate": tr, "agile": tr}, scen)
    assert isinstance(fig, Figure)
    ax_a, ax_b = fig.axes
    assert "[m]" in ax_a.get_xlabel() and "[m]" in ax_a.get_ylabel()
    assert "[s]" in ax_b.get_xlabel() and "[m/s]" in ax_b.get_ylabel()
    labels = [t.get_text() for t in ax_a.get_legend().get_texts()]
    for name in ("cautious", "moderate", "agile", "parked car"):
        assert any(name in s for s in labels), labels
    assert any("pedestrian" in s for s in labels)
    assert len(ax_a.patches) == 2  # the two parked cars
    assert ax_a.get_aspect() == 1.0
    speed_lines = [ln for ln in ax_b.get_lines() if ln.get_label() in ("cautious", "agile")]
    assert len(speed_lines) == 2 and len(speed_lines[0].get_xdata()) == T


def test_fig9_interaction(runs):
    scen, tr = runs["interaction"]
    times = {"learned": np.full(T, 2e-3), "rule-based": np.full(T, 2e-2)}
    traces = {"learned": tr, "rule-based": tr, "IDM+MOBIL": tr}
    inc = {k: np.asarray(mt.action_increment(t.a_tau, t.a_n)) for k, t in traces.items()}
    fig = fg.fig9_interaction(traces, times, scen, inc)
    assert isinstance(fig, Figure)
    panels = [ax for ax in fig.axes if ax.get_title().startswith("(")]
    assert [ax.get_title()[:3] for ax in panels] == ["(a)", "(b)", "(c)", "(d)", "(e)"]
    for ax in panels:
        assert _has_unit(ax.get_xlabel()) and _has_unit(ax.get_ylabel()), ax.get_title()
    assert "[s]" in panels[0].get_xlabel() and "[m]" in panels[1].get_xlabel()
    assert len(panels[4].get_lines()) == 2  # IDM+MOBIL has no timings: skipped
    assert np.allclose(panels[4].get_lines()[1].get_ydata(), 20.0)  # ms
    legend = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    texts = {t.get_text() for lg in legend for t in lg.get_texts()}
    assert {"learned", "rule-based", "IDM+MOBIL"} <= texts
    # (d) matches metrics.py's action increment.
    inc = panels[3].get_lines()[0].get_ydata()
    m = mt.scene_metrics(tr, 0.1, scen.params.num_lanes, scen.params.lane_width)
    assert len(inc) == T - 1
    assert np.isclose(np.mean(inc), float(m["action_increment"]), rtol=1e-4, atol=1e-6)


def test_unwrap_and_extrapolation():
    assert np.allclose(fg.unwrap_s([9982.0, 5.0], 10_000.0), [-18.0, 5.0])
    # Beyond the ends of a straight road a point moves on along the road (x = s).
    x, y, h = global_pose(rd.straight(100.0), np.array([-10.0, 50.0, 110.0]), 2.0)
    assert np.allclose(x, [-10.0, 50.0, 110.0], atol=1e-4) and np.allclose(y, 2.0, atol=1e-4)
    assert x.dtype == np.float64 and x.shape == (3,)
    road = rd.s_curve()
    s = np.linspace(0.0, float(road.length), 97)
    l = np.linspace(-4.0, 4.0, 97)
    xs, ys, hs = global_pose(road, s, l, 0.1)
    xj, yj, hj = rd.frenet_to_cartesian(road, s, l, np.full(97, 0.1))
    assert np.allclose(xs, xj, atol=1e-3) and np.allclose(ys, yj, atol=1e-3)
    assert np.allclose(hs, hj, atol=1e-5)
    # 20 m past the end: the end pose plus 20 m along the end heading.
    end = float(road.length)
    xe, ye, he = global_pose(road, np.array([end, end + 20.0]), 0.0)
    np.testing.assert_allclose(
        [xe[1], ye[1]], [xe[0] + 20.0 * np.cos(he[0]), ye[0] + 20.0 * np.sin(he[0])], atol=1e-3
    )
    c = fg.box_corners(0.0, 0.0, np.pi / 2, 4.0, 1.0)
    assert np.allclose(np.sort(c[:, 1]), [-2, -2, 2, 2]) and np.allclose(np.abs(c[:, 0]), 1.0)


def test_pareto():
    assert list(fg.pareto_front([1, 2, 3, 2], [3, 2, 1, 1])) == [0, 1, 2]
    le, lc = np.meshgrid(np.linspace(0.2, 0.8, 3), np.linspace(0.3, 0.8, 3))
    le, lc = le.ravel(), lc.ravel()
    eff = le / (le + lc)
    com = 1.0 - eff**2
    fig = fg.pareto(le, lc, eff, com, 1.0 - 0.2 * le, np.where(le > 0.7, 0.1, 0.0))
    assert isinstance(fig, Figure)
    ax = fig.axes[0]
    assert len(fig.axes) == 2  # with the colorbar
    assert _has_unit(ax.get_xlabel()) and _has_unit(ax.get_ylabel())
    notes = " ".join(t.get_text() for t in ax.texts)
    assert "cautious" in notes and "moderate" in notes and "agile" in notes
    assert ax.get_legend() is not None


def test_metrics_table(runs):
    metrics = {}
    for name, (scen, tr) in runs.items():
        m = mt.scene_metrics(tr, 0.1, scen.params.num_lanes, scen.params.lane_width)
        m = {k: float(v) for k, v in m.items()}
        metrics[name] = {"IDM+MOBIL": m, "copy": {k: {"mean": v, "std": 0.5} for k, v in m.items()}}
    table = fg.metrics_table(metrics)
    lines = table.strip().splitlines()
    assert len(lines) == 2 + 4  # header, rule, one row per (scenario, planner)
    header = lines[0]
    for key in metrics["curved"]["IDM+MOBIL"]:
        assert key in header
    speed = metrics["interaction"]["IDM+MOBIL"]["mean_speed"]
    assert f"{speed:.3g}" in table and f"{speed:.3g} ± 0.5" in table
    assert lines[2].startswith("| curved | IDM+MOBIL |")
    assert all(len(ln.split("|")) == len(header.split("|")) for ln in lines)


def test_animate(runs, tmp_path):
    from PIL import Image

    for name, (scen, tr) in runs.items():
        path = animate(scen, tr, tmp_path / f"{name}.gif")
        with Image.open(path) as im:
            assert im.format == "GIF" and im.n_frames == T  # all alive (+1 capped at T)
    path = animate(
        runs["curved"][0], runs["curved"][1], tmp_path / "short.gif", max_frames=3, fps=5
    )
    with Image.open(path) as im:
        assert im.n_frames == 3
        # 5 frames per second = 200 ms per frame, played in a loop; the camera follows the ego,
        # so no two frames are the same picture.
        assert im.info["duration"] == 200 and im.info["loop"] == 0
        frames = []
        for k in range(3):
            im.seek(k)
            frames.append(np.asarray(im.convert("RGB")))
        assert frames[0].shape == (245, 420, 3)  # 6 x 3.5 in at 70 dpi
        assert all(not np.array_equal(frames[i], frames[j]) for i, j in ((0, 1), (1, 2)))
    assert path.stat().st_size < 200_000


def test_learning_curves_of_a_log_without_histograms():
    """A metrics.jsonl from before the per-network histograms (an older workdir) still draws:
    the histogram panels say so instead of failing on an empty stack."""
    from jaxplan.viz.curves import learning_curves

    rows = [
        {
            "network": "lane_keep",
            "phase": 0,
            "chunk": i,
            "env_steps": 1000 * (i + 1),
            "reward": 1.0 + 0.1 * i,
            "lk_entropy": 1.0,
            "lk_reward": 1.0 + 0.1 * i,
        }
        for i in range(3)
    ]
    fig = learning_curves(rows)
    texts = [t.get_text() for ax in fig.axes for t in ax.texts]
    assert "no action histogram in this log" in texts


def test_action_names_follow_the_grid_and_label_the_histograms():
    """Each action index gets the name of its candidate, worked out from the grid by hand:
    relative paths count lanes to the left of the reference lane from index 0 (the rightmost);
    the centred speed grid of C_s = 5 over d_e = -3, a_e = 2 is -3, -1.5, 0, 1, 2 (after the
    emergency candidate); the paper grid of C_s = 4 is
    linspace(-3, 2, 4). The learning-curve legend of a C_s = 5 run shows those names."""
    from jaxplan.planning.candidates import CandidateSpec, action_names
    from jaxplan.viz.curves import learning_curves

    assert action_names(CandidateSpec()) == {
        "lc": ["right", "keep", "left"],
        "lk": ["emergency", "a=-3.0", "hold", "a=+2.0"],
    }
    big = action_names(CandidateSpec(num_path=5, num_speed=5))
    assert big["lc"] == ["2 right", "right", "keep", "left", "2 left"]
    assert big["lk"] == ["emergency", "a=-3.0", "a=-1.5", "hold", "a=+1.0", "a=+2.0"]
    paper = CandidateSpec(num_speed=4, speed_grid="paper", emergency=False)
    assert action_names(paper, "absolute", max_lanes=3) == {
        "lc": ["lane 0", "lane 1", "lane 2"],
        "lk": ["a=-3.0", "a=-1.3", "a=+0.3", "a=+2.0"],
    }
    assert action_names(CandidateSpec(num_path=5), "absolute", max_lanes=3)["lc"][4] == "path 4"
    rows = [
        {"network": "lane_keep", "env_steps": 1000 * (i + 1), "reward": 1.0, "lk_reward": 1.0}
        | {f"lk_hist_{k}": 1.0 / 6 for k in range(6)}
        for i in range(3)
    ]
    fig = learning_curves(rows, names=big)
    legend = [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().texts]
    assert "1: a=-3.0" in legend and "5: a=+2.0" in legend

"""jaxplan.play and eval.py --human (issue 37): a person's drive against the planner, headless.

A scripted key source drives the human car; pygame draws off-screen (SDL_VIDEODRIVER=dummy).
"""

import dataclasses
import json
import os
import pathlib
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
pygame = pytest.importorskip("pygame")

from jaxplan import eval as evalmain  # noqa: E402
from jaxplan.evaluation import human as hm  # noqa: E402
from jaxplan.play import __main__ as playmain  # noqa: E402
from jaxplan.play import render  # noqa: E402
from jaxplan.play.control import Control, ScriptedKeys  # noqa: E402
from jaxplan.play.session import Session  # noqa: E402
from jaxplan.sim.traffic import traffic_step  # noqa: E402
from jaxplan.sim.types import HumanInput  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parent.parent
SMOKE = str(ROOT / "configs" / "smoke.py")
PLANNERS = ("learned", "rule-based", "IDM+MOBIL")
T_P, T_D = 0.1, 0.5


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """A smoke-trained workdir (train.py, about a minute)."""
    wd = tmp_path_factory.mktemp("play") / "wd"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cmd = [sys.executable, str(ROOT / "train.py"), f"--config={SMOKE}", f"--workdir={wd}"]
    subprocess.run(cmd, check=True, env=env, capture_output=True, timeout=900)
    return wd


@pytest.fixture(scope="module")
def loaded(workdir):
    """planner name -> (cfg, env, base, plan)."""
    return {name: playmain.load(workdir, name) for name in PLANNERS}


def drive(scen, idx, name, plan, keys, record=None, seed=0) -> Session:
    """Runs a session headless (no picture) until the episode ends or the keys run out."""
    session = Session(scen, idx, name, plan, seed=seed, record=record)
    while not session.end and not keys.finished:
        session.tick(keys.poll())
    if not session.end:
        session.tick({"quit"})
    return session


def test_human_switch_off_is_bit_identical_and_on_takes_the_command(loaded):
    """traffic_step with the switch off equals the step without it, bit for bit; on, the human
    car's speed is v + a dt (by hand) and it steers to the commanded lane."""
    _, env, base, _ = loaded["rule-based"]
    scen, idx = hm.human_scene("interaction", env, base)
    st, p, key = scen.state, scen.params, jax.random.PRNGKey(3)
    step = jax.jit(traffic_step, static_argnums=4)
    plain = step(key, st.others, st.ego, p, 0.5, st.peds)
    off = step(key, st.others, st.ego, p, 0.5, st.peds, HumanInput.off())
    for a, b in zip(jax.tree.leaves(plain), jax.tree.leaves(off), strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b))
    cmd = HumanInput(
        on=jnp.asarray(True),
        index=jnp.int32(idx),
        accel=jnp.float32(-2.0),
        target_lane=jnp.int32(0),
    )
    on = step(key, st.others, st.ego, p, 0.5, st.peds, cmd)
    v0 = float(st.others.v[idx])
    assert float(on.v[idx]) == pytest.approx(v0 - 2.0 * 0.5, abs=1e-6)
    assert int(on.target_lane[idx]) == 0 and float(on.l[idx]) > float(st.others.l[idx])
    # The other cars are untouched by the switch.
    others = np.arange(st.others.s.shape[0]) != idx
    assert np.array_equal(np.asarray(on.v)[others], np.asarray(plain.v)[others])


def test_control_ramps_smoothly():
    """Up held: +jerk*dt per period up to accel_max; released: back to 0 at the same rate."""
    c = Control(accel=0.0, target_lane=1, num_lanes=3, accel_max=3.0, brake_max=5.0, jerk=6.0)
    got = []
    for k in range(8):
        c.update({"up"} if k < 6 else set(), set(), 0.1)
        got.append(round(c.accel, 6))
    assert got == [0.6, 1.2, 1.8, 2.4, 3.0, 3.0, 2.4, 1.8]
    c.update({"left"}, {"left"}, 0.1)
    c.update({"left"}, {"left"}, 0.1)
    assert c.target_lane == 0  # clipped to the road's lanes
    with pytest.raises(ValueError, match="key 'jump' is invalid"):
        ScriptedKeys([["up"], ["jump"]])


def test_human_gaps_by_hand():
    """Eq. 20 lanes (3.5 m wide, 3 lanes, cars 4.5 x 1.9 m): a car centred in the next lane
    shares none with the ego; one straddling the divider shares the ego's; gap = |ds| - 4.5."""
    from types import SimpleNamespace

    from jaxplan.sim.types import EnvParams

    p = EnvParams(num_lanes=jnp.float32(3), ring_length=jnp.float32(10_000.0))
    tr = SimpleNamespace(
        alive=np.array([True, True, True, False]),
        s=np.zeros(4),
        l=np.full(4, -3.5),  # the ego in the right lane
        others_s=np.array([[10.0], [20.0], [-30.0], [1.0]]),
        others_l=np.array([[0.0], [-1.75], [-3.5], [-3.5]]),  # next lane, straddling, same
    )
    g = hm.human_gaps(tr, 0, p, 0.5)
    assert g["min_gap_shared_lane"] == pytest.approx(20.0 - 4.5)  # the last row is not alive
    assert g["min_distance"] == pytest.approx(np.hypot(10.0, 3.5))
    assert g["human_ahead_s"] == pytest.approx(0.5)  # only the straddling row is ahead


# A 20 s drive: speed up, change to the left lane, brake, change back, speed up again.
DRIVE_20S = [
    (0.0, 3.0, "up"),
    (3.5, 3.6, "left"),
    (6.0, 8.0, "down"),
    (10.0, 10.1, "right"),
    (12.0, 15.0, "up"),
]


@pytest.mark.parametrize("planner", ["learned", "rule-based"])
def test_recorded_drive_replays_to_the_same_trajectory_and_decisions(loaded, tmp_path, planner):
    """A scripted human drives the interaction scene for 20 s; the file replays to the same
    human-car trajectory (1e-5) and the ego decides in the replay as it did live. The human
    car's speeds follow the recorded commands, v' = max(v + a T_d, 0) (numpy)."""
    _, env, base, plan = loaded[planner]
    scen, idx = hm.human_scene("interaction", env, base, duration=20.0)
    keys = ScriptedKeys.from_segments(DRIVE_20S, T_P, 20.0)
    path = tmp_path / "drive.json"
    live = drive(scen, idx, planner, plan, keys, record=path)
    rec = hm.load_drive(path)
    assert rec.end in ("time",) or rec.end.startswith("collision"), rec.end
    t = rec.num_decisions
    if rec.end == "time":
        assert t == 40 and len(rec.keys) == 40 * 5
    v = np.asarray(rec.human["v"], np.float64)
    a = np.asarray(rec.accel, np.float64)
    assert np.allclose(v[1:], np.maximum(v[:-1] + a * T_D, 0.0), atol=1e-4)
    assert max(a) == pytest.approx(3.0) and min(a) < -4.0  # the ramps reached their limits
    assert rec.target_lane[-1] == 1 and min(rec.target_lane) == 0
    assert rec.human["lane"][-1] == 1 and 0 in rec.human["lane"]
    tr = hm.replay(scen.env, plan, scen.state, scen.params, rec)
    assert hm.human_deviation(tr, rec, float(scen.params.ring_length)) < 1e-5
    n = int(np.sum(tr.alive))
    assert n == t
    assert np.asarray(tr.action)[:n].tolist() == rec.ego_action == live.drive().ego_action


def _cut_in_scene(env, base):
    """The human car 25 m ahead of the ego in the middle lane, both at 12 m/s; nobody else."""
    scen, idx = hm.human_scene("interaction", env, base, duration=12.0)
    o = scen.state.others
    ego_s = float(scen.state.ego.s)
    keep = np.arange(o.s.shape[0]) == idx
    others = o.replace(
        s=jnp.where(keep, ego_s + 25.0, o.s),
        v=jnp.where(keep, 12.0, o.v),
        active=jnp.asarray(keep),
        l=jnp.where(keep, o.l, 100.0),
    )
    return dataclasses.replace(scen, state=scen.state.replace(others=others)), idx


# Cut into the ego's lane at 0.5 s, then brake as hard as eq. 22's d_m allows, to a stop.
CUT_IN = [(0.5, 0.6, "right"), (1.0, 12.0, "down")]


def test_hard_cut_in_with_eq22_room_never_collides(loaded):
    """A human car cuts in front of the ego and brakes to a stop. Where the cut-in leaves eq.
    22's safe distance (checked by hand at the cut-in), no planner collides, live or replayed."""
    _, env, base, _ = loaded["rule-based"]
    scen, idx = _cut_in_scene(env, base)
    p = scen.params
    t_r, d_m, g = float(p.reaction_time), float(p.max_decel), float(p.stop_gap)
    for name in PLANNERS:
        plan = loaded[name][3]
        keys = ScriptedKeys.from_segments(CUT_IN, T_P, 12.0)
        live = drive(scen, idx, name, plan, keys)
        rec = live.drive()
        k = rec.target_lane.index(2)  # the decision from which the human car steers in
        tr = hm.replay(scen.env, plan, scen.state, p, rec)
        gap = float(tr.others_s[k, idx] - tr.s[k]) - float(p.ego_length)
        v_f, v_l = float(tr.v[k]), float(tr.others_v[k, idx])
        safe = v_f * t_r + (v_f**2 - v_l**2) / (2 * d_m) + g  # eq. 22
        assert gap >= safe, (name, gap, safe)
        assert not rec.end.startswith("collision"), (name, rec.end)
        assert not bool(np.any(tr.crashed)), name
        assert float(np.min(tr.others_v[:, idx])) == 0.0  # the human car did stop


def test_screenshot_shows_road_cars_and_fan(loaded, tmp_path):
    """One frame off-screen: not blank; the ego's and the human car's pixels where their states
    put them (straight road: x = x_ego + SCALE ds, y = y_ego - SCALE dl)."""
    cfg, env, base, plan = loaded["rule-based"]
    scen, idx = hm.human_scene("interaction", env, base, duration=5.0)
    session = Session(scen, idx, "rule-based", plan)
    for _ in range(3):
        session.tick(set())
    view = session.view()
    pygame.display.init()
    pygame.font.init()
    surface = pygame.Surface((render.WIDTH, render.HEIGHT))
    names = env.action_names(cfg.candidates.accel, cfg.candidates.decel)
    render.draw(surface, view, scen.road, scen.params, names, "rule-based")
    path = tmp_path / "frame.png"
    pygame.image.save(surface, str(path))
    img = np.asarray(pygame.surfarray.array3d(pygame.image.load(str(path)))).transpose(1, 0, 2)
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 20  # not blank
    for col in (render.ROAD, render.GRASS, render.CHOSEN, render.FAN, render.OTHER):
        assert np.any(np.all(img == col, axis=-1)), col

    def centroid(col):
        ys, xs = np.nonzero(np.all(img[: render.ROAD_H] == col, axis=-1))
        return xs.mean(), ys.mean(), np.ptp(xs) + 1, np.ptp(ys) + 1

    x0, y0 = render.EGO_X * render.WIDTH, 0.5 * render.ROAD_H
    ex, ey, ew, eh = centroid(render.EGO)
    assert abs(ex - x0) < 1.0 and abs(ey - y0) < 1.0
    s = render.SCALE
    assert abs(ew - s * float(scen.params.ego_length)) <= 2
    assert abs(eh - s * 2 * float(scen.params.ego_half_width)) <= 2
    ring = float(scen.params.ring_length)
    ds = (view.others["s"][idx] - view.ego["s"] + ring / 2) % ring - ring / 2
    dl = view.others["l"][idx] - view.ego["l"]
    hx, hy, _, _ = centroid(render.HUMAN)
    assert abs(hx - (x0 + s * ds)) < 1.5 and abs(hy - (y0 - s * dl)) < 1.5

    # Pause holds the time (a held key is one press); restart ends the episode and records it.
    session.tick({"pause"})
    session.tick({"pause"})
    assert session.view().status == "paused" and session.view().t == pytest.approx(0.3)
    session.tick(set())
    session.tick({"pause"})
    assert not session.paused
    for _ in range(4):
        session.tick(set())
    assert (session.k, session.q) == (1, 3)  # 0.3 + 0.5 s
    session.tick({"restart"})
    assert (session.k, session.q, session.end) == (0, 0, "")
    (rec,) = session.drives
    assert rec.end == "restart" and rec.num_decisions == 1 and len(rec.human["s"]) == 2


def test_cli_headless_writes_drive_gif_and_screenshot(workdir, tmp_path):
    keys = tmp_path / "keys.json"
    keys.write_text(json.dumps([[0.0, 2.0, "up"], [2.5, 2.6, "left"]]))
    out = {k: tmp_path / f"x.{k}" for k in ("json", "gif", "png")}
    rc = playmain.main(
        [
            f"--workdir={workdir}",
            "--planner=IDM+MOBIL",
            f"--keys={keys}",
            "--headless",
            "--duration=4",
            f"--record={out['json']}",
            f"--gif={out['gif']}",
            f"--screenshot={out['png']}",
            "--shot_at=1",
        ]
    )
    assert rc == 0 and all(p.is_file() for p in out.values())
    rec = hm.load_drive(out["json"])
    assert rec.num_decisions == 8 and rec.planner == "IDM+MOBIL" and rec.target_lane[-1] == 0


def test_eval_human_replays_to_every_planner(workdir, tmp_path, loaded):
    _, env, base, plan = loaded["rule-based"]
    scen, idx = hm.human_scene("interaction", env, base, duration=6.0)
    keys = ScriptedKeys.from_segments([(0.0, 2.0, "up"), (2.0, 2.1, "left")], T_P, 6.0)
    path = tmp_path / "d.json"
    drive(scen, idx, "rule-based", plan, keys, record=path)
    assert evalmain.main([f"--workdir={workdir}", f"--human={path}", "--out=human_eval"]) == 0
    out = workdir / "human_eval"
    report = json.loads((out / "human_d.json").read_text())["planners"]
    assert set(report) == set(PLANNERS)
    for row in report.values():
        assert row["human_deviation"] < 1e-5  # the same human car against every planner
        for k in ("action_increment", "boundary_jump", "jerk", "reward", "min_gap_shared_lane"):
            assert np.isfinite(row[k])
    assert (out / "fig9_human_d.png").stat().st_size > 10_000
    assert "| rule-based |" in (out / "human_d.md").read_text()


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("error: "), err
    return err


def test_bad_input_one_line_errors(workdir, tmp_path, capsys, loaded):
    assert playmain.main([f"--workdir={workdir}", "--scenario=highway", "--headless"]) == 2
    assert "scenario='highway' is invalid" in _one_line(capsys)
    bare = tmp_path / "bare"
    bare.mkdir()
    (bare / "config.json").write_text((workdir / "config.json").read_text())
    assert playmain.main([f"--workdir={bare}", "--headless"]) == 2
    assert "no trained params (params.msgpack)" in _one_line(capsys)
    assert playmain.main([f"--workdir={tmp_path}", "--headless"]) == 2
    assert "not a train.py workdir" in _one_line(capsys)
    # Recorded files: missing fields, another scene.
    _, env, base, plan = loaded["rule-based"]
    scen, idx = hm.human_scene("interaction", env, base, duration=2.0)
    good = tmp_path / "good.json"
    drive(scen, idx, "rule-based", plan, ScriptedKeys([[]] * 20), record=good)
    data = json.loads(good.read_text())
    del data["accel"]
    bad = tmp_path / "missing.json"
    bad.write_text(json.dumps(data))
    assert evalmain.main([f"--workdir={workdir}", f"--human={bad}"]) == 2
    assert "lacks the field(s) accel" in _one_line(capsys)
    data = json.loads(good.read_text())
    data["human"]["s"][0] += 30.0  # the human car started elsewhere: another scene
    other = tmp_path / "other.json"
    other.write_text(json.dumps(data))
    assert evalmain.main([f"--workdir={workdir}", f"--human={other}"]) == 2
    assert "is from another scene" in _one_line(capsys)
    data = json.loads(good.read_text())
    data["scenario"] = "curved"  # a curved scene's file: its human car is another slot
    other.write_text(json.dumps(data))
    assert evalmain.main([f"--workdir={workdir}", f"--human={other}"]) == 2
    assert "drives vehicle 0" in _one_line(capsys)
    assert evalmain.main([f"--workdir={workdir}", f"--human={tmp_path / 'none.json'}"]) == 2
    assert "no such drive file" in _one_line(capsys)

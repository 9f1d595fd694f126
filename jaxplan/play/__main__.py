"""``python -m jaxplan.play``: drive one car of a scene against the planner (docs/play.md).

    python -m jaxplan.play --workdir=WD [--scenario=interaction|curved|random]
        [--planner=learned|rule-based|IDM+MOBIL] [--style=moderate] [--seed=0]
        [--duration=60] [--record=FILE] [--keys=FILE] [--headless] [--gif=FILE]
        [--screenshot=FILE] [--shot_at=SECONDS]

A window (pygame) shows the road, the cars, the pedestrians, the ego's candidate fan with the
chosen trajectory, and a panel; the arrow keys drive the human car (:mod:`jaxplan.play.control`).
Each episode's drive is written to ``--record`` (default ``WD/drives/drive.json``; the next
episode after a restart to ``drive-2.json``, ...) for ``eval.py --workdir=WD --human=FILE``.

``--keys=FILE`` drives from a script instead of the keyboard: a JSON list of
``[t_start, t_end, key]`` segments [s] (or of per-period key lists); ``--headless`` draws
off-screen (``SDL_VIDEODRIVER=dummy``) as fast as it can, for CI; ``--gif`` and
``--screenshot`` (the frame at ``--shot_at`` seconds, default 3) save pictures of the drive.
"""

from __future__ import annotations

import json
import os
import pathlib
import sys
import time

USAGE = (
    "usage: python -m jaxplan.play --workdir=WD [--scenario=interaction|curved|random] "
    "[--planner=learned|rule-based|IDM+MOBIL] [--style=moderate] [--seed=0] [--duration=S] "
    "[--record=FILE] [--keys=FILE] [--headless] [--gif=FILE] [--screenshot=FILE] [--shot_at=S]"
)
OPTIONS = (
    "workdir",
    "scenario",
    "planner",
    "style",
    "seed",
    "duration",
    "record",
    "keys",
    "headless",
    "gif",
    "screenshot",
    "shot_at",
)
PLANNERS = ("learned", "rule-based", "IDM+MOBIL")
GIF_EVERY = 2  # a GIF keeps every second planning period (5 frames per second)
GIF_WIDTH = 560  # [px]


def load(workdir: str | pathlib.Path, planner: str):
    """``(cfg, env, base params, planner function)`` of a train.py workdir.

    The learned planner needs the trained ``params.msgpack``; the others only the config.

    Raises:
        ValueError: an unknown planner, a folder that is not a workdir, or a workdir without
            trained params for the learned planner (one line each).
    """
    from jaxplan.evaluation import planners as pl
    from jaxplan.evaluation.run import load_workdir, workdir_config
    from jaxplan.sim.distribution import env_from_config

    if planner not in PLANNERS:
        raise ValueError(f"planner={planner!r} is invalid: must be one of {', '.join(PLANNERS)}")
    wd = pathlib.Path(workdir)
    if not (wd / "config.json").is_file():
        raise ValueError(f"workdir={str(wd)!r} is not a train.py workdir (no config.json)")
    if planner == "learned":
        if not (wd / "params.msgpack").is_file():
            raise ValueError(
                f"workdir={str(wd)!r} has no trained params (params.msgpack): train it first "
                "or use --planner=rule-based"
            )
        cfg, env, base, nets, params = load_workdir(wd)
        return cfg, env, base, pl.learned_planner(nets, params)
    cfg = workdir_config(wd / "config.json")
    env, base = env_from_config(cfg)
    plan = pl.rule_based_planner(env) if planner == "rule-based" else pl.idm_mobil_planner(env)
    return cfg, env, base, plan


def scripted_keys(path: str | pathlib.Path, dt: float, total: float):
    """A :class:`~jaxplan.play.control.ScriptedKeys` from a JSON file (see module docstring)."""
    from jaxplan.play.control import ScriptedKeys

    try:
        data = json.loads(pathlib.Path(path).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"keys={str(path)!r} cannot be read as JSON: {e}") from None
    if not isinstance(data, list):
        raise ValueError(f"keys={str(path)!r} is invalid: must be a JSON list")
    if data and isinstance(data[0], list) and len(data[0]) == 3 and not isinstance(data[0][0], str):
        return ScriptedKeys.from_segments([tuple(x) for x in data], dt, total)
    return ScriptedKeys(data)


def play(
    workdir,
    scenario: str = "interaction",
    planner: str = "learned",
    style: str = "moderate",
    seed: int = 0,
    duration: float | None = None,
    record=None,
    keys=None,
    headless: bool = False,
    gif=None,
    screenshot=None,
    shot_at: float = 3.0,
):
    """Runs a drive (see module docstring); returns the :class:`~jaxplan.play.session.Session`.

    ``keys``: None (the keyboard), a key source (``poll() -> set``, ``finished``), or a path.
    """
    if headless:
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    from jaxplan.evaluation import human as hm

    if scenario not in hm.SCENARIOS:
        raise ValueError(
            f"scenario={scenario!r} is invalid: must be one of {', '.join(hm.SCENARIOS)}"
        )
    cfg, env, base, plan = load(workdir, planner)
    duration = hm.PLAY_DURATION if duration is None else duration
    scen, idx = hm.human_scene(scenario, env, base, style, seed, duration)
    record = pathlib.Path(workdir) / "drives" / "drive.json" if record is None else record
    import pygame

    from jaxplan.play import render
    from jaxplan.play.control import PygameKeys
    from jaxplan.play.session import Session

    pygame.display.init()  # no audio: display and fonts only
    pygame.font.init()
    try:
        if headless:
            surface = pygame.Surface((render.WIDTH, render.HEIGHT))
        else:
            surface = pygame.display.set_mode((render.WIDTH, render.HEIGHT))
            pygame.display.set_caption(f"jaxplan.play: {scenario}, against {planner}")
        dt = env.cfg.spec.dt
        if keys is None:
            keys = PygameKeys()
        elif isinstance(keys, (str, pathlib.Path)):
            keys = scripted_keys(keys, dt, duration)
        session = Session(scen, idx, planner, plan, style, seed, record, scenario)
        names = env.action_names(cfg.candidates.accel, cfg.candidates.decel)
        frames, shot_k = [], int(round(shot_at / dt))
        scripted = not isinstance(keys, PygameKeys)
        period = 0  # planning periods driven (not counting pauses)
        t_next = time.perf_counter()
        while not session.quit:
            view = session.view()
            render.draw(surface, view, scen.road, scen.params, names, planner)
            if screenshot is not None and period == shot_k and not view.status:
                pygame.image.save(surface, str(screenshot))
            if gif is not None and period % GIF_EVERY == 0:
                frames.append(render.to_array(surface))
            if not headless:
                pygame.display.flip()
                t_next += dt
                time.sleep(max(0.0, t_next - time.perf_counter()))  # real time: one T_p a frame
            if scripted and (session.end or keys.finished):
                session.tick({"quit"})  # writes the drive when the script ran out first
                break
            running = not (session.paused or session.end)
            session.tick(keys.poll())
            period += running
        if gif is not None and frames:
            save_gif(frames, gif, dt * GIF_EVERY)
    finally:
        pygame.quit()
    return session


def save_gif(frames, path, period: float) -> None:
    """Frames (``(H, W, 3)`` uint8) as a looping GIF, ``GIF_WIDTH`` wide, ``period`` s each."""
    from PIL import Image

    imgs = []
    for f in frames:
        img = Image.fromarray(f)
        h = int(round(img.height * GIF_WIDTH / img.width))
        imgs.append(img.resize((GIF_WIDTH, h), Image.NEAREST).quantize(48))
    imgs[0].save(path, save_all=True, append_images=imgs[1:], duration=int(1000 * period), loop=0)


def main(argv: list[str] | None = None) -> int:
    """Runs ``python -m jaxplan.play`` on ``argv`` (default ``sys.argv[1:]``)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    opts = {}
    for arg in argv:
        name, eq, value = arg.lstrip("-").partition("=")
        if not arg.startswith("--") or name not in OPTIONS:
            print(f"error: unexpected argument {arg!r}\n{USAGE}", file=sys.stderr)
            return 2
        opts[name] = value if eq else "true"
    if not opts.get("workdir"):
        print(f"error: --workdir is required\n{USAGE}", file=sys.stderr)
        return 2
    try:
        num = {}
        for k, cast in (("seed", int), ("duration", float), ("shot_at", float)):
            if k in opts:
                try:
                    num[k] = cast(opts[k])
                except ValueError:
                    raise ValueError(f"--{k}={opts[k]!r} is invalid: must be a number") from None
        session = play(
            opts["workdir"],
            scenario=opts.get("scenario", "interaction"),
            planner=opts.get("planner", "learned"),
            style=opts.get("style", "moderate"),
            record=opts.get("record"),
            keys=opts.get("keys"),
            headless="headless" in opts,
            gif=opts.get("gif"),
            screenshot=opts.get("screenshot"),
            **num,
        )
    except (ValueError, OSError) as e:
        print(f"error: {e}".replace("\n", " "), file=sys.stderr)
        return 2
    for p in session.saved:
        print(f"recorded {p} ({session.drives[session.saved.index(p)].end})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

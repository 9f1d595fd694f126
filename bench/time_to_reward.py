"""Wall time to the lane-keep reward ``train.py`` reaches: jaxplan vs Stable-Baselines3 A2C.

    python bench/time_to_reward.py [--target=1.1714] [--cap_s=600] [--num_envs=8]
        [--vec=dummy,subproc] [--window=4000] [--jaxplan_cache=cold,warm] [--full]
        [--skip_jaxplan] [--skip_sb3] [--json]

Both learners are run one after the other in this invocation (never at the same time), each as
a fresh process whose clock starts at its launch (imports and compilation included), and each
is stopped as soon as its lane-keep reward per decision first reaches ``--target``, or at
``--cap_s``:

* **jaxplan**: ``python train.py --config.train.phases="('lane_keep',)" --no_progress`` (the
  default config otherwise: PPO, 1024 scenes x 10 decisions per update) in a temporary workdir.
  The reward is ``lk_reward`` of its ``metrics.jsonl``: the mean over a chunk's training
  decisions (10 updates = 102,400 decisions, sampled from the policy) of the lane-keep reward
  (``RewardTerms.lane_keep``: F + lambda_e E - the collision penalty, the reward that phase
  learns on); the time is when that chunk's row appears in the file (polled every 0.05 s).
  ``--jaxplan_cache`` runs it once per entry with a fresh persistent compilation cache
  (``JAXPLAN_CACHE_DIR``, which ``train.py`` uses by default): ``cold`` compiles everything,
  ``warm`` runs again with the cache that ``cold`` filled (``off`` disables it).
* **Stable-Baselines3** ``A2C("MlpPolicy", env, seed=0)`` with its default hyperparameters on
  ``--num_envs`` copies of the Gymnasium wrapper ``GymTrafficEnv`` (default config, a scene
  drawn from the training distribution at every reset) in a ``DummyVecEnv`` and/or a
  ``SubprocVecEnv`` (``--vec``), in the same lane-keep setting: the path is the keep-lane
  candidate (``TrafficEnv.keep_lane_action``) at every decision, the agent picks only the speed
  candidate (``Discrete(C_s + 1)``) from the ``"lk"`` input (the lane-keep network's input on
  that path), and its reward is ``info["reward_lane_keep"]``, the same ``RewardTerms.lane_keep``
  of the same step function. SB3's A2C cannot mask actions: a speed candidate the env masks
  (too much lateral acceleration in a bend) is replaced by the fastest allowed slower one (the
  emergency braking candidate, index 0, is always allowed), so both learners drive only allowed
  actions; the share replaced is reported. Its reward is measured as jaxplan's is: the mean of
  the lane-keep reward over its own training decisions, in consecutive blocks of ``--window``
  decisions (jaxplan's blocks are its 102,400-decision chunks).

``--full`` runs the first jaxplan process to the end of its phase (its time is still that of the
first hit) and prints where the reward goes: first chunk, plateau, and 95% of the rise, the
target's definition (docs/experiments/perf_history.md, "Issue 10: time to the lane-keep reward").

Prints both wall times, the decisions each needed, and the ratio (SB3 wall / jaxplan wall);
``--json`` prints only one JSON object. Stable-Baselines3 is optional (``pip install
'jaxplan[sb3]'``, which brings torch): without it the SB3 rows are skipped with a message.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from typing import Any

ROOT = pathlib.Path(__file__).resolve().parents[1]
# 95% of the rise of train.py's default lane-keep phase now (``--full`` on 2026-12-17: 0.9377 ->
# plateau 1.1837; PPO with the boundary-jump cost). The earlier defaults' targets were 1.3335 (A2C,
# the paper's lane-keep reward) and the 1.295 (an earlier, 1 M-decision run):
# docs/experiments/perf_history.md
TARGET = 1.1714
REWARD_KEYS = ("lk_reward", "reward")  # the lane-keep phase logs both; lk_reward first
SB3_MISSING = (
    "skipped: stable-baselines3 is not installed (pip install 'jaxplan[sb3]', which brings "
    "torch; a CPU build is enough)"
)


# ---------------------------------------------------------------------------------------------
# jaxplan side
# ---------------------------------------------------------------------------------------------
def lane_keep_reward(row: dict) -> float | None:
    """The lane-keep reward per decision of one ``metrics.jsonl`` row of the lane-keep phase."""
    if row.get("network") != "lane_keep":
        return None
    for k in REWARD_KEYS:
        v = row.get(k)
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            return float(v)
    return None


def first_reaching(rows: list[dict], target: float) -> dict | None:
    """The first lane-keep row whose lane-keep reward is >= ``target`` (None: none yet)."""
    for row in rows:
        r = lane_keep_reward(row)
        if r is not None and r >= target:
            return row
    return None


def read_rows(path: pathlib.Path) -> list[dict]:
    """The rows of a ``metrics.jsonl`` that may be being written (a torn last line is skipped)."""
    from jaxplan.io.metrics import read

    return read(path) if path.exists() else []


def _kill(proc: subprocess.Popen) -> None:
    """Ends a child started with ``start_new_session`` (its process group) and reaps it."""
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    proc.wait()


def plateau_check(rows: list[dict]) -> dict[str, float] | None:
    """Where a whole lane-keep phase's reward goes: first chunk, plateau (the mean of the last
    20% of chunks, as ``bench/train_throughput.py``) and 95% of the way between them."""
    y = [lane_keep_reward(r) for r in rows]
    y = [v for v in y if v is not None]
    if len(y) < 2:
        return None
    tail = max(1, len(y) // 5)
    plateau = sum(y[-tail:]) / tail
    return {"first": y[0], "plateau": plateau, "rise_95": y[0] + 0.95 * (plateau - y[0])}


def run_jaxplan(
    target: float, cap_s: float, cache_dir: str, python: str, full: bool = False
) -> dict[str, Any]:
    """``train.py``'s lane-keep phase until its lane-keep reward reaches ``target`` (``full``:
    the whole phase, for :func:`plateau_check`; the time is still that of the first hit)."""
    with tempfile.TemporaryDirectory(prefix="ttr-jaxplan-") as wd:
        log = pathlib.Path(wd) / "metrics.jsonl"
        cmd = [
            python,
            str(ROOT / "train.py"),
            f"--workdir={wd}",
            "--config.train.phases=('lane_keep',)",
            "--no_progress",
        ]
        env = dict(os.environ, JAXPLAN_CACHE_DIR=cache_dir)
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
        t0 = time.perf_counter()
        proc = subprocess.Popen(
            cmd,
            cwd=ROOT,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            start_new_session=True,
        )
        hit, wall, stamp = None, None, None
        try:
            while True:
                done = proc.poll() is not None
                st = log.stat().st_mtime_ns if log.exists() else None
                if st != stamp:
                    stamp = st
                    if hit is None:
                        hit = first_reaching(read_rows(log), target)
                        if hit is not None:
                            wall = time.perf_counter() - t0
                    if hit is not None and not full:
                        break
                if done or time.perf_counter() - t0 > cap_s:
                    break
                time.sleep(0.05)
            elapsed = time.perf_counter() - t0
        finally:
            _kill(proc)
        rows = read_rows(log)
        err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
    lk = [r for r in rows if lane_keep_reward(r) is not None]
    out: dict[str, Any] = {
        "reached": hit is not None,
        "wall_s": wall,
        "decisions": hit["env_steps"] if hit else None,
        "reward": lane_keep_reward(hit) if hit else None,
        "loop_wall_s": hit["wall_s"] if hit else None,  # from the chunk loop's start
        "elapsed_s": elapsed,
        "best_reward": max((lane_keep_reward(r) for r in lk), default=None),
        "plateau_check": plateau_check(lk) if full and proc.returncode == 0 else None,
        "chunks": [
            [r["env_steps"], round(lane_keep_reward(r), 4), round(r["wall_s"], 2)] for r in lk
        ],
    }
    if hit is None and proc.returncode not in (0, -signal.SIGKILL):
        out["error"] = err.strip().splitlines()[-1:] or [f"exit {proc.returncode}"]
    return out


# ---------------------------------------------------------------------------------------------
# Stable-Baselines3 side (a worker process: python bench/time_to_reward.py --sb3_worker ...)
# ---------------------------------------------------------------------------------------------
def sb3_available(python: str = sys.executable) -> bool:
    """Whether ``python`` (the interpreter the SB3 worker runs in) can import SB3 and torch."""
    if os.path.abspath(python) == os.path.abspath(sys.executable):  # not realpath: venvs
        return all(importlib.util.find_spec(m) is not None for m in ("stable_baselines3", "torch"))
    probe = (
        "import importlib.util as u, sys; "
        "sys.exit(not all(u.find_spec(m) for m in ('stable_baselines3', 'torch')))"
    )
    return subprocess.run([python, "-c", probe], capture_output=True).returncode == 0


def allowed_speed(j: int, speed_mask) -> int:
    """``j`` if allowed, else the highest allowed index below it (0, emergency braking, is)."""
    j = int(j)
    while j > 0 and not speed_mask[j]:
        j -= 1
    return j


def make_lane_keep_env(config: str = "default"):
    """``GymTrafficEnv`` in the lane-keep setting: path = keep lane, action = speed candidate."""
    import gymnasium as gym
    import numpy as np

    from jaxplan.sim.gym_env import GymTrafficEnv

    class LaneKeepSpeedEnv(gym.Env):
        metadata = {"render_modes": []}

        def __init__(self):
            self.inner = GymTrafficEnv(config)
            self.action_space = gym.spaces.Discrete(int(self.inner.action_space.nvec[1]))
            self.observation_space = self.inner.observation_space["lk"]
            self._obs = None

        def reset(self, *, seed=None, options=None):
            self._obs, info = self.inner.reset(seed=seed, options=options)
            return self._obs["lk"], info

        def step(self, action):
            inner = self.inner
            if inner.env.relative:  # the middle candidate: no device call per step
                path = (int(inner.action_space.nvec[0]) - 1) // 2
            else:
                path = int(inner.env.keep_lane_action(inner._state, inner.params))
            mask = self._obs["speed_mask"].astype(bool)
            j = allowed_speed(int(np.asarray(action).reshape(())), mask)
            self._obs, _, term, trunc, info = inner.step(np.array([path, j]))
            info["remapped"] = j != int(action)
            return self._obs["lk"], float(info["reward_lane_keep"]), term, trunc, info

    return LaneKeepSpeedEnv()


def sb3_worker(args) -> int:
    """Trains SB3 A2C until the windowed lane-keep reward reaches the target; prints JSON."""
    t_launch = args.launch_time
    try:
        from stable_baselines3 import A2C
        from stable_baselines3.common.callbacks import BaseCallback
        from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv
    except ImportError:
        print(SB3_MISSING, file=sys.stderr)
        return 3
    fns = [lambda: make_lane_keep_env(args.config) for _ in range(args.num_envs)]
    venv = DummyVecEnv(fns) if args.vec == "dummy" else SubprocVecEnv(fns)
    model = A2C("MlpPolicy", venv, seed=args.seed, device="cpu")
    state = {"sum": 0.0, "n": 0, "decisions": 0, "remapped": 0, "blocks": [], "hit": None}
    t_ready = time.time()

    class Stop(BaseCallback):
        def _on_step(self) -> bool:
            infos = self.locals["infos"]
            r = [float(i["reward_lane_keep"]) for i in infos]
            state["sum"] += sum(r)
            state["n"] += len(r)
            state["decisions"] += len(r)
            state["remapped"] += sum(bool(i.get("remapped")) for i in infos)
            now = time.time()
            if state["n"] >= args.window:
                mean = state["sum"] / state["n"]
                block = [state["decisions"], round(mean, 4), round(now - t_launch, 2)]
                state["blocks"].append(block)
                print(json.dumps({"block": block}), flush=True)  # kept if stopped at the cap
                state["sum"], state["n"] = 0.0, 0
                if mean >= args.target:
                    state["hit"] = (now, state["decisions"], mean)
                    return False
            return now - t_launch < args.cap_s

    model.learn(total_timesteps=10**9, callback=Stop())
    venv.close()
    hit = state["hit"]
    blocks = state["blocks"]
    print(
        json.dumps(
            {
                "reached": hit is not None,
                "hit_time": hit[0] if hit else None,
                "decisions": hit[1] if hit else None,
                "reward": hit[2] if hit else None,
                "setup_s": t_ready - t_launch,  # imports, env construction, A2C construction
                "decisions_total": state["decisions"],
                "best_reward": max((b[1] for b in blocks), default=None),
                "remapped_share": state["remapped"] / max(state["decisions"], 1),
                "decisions_per_s": state["decisions"] / max(time.time() - t_ready, 1e-9),
                "blocks": blocks,
                "versions": _versions(),
            }
        )
    )
    return 0


def _versions() -> dict[str, str]:
    import stable_baselines3
    import torch

    return {"stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__}


def run_sb3(args, vec: str, python: str) -> dict[str, Any]:
    """One SB3 worker process; its wall time runs from its launch to the target."""
    launch = time.time()
    t0 = time.perf_counter()
    cmd = [
        python,
        str(pathlib.Path(__file__).resolve()),
        "--sb3_worker",
        f"--vec={vec}",
        f"--launch_time={launch!r}",
        f"--target={args.target}",
        f"--cap_s={args.cap_s}",
        f"--num_envs={args.num_envs}",
        f"--window={args.window}",
        f"--seed={args.seed}",
        f"--config={args.config}",
    ]
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    proc = subprocess.Popen(
        cmd,
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    try:
        out, err = proc.communicate(timeout=args.cap_s + 30)
    except subprocess.TimeoutExpired:  # still setting up (compiling) at the cap
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        blocks = [json.loads(ln)["block"] for ln in out.decode().splitlines() if '"block"' in ln]
        return {
            "reached": False,
            "error": f"stopped at the cap of {args.cap_s:.0f} s",
            "best_reward": max((b[1] for b in blocks), default=None),
            "blocks": blocks,
        }
    elapsed = time.perf_counter() - t0
    lines = [ln for ln in out.decode().splitlines() if ln.startswith('{"reached"')]
    if proc.returncode != 0 or not lines:
        tail = err.decode(errors="replace").strip().splitlines()[-3:]
        return {"reached": False, "error": tail or [f"exit {proc.returncode}"]}
    res = json.loads(lines[-1])
    res["wall_s"] = res["hit_time"] - launch if res["reached"] else None
    b = res["blocks"]
    if len(b) >= 2:  # after the first block, which holds the env's compilation
        res["steady_decisions_per_s"] = (b[-1][0] - b[0][0]) / max(b[-1][2] - b[0][2], 1e-9)
    res["elapsed_s"] = elapsed
    return res


# ---------------------------------------------------------------------------------------------
# Main
# ---------------------------------------------------------------------------------------------
def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--target", type=float, default=TARGET, help="lane-keep reward per decision")
    ap.add_argument("--cap_s", type=float, default=600.0, help="wall cap of each learner [s]")
    ap.add_argument("--num_envs", type=int, default=8, help="SB3's environments")
    ap.add_argument("--vec", default="dummy,subproc", help="SB3 VecEnvs: dummy, subproc")
    ap.add_argument("--window", type=int, default=4000, help="SB3 decisions per reward block")
    ap.add_argument("--jaxplan_cache", default="cold,warm", help="cold, warm and/or off")
    ap.add_argument(
        "--full", action="store_true", help="run jaxplan's first phase to its end (plateau)"
    )
    ap.add_argument("--seed", type=int, default=0, help="SB3's seed (train.py: config seed 0)")
    ap.add_argument("--config", default="default", help="the env config of the gym wrapper")
    ap.add_argument("--python", default=sys.executable, help="interpreter of both processes")
    ap.add_argument("--skip_jaxplan", action="store_true")
    ap.add_argument("--skip_sb3", action="store_true")
    ap.add_argument("--json", action="store_true", help="print only one JSON object")
    ap.add_argument("--sb3_worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--launch_time", type=float, default=None, help=argparse.SUPPRESS)
    return ap


def _ratio(sb3: dict, jp: dict) -> float | None:
    if sb3.get("wall_s") and jp.get("wall_s"):
        return sb3["wall_s"] / jp["wall_s"]
    return None


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.sb3_worker:
        if args.launch_time is None:
            args.launch_time = time.time()
        return sb3_worker(args)
    say = (lambda *a, **k: None) if args.json else print
    result: dict[str, Any] = {"target": args.target, "cap_s": args.cap_s, "jaxplan": {}}
    for mode in [m for m in args.jaxplan_cache.split(",") if m] if not args.skip_jaxplan else []:
        if mode not in ("cold", "warm", "off"):
            raise SystemExit(f"--jaxplan_cache={mode!r}: must be cold, warm or off")
    cache_root = tempfile.mkdtemp(prefix="ttr-cache-")
    try:
        if not args.skip_jaxplan:
            for mode in args.jaxplan_cache.split(","):
                cache = "off" if mode == "off" else os.path.join(cache_root, "xla")
                if mode == "cold":
                    shutil.rmtree(cache, ignore_errors=True)
                say(f"jaxplan train.py, lane-keep phase, cache {mode} ...", flush=True)
                full = args.full and not result["jaxplan"]
                r = run_jaxplan(args.target, args.cap_s, cache, args.python, full)
                result["jaxplan"][mode] = r
                say(f"  {_line(r)}")
                if r.get("plateau_check"):
                    say(
                        "  whole phase: lane-keep reward {first:.4f} -> plateau {plateau:.4f}; "
                        "95% of the rise: {rise_95:.4f}".format(**r["plateau_check"])
                    )
    finally:
        shutil.rmtree(cache_root, ignore_errors=True)
    result["sb3"] = {}
    if args.skip_sb3:
        pass
    elif not sb3_available(args.python):
        result["sb3_skipped"] = SB3_MISSING
        say(SB3_MISSING)
    else:
        for vec in args.vec.split(","):
            if vec not in ("dummy", "subproc"):
                raise SystemExit(f"--vec={vec!r}: must be dummy or subproc")
            say(f"SB3 A2C, {args.num_envs} envs, {vec.capitalize()}VecEnv ...", flush=True)
            r = run_sb3(args, vec, args.python)
            result["sb3"][vec] = r
            say(f"  {_line(r)}")
    result["ratios"] = {
        f"sb3_{vec}/jaxplan_{mode}": _ratio(s, j)
        for vec, s in result["sb3"].items()
        for mode, j in result["jaxplan"].items()
    }
    for name, ratio in result["ratios"].items():
        say(
            f"{name}: "
            + ("n/a (a learner did not reach the target)" if ratio is None else f"{ratio:.2f}x")
        )
    if args.json:
        print(json.dumps(result))
    return 0


def _line(r: dict) -> str:
    if r.get("reached"):
        extra = ""
        if "remapped_share" in r:
            extra = (
                f", {r['decisions_per_s']:.0f} decisions/s, masked actions remapped "
                f"{r['remapped_share']:.2%}"
            )
        return (
            f"reached {r['reward']:.4f} after {r['decisions']:,} decisions, {r['wall_s']:.1f} s "
            f"from launch{extra}"
        )
    return f"did not reach the target (best {r.get('best_reward')}); {r.get('error', '')}"


if __name__ == "__main__":
    raise SystemExit(main())

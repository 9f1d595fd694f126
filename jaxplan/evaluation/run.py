"""The host side of evaluation: load a trained workdir, run the paper's experiments, write files.

Everything heavy is one jitted call per experiment (rollouts ``vmap``-ed over scenes, styles
and planners' scenes); this module only wires them, times decisions, and writes
``DIR/eval/``: ``metrics.json``, ``metrics.md`` and the figures. It checks that ``DIR/eval`` can be
written before running anything, and holds the workdir lock (``jaxplan.io.workdir``) while it
writes; ``metrics.json`` is replaced atomically, and a damaged one is reported and started afresh.
"""

from __future__ import annotations

import json
import pathlib
import sys
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxplan import config as cfglib
from jaxplan import experiment
from jaxplan.agents.a2c import Networks
from jaxplan.evaluation import metrics as mt
from jaxplan.evaluation import planners as pl
from jaxplan.evaluation import scenarios as sc
from jaxplan.evaluation.rollout import Trace, rollout
from jaxplan.io.workdir import WorkdirLock, atomic_write, check_dir, check_kind, check_unlocked
from jaxplan.sim.env import TrafficEnv
from jaxplan.sim.scenarios import env_from_config, with_styles
from jaxplan.sim.types import EnvParams

PLANNERS = ("learned", "rule-based", "IDM+MOBIL")
EXPERIMENTS = ("curved", "interaction", "random", "sweep", "figures")


def load_workdir(workdir: str | pathlib.Path):
    """(config, env, base params, networks, trained params) of a train.py workdir."""
    wd = pathlib.Path(workdir)
    cfg_path = wd / "config.json"
    if not cfg_path.is_file():
        raise FileNotFoundError(f"{wd} is not a train.py workdir (no config.json)")
    saved = cfglib._flatten(cfglib.read_json(cfg_path))
    cfg = cfglib.load()  # keys added since the run was trained keep their defaults
    try:
        cfglib.apply_overrides(
            cfg, {k: repr(v) if not isinstance(v, str) else v for k, v in saved.items()}
        )
        cfg = cfglib.validate(cfg)
    except cfglib.ConfigError as e:
        raise cfglib.ConfigError(f"{cfg_path}: {e}") from None
    env, base = env_from_config(cfg)
    nets = Networks(env, cfg.train.hidden)
    params = experiment.load_params(wd / "params.msgpack", nets.init(jax.random.PRNGKey(0)))
    return cfg, env, base, nets, params


def make_planners(env: TrafficEnv, nets: Networks, params: dict) -> dict:
    return {
        "learned": pl.learned_planner(nets, params),
        "rule-based": pl.rule_based_planner(env),
        "IDM+MOBIL": pl.idm_mobil_planner(env),
    }


def _host(tree):
    return jax.tree.map(np.asarray, tree)


def _metrics(trace: Trace, params: EnvParams, dt: float) -> dict[str, float]:
    m = mt.scene_metrics(trace, dt, params.num_lanes, params.lane_width)
    return {k: float(v) for k, v in m.items()}


def run_scenario(scen: sc.Scenario, planners: dict, key: jax.Array) -> dict[str, Trace]:
    """One rollout per planner of a paper scenario (deterministic scenario, one scene)."""
    out = {}
    for name, plan in planners.items():
        f = jax.jit(
            lambda st, k, plan=plan: rollout(scen.env, plan, st, scen.params, k, scen.num_decisions)
        )
        out[name] = _host(f(scen.state, key))
    return out


def decision_times(scen: sc.Scenario, planners: dict, trace: Trace, names, repeats: int = 5):
    """Wall time per decision of each planner on the states of ``trace`` (Fig. 9e).

    Each planner's decision (observation or candidate scoring included) is jitted and compiled
    first; then the planners are timed alternately on every recorded decision, the median of
    ``repeats`` calls each, so both see the same machine load.
    """
    env, params = scen.env, scen.params
    state = scen.state
    fns = {}
    for n in names:
        plan = planners[n]
        fns[n] = jax.jit(lambda st, k, plan=plan: plan(k, env.observe(st, params), st, params))
    n_dec = int(np.sum(trace.alive))
    states = []
    for t in range(n_dec):
        o = state.others.replace(
            s=jnp.asarray(trace.others_s[t]),
            l=jnp.asarray(trace.others_l[t]),
            yaw=jnp.asarray(trace.others_yaw[t]),
            v=jnp.asarray(trace.others_v[t]),
        )
        ego = state.ego.replace(
            s=jnp.asarray(trace.s[t]),
            l=jnp.asarray(trace.l[t]),
            v=jnp.asarray(trace.v[t]),
            yaw=jnp.asarray(trace.yaw[t]),
        )
        states.append(state.replace(ego=ego, others=o))
    key = jax.random.PRNGKey(0)
    for f in fns.values():
        jax.block_until_ready(f(states[0], key))
    times = {n: np.zeros(n_dec) for n in names}
    for t, st in enumerate(states):
        for n, f in fns.items():
            ts = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                jax.block_until_ready(f(st, key))
                ts.append(time.perf_counter() - t0)
            times[n][t] = np.median(ts)
    return times


def batched_decision_times(
    env: TrafficEnv,
    base: EnvParams,
    planners: dict,
    names,
    key: jax.Array,
    batch: int = 1024,
    repeats: int = 7,
) -> dict:
    """Compute time per decision [s] of each planner when ``batch`` scenes decide at once.

    A single decision is so small that one call is dominated by the fixed cost of dispatching a
    jitted function (~0.1 ms here); deciding for ``batch`` random scenes in one call shows the
    planners' own cost. Alternating, median of ``repeats`` calls, divided by ``batch``.
    """
    params = with_styles(base, jnp.full((batch,), base.lambda_e), jnp.full((batch,), base.lambda_c))
    states = jax.vmap(env.reset_env)(jax.random.split(key, batch), params)
    fns = {}
    for n in names:
        plan = planners[n]
        fns[n] = jax.jit(jax.vmap(lambda st, p, plan=plan: plan(None, env.observe(st, p), st, p)))
        jax.block_until_ready(fns[n](states, params))
    times = {n: [] for n in names}
    for _ in range(repeats):
        for n, f in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f(states, params))
            times[n].append((time.perf_counter() - t0) / batch)
    return {n: float(np.median(v)) for n, v in times.items()}


def random_scenes(
    env: TrafficEnv,
    base: EnvParams,
    planners: dict,
    key: jax.Array,
    num_scenes: int,
    num_decisions: int,
    batch: int = 1000,
) -> dict:
    """Metrics of each planner over ``num_scenes`` random dense-traffic scenes (same scenes)."""
    dt = env.cfg.spec.dt
    params = with_styles(base, jnp.full((batch,), base.lambda_e), jnp.full((batch,), base.lambda_c))
    results = {}
    for name, plan in planners.items():

        def scenes(keys, plan=plan):
            def one(scene_key, p):
                k0, k1 = jax.random.split(scene_key)
                state = env.reset_env(k0, p)
                tr = rollout(env, plan, state, p, k1, num_decisions, record_fan=False)
                return mt.scene_metrics(tr, dt, p.num_lanes, p.lane_width)

            return jax.vmap(one)(keys, params)

        f = jax.jit(scenes)
        chunks = []
        for c in range(-(-num_scenes // batch)):
            keys = jax.random.split(jax.random.fold_in(key, c), batch)
            chunks.append(_host(f(keys)))
        cat = {k: np.concatenate([c[k] for c in chunks])[:num_scenes] for k in chunks[0]}
        results[name] = cat
    return results


def style_sweep(
    env: TrafficEnv,
    base: EnvParams,
    nets: Networks,
    net_params: dict,
    key: jax.Array,
    grid: int = 10,
    num_scenes: int = 1000,
    num_decisions: int = 40,
) -> dict[str, np.ndarray]:
    """The learned planner over ``grid x grid`` (lambda_e, lambda_c) pairs x ``num_scenes``.

    One jitted call ``vmap``s over pairs and scenes (the same scenes for every pair).
    """
    dt = env.cfg.spec.dt
    lam = jnp.linspace(0.1, 0.9, grid)
    lam_e, lam_c = [a.reshape(-1) for a in jnp.meshgrid(lam, lam, indexing="ij")]
    plan = pl.learned_planner(nets, net_params)

    def pair(le, lc):
        params = with_styles(base, jnp.full((num_scenes,), le), jnp.full((num_scenes,), lc))

        def one(k, p):
            k0, k1 = jax.random.split(k)
            tr = rollout(env, plan, env.reset_env(k0, p), p, k1, num_decisions, record_fan=False)
            return mt.scene_metrics(tr, dt, p.num_lanes, p.lane_width)

        m = jax.vmap(one)(jax.random.split(key, num_scenes), params)
        return jax.tree.map(jnp.mean, m)

    t0 = time.perf_counter()
    out = _host(jax.jit(jax.vmap(pair))(lam_e, lam_c))
    out["wall_s"] = np.asarray(time.perf_counter() - t0)
    out["lambda_e"], out["lambda_c"] = np.asarray(lam_e), np.asarray(lam_c)
    return out


def _summ(values: np.ndarray) -> dict[str, float]:
    return {"mean": float(np.mean(values)), "std": float(np.std(values))}


def evaluate(
    workdir: str | pathlib.Path,
    only: tuple[str, ...] = EXPERIMENTS,
    num_scenes: int = 10_000,
    sweep_scenes: int = 1000,
    seed: int = 0,
    gif: bool = True,
) -> dict[str, Any]:
    """Runs the selected experiments and writes ``workdir/eval/`` (see module docstring)."""
    bad = [o for o in only if o not in EXPERIMENTS]
    if bad:
        raise ValueError(f"unknown experiment {bad[0]!r}: choose from {', '.join(EXPERIMENTS)}")
    wd = pathlib.Path(workdir)
    cfg, env, base, nets, params = load_workdir(wd)
    out_dir = wd / "eval"
    _check_out_dir(out_dir)
    with WorkdirLock(wd):
        out_dir.mkdir(exist_ok=True)
        results, figs = _run_experiments(
            out_dir, env, base, nets, params, only, num_scenes, sweep_scenes, seed
        )
        _write_outputs(out_dir, wd, figs, results, gif, "figures" in only)
    return results


def _check_out_dir(out_dir: pathlib.Path) -> None:
    """Checks, without writing, that ``DIR/eval`` can be created or written."""
    check_dir(out_dir, "eval output folder")
    check_unlocked(out_dir.parent)
    for name in ("metrics.json", "metrics.md"):
        check_kind(out_dir / name, "file")


def _load_results(mpath: pathlib.Path) -> dict[str, Any]:
    """The results of earlier evaluations (kept for experiments not rerun), or a fresh one."""
    results: dict[str, Any] = {"metrics": {}, "files": []}
    if not mpath.exists():
        return results
    try:
        old = json.loads(mpath.read_text())
        if not isinstance(old, dict):
            raise ValueError("not a JSON object")
    except (OSError, UnicodeDecodeError, ValueError) as e:
        reason = str(e).split("\n")[0]
        print(f"warning: {mpath} is damaged ({reason}); starting a fresh one", file=sys.stderr)
        return results
    old.setdefault("metrics", {})
    old.setdefault("files", [])
    return old


def _run_experiments(out_dir, env, base, nets, params, only, num_scenes, sweep_scenes, seed):
    """Runs the selected experiments and writes metrics.json; returns (results, figures' data)."""
    key = jax.random.PRNGKey(seed)
    mpath = out_dir / "metrics.json"
    results = _load_results(mpath)
    figs: dict[str, Any] = {}

    if "interaction" in only:
        scen = sc.interaction(env, base)
        planners = make_planners(scen.env, nets, params)
        traces = run_scenario(scen, planners, key)
        times = decision_times(scen, planners, traces["learned"], ["learned", "rule-based"])
        results["metrics"]["interaction"] = {
            n: _metrics(tr, scen.params, env.cfg.spec.dt) for n, tr in traces.items()
        }
        ratio = np.median(times["rule-based"]) / np.median(times["learned"])
        batched = batched_decision_times(
            env, base, make_planners(env, nets, params), ["learned", "rule-based"], key
        )
        results["timing"] = {
            "learned_ms_median": 1e3 * float(np.median(times["learned"])),
            "rule_based_ms_median": 1e3 * float(np.median(times["rule-based"])),
            "rule_over_learned": float(ratio),
            "batched_learned_us_per_decision": 1e6 * batched["learned"],
            "batched_rule_based_us_per_decision": 1e6 * batched["rule-based"],
            "batched_rule_over_learned": batched["rule-based"] / batched["learned"],
        }
        figs["interaction"] = (scen, traces, times)
    if "curved" in only:
        curved = {}
        for style in sc.STYLES:
            scen = sc.curved_overtaking(env, base, style)
            planners = make_planners(scen.env, nets, params)
            traces = run_scenario(scen, planners, key)
            curved[style] = (scen, traces)
            results["metrics"][f"curved_{style}"] = {
                n: _metrics(tr, scen.params, env.cfg.spec.dt) for n, tr in traces.items()
            }
        figs["curved"] = curved
    if "random" in only:
        planners = make_planners(env, nets, params)
        t0 = time.perf_counter()
        rnd = random_scenes(env, base, planners, key, num_scenes, env.cfg.horizon)
        results["metrics"]["random"] = {
            n: {k: _summ(v) for k, v in m.items()} for n, m in rnd.items()
        }
        results["random_scenes"] = {
            "num_scenes": num_scenes,
            "decisions": env.cfg.horizon,
            "wall_s": time.perf_counter() - t0,
        }
    if "sweep" in only:
        sw = style_sweep(env, base, nets, params, key, num_scenes=sweep_scenes)
        results["sweep"] = {k: np.asarray(v).tolist() for k, v in sw.items()}
        figs["sweep"] = sw

    atomic_write(mpath, json.dumps(results, indent=2) + "\n")
    return results, figs


def _write_outputs(out_dir, wd, figs, results, gif, all_figures):
    """Figures and the Markdown table (host only; imports matplotlib lazily)."""
    from jaxplan.io.metrics import read
    from jaxplan.viz import figures as vf
    from jaxplan.viz.curves import learning_curves
    from jaxplan.viz.traversal import traversal_figure

    def save(fig, name):
        path = out_dir / name
        fig.savefig(path, dpi=100)
        import matplotlib.pyplot as plt

        plt.close(fig)
        if name not in results["files"]:
            results["files"].append(name)

    table = {}
    for scen_name, per in results["metrics"].items():
        table[scen_name] = per
    atomic_write(out_dir / "metrics.md", vf.metrics_table(table) + "\n")
    if "metrics.md" not in results["files"]:
        results["files"].append("metrics.md")
    if all_figures:
        save(traversal_figure(), "fig3_traversal.png")
        rows = read(wd / "metrics.jsonl")
        save(learning_curves(rows), "fig6_learning_curves.png")
    if "interaction" in figs:
        scen, traces, times = figs["interaction"]
        save(vf.fig9_interaction(traces, times, scen), "fig9_interaction.png")
        if gif:
            from jaxplan.viz.animate import animate

            animate(scen, traces["learned"], out_dir / "interaction_learned.gif")
            results["files"].append("interaction_learned.gif")
    if "curved" in figs:
        curved = figs["curved"]
        for planner in ("learned", "rule-based"):
            traces = {style: tr[planner] for style, (_, tr) in curved.items()}
            scen = curved["moderate"][0]
            save(vf.fig7_styles(traces, scen), f"fig7_styles_{planner}.png")
        if gif:
            from jaxplan.viz.animate import animate

            scen, traces = curved["moderate"]
            animate(scen, traces["learned"], out_dir / "curved_moderate_learned.gif")
            results["files"].append("curved_moderate_learned.gif")
    if "sweep" in figs:
        sw = figs["sweep"]
        save(
            vf.pareto(
                sw["lambda_e"],
                sw["lambda_c"],
                sw["efficiency"],
                sw["comfort"],
                sw["safety"],
                sw["collision"],
            ),
            "pareto_styles.png",
        )
    results["files"] = sorted(set(results["files"]))
    atomic_write(out_dir / "metrics.json", json.dumps(results, indent=2) + "\n")

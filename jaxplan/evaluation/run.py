"""The host side of evaluation: load a trained workdir, run the paper's experiments, write files.

Everything heavy is a jitted program (rollouts ``vmap``-ed over scenes and styles), built once
per environment and planner by :class:`Programs` and shared by the experiments that run on the
same environment (the three curved-road styles, the random scenes' chunks); this module only
wires them, times decisions, reports progress on stderr (:class:`Progress`), and writes
``DIR/eval/``: ``metrics.json``, ``metrics.md`` and the figures. It checks that ``DIR/eval`` can be
written before running anything, and holds the workdir lock (``jaxplan.io.workdir``) while it
writes; ``metrics.json`` is replaced atomically, and a damaged one is reported and started afresh.
"""

from __future__ import annotations

import contextlib
import json
import pathlib
import sys
import time
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec

from jaxplan import config as cfglib
from jaxplan import experiment
from jaxplan.agents.networks import Networks
from jaxplan.evaluation import metrics as mt
from jaxplan.evaluation import planners as pl
from jaxplan.evaluation import scenarios as sc
from jaxplan.evaluation.rollout import Trace, rollout, rollout_batch
from jaxplan.io.checkpoint import check_networks
from jaxplan.io.workdir import WorkdirLock, atomic_write, check_dir, check_kind, check_unlocked
from jaxplan.runtime import batch_sharding, make_mesh
from jaxplan.sim.distribution import env_from_config, with_styles
from jaxplan.sim.env import TrafficEnv
from jaxplan.sim.types import EnvParams

__all__ = [
    "EVAL_PARKED_PROB",
    "EXPERIMENTS",
    "EXTRA_PLANNERS",
    "PLANNERS",
    "RUN_ORDER",
    "batched_decision_times",
    "BoundProgram",
    "decision_times",
    "evaluate",
    "load_workdir",
    "make_planners",
    "NETWORK_PLANNERS",
    "network_planner",
    "Programs",
    "Progress",
    "random_scene_params",
    "random_scenes",
    "run_scenario",
    "style_sweep",
    "workdir_config",
]

PLANNERS = ("learned", "rule-based", "IDM+MOBIL")
# Planners an evaluation runs only when asked (eval.py --stress_planners): the learned planner
# behind the rule-based planner's safety check (planners.checked_planner).
EXTRA_PLANNERS = ("learned+check",)
EXPERIMENTS = ("curved", "interaction", "random", "sweep", "figures")  # the default run
OPTIONAL = ("stress",)  # run only when --only names them (evaluation.stress: issue 35)
RUN_ORDER = ("interaction", "curved", "random", "sweep", "stress")  # as _run_experiments runs


def workdir_config(
    cfg_path: str | pathlib.Path, overrides: dict[str, str] | None = None
) -> ml_collections.ConfigDict:
    """The validated config of a workdir's ``config.json``, then ``overrides`` (``KEY: text``).

    Keys the file lacks (added after the run was trained) take the value such runs ran with
    (``params.later_defaults``: the same rule as the config hash), any other missing key its
    default.
    """
    cfg_path = pathlib.Path(cfg_path)
    saved = cfglib._flatten(cfglib.read_json(cfg_path))  # later keys filled, removed ones gone
    cfg = cfglib.load()
    try:
        cfglib.apply_overrides(
            cfg, {k: repr(v) if not isinstance(v, str) else v for k, v in saved.items()}
        )
        cfg = cfglib.validate(cfg)
    except cfglib.ConfigError as e:
        raise cfglib.ConfigError(f"{cfg_path}: {e}") from None
    if overrides:
        cfglib.apply_overrides(cfg, overrides)
        cfg = cfglib.validate(cfg)
    return cfg


def load_workdir(workdir: str | pathlib.Path, overrides: dict[str, str] | None = None):
    """(config, env, base params, networks, trained params) of a train.py workdir.

    ``overrides`` (``KEY: text``) change the config after it is read (scenes and reward, not the
    networks' shapes)."""
    wd = pathlib.Path(workdir)
    cfg_path = wd / "config.json"
    if not cfg_path.is_file():
        raise FileNotFoundError(f"{wd} is not a train.py workdir (no config.json)")
    cfg = workdir_config(cfg_path, overrides)
    env, base = env_from_config(cfg)
    nets = Networks(env, cfg.train.hidden)
    template = jax.jit(nets.init)(jax.random.PRNGKey(0))  # jitted: one program, not dozens
    params = experiment.load_params(wd / "params.msgpack", template)
    params = check_networks(wd / "params.msgpack", params, template)  # no NaN, no int32 cast
    return cfg, env, base, nets, params


# The planners that decide with the networks, by name: ``f(env, nets, params) -> Planner``.
NETWORK_PLANNERS = {
    "learned": lambda env, nets, params: pl.learned_planner(nets, params),
    "learned+check": pl.checked_planner,
}


def make_planners(env: TrafficEnv, nets: Networks, params: dict) -> dict:
    """Every planner by name: :data:`PLANNERS` and :data:`EXTRA_PLANNERS`."""
    return {
        "learned": network_planner(env, "learned", nets, params),
        "rule-based": pl.rule_based_planner(env),
        "IDM+MOBIL": pl.idm_mobil_planner(env),
        "learned+check": network_planner(env, "learned+check", nets, params),
    }


def network_planner(env: TrafficEnv, name: str, nets: Networks, params: dict):
    """Planner ``name`` (of :data:`NETWORK_PLANNERS`) of the networks with ``params``."""
    return NETWORK_PLANNERS[name](env, nets, params)


class BoundProgram:
    """A jitted program whose first argument is bound: ``f(*args) = jitted(first, *args)``.

    ``trace(*args)`` traces it with the same first argument (``jax.jit(...).trace``), and
    ``first`` and ``jitted`` are there for callers that lower or time it themselves.
    """

    def __init__(self, jitted, first):
        self.jitted, self.first = jitted, first

    def __call__(self, *args):
        return self.jitted(self.first, *args)

    def trace(self, *args):
        return self.jitted.trace(self.first, *args)


class Programs:
    """The jitted programs of one evaluation, each traced and compiled once.

    A program is keyed by the environment's static settings (``env.cfg``) and what it runs;
    states, params, keys and the networks' parameters are its arguments, never constants closed
    over (but for :meth:`decide`), so every call on the same environment reuses it (and the
    persistent compilation cache serves every workdir of one config): the three curved-road
    styles share one rollout per planner, the random scenes' chunks one program per planner,
    the style sweep's chunks of pairs one.

    The batched programs (random scenes, style sweep) run sharded over ``devices`` (default
    ``jax.devices()``: the host devices ``eval.py`` asks for, ``jaxplan.runtime``): each
    device rolls out its share of the scenes. A batch that does not divide by the device count
    runs unsharded. Sharding changes no result (``tests/test_eval.py``).

    Args:
        nets: the two networks; net_params: their trained parameters (the learned planner).
        devices: the devices to shard the scene batches over (None: ``jax.devices()``).
    """

    def __init__(self, nets: Networks, net_params: dict, devices=None):
        self.nets, self.net_params = nets, net_params
        self._cache: dict[tuple, Any] = {}
        devices = list(jax.devices() if devices is None else devices)
        self.mesh = make_mesh(devices) if len(devices) > 1 else None

    def _batch_sharding(self, batch: int):
        """The sharding of arrays whose leading axis is a batch of ``batch`` scenes, or None."""
        if self.mesh is None or batch % self.mesh.size:
            return None
        return batch_sharding(self.mesh)

    def shard(self, tree, batch: int):
        """``tree`` with its ``(batch, ...)`` leaves placed over the devices (outside ``jit``)."""
        sh = self._batch_sharding(batch)
        if sh is None:
            return tree
        repl = NamedSharding(self.mesh, PartitionSpec())

        def put(x):
            return jax.device_put(x, sh if x.ndim and x.shape[0] == batch else repl)

        return jax.tree.map(put, tree)

    def constrain(self, tree, batch: int):
        """:meth:`shard` inside ``jit``: a sharding constraint on the ``(batch, ...)`` leaves."""
        sh = self._batch_sharding(batch)
        if sh is None:
            return tree

        def con(x):
            if x.ndim and x.shape[0] == batch:
                return jax.lax.with_sharding_constraint(x, sh)
            return x

        return jax.tree.map(con, tree)

    def _get(self, key: tuple, build):
        if key not in self._cache:
            self._cache[key] = build()
        return self._cache[key]

    def planners(self, env: TrafficEnv) -> dict:
        """The three planners of :data:`PLANNERS` on ``env`` (the learned one closes over the
        networks' parameters: for direct use, not for the programs below)."""
        return self._get(
            ("planners", env.cfg), lambda: make_planners(env, self.nets, self.net_params)
        )

    def _program(self, env: TrafficEnv, name: str, body):
        """``jit(body(plan, *args))`` for planner ``name``, called as ``f(*args)``.

        The learned planner's networks' parameters are an argument of the program, not
        constants in it: the compiled program is then the same for every workdir of one config,
        so the persistent compilation cache serves a freshly trained workdir as well (with the
        weights as constants each workdir compiled its own: docs/experiments/perf_history.md,
        "2026-12-20 late").
        """
        if name not in NETWORK_PLANNERS:
            plan = self.planners(env)[name]
            return jax.jit(lambda *args: body(plan, *args))
        nets = self.nets
        jitted = jax.jit(lambda np_, *args: body(network_planner(env, name, nets, np_), *args))
        return BoundProgram(jitted, self.net_params)

    def rollout(self, env: TrafficEnv, name: str, num_decisions: int):
        """``f(state, params, key) -> Trace``: planner ``name``, ``num_decisions`` (one scene)."""

        def body(plan, st, p, k):
            return rollout(env, plan, st, p, k, num_decisions)

        key = ("rollout", env.cfg, name, num_decisions)
        return self._get(key, lambda: self._program(env, name, body))

    def decide(self, env: TrafficEnv, name: str):
        """``f(state, params, key) -> (2,) action``: one decision, observation included.

        The one program that closes over the learned planner's weights: it times one decision
        at a time (Fig. 9(e)), and passing the weights as an argument would add their transfer
        to every timed call (0.43-0.51 ms against 0.22-0.39 ms per decision,
        docs/experiments/perf_history.md).
        """

        def build():
            plan = self.planners(env)[name]
            return jax.jit(lambda st, p, k: plan(k, env.observe(st, p), st, p))

        return self._get(("decide", env.cfg, name), build)

    def decide_batch(self, env: TrafficEnv, name: str):
        """``f(states, params) -> (B, 2) actions``: one decision of each of a batch of scenes."""

        def body(plan, states, p):
            return jax.vmap(lambda st, q: plan(None, env.observe(st, q), st, q))(states, p)

        key = ("decide_batch", env.cfg, name)
        return self._get(key, lambda: self._program(env, name, body))

    def _scenes(self, env: TrafficEnv, plan, num_decisions: int):
        """``f(keys (B,), params (B, ...)) -> metrics (B,)`` of random scenes (not jitted).

        One ``lax.scan`` over decisions of the whole batch (:func:`rollout_batch`); scene ``b``
        is ``rollout`` from ``reset_env`` with the halves of ``split(keys[b])``."""
        dt = env.cfg.spec.dt

        def scenes(keys, p):
            k = jax.vmap(jax.random.split)(keys)
            states = jax.vmap(env.reset_env)(k[:, 0], p)
            tr = rollout_batch(env, plan, states, p, k[:, 1], num_decisions, record_fan=False)
            return jax.vmap(lambda t, q: mt.scene_metrics(t, q, dt))(tr, p)

        return scenes

    def scene_metrics(self, env: TrafficEnv, name: str, num_decisions: int):
        """Jitted ``f(keys (B,), params (B, ...)) -> metrics (B,)``: random scenes from
        ``reset_env``, planner ``name`` for ``num_decisions`` each."""

        def body(plan, keys, p):
            return self._scenes(env, plan, num_decisions)(keys, p)

        key = ("scene_metrics", env.cfg, name, num_decisions)
        return self._get(key, lambda: self._program(env, name, body))

    def sweep_pairs(
        self, env: TrafficEnv, num_scenes: int, num_decisions: int, planner: str = "learned"
    ):
        """Jitted ``f(lam_e (P,), lam_c (P,), base, key) -> metrics (P,)``: per style pair,
        ``planner``'s mean over ``num_scenes`` scenes (the same scenes for every pair).

        The ``P x num_scenes`` runs are one flat batch (pair-major) of :meth:`_scenes`."""

        def pairs(plan, le, lc, base, key):
            n_pairs = le.shape[0]
            rep = lambda x: jnp.repeat(x, num_scenes)  # noqa: E731
            keys = jnp.tile(jax.random.split(key, num_scenes), (n_pairs, 1))
            p = with_styles(base, rep(le), rep(lc))
            keys, p = self.constrain((keys, p), n_pairs * num_scenes)
            m = self._scenes(env, plan, num_decisions)(keys, p)
            return jax.tree.map(lambda x: x.reshape(n_pairs, num_scenes).mean(1), m)

        key = ("sweep", env.cfg, num_scenes, num_decisions, planner)
        return self._get(key, lambda: self._program(env, planner, pairs))


class Progress:
    """Progress on stderr: a line when a stage starts and ends, a bar for its chunks.

    ``eval [2/5] curved: 3 styles x 3 planners`` ... ``eval [2/5] curved: done in 9.1 s``; the
    bars (tqdm, on stderr) count the chunks of the long stages. ``enabled=False`` prints nothing.
    """

    def __init__(self, stages: tuple[str, ...], enabled: bool = True):
        self.stages, self.enabled = stages, enabled
        self.t0 = time.perf_counter()

    def _print(self, msg: str) -> None:
        if self.enabled:
            print(msg, file=sys.stderr, flush=True)

    @contextlib.contextmanager
    def stage(self, name: str, what: str):
        i = self.stages.index(name) + 1
        head = f"eval [{i}/{len(self.stages)}] {name}"
        self._print(f"{head}: {what}")
        t0 = time.perf_counter()
        yield
        self._print(f"{head}: done in {time.perf_counter() - t0:.1f} s")

    def bar(self, total: int, desc: str):
        from tqdm import tqdm

        return tqdm(
            total=total,
            desc=f"  {desc}",
            unit="chunk",
            file=sys.stderr,
            disable=not self.enabled,
            leave=False,
            dynamic_ncols=True,
        )

    def note(self, msg: str) -> None:
        """One line on stderr (a stage's progress between its start and end lines)."""
        self._print(msg)

    def done(self) -> None:
        self._print(f"eval: finished in {time.perf_counter() - self.t0:.1f} s")


def _host(tree):
    return jax.tree.map(np.asarray, tree)


# One program per trace length: eagerly, each of scene_metrics' jnp operations would compile one
# of its own (docs/experiments/perf_history.md, "the eager work of eval.py").
_scene_metrics = jax.jit(mt.scene_metrics, static_argnames="dt")


def _metrics(trace: Trace, params: EnvParams, dt: float) -> dict[str, float]:
    m = _scene_metrics(trace, params, dt=dt)
    return {k: float(v) for k, v in m.items()}


def run_scenario(scen: sc.Scenario, programs: Programs, key: jax.Array) -> dict[str, Trace]:
    """One rollout per planner of a paper scenario (deterministic scenario, one scene)."""
    out = {}
    for name in PLANNERS:
        f = programs.rollout(scen.env, name, scen.num_decisions)
        out[name] = _host(f(scen.state, scen.params, key))
    return out


def decision_times(
    scen: sc.Scenario, programs: Programs, trace: Trace, names, repeats: int = 5
) -> dict[str, np.ndarray]:
    """Wall time per decision of each planner on the states of ``trace`` (Fig. 9e).

    Each planner's decision (observation or candidate scoring included) is jitted and compiled
    first; then the planners are timed alternately on every recorded decision, the median of
    ``repeats`` calls each, so both see the same machine load.
    """
    env, params = scen.env, scen.params
    state = scen.state
    fns = {n: programs.decide(env, n) for n in names}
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
        jax.block_until_ready(f(states[0], params, key))
    times = {n: np.zeros(n_dec) for n in names}
    for t, st in enumerate(states):
        for n, f in fns.items():
            ts = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                jax.block_until_ready(f(st, params, key))
                ts.append(time.perf_counter() - t0)
            times[n][t] = np.median(ts)
    return times


def batched_decision_times(
    env: TrafficEnv,
    base: EnvParams,
    programs: Programs,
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
    states = jax.jit(jax.vmap(env.reset_env))(jax.random.split(key, batch), params)
    fns = {n: programs.decide_batch(env, n) for n in names}
    for f in fns.values():
        jax.block_until_ready(f(states, params))
    times = {n: [] for n in names}
    for _ in range(repeats):
        for n, f in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f(states, params))
            times[n].append((time.perf_counter() - t0) / batch)
    return {n: float(np.median(v)) for n, v in times.items()}


# The random scenes of section 4 and the style sweep are one benchmark for every config: 5% of
# the cars parked, no obstacle scene and walkers on the footway, whatever the training scenes
# draw (env.parked_prob, env.obstacle_prob and env.walker_lane_prob of the config are training
# knobs; the default trains on 15%, 50% and 50%).
EVAL_PARKED_PROB = 0.05


def random_scene_params(base: EnvParams) -> EnvParams:
    """``base`` with the random evaluation scenes' parked cars, no obstacle scene and no walker
    in a lane."""
    f = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    return base.replace(
        parked_prob=f(EVAL_PARKED_PROB), obstacle_prob=f(0.0), walker_lane_prob=f(0.0)
    )


def random_scenes(
    env: TrafficEnv,
    base: EnvParams,
    programs: Programs,
    key: jax.Array,
    num_scenes: int,
    num_decisions: int,
    batch: int = 1000,
    progress: Progress | None = None,
) -> dict:
    """Metrics of each planner over ``num_scenes`` random dense-traffic scenes (same scenes).

    Chunks of ``batch`` scenes (the last one padded to ``batch`` and cut, so that every chunk
    runs the same compiled program); chunk ``c``'s scenes come from ``fold_in(key, c)``.
    """
    batch = min(batch, num_scenes)
    base = random_scene_params(base)
    params = with_styles(base, jnp.full((batch,), base.lambda_e), jnp.full((batch,), base.lambda_c))
    params = programs.shard(params, batch)
    chunks = -(-num_scenes // batch)
    bar = (progress or Progress((), enabled=False)).bar(chunks * len(PLANNERS), "random scenes")
    results = {}
    with bar:
        for name in PLANNERS:
            f = programs.scene_metrics(env, name, num_decisions)
            out = []
            for c in range(chunks):
                keys = jax.random.split(jax.random.fold_in(key, c), batch)
                out.append(_host(f(programs.shard(keys, batch), params)))
                bar.update()
            results[name] = {k: np.concatenate([o[k] for o in out])[:num_scenes] for k in out[0]}
    return results


def style_sweep(
    env: TrafficEnv,
    base: EnvParams,
    programs: Programs,
    key: jax.Array,
    grid: int = 10,
    num_scenes: int = 1000,
    num_decisions: int = 40,
    pairs_per_call: int = 10,
    progress: Progress | None = None,
    planner: str = "learned",
) -> dict[str, np.ndarray]:
    """``planner`` (of :data:`PLANNERS`) over ``grid x grid`` (lambda_e, lambda_c) pairs x
    ``num_scenes``.

    Each jitted call ``vmap``s over ``pairs_per_call`` pairs and the scenes (the same scenes for
    every pair); the last call is padded with repeats of the last pair, cut from the result.
    """
    lam = jnp.linspace(0.1, 0.9, grid)
    lam_e, lam_c = [a.reshape(-1) for a in jnp.meshgrid(lam, lam, indexing="ij")]
    n = int(lam_e.shape[0])
    per = min(pairs_per_call, n)
    calls = -(-n // per)
    if planner not in PLANNERS:
        raise ValueError(f"unknown planner {planner!r}: choose from {', '.join(PLANNERS)}")
    f = programs.sweep_pairs(env, num_scenes, num_decisions, planner)
    base = random_scene_params(base)
    pad = lambda a: jnp.concatenate([a, jnp.full((calls * per - n,), a[-1])])  # noqa: E731
    le, lc = pad(lam_e), pad(lam_c)
    t0 = time.perf_counter()
    out = []
    desc = "style pairs" if planner == "learned" else f"style pairs, {planner}"
    with (progress or Progress((), enabled=False)).bar(calls, desc) as bar:
        for c in range(calls):
            out.append(
                _host(f(le[c * per : (c + 1) * per], lc[c * per : (c + 1) * per], base, key))
            )
            bar.update()
    res = {k: np.concatenate([o[k] for o in out])[:n] for k in out[0]}
    res["wall_s"] = np.asarray(time.perf_counter() - t0)
    res["lambda_e"], res["lambda_c"] = np.asarray(lam_e), np.asarray(lam_c)
    return res


def _pareto_name(planner: str) -> str:
    """The style sweep's Pareto figure of ``planner``: ``pareto_styles.png`` for the learned
    one, ``pareto_styles_rule_based.png``, ``pareto_styles_idm_mobil.png`` for the baselines."""
    if planner == "learned":
        return "pareto_styles.png"
    return "pareto_styles_" + planner.lower().replace("+", "_").replace("-", "_") + ".png"


def _summ(values: np.ndarray) -> dict[str, float]:
    return {"mean": float(np.mean(values)), "std": float(np.std(values))}


def _some_of(chosen: tuple[str, ...], names: tuple[str, ...], what: str, option: str, which: str):
    """``chosen`` (option ``option``) if it is one or more of ``names``, each once; else a
    one-line ValueError."""
    bad = [c for c in chosen if c not in names]
    if bad or not chosen or len(set(chosen)) != len(chosen):
        head = f"unknown {what} {bad[0]!r}" if bad else f"{option}={chosen!r}"
        raise ValueError(
            f"{head} is invalid: {which} are one or more of {', '.join(names)}, each once"
        )
    return chosen


def _check_stress(variants: tuple[str, ...] | None, planners: tuple[str, ...]):
    """The stress stage's planners, checked, after its variants (None: all) are checked."""
    if variants is not None:
        from jaxplan.evaluation.stress import VARIANTS

        _some_of(tuple(variants), tuple(VARIANTS), "variant", "stress_variants", "the variants")
    return _some_of(
        tuple(planners),
        PLANNERS + EXTRA_PLANNERS,
        "planner",
        "stress_planners",
        "the stress stage's planners",
    )


def evaluate(
    workdir: str | pathlib.Path,
    only: tuple[str, ...] = EXPERIMENTS,
    num_scenes: int = 10_000,
    sweep_scenes: int = 1000,
    seed: int = 0,
    gif: bool = True,
    gif_frames: int | None = None,
    random_decisions: int | None = None,
    sweep_grid: int = 10,
    sweep_decisions: int = 40,
    curved_decisions: int | None = None,
    progress: bool = True,
    overrides: dict[str, str] | None = None,
    out: str = "eval",
    sweep_planners: tuple[str, ...] = ("learned",),
    stress_scenes: int = 10_000,
    stress_decisions: int | None = None,
    stress_variants: tuple[str, ...] | None = None,
    stress_planners: tuple[str, ...] = PLANNERS,
) -> dict[str, Any]:
    """Runs the selected experiments and writes ``workdir/eval/`` (see module docstring).

    Args:
        workdir: a train.py workdir.
        only: the experiments to run (of :data:`EXPERIMENTS`).
        num_scenes: random dense-traffic scenes per planner.
        sweep_scenes: scenes per style pair of the sweep.
        seed: of every random draw.
        gif: write the GIFs of both paper scenarios.
        gif_frames: at most this many frames per GIF, the first ones (None: the whole scene).
        random_decisions: decisions per random scene (None: the training horizon).
        sweep_grid: the sweep's pairs are ``sweep_grid x sweep_grid`` (lambda_e, lambda_c).
        sweep_decisions: decisions per scene of the sweep.
        curved_decisions: decisions of the curved scene (None: its whole
            :data:`~jaxplan.evaluation.scenarios.CURVED_DURATION`).
        progress: report the stages and chunks on stderr (:class:`Progress`).
        overrides: config changes (``KEY: text``) to evaluate the trained networks under, e.g.
            ``{"env.lane_change_check": "true"}`` (scenes, reward, masks; not network shapes).
        out: the output folder's name inside the workdir (a plain name, no path).
        sweep_planners: the planners (of :data:`PLANNERS`) the style sweep runs, each on the
            same scenes: the learned one's goes to ``metrics.json["sweep"]`` and
            ``pareto_styles.png``, a baseline's to ``["sweep_baselines"][name]`` and
            ``pareto_styles_<name>.png``; ``sweep_speed.png`` plots them all. A sweep replaces
            every sweep result of an earlier evaluation in the same folder.
        stress_scenes: scenes per variant of the stress stage (``only`` with ``"stress"``).
        stress_decisions: decisions per stress scene (None: ``stress.STRESS_SECONDS``).
        stress_variants: the stress stage's variants (of ``stress.VARIANTS``; None: all).
        stress_planners: the stress stage's planners (of :data:`PLANNERS` and
            :data:`EXTRA_PLANNERS`).
    """
    bad = [o for o in only if o not in EXPERIMENTS + OPTIONAL]
    if bad:
        allowed = ", ".join(EXPERIMENTS + OPTIONAL)
        raise ValueError(f"unknown experiment {bad[0]!r}: choose from {allowed}")
    sweep_planners = _some_of(
        tuple(sweep_planners), PLANNERS, "planner", "sweep_planners", "the sweep's planners"
    )
    stress_planners = _check_stress(stress_variants, stress_planners)
    wd = pathlib.Path(workdir)
    if not out or pathlib.PurePath(out).name != out or out in (".", ".."):
        raise ValueError(f"out={out!r} is invalid: must be a plain folder name, like 'eval'")
    cfg, env, base, nets, params = load_workdir(wd, overrides)
    names = env.action_names(cfg.candidates.accel, cfg.candidates.decel)
    out_dir = wd / out
    _check_out_dir(out_dir)
    sizes = {
        "num_scenes": num_scenes,
        "sweep_scenes": sweep_scenes,
        "random_decisions": env.cfg.horizon if random_decisions is None else random_decisions,
        "sweep_grid": sweep_grid,
        "sweep_decisions": sweep_decisions,
        "sweep_planners": sweep_planners,
        "stress_scenes": stress_scenes,
        "stress_decisions": stress_decisions,
        "stress_variants": stress_variants,
        "stress_planners": stress_planners,
        "curved_seconds": (
            sc.CURVED_DURATION
            if curved_decisions is None
            else curved_decisions * env.cfg.decision_period
        ),
    }
    stages = tuple(o for o in RUN_ORDER if o in only) + ("files",)
    prog = Progress(stages, enabled=progress)
    with WorkdirLock(wd):
        out_dir.mkdir(exist_ok=True)
        results, figs = _run_experiments(
            out_dir, env, base, Programs(nets, params), only, sizes, seed, prog, cfg
        )
        results["config_overrides"] = dict(overrides or {})
        what = "figures, tables" + (" and GIFs" if gif else "")
        with prog.stage("files", what):
            _write_outputs(out_dir, wd, figs, results, gif, "figures" in only, gif_frames, names)
    prog.done()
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


def _run_experiments(out_dir, env, base, programs, only, sizes, seed, prog, cfg=None):
    """Runs the selected experiments and writes metrics.json; returns (results, figures' data)."""
    key = jax.random.PRNGKey(seed)
    mpath = out_dir / "metrics.json"
    results = _load_results(mpath)
    figs: dict[str, Any] = {}
    dt = env.cfg.spec.dt

    if "interaction" in only:
        with prog.stage("interaction", "Table 3, 3 planners; decision times"):
            scen = sc.interaction(env, base)
            traces = run_scenario(scen, programs, key)
            timed = ["learned", "rule-based"]
            times = decision_times(scen, programs, traces["learned"], timed)
            results["metrics"]["interaction"] = {
                n: _metrics(tr, scen.params, dt) for n, tr in traces.items()
            }
            lanes, width = int(scen.params.num_lanes), float(scen.params.lane_width)
            results["interaction_phases"] = {
                n: mt.phases(tr, scen.env.cfg.decision_period, lanes, width)
                for n, tr in traces.items()
            }
            ratio = np.median(times["rule-based"]) / np.median(times["learned"])
            batched = batched_decision_times(env, base, programs, timed, key)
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
        with prog.stage("curved", f"Table 2, {len(sc.STYLES)} styles x {len(PLANNERS)} planners"):
            curved = {}
            for style in sc.STYLES:
                scen = sc.curved_overtaking(env, base, style, sizes["curved_seconds"])
                traces = run_scenario(scen, programs, key)
                curved[style] = (scen, traces)
                results["metrics"][f"curved_{style}"] = {
                    n: _metrics(tr, scen.params, dt) for n, tr in traces.items()
                }
            results["curved"] = {
                "duration_s": scen.num_decisions * env.cfg.decision_period,
                "road_length_m": float(scen.road.length),
            }
            figs["curved"] = curved
    if "random" in only:
        n, n_dec = sizes["num_scenes"], sizes["random_decisions"]
        with prog.stage("random", f"{n} scenes x {n_dec} decisions x {len(PLANNERS)} planners"):
            t0 = time.perf_counter()
            rnd = random_scenes(env, base, programs, key, n, n_dec, progress=prog)
            results["metrics"]["random"] = {
                name: {k: _summ(v) for k, v in m.items()} for name, m in rnd.items()
            }
            results["random_scenes"] = {
                "num_scenes": n,
                "decisions": n_dec,
                "wall_s": time.perf_counter() - t0,
            }
    if "sweep" in only:
        g, n, n_dec = sizes["sweep_grid"], sizes["sweep_scenes"], sizes["sweep_decisions"]
        names = sizes["sweep_planners"]
        what = f"{g}x{g} styles x {n} scenes x {n_dec} decisions, {', '.join(names)}"
        with prog.stage("sweep", what):
            # A sweep replaces every sweep result of an earlier evaluation (one set of sizes).
            results.pop("sweep", None)
            results.pop("sweep_baselines", None)
            figs["sweep"] = {}
            for name in names:
                sw = style_sweep(env, base, programs, key, g, n, n_dec, progress=prog, planner=name)
                row = {k: np.asarray(v).tolist() for k, v in sw.items()}
                if name == "learned":
                    results["sweep"] = row
                else:
                    results.setdefault("sweep_baselines", {})[name] = row
                figs["sweep"][name] = sw
    if "stress" in only:
        from jaxplan.evaluation import stress

        n, variants = sizes["stress_scenes"], sizes["stress_variants"] or tuple(stress.VARIANTS)
        names = sizes["stress_planners"]
        with prog.stage("stress", f"{len(variants)} variants x {n} scenes x {len(names)} planners"):
            results["stress"] = stress.run_stress(
                cfg,
                programs,
                key,
                n,
                sizes["stress_decisions"],
                variants,
                note=prog.note,
                planners=names,
            )
            figs["stress"] = results["stress"]

    atomic_write(mpath, json.dumps(results, indent=2) + "\n")
    return results, figs


def _write_sweep(save, out_dir, sweeps: dict, results: dict) -> None:
    """The style sweeps' figures: a Pareto plot per planner and ``sweep_speed.png``."""
    from jaxplan.evaluation import seeds
    from jaxplan.viz import figures as vf

    # The sweep's figures of an earlier evaluation that this one does not redraw go.
    fresh = {"sweep_speed.png"} | {_pareto_name(n) for n in sweeps}
    for name in [f for f in results["files"] if f.startswith(("pareto_styles", "sweep_"))]:
        if name not in fresh:
            results["files"].remove(name)
            (out_dir / name).unlink(missing_ok=True)
    for name, sw in sweeps.items():
        fig = vf.pareto(
            sw["lambda_e"],
            sw["lambda_c"],
            sw["efficiency"],
            sw["comfort"],
            sw["safety"],
            sw["collision"],
            planner=name,
        )
        save(fig, _pareto_name(name))
    lines = {name: seeds.speed_lines(sw) for name, sw in sweeps.items()}
    save(vf.sweep_speed(lines), "sweep_speed.png")


def _more_tables(results) -> str:
    """Section 4.2's phases (one row per planner) and the stress stage's table, if run."""
    from jaxplan.viz import figures as vf

    text = ""
    if "interaction_phases" in results:
        text += "\n" + vf.metrics_table({"interaction phases": results["interaction_phases"]})
    if "stress" in results:
        from jaxplan.evaluation.stress import stress_table

        text += "\n" + stress_table(results["stress"])
    return text


def _stress_figure(figs, save) -> None:
    """``stress.png`` (collision rate per variant and planner) when the stress stage ran."""
    if "stress" not in figs:
        return
    from jaxplan.evaluation.stress import figure_numbers
    from jaxplan.viz.stress import collision_bars

    variants, rates, fault = figure_numbers(figs["stress"])
    title = f"Stress: {figs['stress']['num_scenes']} scenes per variant"
    save(collision_bars(variants, rates, fault, title), "stress.png")


def _write_outputs(out_dir, wd, figs, results, gif, all_figures, gif_frames=None, names=None):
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
    text = vf.metrics_table(table) + _more_tables(results)
    atomic_write(out_dir / "metrics.md", text + "\n")
    if "metrics.md" not in results["files"]:
        results["files"].append("metrics.md")
    if all_figures:
        save(traversal_figure(), "fig3_traversal.png")
        rows = read(wd / "metrics.jsonl")
        save(learning_curves(rows, names=names), "fig6_learning_curves.png")
    if "interaction" in figs:
        scen, traces, times = figs["interaction"]
        inc = {k: np.asarray(mt.action_increment(tr.a_tau, tr.a_n)) for k, tr in traces.items()}
        save(vf.fig9_interaction(traces, times, scen, inc), "fig9_interaction.png")
        if gif:
            from jaxplan.viz.animate import animate

            animate(
                scen, traces["learned"], out_dir / "interaction_learned.gif", max_frames=gif_frames
            )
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
            animate(
                scen,
                traces["learned"],
                out_dir / "curved_moderate_learned.gif",
                max_frames=gif_frames,
            )
            results["files"].append("curved_moderate_learned.gif")
    if "sweep" in figs:
        _write_sweep(save, out_dir, figs["sweep"], results)
    _stress_figure(figs, save)
    results["files"] = sorted(set(results["files"]))
    atomic_write(out_dir / "metrics.json", json.dumps(results, indent=2) + "\n")

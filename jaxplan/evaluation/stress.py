"""The stress stage (issue 35): the three planners in traffic the networks were not trained on.

Every variant starts from the training distribution of the workdir's config
(:func:`jaxplan.sim.distribution.sample_training_params`: lane counts, ``v_ref``, roads with bends,
density, parked cars, obstacle scenes and walkers as training draws them) at the config's fixed
style, as ``eval.py``'s random scenes, and pushes it out along one axis:

=============  ==========================================================================
``training``   none: the control (the training distribution itself)
``dense``      twice the training's largest vehicle count on the same ring, in every scene
``fast``       ``v_ref`` from ``U[v_ref_hi, FAST_FACTOR v_ref_hi]`` (16 -> 20 m/s for the
               default) and the others' desired speeds ``FAST_FACTOR`` times the training's
``two_lanes``  two lanes and the training's largest vehicle count in every scene (the edge of
               the training distribution, not beyond it: training draws 2-3 lanes and thins
               the traffic to ``U[density_lo, 1]``)
``four_lanes`` four lanes (training: at most ``env.num_lanes`` = 3) with 4/3 of the vehicles
               (the same vehicles per lane as the training's 3-lane scenes)
``parked``     parked cars twice as likely (``PARKED_PROB`` at least) and an obstacle scene
               (a parked car 2-5 slots ahead in the ego's lane) every time
``pedestrians`` ``STRESS_PEDESTRIANS`` pedestrian slots (training: 2), every one used, and
               every walker in the outer lane (crossing ones: ``env.ped_cross_prob`` as trained)
``hard``       ``env.hard``: cut-ins, jaywalkers, walkers in the lane, tight spawns
``styles``     ``lambda_e, lambda_c ~ U[0.1, 0.9]`` each, per scene (the other variants hold
               the config's style): the training's style range, in every traffic of training
=============  ==========================================================================

A variant that changes a static size (vehicle slots, lane slots, pedestrian slots) runs on its
own environment, built like the training one (:func:`env_from_config` on the config with the
variant's overrides). The scenes of a variant (keys and params) are drawn once from a key of
the variant's name and are the same for every planner. Each scene runs ``STRESS_SECONDS``.

:func:`run_stress` returns, per variant and planner, :func:`summarise`'s numbers (collisions by
kind and by fault, mean speed, eq. 21 reward, jerk, lane changes, min TTC), which
:func:`stress_table` writes as Markdown and ``jaxplan.viz.stress.collision_bars`` draws.
"""

from __future__ import annotations

import dataclasses
import operator
import time
import zlib
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from jaxplan import config as cfglib
from jaxplan.evaluation import run
from jaxplan.sim.collision import COLLISION_KINDS
from jaxplan.sim.distribution import env_from_config, sample_training_params
from jaxplan.sim.env import TrafficEnv
from jaxplan.sim.types import EnvParams

STRESS_SECONDS = 50.0  # length of a stress scene [s]
FAST_FACTOR = 1.25  # the fast variant's speeds over the training's highest (16 -> 20 m/s) [-]
PARKED_PROB = 0.3  # the parked variant's chance of a parked car, at least (2 x the default's)
STRESS_PEDESTRIANS = 4  # pedestrian slots of the pedestrians variant (training: 2) [-]
STYLE_RANGE = (0.1, 0.9)  # the styles variant draws lambda_e, lambda_c from U[lo, hi] [-]
KINDS = COLLISION_KINDS[1:]  # front, rear, side, pedestrian, parked, offroad


@dataclasses.dataclass(frozen=True)
class Variant:
    """One stress variant: what it changes, its static sizes and how its scenes are drawn.

    ``draw(key, cfg, n, base)`` returns ``(n, ...)`` params from the variant's config ``cfg``
    (the workdir's with ``overrides``) and that config's base params.
    """

    name: str
    what: str  # one line for the table
    draw: Callable[[jax.Array, ml_collections.ConfigDict, int, EnvParams], EnvParams]
    overrides: tuple[tuple[str, Callable[[ml_collections.ConfigDict], Any]], ...] = ()
    max_pedestrians: int | None = None  # pedestrian slots (None: the training env's)


def _full(n: int, x) -> jax.Array:
    return jnp.full((n,), x, jnp.float32)


def _training(key, cfg, n, base) -> EnvParams:
    """The training distribution at the config's fixed style."""
    p = sample_training_params(key, cfg, n, base)
    return p.replace(lambda_e=_full(n, cfg.reward.lambda_e), lambda_c=_full(n, cfg.reward.lambda_c))


def _dense(key, cfg, n, base):
    return _training(key, cfg, n, base).replace(num_active=_full(n, cfg.env.num_vehicles))


def _fast(key, cfg, n, base):
    k_ref, k_train = jax.random.split(key)
    lo = cfg.env.v_ref_hi
    v_ref = jax.random.uniform(k_ref, (n,), jnp.float32, lo, FAST_FACTOR * lo)
    return _training(k_train, cfg, n, base).replace(
        v_ref=v_ref,
        v_des_lo=_full(n, FAST_FACTOR * base.v_des_lo),
        v_des_hi=_full(n, FAST_FACTOR * base.v_des_hi),
    )


def _two_lanes(key, cfg, n, base):
    p = _training(key, cfg, n, base)
    return p.replace(num_lanes=_full(n, 2.0), num_active=_full(n, cfg.env.num_vehicles))


def _four_lanes(key, cfg, n, base):
    return _training(key, cfg, n, base).replace(num_lanes=_full(n, 4.0))


def _parked(key, cfg, n, base):
    prob = min(1.0, max(PARKED_PROB, 2.0 * float(base.parked_prob)))
    return _training(key, cfg, n, base).replace(
        parked_prob=_full(n, prob), obstacle_prob=_full(n, 1.0)
    )


def _pedestrians(key, cfg, n, base):
    return _training(key, cfg, n, base).replace(
        ped_prob=_full(n, 1.0), walker_lane_prob=_full(n, 1.0)
    )


def _hard(key, cfg, n, base):
    return _training(key, cfg, n, base).replace(hard=_full(n, 1.0))


def _styles(key, cfg, n, base):
    k_e, k_c, k_train = jax.random.split(key, 3)
    lo, hi = STYLE_RANGE
    return _training(k_train, cfg, n, base).replace(
        lambda_e=jax.random.uniform(k_e, (n,), jnp.float32, lo, hi),
        lambda_c=jax.random.uniform(k_c, (n,), jnp.float32, lo, hi),
    )


VARIANTS: dict[str, Variant] = {
    v.name: v
    for v in (
        Variant("training", "the training distribution (control)", _training),
        Variant(
            "dense",
            "2x the training's most vehicles, same ring",
            _dense,
            (("env.num_vehicles", lambda c: 2 * c.env.num_vehicles),),
        ),
        Variant("fast", "v_ref and the others' speeds up to 1.25x the training's", _fast),
        Variant("two_lanes", "2 lanes, the training's most vehicles", _two_lanes),
        Variant(
            "four_lanes",
            "4 lanes, 4/3 of the vehicles",
            _four_lanes,
            (
                ("env.num_lanes", lambda c: 4),
                ("env.num_vehicles", lambda c: round(4 * c.env.num_vehicles / 3)),
            ),
        ),
        Variant("parked", "parked cars 2x as likely, an obstacle in every scene", _parked),
        Variant(
            "pedestrians",
            f"{STRESS_PEDESTRIANS} pedestrians, walkers in the outer lane",
            _pedestrians,
            max_pedestrians=STRESS_PEDESTRIANS,
        ),
        Variant("hard", "env.hard: cut-ins, jaywalkers, tight spawns", _hard),
        Variant("styles", "styles U[0.1, 0.9] per scene", _styles),
    )
}


def variant_env(
    cfg: ml_collections.ConfigDict, name: str
) -> tuple[TrafficEnv, EnvParams, ml_collections.ConfigDict]:
    """(env, base params, config) of variant ``name``: the training env unless it changes a size.

    Raises:
        ValueError: for a name not in :data:`VARIANTS`.
    """
    if name not in VARIANTS:
        raise ValueError(f"unknown stress variant {name!r}: choose from {', '.join(VARIANTS)}")
    v = VARIANTS[name]
    vcfg = cfg
    if v.overrides:
        vcfg = cfglib.apply_overrides(
            cfg.copy_and_resolve_references(), {k: repr(f(cfg)) for k, f in v.overrides}
        )
        vcfg = cfglib.validate(vcfg)
    env, base = env_from_config(vcfg)
    if v.max_pedestrians is not None:
        env = TrafficEnv(dataclasses.replace(env.cfg, max_pedestrians=v.max_pedestrians))
    return env, base, vcfg


def variant_params(
    cfg: ml_collections.ConfigDict, name: str, key: jax.Array, n: int
) -> tuple[TrafficEnv, EnvParams]:
    """The env and ``(n, ...)`` params of ``n`` scenes of variant ``name`` (drawn from ``key``)."""
    env, base, vcfg = variant_env(cfg, name)
    return env, VARIANTS[name].draw(key, vcfg, n, base)


def variant_key(key: jax.Array, name: str) -> jax.Array:
    """The key of a variant's scenes: the same whichever other variants run."""
    return jax.random.fold_in(key, zlib.crc32(name.encode()) & 0x7FFFFFFF)


def variant_scenes(
    cfg: ml_collections.ConfigDict, name: str, key: jax.Array, n: int
) -> tuple[TrafficEnv, EnvParams, jax.Array]:
    """(env, ``(n, ...)`` params, scene key) of the stage's ``n`` scenes of variant ``name``:
    :func:`run_stress` with ``key`` runs scene ``b`` from ``split(scene key, n)[b]``."""
    vkey = variant_key(key, name)
    env, params = variant_params(cfg, name, vkey, n)
    return env, params, jax.random.fold_in(vkey, 1)


def run_variant(
    programs: run.Programs,
    env: TrafficEnv,
    params: EnvParams,
    key: jax.Array,
    num_decisions: int,
    batch: int = 1000,
    planners: Sequence[str] = run.PLANNERS,
    bar=None,
) -> dict[str, dict[str, np.ndarray]]:
    """Per-scene metrics of each planner on the same ``N`` scenes: ``{planner: {metric: (N,)}}``.

    Scene ``b`` starts from ``reset_env`` with ``params[b]`` and the key ``keys[b]`` of
    ``split(key, N)``, for every planner. Chunks of ``batch`` scenes; the last one is padded
    with repeats of the last scene (so every chunk runs one compiled program) and cut.
    """
    n = int(params.lambda_e.shape[0])
    batch = min(batch, n)
    chunks = -(-n // batch)
    idx = np.minimum(np.arange(chunks * batch), n - 1)
    per_chunk = lambda x: x[idx].reshape((chunks, batch) + x.shape[1:])  # noqa: E731
    keys, params = per_chunk(jax.random.split(key, n)), jax.tree.map(per_chunk, params)
    out: dict[str, dict[str, np.ndarray]] = {}
    for name in planners:
        f = programs.scene_metrics(env, name, num_decisions)
        parts = []
        for c in range(chunks):
            k_c, p_c = programs.shard(jax.tree.map(operator.itemgetter(c), (keys, params)), batch)
            parts.append(jax.tree.map(np.asarray, f(k_c, p_c)))
            if bar is not None:
                bar.update()
        out[name] = {k: np.concatenate([p[k] for p in parts])[:n] for k in parts[0]}
    return out


def summarise(scenes: dict[str, np.ndarray]) -> dict[str, Any]:
    """Counts and means of one planner's per-scene metrics (:func:`run_variant`'s arrays).

    ``collisions`` counts the scenes that ended in one; ``by_kind[kind]`` splits them by kind
    (``COLLISION_KINDS``) into ``ego_at_fault`` and ``other_at_fault``; rates are fractions of
    the scenes. The means are over scenes (each scene's own mean over its running decisions).
    """
    hit = np.asarray(scenes["collision"]) > 0.5
    fault = hit & (np.asarray(scenes["ego_at_fault"]) > 0.5)
    code = np.rint(np.asarray(scenes["collision_kind"])).astype(int)
    n = int(hit.size)
    by_kind = {}
    for k, kind in enumerate(KINDS, start=1):
        this = hit & (code == k)
        by_kind[kind] = {
            "total": int(this.sum()),
            "ego_at_fault": int((this & fault).sum()),
            "other_at_fault": int((this & ~fault).sum()),
        }
    mean = lambda key: float(np.mean(scenes[key])) if n else float("nan")  # noqa: E731
    return {
        "scenes": n,
        "collisions": int(hit.sum()),
        "collision_rate": float(hit.mean()) if n else 0.0,
        "ego_at_fault": int(fault.sum()),
        "ego_at_fault_rate": float(fault.mean()) if n else 0.0,
        "by_kind": by_kind,
        "mean_speed": mean("mean_speed"),
        "reward": mean("reward"),
        "jerk": mean("jerk"),
        "lane_changes": mean("lane_changes"),
        "min_ttc": mean("min_ttc"),
    }


def run_stress(
    cfg: ml_collections.ConfigDict,
    programs: run.Programs,
    key: jax.Array,
    num_scenes: int = 10_000,
    num_decisions: int | None = None,
    variants: Sequence[str] = tuple(VARIANTS),
    batch: int = 1000,
    note: Callable[[str], None] | None = None,
    keep_scenes: bool = False,
    planners: Sequence[str] = run.PLANNERS,
) -> dict[str, Any]:
    """The stress stage: every planner on ``num_scenes`` scenes of each variant.

    Args:
        cfg: the workdir's config (its training distribution and static sizes).
        programs: the evaluation's programs (the trained networks; ``run.Programs``).
        key: of every draw; variant ``v``'s scenes come from :func:`variant_key`.
        num_scenes: scenes per variant (the same for every planner).
        num_decisions: decisions per scene (None: ``STRESS_SECONDS``).
        variants: names of :data:`VARIANTS`, in order.
        batch: scenes per jitted call.
        note: called with one progress line per variant (None: silent).
        keep_scenes: also return the per-scene arrays (``["scenes"][variant][planner]``).
        planners: the planners, by their names in ``programs.planners(env)``.

    Returns:
        ``{"num_scenes", "decisions", "seconds", "planners", "variants": {name: {"what",
        "planners": {planner: summarise(...)}, "wall_s"}}, "skipped": {name: why}}``.
    """
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        raise ValueError(f"unknown stress variant {bad[0]!r}: choose from {', '.join(VARIANTS)}")
    if num_scenes < 1:
        raise ValueError(f"num_scenes={num_scenes!r} is invalid: must be an integer >= 1")
    say = note or (lambda msg: None)
    out: dict[str, Any] = {"num_scenes": num_scenes, "planners": list(planners)}
    out.update(variants={}, skipped={})
    scenes: dict[str, Any] = {}
    for i, name in enumerate(variants, start=1):
        head = f"  stress [{i}/{len(variants)}] {name}"
        env, params, k_scenes = variant_scenes(cfg, name, key, num_scenes)
        dec = num_decisions or max(1, round(STRESS_SECONDS / env.cfg.decision_period))
        out["decisions"], out["seconds"] = dec, dec * env.cfg.decision_period
        if env.obs_dims != (programs.nets.lc_dim, programs.nets.lk_dim):
            why = f"the networks' inputs are {programs.nets.lc_dim, programs.nets.lk_dim}, "
            why += f"this variant's env gives {env.obs_dims}"
            out["skipped"][name] = why
            say(f"{head}: skipped ({why})")
            continue
        say(f"{head}: {VARIANTS[name].what}; {num_scenes} scenes x {dec} decisions")
        t0 = time.perf_counter()
        per = run_variant(programs, env, params, k_scenes, dec, batch, planners)
        summ = {p: summarise(m) for p, m in per.items()}
        wall = time.perf_counter() - t0
        out["variants"][name] = {"what": VARIANTS[name].what, "planners": summ, "wall_s": wall}
        rates = ", ".join(f"{p} {100 * s['collision_rate']:.2f}%" for p, s in summ.items())
        say(f"{head}: done in {wall:.1f} s; collisions {rates}")
        if keep_scenes:
            scenes[name] = per
    if keep_scenes:
        out["scenes"] = scenes
    return out


def _kinds_text(s: dict) -> str:
    parts = [
        f"{kind} {c['ego_at_fault']}/{c['other_at_fault']}"
        for kind, c in s["by_kind"].items()
        if c["total"]
    ]
    return ", ".join(parts) or "-"


def stress_table(res: dict[str, Any]) -> str:
    """Markdown table of :func:`run_stress`'s results: one row per variant and planner."""
    lines = [
        f"## Stress ({res['num_scenes']} scenes of {res.get('seconds', 0):g} s per variant, "
        "the same scenes for every planner)",
        "",
        "Collisions by kind: ego at fault / other at fault (scene counts).",
        "",
        "| variant | planner | collisions [%] | ego at fault [%] | by kind (ego/other) "
        "| mean speed [m/s] | reward | jerk [m/s^3] | lane changes | min TTC [s] |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, v in res["variants"].items():
        for planner, s in v["planners"].items():
            lines.append(
                f"| {name} | {planner} | {100 * s['collision_rate']:.2f} "
                f"| {100 * s['ego_at_fault_rate']:.2f} | {_kinds_text(s)} "
                f"| {s['mean_speed']:.2f} | {s['reward']:.3f} | {s['jerk']:.2f} "
                f"| {s['lane_changes']:.2f} | {s['min_ttc']:.2f} |"
            )
    for name, why in res.get("skipped", {}).items():
        lines.append(f"\n{name}: skipped ({why})")
    return "\n".join(lines) + "\n"


def figure_numbers(res: dict[str, Any]) -> tuple[list[str], dict[str, list[float]], dict]:
    """(variants, {planner: collision rate [%] per variant}, {planner: ego-at-fault [%]})."""
    names = list(res["variants"])
    planners = res["planners"]
    rate = {
        p: [100 * res["variants"][v]["planners"][p]["collision_rate"] for v in names]
        for p in planners
    }
    fault = {
        p: [100 * res["variants"][v]["planners"][p]["ego_at_fault_rate"] for v in names]
        for p in planners
    }
    return names, rate, fault


__all__ = [
    "Variant",
    "figure_numbers",
    "run_stress",
    "run_variant",
    "stress_table",
    "summarise",
    "variant_env",
    "variant_key",
    "variant_params",
    "variant_scenes",
]

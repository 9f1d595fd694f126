"""The host side of training: workdir, jitted chunks, progress, metrics, checkpoints, resume.

Workdir layout (``train.py --workdir=DIR``)::

    DIR/config.json          the effective config (a resumed run must match it)
    DIR/metrics.jsonl        one JSON object per chunk (see ``_row``)
    DIR/checkpoints/step_N/  the runner state after global chunk N (msgpack + meta.json, whose
                             "metrics_row" is chunk N's row of metrics.jsonl)
    DIR/params.msgpack       the final networks (all four), written at the end
    DIR/summary.json, DIR/fig6_learning_curves.png
    DIR/.lock                held (flock) while a run writes here; holds the writer's pid

Before anything is written, every check is made: the filesystem (see ``jaxplan.io.workdir``),
the lock, ``config.json`` against the config, the latest checkpoint's config hash, and the
checkpoint itself is restored and verified. A refused run leaves the workdir as it was.

Resume: if ``DIR/checkpoints`` has a checkpoint, training continues after it; ``metrics.jsonl`` is
cut back to the checkpoint, and rows it lacks up to it (a torn last line, a kill between the
checkpoint and its row) are put back from the checkpoints' ``meta.json``, so a resumed run's log
equals an unkilled one's. A workdir written by another config, or a damaged checkpoint, is an
error, never a silent restart. A chunk whose metrics or network parameters are not finite
stops the run (:class:`TrainingDiverged`) before that chunk is saved.

Several processes (``jax.distributed``, see ``jaxplan.runtime.use_distributed``): every process
runs the same plan with the same config and workdir, the scenario batch is sharded over every
process's devices (``jax.devices()``), and only process 0 takes the lock and writes (config,
metrics, checkpoints, params, figure); the others read the workdir to resume from the same
checkpoint (a workdir every process can read: one machine, or a shared filesystem).
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from flax import serialization, traverse_util

from jaxplan import config as cfglib
from jaxplan import runtime
from jaxplan.agents import state as state_lib
from jaxplan.agents import trainer as trainer_lib
from jaxplan.io import checkpoint as ckpt
from jaxplan.io import workdir as wdio
from jaxplan.io.metrics import MetricsLog, read, rewrite, to_jsonable
from jaxplan.io.workdir import WorkdirError

__all__ = [
    "TIMING_KEYS",
    "ChunkEvent",
    "TrainingDiverged",
    "WorkdirError",
    "entropy_warning",
    "load_params",
    "resume",
    "run_phase",
    "save_params",
    "train",
]

TIMING_KEYS = ("wall_s", "env_steps_per_s", "chunk_s")  # differ between otherwise equal runs
# Per-episode means of a chunk: NaN (not a divergence) when no episode ended in it
# (``trainer_lib.make_train``'s update_chunk).
EPISODE_MEANS = (
    "mean_episode_return",
    "mean_episode_total",
    "mean_episode_len",
    "crash_per_episode",
)
# Entries of DIR and what they must be.
_LAYOUT = (
    ("config.json", "file"),
    ("metrics.jsonl", "file"),
    ("checkpoints", "dir"),
    ("params.msgpack", "file"),
    ("summary.json", "file"),
    ("fig6_learning_curves.png", "file"),
    (wdio.LOCK_FILE, "file"),
)


class TrainingDiverged(ValueError):
    """A chunk produced non-finite metrics or network parameters; it was not saved."""


# ---------------------------------------------------------------------------------------------
# Checks made before anything is written
# ---------------------------------------------------------------------------------------------
def _check_layout(wd: pathlib.Path) -> None:
    wdio.check_dir(wd, "--workdir")
    for name, kind in _LAYOUT:
        path = wd / name
        wdio.check_kind(path, kind)
        if path.is_file() and not os.access(path, os.W_OK):
            raise WorkdirError(f"{path} is not writable")
    if (wd / "checkpoints").is_dir():
        wdio.check_dir(wd / "checkpoints", "checkpoint folder")


def _check_config_json(path: pathlib.Path, text: str) -> None:
    """The workdir's config.json, if any, must be this config."""
    if not path.exists():
        return
    try:
        old = cfglib.to_json(cfglib.read_json(path))
    except cfglib.ConfigError as e:
        raise WorkdirError(
            f"{e}; restore it, or delete it to adopt this config (the checkpoints' config hash "
            "is still checked)"
        ) from None
    if ckpt.config_hash(old) == ckpt.config_hash(text):
        return
    old_flat = cfglib._flatten(cfglib.from_json(old))
    new_flat = cfglib._flatten(cfglib.from_json(text))
    diff = [k for k in sorted(set(old_flat) | set(new_flat)) if old_flat.get(k) != new_flat.get(k)]
    raise WorkdirError(
        f"workdir {path.parent} was made by a different config (differs in "
        f"{', '.join(diff[:5])}); use a new --workdir or the same config"
    )


def check_workdir(cfg: ml_collections.ConfigDict, workdir: str | os.PathLike) -> int | None:
    """Checks, without writing anything, that ``cfg`` may run in ``workdir``.

    Returns:
        The latest checkpointed global chunk, or ``None`` for a fresh run.

    Raises:
        WorkdirError: a filesystem problem, or the workdir (its ``config.json`` or its latest
            checkpoint) was made by another config.
        CheckpointError: the latest checkpoint's ``meta.json`` is damaged.
        ValueError: ``metrics.jsonl`` is damaged before its last line.
    """
    wd = pathlib.Path(workdir)
    _check_layout(wd)
    text = cfglib.to_json(cfg)
    _check_config_json(wd / "config.json", text)
    read(wd / "metrics.jsonl")  # a line damaged before the last one is an error naming it
    last = ckpt.latest_step(wd / "checkpoints")
    if last is not None:
        meta = ckpt.read_meta(wd / "checkpoints", last)
        chash = ckpt.config_hash(text)
        if meta["config_hash"] != chash:
            raise WorkdirError(
                f"checkpoint {ckpt.step_dir(wd / 'checkpoints', last)} was written by a different "
                f"config (hash {meta['config_hash']} != {chash}); use a new --workdir or the "
                "original config"
            )
    return last


# ---------------------------------------------------------------------------------------------
# Small helpers
# ---------------------------------------------------------------------------------------------
def _phase_key(seed: int, phase_idx: int) -> jax.Array:
    return jax.random.fold_in(jax.random.PRNGKey(seed), phase_idx)


def _to_host(m: dict) -> dict:
    return {k: float(np.asarray(v)) for k, v in m.items()}


def _seed_mean(m: dict) -> dict:
    """Mean over the vmapped seeds, plus the spread of the mean reward."""
    out = {k: float(np.nanmean(np.asarray(v))) for k, v in m.items()}
    out["reward_seed_std"] = float(np.std(np.asarray(m["reward"])))
    return out


def _seed_keys(cfg: ml_collections.ConfigDict, phase_idx: int) -> jax.Array:
    """(num_seeds, 2) keys of one phase; seed s of a multi-seed run is cfg.seed + s."""
    return jnp.stack([_phase_key(cfg.seed + s, phase_idx) for s in range(cfg.train.num_seeds)])


def _vinit(init_fn, seeds: int):
    """``init_fn`` over the (seeds, 2) keys: vmapped for several seeds."""
    if seeds == 1:
        return lambda k, p=None: init_fn(k[0], p)
    return lambda k, p=None: jax.vmap(init_fn, in_axes=(0, None if p is None else 0))(k, p)


@jax.jit
def _all_finite(tree) -> jax.Array:
    """One on-device reduction: are all leaves of ``tree`` finite?"""
    return jnp.all(jnp.stack([jnp.isfinite(x).all() for x in jax.tree.leaves(tree)]))


def _global_chunk(row: dict) -> int | None:
    g = row.get("global_chunk")
    return g if isinstance(g, int) and not isinstance(g, bool) else None


def save_params(path: pathlib.Path, params: dict) -> None:
    """The four networks' params as one msgpack file (atomic write)."""
    data = serialization.msgpack_serialize(
        jax.tree.map(np.asarray, serialization.to_state_dict(params))
    )
    wdio.atomic_write(path, data)


def _check_params_fit(path: pathlib.Path, target: dict, state: Any) -> None:
    """One-line error for the first leaf of ``state`` that is missing or of another shape."""
    want = traverse_util.flatten_dict(serialization.to_state_dict(target), sep="/")
    got = traverse_util.flatten_dict(state, sep="/") if isinstance(state, dict) else {}
    for name, w in want.items():
        if name not in got:
            raise ckpt.CheckpointError(f"{path} holds other networks: it has no {name}")
        if np.shape(got[name]) != np.shape(w):
            raise ckpt.CheckpointError(
                f"{path} holds networks of another size: {name} has shape "
                f"{tuple(np.shape(got[name]))}, this config expects {tuple(np.shape(w))} "
                "(trained with another config.train.hidden?)"
            )
    extra = sorted(set(got) - set(want))
    if extra:
        raise ckpt.CheckpointError(f"{path} holds other networks: it has {extra[0]}")


def load_params(path: str | os.PathLike, target: dict) -> dict:
    """Loads :func:`save_params` output into the structure of ``target`` (msgpack, no pickle)."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no trained networks at {path}: run train.py on this workdir")
    try:
        state = serialization.msgpack_restore(path.read_bytes())
    except Exception as e:  # noqa: BLE001 - reported as one line
        raise ckpt.CheckpointError(f"{path} is damaged: {e}".replace("\n", " ")) from e
    _check_params_fit(path, target, state)
    try:
        return serialization.from_state_dict(target, state)
    except Exception as e:  # noqa: BLE001 - reported as one line
        raise ckpt.CheckpointError(f"{path} does not fit these networks: {e}") from e


# ---------------------------------------------------------------------------------------------
# The run
# ---------------------------------------------------------------------------------------------
@dataclasses.dataclass
class _Plan:
    """Everything a run needs, worked out (and checked) before anything is written."""

    cfg: ml_collections.ConfigDict
    wd: pathlib.Path
    chash: str
    mesh: Any
    builders: list  # the trainer_lib.Trainer of each phase
    offsets: np.ndarray  # (num_phases + 1,) first global chunk of each phase, then the total
    last: int | None  # latest checkpointed global chunk
    restored: Any  # runner state of checkpoint `last`, or None
    init_params: Any = None  # networks of train.init_params to start the first phase from
    rows: list = dataclasses.field(default_factory=list)  # metrics rows of this invocation

    @property
    def ckpt_root(self) -> pathlib.Path:
        return self.wd / "checkpoints"

    @property
    def log_path(self) -> pathlib.Path:
        return self.wd / "metrics.jsonl"

    @property
    def start_chunk(self) -> int:
        return 0 if self.last is None else self.last + 1


@dataclasses.dataclass(frozen=True)
class ChunkEvent:
    """What ``on_chunk`` callbacks get after each chunk is checkpointed and logged."""

    phase: str  # the phase's name
    global_chunk: int  # chunk index over the whole run
    chunks_this_run: int  # chunks checkpointed by this invocation so far
    row: dict  # the chunk's row of metrics.jsonl
    checkpoint: pathlib.Path  # the chunk's checkpoint folder


OnChunk = Callable[[ChunkEvent], None]


@dataclasses.dataclass
class _Loop:
    """Host state of the chunk loop of one invocation."""

    log: MetricsLog | None  # None on processes other than 0 (they write nothing)
    bar: Any  # tqdm or None
    wall0: float  # wall time of the run before this invocation [s]
    t_start: float  # perf_counter at the start of this invocation [s]
    on_chunk: tuple  # callbacks, in order
    done: int = 0  # chunks checkpointed by this invocation
    warned: set = dataclasses.field(default_factory=set)  # (phase, head) entropy warnings given


def _lead() -> bool:
    """Whether this process writes the workdir (process 0; the only one without jax.distributed)."""
    return jax.process_index() == 0


def _to_numpy(x: Any) -> Any:
    """A leaf as a host array; one sharded over several processes is gathered (a collective:
    every process must call this in the same order)."""
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
        if x.is_fully_replicated:
            return np.asarray(x.addressable_data(0))  # no collective
        from jax.experimental import multihost_utils

        return multihost_utils.process_allgather(x, tiled=True)
    return x


def _plan(cfg: ml_collections.ConfigDict, workdir, num_devices: int | None) -> _Plan:
    """Checks the workdir, builds the phases and restores the latest checkpoint (no writes)."""
    wd = pathlib.Path(workdir)
    last = check_workdir(cfg, wd)
    if _lead():  # the others never take the lock
        wdio.check_unlocked(wd)  # a run in progress: say so, not that its checkpoints look odd
    tc = cfg.train
    if jax.process_count() > 1 and tc.num_seeds > 1:
        raise cfglib.ConfigError(
            f"config.train.num_seeds={tc.num_seeds} runs on one device; with "
            f"{jax.process_count()} processes use num_seeds=1 (the batch is sharded over them)"
        )
    devices = jax.devices()[: num_devices or None]
    n_dev = len(devices)
    if tc.num_envs % n_dev:
        raise cfglib.ConfigError(
            f"config.train.num_envs={tc.num_envs} must be divisible by the {n_dev} devices "
            f"(jax.devices()) it is sharded over"
        )
    # Several seeds are vmapped on one device; one seed shards its scenarios over all devices.
    mesh = runtime.make_mesh(devices) if (n_dev > 1 and tc.num_seeds == 1) else None
    builders = [trainer_lib.make_train(cfg, p, mesh) for p in tc.phases]
    offsets = np.concatenate([[0], np.cumsum([b.num_chunks for b in builders])]).astype(int)
    chash = ckpt.config_hash(cfglib.to_json(cfg))
    plan = _Plan(cfg, wd, chash, mesh, builders, offsets, last, None)
    if tc.init_params and last is None:
        target = builders[0].networks.init(jax.random.PRNGKey(0))
        try:
            plan.init_params = load_params(tc.init_params, target)
        except FileNotFoundError:
            raise WorkdirError(
                f"config.train.init_params={tc.init_params!r}: no such file (a params.msgpack "
                "written by train.py)"
            ) from None
    if last is not None:
        phase_of = int(np.searchsorted(offsets, last, side="right") - 1)
        init_fn = builders[phase_of].init
        target = jax.eval_shape(_vinit(init_fn, tc.num_seeds), _seed_keys(cfg, phase_of))
        restored, _ = ckpt.restore(plan.ckpt_root, {"runner": target}, chash, step=last)
        plan.restored = restored["runner"]
    return plan


def _write_start(plan: _Plan) -> None:
    """Under the lock: config.json, and the metrics log made to match the checkpoints."""
    path = plan.wd / "config.json"
    if not path.exists():
        wdio.atomic_write(path, cfglib.to_json(plan.cfg))
    last = -1 if plan.last is None else plan.last
    rows, have = [], set()
    for r in read(plan.log_path):
        g = _global_chunk(r)
        if g is not None and g <= last and g not in have:  # a duplicated row is dropped
            rows.append(r)
            have.add(g)
    for step in ckpt.all_steps(plan.ckpt_root):
        if step <= last and step not in have:
            try:
                row = ckpt.read_meta(plan.ckpt_root, step).get("metrics_row")
            except ckpt.CheckpointError:
                row = None  # an older damaged checkpoint: its row stays missing
            if isinstance(row, dict):
                rows.append(row)
    rows.sort(key=lambda r: r["global_chunk"])
    if rows or plan.log_path.exists():
        rewrite(plan.log_path, rows)


def _progress_bar(plan: _Plan):
    from tqdm import tqdm

    seeds = plan.cfg.train.num_seeds
    steps_of = [b.chunk_env_steps * seeds for b in plan.builders]
    total = int(plan.offsets[-1])
    phase_of_chunk = np.searchsorted(plan.offsets, np.arange(total), side="right") - 1
    return tqdm(
        total=int(sum(steps_of[p] for p in phase_of_chunk)),
        initial=int(sum(steps_of[p] for p in phase_of_chunk[: plan.start_chunk])),
        unit="step",
        unit_scale=True,
        desc="train",
        dynamic_ncols=True,
    )


def _check_finite(plan: _Plan, p_idx: int, g: int, m: dict, params_ok: bool) -> None:
    """Raises :class:`TrainingDiverged` if chunk ``g``'s metrics or params are not finite."""
    episodes = np.asarray(m.get("episodes", 1.0))
    what = None
    for k, v in m.items():
        v = np.asarray(v, np.float64)
        ok = np.isfinite(v)
        if k in EPISODE_MEANS:
            ok |= np.isnan(v) & (episodes == 0)
        if not ok.all():
            what = f"metric {k} is {v[~ok].flat[0]:g}"
            break
    if what is None and params_ok:
        return
    what = what or "the network parameters are not finite"
    kept = ckpt.latest_step(plan.ckpt_root)
    kept = (
        f"the last good checkpoint, {ckpt.step_dir(plan.ckpt_root, kept)}, is kept"
        if kept is not None
        else "no checkpoint was written before it"
    )
    raise TrainingDiverged(
        f"training diverged in phase {plan.cfg.train.phases[p_idx]!r} at global chunk {g}: "
        f"{what}; this chunk is not saved and {kept} (try lower train.actor_lr / "
        "train.critic_lr, or train.max_grad_norm > 0)"
    )


def _row(plan: _Plan, p_idx: int, g: int, m: dict, dt: float, loop: _Loop) -> dict:
    """Chunk ``g``'s row of metrics.jsonl."""
    trainer = plan.builders[p_idx]
    c_idx = g - int(plan.offsets[p_idx])
    return {
        "network": plan.cfg.train.phases[p_idx],
        "phase": p_idx,
        "chunk": c_idx,
        "global_chunk": g,
        "env_steps": (c_idx + 1) * trainer.chunk_env_steps,
        "chunk_s": dt,
        "env_steps_per_s": trainer.chunk_env_steps * plan.cfg.train.num_seeds / dt,
        "wall_s": loop.wall0 + time.perf_counter() - loop.t_start,
        **m,
    }


def entropy_warning(rows: list[dict], head: str, floor: float) -> str | None:
    """A warning if ``head``'s normalised entropy is below ``floor`` while the reward still rises.

    ``rows`` are the phase's chunk rows so far. The reward "still rises" when the mean of the
    last three chunks is above the mean of the three before by more than 1% of its scale
    (a collapse after the plateau is exploitation, before it the policy stopped exploring).
    """
    key = f"{head}_entropy_norm"
    if not rows or rows[-1].get(key) is None or rows[-1][key] >= floor:
        return None
    rewards = [r["reward"] for r in rows if r.get("reward") is not None]
    rising = True
    if len(rewards) >= 6:
        last, prev = np.mean(rewards[-3:]), np.mean(rewards[-6:-3])
        rising = last - prev > 0.01 * max(1.0, abs(prev))
    if not rising:
        return None
    name = {"lc": "lane-change", "lk": "lane-keep"}[head]
    return (
        f"warning: the {name} network's entropy fell to {rows[-1][key]:.3f} of its maximum "
        f"(floor {floor}) at chunk {rows[-1]['chunk']} of phase {rows[-1]['network']!r} while "
        "its reward is still rising: it may have collapsed onto one action (see the action "
        f"histogram {head}_hist_* in metrics.jsonl; try a larger train.entropy_coef)"
    )


def plateaued(rewards: list[float], window: int) -> bool:
    """Whether a phase's reward has stopped rising: the mean of its last ``window`` chunk rewards
    is at most one standard error of the difference above the mean of the ``window`` before.

    ``rewards`` are the phase's chunk rewards so far (the mean over seeds in a multi-seed run).
    Fewer than ``2 * window`` chunks, or ``window`` 0: not yet (0 never stops a phase).
    """
    if window <= 0 or len(rewards) < 2 * window:
        return False
    last = np.asarray(rewards[-window:], np.float64)
    prev = np.asarray(rewards[-2 * window : -window], np.float64)
    noise = np.sqrt((last.var(ddof=1) + prev.var(ddof=1)) / window) if window > 1 else 0.0
    return bool(last.mean() - prev.mean() <= noise)


def _phase_done(rows: list[dict], window: int) -> bool:
    return plateaued([r["reward"] for r in rows], window)


def run_phase(plan: _Plan, p_idx: int, runner: Any, loop: _Loop) -> Any:
    """Runs the remaining chunks of phase ``p_idx``; returns the final runner state.

    Each chunk is checked for non-finite values, checkpointed, logged, then handed to the
    ``on_chunk`` callbacks.
    """
    tc = plan.cfg.train
    trainer = plan.builders[p_idx]
    first, end = int(plan.offsets[p_idx]), int(plan.offsets[p_idx + 1])
    step_fn = jax.jit(
        trainer.update_chunk if tc.num_seeds == 1 else jax.vmap(trainer.update_chunk),
        donate_argnums=0,
    )
    phase_rows = [r for r in read(plan.log_path) if r.get("phase") == p_idx]
    for g in range(max(plan.start_chunk, first), end):
        if _phase_done(phase_rows, tc.plateau_window):  # the phase ends before its cap
            if loop.bar is not None:
                loop.bar.total -= (end - g) * trainer.chunk_env_steps * tc.num_seeds
                loop.bar.write(
                    f"{tc.phases[p_idx]}: the reward plateaued after {g - first} of "
                    f"{end - first} chunks ({phase_rows[-1]['env_steps']:,} decisions)"
                )
                loop.bar.refresh()
            break
        t0 = time.perf_counter()
        runner, m = step_fn(runner)
        m, params_ok = jax.device_get((m, _all_finite(runner.params)))
        _check_finite(plan, p_idx, g, m, bool(params_ok))
        m = _to_host(m) if tc.num_seeds == 1 else _seed_mean(m)
        row = _row(plan, p_idx, g, m, time.perf_counter() - t0, loop)
        plan.rows.append(row)
        loop.done += 1
        phase_rows.append(row)
        state = jax.tree.map(_to_numpy, runner) if jax.process_count() > 1 else runner
        if loop.log is None:
            continue  # not process 0: nothing to write or report
        extra = {"phase": tc.phases[p_idx], "chunk": g - first, "metrics_row": to_jsonable(row)}
        ckpt.save(
            plan.ckpt_root, g, {"runner": state}, plan.chash, extra=extra, keep=tc.keep_checkpoints
        )
        loop.log.append(row)  # after the checkpoint: a lost row is put back from its meta.json
        for head in trainer.heads:
            msg = entropy_warning(phase_rows, head, tc.entropy_floor)
            if msg and (p_idx, head) not in loop.warned:
                loop.warned.add((p_idx, head))
                (loop.bar.write if loop.bar is not None else print)(msg)
        if loop.bar is not None:
            loop.bar.update(trainer.chunk_env_steps * tc.num_seeds)
            loop.bar.set_postfix(
                steps_s=f"{row['env_steps_per_s']:.0f}",
                ret=f"{m['reward']:.3f}",
                crash=f"{m['collision_rate']:.4f}",
            )
        event = ChunkEvent(tc.phases[p_idx], g, loop.done, row, ckpt.step_dir(plan.ckpt_root, g))
        for callback in loop.on_chunk:
            callback(event)
    return runner


def _run_phases(plan: _Plan, progress: bool, on_chunk: tuple):
    """Every remaining chunk of every phase; returns the final params."""
    prior = read(plan.log_path)
    loop = _Loop(
        log=MetricsLog(plan.log_path) if _lead() else None,
        bar=_progress_bar(plan) if progress else None,
        wall0=prior[-1]["wall_s"] if prior else 0.0,
        t_start=time.perf_counter(),
        on_chunk=on_chunk,
    )
    params = plan.init_params if plan.restored is None else plan.restored.params
    try:
        for p_idx, phase in enumerate(plan.cfg.train.phases):
            trainer = plan.builders[p_idx]
            first, end = int(plan.offsets[p_idx]), int(plan.offsets[p_idx + 1])
            if plan.start_chunk >= end:
                continue  # phase already complete; its params were restored
            if plan.restored is not None and first <= plan.last < end:
                runner = plan.restored
            else:
                keys = _seed_keys(plan.cfg, p_idx)
                runner = jax.jit(_vinit(trainer.init, plan.cfg.train.num_seeds))(keys, params)
            runner = state_lib.shard_runner(runner, plan.mesh)
            if loop.bar is not None:
                loop.bar.set_description(phase)
            runner = run_phase(plan, p_idx, runner, loop)
            params = runner.params
            plan.restored = None
    finally:
        if loop.bar is not None:
            loop.bar.close()
    return params


def _summary(rows: list[dict], phases, total_chunks: int) -> dict[str, Any]:
    summary: dict[str, Any] = {"phases": {}}
    keys = ("reward", "collision_rate", "mean_episode_return", "env_steps")
    keys += ("safety", "efficiency", "comfort")
    for phase in phases:
        last_rows = [r for r in rows if r["network"] == phase]
        if last_rows:
            summary["phases"][phase] = {k: last_rows[-1][k] for k in keys}
    summary["wall_s"] = rows[-1]["wall_s"] if rows else 0.0
    summary["total_chunks"] = total_chunks
    return summary


def _write_seeds(plan: _Plan, params: Any) -> None:
    """``seeds/s<k>/`` for each seed ``k`` of a multi-seed run: its networks and the config of
    the one-seed run it stands for (``seed + k``, ``num_seeds = 1``), so that ``eval.py
    --workdir=WD/seeds/s<k>`` evaluates it as any workdir."""
    for k in range(plan.cfg.train.num_seeds):
        one = cfglib.from_json(cfglib.to_json(plan.cfg))
        one.seed = plan.cfg.seed + k
        one.train.num_seeds = 1
        d = plan.wd / "seeds" / f"s{k}"
        d.mkdir(parents=True, exist_ok=True)
        wdio.atomic_write(d / "config.json", cfglib.to_json(one))
        save_params(d / "params.msgpack", jax.tree.map(lambda x, k=k: x[k], params))


def _finish(plan: _Plan, params: Any) -> dict[str, Any]:
    """params.msgpack, summary.json and the learning-curve figure."""
    if params is None:  # everything was complete already
        raise WorkdirError(f"workdir {plan.wd} has no runs to continue and no params")
    params = jax.tree.map(lambda x: jnp.asarray(jax.device_get(_to_numpy(x))), params)
    if plan.cfg.train.num_seeds > 1:
        _write_seeds(plan, params)
        params = jax.tree.map(lambda x: x[0], params)  # the first seed's networks are the result
    save_params(plan.wd / "params.msgpack", params)
    rows = read(plan.log_path)
    summary = _summary(rows, plan.cfg.train.phases, int(plan.offsets[-1]))
    wdio.atomic_write(plan.wd / "summary.json", json.dumps(summary, indent=2) + "\n")
    try:
        from jaxplan.viz.curves import learning_curves

        c = plan.cfg.candidates
        names = plan.builders[0].env.action_names(c.accel, c.decel)
        fig = learning_curves(rows, plan.cfg.train.entropy_floor, names)
        fig.savefig(plan.wd / "fig6_learning_curves.png", dpi=110)
    except Exception as e:  # noqa: BLE001 - a figure must not lose a finished run
        print(f"warning: learning-curve figure failed: {e}")
    return summary


def resume(
    cfg: ml_collections.ConfigDict, workdir: str | os.PathLike, num_devices: int | None = None
) -> _Plan:
    """Checks ``workdir`` for ``cfg``, builds the phases and restores the latest checkpoint.

    Writes nothing. The returned plan says where the run continues (``plan.start_chunk``).
    """
    return _plan(cfg, workdir, num_devices)


def train(
    cfg: ml_collections.ConfigDict,
    workdir: str | os.PathLike,
    progress: bool = True,
    on_chunk: OnChunk | tuple[OnChunk, ...] = (),
    num_devices: int | None = None,
) -> dict[str, Any]:
    """Runs (or resumes) every phase of ``cfg.train.phases`` in ``workdir``.

    Three steps: :func:`resume` (checks and restores, no writes), then under the workdir lock
    :func:`run_phase` for every phase left, then the summary (``params.msgpack``,
    ``summary.json``, the learning-curve figure).

    Args:
        cfg: validated, locked config.
        workdir: run directory (see module docstring).
        progress: show a tqdm progress bar.
        on_chunk: callback(s) called with a :class:`ChunkEvent` after each chunk has been
            checkpointed and logged (progress reports, early stopping by raising, the
            kill-and-resume test's SIGKILL); with several processes, on process 0 only.
        num_devices: shard over the first this many of ``jax.devices()`` (default: all).

    Returns:
        Summary: final metrics per phase, total env steps and wall time (on processes other
        than 0: of the chunks this invocation ran, with ``process_index``).

    Raises:
        WorkdirError, CheckpointError, ConfigError: before anything is written.
        TrainingDiverged: a chunk's metrics or params are not finite (that chunk is not saved).
    """
    callbacks = (on_chunk,) if callable(on_chunk) else tuple(on_chunk)
    plan = resume(cfg, workdir, num_devices)
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.assert_equal(
            np.int64(-1 if plan.last is None else plan.last),
            f"the processes see different checkpoints in {plan.wd} (each must read process 0's "
            "workdir: the same machine or a shared filesystem)",
        )
        if not _lead():
            _run_phases(plan, False, ())
            summary = _summary(plan.rows, cfg.train.phases, int(plan.offsets[-1]))
            return dict(summary, process_index=jax.process_index())
    with wdio.WorkdirLock(plan.wd):
        if check_workdir(cfg, plan.wd) != plan.last:
            raise WorkdirError(
                f"workdir {plan.wd} changed while this run was starting (another run wrote "
                "to it); start again"
            )
        _write_start(plan)
        params = _run_phases(plan, progress, callbacks)
        return _finish(plan, params)

"""The host side of training: workdir, jitted chunks, progress, metrics, checkpoints, resume.

Workdir layout (``train.py --workdir=DIR``)::

    DIR/config.json          the effective config (a resumed run must match it)
    DIR/metrics.jsonl        one JSON object per chunk (see ``_row``)
    DIR/checkpoints/step_N/  the runner state after global chunk N (msgpack + meta.json)
    DIR/params.msgpack       the final networks (all four), written at the end
    DIR/fig6_learning_curves.png

Resume: if ``DIR/checkpoints`` has a checkpoint, training continues after it; ``metrics.jsonl`` is
cut back to the checkpoint so a resumed run's log equals an unkilled one's. A workdir written by
another config, or a damaged checkpoint, is an error, never a silent restart.
"""

from __future__ import annotations

import json
import os
import pathlib
import signal
import time
from typing import Any

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np
from flax import serialization

from jaxplan import config as cfglib
from jaxplan.agents import a2c
from jaxplan.io import checkpoint as ckpt
from jaxplan.io.metrics import MetricsLog, read, truncate_after

TIMING_KEYS = ("wall_s", "env_steps_per_s", "chunk_s")  # differ between otherwise equal runs


class WorkdirError(ValueError):
    """The workdir cannot be used with this config."""


def prepare_workdir(cfg: ml_collections.ConfigDict, workdir: str | os.PathLike) -> pathlib.Path:
    """Creates the workdir or checks that an existing one was made by the same config."""
    wd = pathlib.Path(workdir)
    wd.mkdir(parents=True, exist_ok=True)
    text = cfglib.to_json(cfg)
    path = wd / "config.json"
    if path.exists():
        old = path.read_text()
        if ckpt.config_hash(old) != ckpt.config_hash(text):
            old_flat = cfglib._flatten(cfglib.from_json(old))
            new_flat = cfglib._flatten(cfglib.from_json(text))
            diff = [
                k
                for k in sorted(set(old_flat) | set(new_flat))
                if old_flat.get(k) != new_flat.get(k)
            ]
            raise WorkdirError(
                f"workdir {wd} was made by a different config (differs in "
                f"{', '.join(diff[:5])}); use a new --workdir or the same config"
            )
    else:
        tmp = path.with_suffix(".json.tmp")
        tmp.write_text(text)
        os.replace(tmp, path)
    return wd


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


def save_params(path: pathlib.Path, params: dict) -> None:
    """The four networks' params as one msgpack file (atomic write)."""
    data = serialization.msgpack_serialize(
        jax.tree.map(np.asarray, serialization.to_state_dict(params))
    )
    tmp = path.with_suffix(".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def load_params(path: str | os.PathLike, target: dict) -> dict:
    """Loads :func:`save_params` output into the structure of ``target`` (msgpack, no pickle)."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no trained networks at {path}: run train.py on this workdir")
    try:
        state = serialization.msgpack_restore(path.read_bytes())
        return serialization.from_state_dict(target, state)
    except Exception as e:  # noqa: BLE001 - reported as one line
        raise ckpt.CheckpointError(f"{path} is damaged or from another config: {e}") from e


def train(
    cfg: ml_collections.ConfigDict,
    workdir: str | os.PathLike,
    progress: bool = True,
    kill_after_chunks: int | None = None,
    num_devices: int | None = None,
) -> dict[str, Any]:
    """Runs (or resumes) every phase of ``cfg.train.phases`` in ``workdir``.

    Args:
        cfg: validated, locked config.
        workdir: run directory (see module docstring).
        progress: show a tqdm progress bar.
        kill_after_chunks: testing hook: SIGKILL this process after this many chunks of this
            invocation have been checkpointed (for the kill-and-resume test).
        num_devices: shard over the first this many of ``jax.devices()`` (default: all).

    Returns:
        Summary: final metrics per phase, total env steps and wall time.
    """
    wd = prepare_workdir(cfg, workdir)
    chash = ckpt.config_hash(cfglib.to_json(cfg))
    ckpt_root = wd / "checkpoints"
    log_path = wd / "metrics.jsonl"
    tc = cfg.train
    devices = jax.devices()[: num_devices or None]
    n_dev = len(devices)
    if tc.num_envs % n_dev:
        raise cfglib.ConfigError(
            f"config.train.num_envs={tc.num_envs} must be divisible by the {n_dev} devices "
            f"(jax.devices()) it is sharded over"
        )
    seeds = tc.num_seeds
    # Several seeds are vmapped on one device; one seed shards its scenarios over all devices.
    mesh = a2c.make_mesh(devices) if (n_dev > 1 and seeds == 1) else None

    def vinit(init_fn):
        if seeds == 1:
            return lambda k, p=None: init_fn(k[0], p)
        return lambda k, p=None: jax.vmap(init_fn, in_axes=(0, None if p is None else 0))(k, p)

    phases = list(tc.phases)
    builders = [a2c.make_train(cfg, p, mesh) for p in phases]
    chunks_per_phase = [b[0].num_chunks for b in builders]
    offsets = np.concatenate([[0], np.cumsum(chunks_per_phase)]).astype(int)
    total_chunks = int(offsets[-1])

    # Resume point.
    last = ckpt.latest_step(ckpt_root)
    start_chunk = 0 if last is None else last + 1
    restored, params = None, None
    if last is not None:
        phase_of = int(np.searchsorted(offsets, last, side="right") - 1)
        init_fn = builders[phase_of][0]
        target = jax.eval_shape(vinit(init_fn), _seed_keys(cfg, phase_of))
        restored, _ = ckpt.restore(ckpt_root, {"runner": target}, chash, step=last)
        restored = restored["runner"]
        params = restored.params
        truncate_after(log_path, "global_chunk", last)
    log = MetricsLog(log_path)
    prior = read(log_path)
    wall0 = prior[-1]["wall_s"] if prior else 0.0
    t_start = time.perf_counter()

    bar = None
    if progress:
        from tqdm import tqdm

        steps_of = [b[0].chunk_env_steps * seeds for b in builders]
        phase_of_chunk = np.searchsorted(offsets, np.arange(total_chunks), side="right") - 1
        bar = tqdm(
            total=int(sum(steps_of[p] for p in phase_of_chunk)),
            initial=int(sum(steps_of[p] for p in phase_of_chunk[:start_chunk])),
            unit="step",
            unit_scale=True,
            desc="train",
            dynamic_ncols=True,
        )

    done_this_run = 0
    summary: dict[str, Any] = {"phases": {}}
    for p_idx, phase in enumerate(phases):
        init_fn, chunk_fn, _ = builders[p_idx]
        first, end = int(offsets[p_idx]), int(offsets[p_idx + 1])
        if start_chunk >= end:
            continue  # phase already complete; its params were restored
        if restored is not None and first <= last < end:
            runner = restored
        else:
            runner = jax.jit(vinit(init_fn))(_seed_keys(cfg, p_idx), params)
        runner = a2c.shard_runner(runner, mesh)
        step_fn = jax.jit(chunk_fn if seeds == 1 else jax.vmap(chunk_fn), donate_argnums=0)
        if bar is not None:
            bar.set_description(phase)
        for g in range(max(start_chunk, first), end):
            t0 = time.perf_counter()
            runner, m = step_fn(runner)
            m = _to_host(m) if seeds == 1 else _seed_mean(m)
            dt = time.perf_counter() - t0
            c_idx = g - first
            row = {
                "network": phase,
                "phase": p_idx,
                "chunk": c_idx,
                "global_chunk": g,
                "env_steps": (c_idx + 1) * init_fn.chunk_env_steps,
                "chunk_s": dt,
                "env_steps_per_s": init_fn.chunk_env_steps * seeds / dt,
                "wall_s": wall0 + time.perf_counter() - t_start,
                **m,
            }
            log.append(row)
            ckpt.save(
                ckpt_root,
                g,
                {"runner": runner},
                chash,
                extra={"phase": phase, "chunk": c_idx},
                keep=tc.keep_checkpoints,
            )
            done_this_run += 1
            if bar is not None:
                bar.update(init_fn.chunk_env_steps * seeds)
                bar.set_postfix(
                    steps_s=f"{row['env_steps_per_s']:.0f}",
                    ret=f"{m['reward']:.3f}",
                    crash=f"{m['collision_rate']:.4f}",
                )
            if kill_after_chunks is not None and done_this_run >= kill_after_chunks:
                os.kill(os.getpid(), signal.SIGKILL)
        params = runner.params
        restored = None
    if bar is not None:
        bar.close()
    if params is None:  # everything was complete already
        raise WorkdirError(f"workdir {wd} has no runs to continue and no params")
    params = jax.tree.map(jnp.asarray, jax.device_get(params))
    if seeds > 1:
        params = jax.tree.map(lambda x: x[0], params)  # the first seed's networks are the result
    save_params(wd / "params.msgpack", params)
    rows = read(log_path)
    for phase in phases:
        last_rows = [r for r in rows if r["network"] == phase]
        if last_rows:
            summary["phases"][phase] = {
                k: last_rows[-1][k]
                for k in (
                    "reward",
                    "collision_rate",
                    "mean_episode_return",
                    "env_steps",
                    "safety",
                    "efficiency",
                    "comfort",
                )
            }
    summary["wall_s"] = rows[-1]["wall_s"] if rows else 0.0
    summary["total_chunks"] = total_chunks
    (wd / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    try:
        from jaxplan.viz.curves import learning_curves

        fig = learning_curves(rows)
        fig.savefig(wd / "fig6_learning_curves.png", dpi=110)
    except Exception as e:  # noqa: BLE001 - a figure must not lose a finished run
        print(f"warning: learning-curve figure failed: {e}")
    return summary

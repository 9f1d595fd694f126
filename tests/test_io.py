"""Tests of jaxplan.io.checkpoint and jaxplan.io.metrics."""

from __future__ import annotations

import hashlib
import json
import pickle

import jax
import jax.numpy as jnp
import msgpack
import numpy as np
import optax
import pytest

from jaxplan.agents.networks import Actor
from jaxplan.io import checkpoint as ckpt
from jaxplan.io import metrics

CFG = ckpt.config_hash('{"lr": 0.001, "env": {"lanes": 3}}')


@pytest.fixture(scope="module")
def tree():
    """Nested dict of arrays plus an optax adam state (after one update) of a tiny Actor."""
    actor = Actor(3, (4,))
    params = actor.init(jax.random.key(0), jnp.zeros((2,)))
    opt = optax.adam(1e-3)
    opt_state = opt.init(params)
    grads = jax.tree.map(jnp.ones_like, params)
    _, opt_state = opt.update(grads, opt_state, params)
    return {
        "arrays": {
            "a": jnp.arange(6, dtype=jnp.float32).reshape(2, 3),
            "b": {"c": jnp.array([1, 2, 3], jnp.int32), "flag": jnp.array(True)},
        },
        "list": [jnp.zeros((1,)), np.ones((2, 2), np.float32)],
        "params": params,
        "opt_state": opt_state,
        "count": 7,
    }


def _assert_tree_equal(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        assert type(x) is type(y) or (isinstance(x, jax.Array) and isinstance(y, jax.Array))
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        assert np.asarray(x).dtype == np.asarray(y).dtype


# --------------------------------------------------------------------------------------------
# Checkpoints
# --------------------------------------------------------------------------------------------


def test_config_hash_canonical():
    assert CFG == ckpt.config_hash('{ "env": {"lanes": 3},\n "lr": 1e-3 }')
    assert CFG != ckpt.config_hash('{"lr": 0.002, "env": {"lanes": 3}}')
    assert len(CFG) == 16 and int(CFG, 16) >= 0


def test_round_trip_latest_step_and_meta(tmp_path, tree):
    root = tmp_path / "ckpt"
    assert ckpt.latest_step(root) is None
    with pytest.raises(ckpt.CheckpointError, match="no checkpoint"):
        ckpt.restore(root, tree, CFG)
    path = ckpt.save(root, 10, tree, CFG, extra={"wall_time": 1.5, "note": "x"})
    assert path == root / "step_0000000010"
    assert sorted(p.name for p in path.iterdir()) == ["meta.json", "state.msgpack"]
    assert ckpt.latest_step(root) == 10

    restored, meta = ckpt.restore(root, tree, CFG)
    _assert_tree_equal(restored, tree)
    assert isinstance(restored["opt_state"][0], optax.ScaleByAdamState)
    assert int(restored["opt_state"][0].count) == 1
    assert meta["step"] == 10 and meta["config_hash"] == CFG and meta["note"] == "x"
    assert meta["format"] == "jaxplan-ckpt-1" and len(meta["sha256"]) == 64

    # Abstract target works as well.
    abstract = jax.tree.map(
        lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype) if isinstance(x, jax.Array) else x, tree
    )
    restored2, _ = ckpt.restore(root, abstract, CFG, step=10)
    _assert_tree_equal(restored2, tree)

    with pytest.raises(ValueError, match="reserved"):
        ckpt.save(root, 11, tree, CFG, extra={"step": 3})


def test_no_pickle(tmp_path, tree, monkeypatch):
    path = ckpt.save(tmp_path, 1, tree, CFG)
    data = (path / "state.msgpack").read_bytes()
    assert not data.startswith(b"\x80")  # pickle protocol >= 2 header
    plain = msgpack.unpackb(data, raw=False, strict_map_key=False)  # no ext hook: plain msgpack
    assert set(plain) == set(tree)

    def boom(*args, **kwargs):
        raise AssertionError("pickle used")

    for name in ("load", "loads", "Unpickler"):
        monkeypatch.setattr(pickle, name, boom)
    restored, _ = ckpt.restore(tmp_path, tree, CFG)
    _assert_tree_equal(restored, tree)


def test_keep_pruning_and_overwrite(tmp_path, tree):
    for step in (1, 2, 3, 4, 5):
        ckpt.save(tmp_path, step, tree, CFG, keep=2)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["step_0000000004", "step_0000000005"]
    ckpt.save(tmp_path, 6, tree, CFG, keep=None)
    assert ckpt.latest_step(tmp_path) == 6 and len(list(tmp_path.iterdir())) == 3

    changed = dict(tree, count=8)
    ckpt.save(tmp_path, 6, changed, CFG)  # same step again: replaced
    restored, _ = ckpt.restore(tmp_path, tree, CFG)
    assert restored["count"] == 8
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "step_0000000004",
        "step_0000000005",
        "step_0000000006",
    ]


def test_leftover_temp_dir_ignored(tmp_path, tree):
    ckpt.save(tmp_path, 3, tree, CFG)
    junk = tmp_path / ".tmp-step_0000000009-123-deadbeef"
    junk.mkdir()
    (junk / "state.msgpack").write_bytes(b"partial")
    assert ckpt.latest_step(tmp_path) == 3
    restored, meta = ckpt.restore(tmp_path, tree, CFG)
    assert meta["step"] == 3
    ckpt.save(tmp_path, 4, tree, CFG)  # a later save cleans leftovers up
    assert not junk.exists()


def _expect_error(root, target, match, cfg=CFG, step=None):
    with pytest.raises(ckpt.CheckpointError, match=match) as info:
        ckpt.restore(root, target, cfg, step=step)
    msg = str(info.value)
    assert str(ckpt.step_dir(root, step if step is not None else 5)) in msg
    assert "\n" not in msg
    return msg


def test_error_wrong_config(tmp_path, tree):
    ckpt.save(tmp_path, 5, tree, CFG)
    other = ckpt.config_hash('{"lr": 0.5}')
    msg = _expect_error(tmp_path, tree, "different config", cfg=other)
    assert f"hash {CFG} != {other}" in msg and "--workdir" in msg


def test_error_flipped_byte(tmp_path, tree):
    path = ckpt.save(tmp_path, 5, tree, CFG)
    data = bytearray((path / "state.msgpack").read_bytes())
    data[len(data) // 2] ^= 0x01
    (path / "state.msgpack").write_bytes(bytes(data))
    _expect_error(tmp_path, tree, "damaged.*sha256")


def test_error_truncated_file(tmp_path, tree):
    path = ckpt.save(tmp_path, 5, tree, CFG)
    data = (path / "state.msgpack").read_bytes()
    (path / "state.msgpack").write_bytes(data[: len(data) // 3])
    _expect_error(tmp_path, tree, "damaged")


def test_error_undecodable_with_matching_hash(tmp_path, tree):
    path = ckpt.save(tmp_path, 5, tree, CFG)
    data = (path / "state.msgpack").read_bytes()[:-7]  # truncated msgpack, hash "fixed up"
    (path / "state.msgpack").write_bytes(data)
    meta = json.loads((path / "meta.json").read_text())
    meta["sha256"] = hashlib.sha256(data).hexdigest()
    (path / "meta.json").write_text(json.dumps(meta))
    _expect_error(tmp_path, tree, "cannot decode")


def test_error_missing_files(tmp_path, tree):
    path = ckpt.save(tmp_path, 5, tree, CFG)
    (path / "meta.json").unlink()
    _expect_error(tmp_path, tree, "meta.json is missing")
    path = ckpt.save(tmp_path, 5, tree, CFG)
    (path / "state.msgpack").unlink()
    _expect_error(tmp_path, tree, "state.msgpack is missing")
    (path / "meta.json").write_text("{not json")
    _expect_error(tmp_path, tree, "cannot read meta.json")
    with pytest.raises(ckpt.CheckpointError, match="does not exist"):
        ckpt.restore(tmp_path, tree, CFG, step=99)


def test_error_structure_mismatch(tmp_path, tree):
    ckpt.save(tmp_path, 5, tree, CFG)
    wrong_shape = dict(tree, arrays=dict(tree["arrays"], a=jnp.zeros((3, 2))))
    msg = _expect_error(tmp_path, wrong_shape, "does not match the target")
    assert "arrays/a" in msg and "(2, 3)" in msg
    extra_key = dict(tree, new=jnp.zeros(2))
    assert "new" in _expect_error(tmp_path, extra_key, "missing keys")
    fewer = {k: v for k, v in tree.items() if k != "list"}
    assert "list" in _expect_error(tmp_path, fewer, "unexpected keys")
    bigger_actor = Actor(3, (5,)).init(jax.random.key(0), jnp.zeros((2,)))
    _expect_error(tmp_path, dict(tree, params=bigger_actor), "shape")


def test_prng_keys(tmp_path):
    state = {"key": jax.random.key(3), "raw": jax.random.PRNGKey(4)}
    ckpt.save(tmp_path, 0, state, CFG)
    restored, _ = ckpt.restore(tmp_path, state, CFG)
    np.testing.assert_array_equal(
        np.asarray(jax.random.key_data(restored["key"])),
        np.asarray(jax.random.key_data(state["key"])),
    )
    np.testing.assert_array_equal(np.asarray(restored["raw"]), np.asarray(state["raw"]))


# --------------------------------------------------------------------------------------------
# Metrics
# --------------------------------------------------------------------------------------------


def test_metrics_append_read(tmp_path):
    path = tmp_path / "logs" / "metrics.jsonl"
    log = metrics.MetricsLog(path)
    log.append({"step": np.int64(1), "loss": np.float32(0.5), "ret": jnp.asarray(2.0)})
    log.append({"step": 2, "loss": float("nan"), "ok": np.bool_(True), "v": jnp.arange(2)})
    log.append({"step": jnp.asarray(3), "inf": np.inf, "nested": {"a": np.float64(1.25)}})
    rows = metrics.read(path)
    assert rows == [
        {"step": 1, "loss": 0.5, "ret": 2.0},
        {"step": 2, "loss": None, "ok": True, "v": [0, 1]},
        {"step": 3, "inf": None, "nested": {"a": 1.25}},
    ]
    assert type(rows[0]["step"]) is int and type(rows[0]["loss"]) is float
    assert "NaN" not in path.read_text()
    assert metrics.MetricsLog.read(path) == rows
    assert metrics.read(tmp_path / "missing.jsonl") == []


def test_metrics_damaged_last_line(tmp_path):
    path = tmp_path / "m.jsonl"
    log = metrics.MetricsLog(path)
    log.append({"step": 1})
    log.append({"step": 2})
    with open(path, "a") as f:
        f.write('{"step": 3, "lo')  # crash mid-line
    assert metrics.read(path) == [{"step": 1}, {"step": 2}]
    log = metrics.MetricsLog(path)  # reopening repairs the tail
    log.append({"step": 3})
    assert metrics.read(path) == [{"step": 1}, {"step": 2}, {"step": 3}]

    path.write_text('{"step": 1}\n{"ste\n{"step": 3}\n')
    with pytest.raises(ValueError, match="line 2"):
        metrics.read(path)


def test_metrics_truncate_after(tmp_path):
    path = tmp_path / "m.jsonl"
    log = metrics.MetricsLog(path)
    for step in range(10):
        log.append({"step": step, "x": step * 0.5})
    with open(path, "a") as f:
        f.write('{"step": 10, "x"')
    metrics.truncate_after(path, "step", 4)
    assert [r["step"] for r in metrics.read(path)] == [0, 1, 2, 3, 4]
    log.append({"step": 5, "x": 2.5})  # same log object keeps working after the rewrite
    assert metrics.read(path)[-1] == {"step": 5, "x": 2.5}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.jsonl"]  # no temp files left
    metrics.truncate_after(tmp_path / "absent.jsonl", "step", 3)
    assert not (tmp_path / "absent.jsonl").exists()


def test_metrics_rewrite_and_checkpoint_meta(tmp_path, tree):
    path = tmp_path / "m.jsonl"
    metrics.rewrite(path, [{"step": 1, "x": float("nan")}, {"step": 2, "x": np.float32(2.0)}])
    assert metrics.read(path) == [{"step": 1, "x": None}, {"step": 2, "x": 2.0}]
    assert [p.name for p in tmp_path.iterdir()] == ["m.jsonl"]  # no temporary file left
    root = tmp_path / "ck"
    for step in (3, 1):
        ckpt.save(root, step, tree, CFG, extra={"row": {"step": step}}, keep=None)
    assert ckpt.all_steps(root) == [1, 3]
    assert ckpt.read_meta(root, 3)["row"] == {"step": 3}
    with pytest.raises(ckpt.CheckpointError, match="meta.json is missing"):
        ckpt.read_meta(root, 2)

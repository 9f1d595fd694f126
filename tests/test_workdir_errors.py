"""Workdirs, configs and inputs (issue 11, host side): every bad case is a one-line error that
names the file, key or value, exits 2 from train.py / eval.py, and leaves the workdir as it was."""

import dataclasses
import importlib.util
import json
import os
import pathlib
import shutil
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import pytest
from flax import serialization, traverse_util

from jaxplan import config as cfglib
from jaxplan import experiment
from jaxplan.agents import trainer as trainer_lib
from jaxplan.io import checkpoint as ckpt
from jaxplan.io import workdir as wdio
from jaxplan.io.metrics import read

ROOT = pathlib.Path(__file__).resolve().parent.parent
SMOKE = str(ROOT / "configs" / "smoke.py")
TIMING = set(experiment.TIMING_KEYS)
# Two chunks of one phase, tiny networks: a run compiles in seconds.
TINY = (
    f"--config={SMOKE}",
    "--config.train.num_envs=8",
    "--config.train.num_steps=2",
    "--config.train.total_env_steps=64",
    "--config.train.hidden=(8,)",
    "--config.train.updates_per_chunk=2",
    "--config.train.phases=('lane_keep',)",
    "--config.train.keep_checkpoints=5",
)
AS_ROOT = os.geteuid() == 0
ROOT_SKIP = "runs as root, for whom chmod does not stop writes"


def _script(name):
    spec = importlib.util.spec_from_file_location(f"{name}_script", ROOT / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


train_py, eval_py = _script("train"), _script("eval")


def with_tiny(*args):
    """TINY with ``args`` added, an option in both taken from ``args``."""
    names = {a.partition("=")[0] for a in args}
    return [a for a in TINY if a.partition("=")[0] not in names] + list(args)


def tiny(*overrides):
    return cfglib.parse_args(with_tiny(*overrides))[0]


def run_train(capsys, *args):
    """train.main in process: (exit code, stderr)."""
    capsys.readouterr()
    rc = train_py.main(with_tiny("--no_progress", *args))
    return rc, capsys.readouterr().err.strip()


def run_eval(capsys, *args):
    """eval.main in process, without its progress lines: (exit code, stderr)."""
    capsys.readouterr()
    rc = eval_py.main([*args, "--no_progress"])
    return rc, capsys.readouterr().err.strip()


def one_line_error(err, *words):
    assert err.startswith("error: ") and "\n" not in err, err
    for w in words:
        assert str(w) in err, (w, err)


def snapshot(d):
    d = pathlib.Path(d)
    if not d.exists():
        return None
    return {
        str(p.relative_to(d)): (p.read_bytes() if p.is_file() else "dir")
        for p in sorted(d.rglob("*"))
    }


def strip(rows):
    return [{k: v for k, v in r.items() if k not in TIMING} for r in rows]


@pytest.fixture(scope="module")
def ref(tmp_path_factory):
    """A finished tiny run (two checkpointed chunks)."""
    wd = tmp_path_factory.mktemp("ref") / "run"
    experiment.train(tiny(), wd, progress=False)
    return wd


@pytest.fixture
def copy(ref, tmp_path):
    wd = tmp_path / "run"
    shutil.copytree(ref, wd)
    return wd


@pytest.fixture
def no_training(monkeypatch):
    """Fails a test that gets as far as building (let alone compiling) the training functions."""

    def fail(*a, **k):
        raise AssertionError("the error was not found before building the training functions")

    monkeypatch.setattr(trainer_lib, "make_train", fail)


# 1. A diverged run stops --------------------------------------------------------------------
def test_diverged_run_stops_and_writes_nothing_of_it(tmp_path, capsys):
    wd = tmp_path / "div"
    rc, err = run_train(
        capsys,
        f"--workdir={wd}",
        "--config.train.actor_lr=1e12",
        "--config.train.critic_lr=1e12",
        "--config.train.max_grad_norm=0",
    )
    assert rc == 2
    one_line_error(err, "diverged", "'lane_keep'", "global chunk 0", "not saved")
    assert "metric " in err or "network parameters" in err
    assert not (wd / "params.msgpack").exists()
    assert ckpt.latest_step(wd / "checkpoints") is None
    assert read(wd / "metrics.jsonl") == []


def test_diverged_params_keep_the_last_good_checkpoint(ref, tmp_path, monkeypatch):
    """Params (not metrics) go non-finite in the second chunk: chunk 0 stays, chunk 1 is lost."""
    make_train = trainer_lib.make_train

    def poisoned(cfg, phase, mesh=None):
        trainer = make_train(cfg, phase, mesh)

        def chunk2(runner):
            runner, m = trainer.update_chunk(runner)
            bad = runner.update > cfg.train.updates_per_chunk  # after the second chunk
            states = jax.tree.map(lambda x: jnp.where(bad, jnp.nan, x), runner.states)
            return runner.replace(states=states), m

        return dataclasses.replace(trainer, update_chunk=chunk2)

    monkeypatch.setattr(trainer_lib, "make_train", poisoned)
    wd = tmp_path / "div"
    with pytest.raises(experiment.TrainingDiverged) as e:
        experiment.train(tiny(), wd, progress=False)
    msg = str(e.value)
    assert "\n" not in msg
    for w in ("global chunk 1", "network parameters", str(ckpt.step_dir(wd / "checkpoints", 0))):
        assert w in msg, (w, msg)
    assert ckpt.all_steps(wd / "checkpoints") == [0]
    assert strip(read(wd / "metrics.jsonl")) == strip(read(ref / "metrics.jsonl"))[:1]
    assert not (wd / "params.msgpack").exists()


# 2. A refused resume does not damage the workdir --------------------------------------------
def test_refused_resume_leaves_the_workdir_as_it_was(copy, capsys):
    (copy / "config.json").unlink()
    before = snapshot(copy)
    rc, err = run_train(capsys, f"--workdir={copy}", "--config.train.entropy_coef=0.5")
    assert rc == 2
    one_line_error(err, ckpt.step_dir(copy / "checkpoints", 1), "different config")
    assert snapshot(copy) == before  # config.json was not written

    # A damaged latest checkpoint is found (and refused) before config.json is written, too.
    state = ckpt.step_dir(copy / "checkpoints", 1) / "state.msgpack"
    state.write_bytes(state.read_bytes()[:-10])
    before = snapshot(copy)
    rc, err = run_train(capsys, f"--workdir={copy}")
    assert rc == 2
    one_line_error(err, state.parent, "damaged")
    assert snapshot(copy) == before


def test_config_mismatch_names_the_keys_and_writes_nothing(copy, capsys, no_training):
    before = snapshot(copy)
    rc, err = run_train(capsys, f"--workdir={copy}", "--config.train.entropy_coef=0.5")
    assert rc == 2
    one_line_error(err, copy, "different config", "train.entropy_coef")
    assert snapshot(copy) == before


# 3. Workdir lock ------------------------------------------------------------------------------
def _wait_for_lock_pid(wd, pid, timeout=240):
    t0 = time.time()
    while time.time() - t0 < timeout:
        try:
            if (wd / wdio.LOCK_FILE).read_text().strip() == str(pid):
                return
        except FileNotFoundError:
            pass
        time.sleep(0.05)
    raise AssertionError(f"no lock with pid {pid} in {wd}")


def test_second_train_py_is_refused_while_the_first_runs(tmp_path, capsys, subprocess_env):
    wd = tmp_path / "busy"
    cmd = [sys.executable, str(ROOT / "train.py"), *TINY, f"--workdir={wd}", "--no_progress"]
    first = subprocess.Popen(
        cmd, env=subprocess_env(), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    try:
        _wait_for_lock_pid(wd, first.pid)
        rc, err = run_train(capsys, f"--workdir={wd}")
        assert rc == 2
        one_line_error(err, f"workdir {wd}", "in use", f"pid {first.pid}")
        out, errs = first.communicate(timeout=300)
    finally:
        first.kill()
        first.wait()
    assert first.returncode == 0, errs.decode()[-2000:]
    rows = read(wd / "metrics.jsonl")
    assert [r["global_chunk"] for r in rows] == [0, 1]
    assert ckpt.all_steps(wd / "checkpoints") == [0, 1]
    assert not [p for p in (wd / "checkpoints").iterdir() if p.name.startswith(".tmp")]


def test_eval_takes_the_same_lock(copy, tmp_path, capsys):
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import sys, time; from jaxplan.io.workdir import WorkdirLock\n"
            "with WorkdirLock(sys.argv[1]):\n    print('locked', flush=True); time.sleep(120)",
            str(copy),
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
    )
    try:
        assert holder.stdout.readline().strip() == b"locked"
        before = snapshot(copy)
        rc, err = run_eval(capsys, f"--workdir={copy}", "--only=figures")
        assert rc == 2
        one_line_error(err, f"workdir {copy}", "in use", f"pid {holder.pid}")
        rc, err = run_train(capsys, f"--workdir={copy}")
        assert rc == 2
        one_line_error(err, f"workdir {copy}", "in use", f"pid {holder.pid}")
        assert snapshot(copy) == before
    finally:
        holder.kill()
        holder.wait()
    with wdio.WorkdirLock(copy):  # a dead holder's lock is free
        with pytest.raises(wdio.WorkdirError, match="in use"):
            wdio.WorkdirLock(copy).__enter__()


# 4. Filesystem errors, found before compiling -----------------------------------------------
def _file(tmp_path):
    f = tmp_path / "a_file"
    f.write_text("x")
    return f


@pytest.mark.parametrize(
    "case",
    ["workdir_is_file", "under_a_file", "checkpoints_is_file", "read_only", "read_only_parent"],
)
def test_filesystem_errors_before_compiling(case, tmp_path, capsys, no_training):
    if case.startswith("read_only") and AS_ROOT:
        pytest.skip(ROOT_SKIP)
    if case == "workdir_is_file":
        wd = _file(tmp_path)
        words = [wd, "is a file"]
    elif case == "under_a_file":
        wd = _file(tmp_path) / "run"
        words = [wd, "cannot be created", f"{tmp_path / 'a_file'} is a file"]
    elif case == "checkpoints_is_file":
        wd = tmp_path / "run"
        wd.mkdir()
        (wd / "checkpoints").write_text("x")
        words = [wd / "checkpoints", "is a file, not a directory"]
    elif case == "read_only":
        wd = tmp_path / "run"
        wd.mkdir()
        wd.chmod(0o555)
        words = [wd, "not writable"]
    else:
        (tmp_path / "parent").mkdir()
        (tmp_path / "parent").chmod(0o555)
        wd = tmp_path / "parent" / "run"
        words = [wd, "cannot be created", "not writable"]
    before = snapshot(tmp_path)
    try:
        rc, err = run_train(capsys, f"--workdir={wd}")
    finally:
        for p in (tmp_path / "run", tmp_path / "parent"):
            if p.exists():
                p.chmod(0o755)
    assert rc == 2
    one_line_error(err, *words)
    assert snapshot(tmp_path) == before


@pytest.mark.parametrize("case", ["eval_is_file", "read_only"])
def test_eval_filesystem_errors_before_running(case, copy, capsys, monkeypatch):
    from jaxplan.evaluation import run

    def fail(*a, **k):
        raise AssertionError("the error was not found before running the experiments")

    monkeypatch.setattr(run, "_run_experiments", fail)
    if case == "read_only" and AS_ROOT:
        pytest.skip(ROOT_SKIP)
    if case == "eval_is_file":
        (copy / "eval").write_text("x")
        words = [copy / "eval", "is a file"]
    else:
        copy.chmod(0o555)
        words = [copy / "eval", "not writable"]
    before = snapshot(copy)
    try:
        rc, err = run_eval(capsys, f"--workdir={copy}", "--only=figures")
    finally:
        copy.chmod(0o755)
    assert rc == 2
    one_line_error(err, *words)
    assert snapshot(copy) == before


READ_ONLY_SCRIPT = """
set -u
mount -t tmpfs none "$1"
mkdir "$1/run"
cp -r "$2" "$1/trained"
mount -o remount,ro "$1"
for wd in "$1/run" "$1/new/run"; do
  "$3" train.py "${@:4}" --workdir="$wd"; echo "rc=$?"
done
"$3" eval.py --workdir="$1/trained" --only=figures; echo "rc=$?"
"""


@pytest.mark.skipif(not AS_ROOT, reason="the chmod tests above cover a non-root user")
def test_read_only_filesystem_as_root(ref, tmp_path, subprocess_env):
    """Root ignores chmod; a read-only mount (in a private mount namespace) stops it too."""
    mnt = tmp_path / "ro"
    mnt.mkdir()
    res = subprocess.run(
        ["unshare", "-m", "bash", "-c", READ_ONLY_SCRIPT, "-", mnt, ref, sys.executable]
        + with_tiny("--no_progress"),
        capture_output=True,
        cwd=ROOT,
        env=subprocess_env(),
        timeout=300,
    )
    if res.returncode != 0 or b"rc=" not in res.stdout:
        pytest.skip(f"no private read-only mount here: {res.stderr.decode()[-300:]}")
    errors = [ln for ln in res.stderr.decode().splitlines() if ln.startswith("error: ")]
    assert res.stdout.decode().split() == ["rc=2"] * 3, res.stderr.decode()[-2000:]
    expected = [
        [f"{mnt}/run", "not writable"],
        [f"{mnt}/new/run", "cannot be created", f"{mnt} is not writable"],
        [f"{mnt}/trained/eval", "cannot be created", f"{mnt}/trained is not writable"],
    ]
    assert len(errors) == len(expected), res.stderr.decode()[-2000:]
    for err, words in zip(errors, expected, strict=True):
        one_line_error(err, *words)


# 5. Seeds ------------------------------------------------------------------------------------
def test_seed_beyond_32_bits_is_refused_before_the_workdir_is_made(tmp_path, capsys):
    wd = tmp_path / "run"
    rc, err = run_train(capsys, f"--workdir={wd}", f"--config.seed={2**64}")
    assert rc == 2
    one_line_error(err, f"config.seed={2**64}", "[0, 2**32 - 1]")
    assert not wd.exists()


# 6. Params of another network size -----------------------------------------------------------
def test_params_of_another_network_size(ref):
    path = ref / "params.msgpack"
    trainer = trainer_lib.make_train(tiny("--config.train.hidden=(16,)"), "lane_keep")
    target = trainer.networks.init(jax.random.PRNGKey(0))
    with pytest.raises(ckpt.CheckpointError) as e:
        experiment.load_params(path, target)
    # The first leaf whose shape differs, worked out here from the two trees.
    want = traverse_util.flatten_dict(serialization.to_state_dict(target), sep="/")
    got = traverse_util.flatten_dict(serialization.msgpack_restore(path.read_bytes()), sep="/")
    name = next(k for k in want if got[k].shape != want[k].shape)
    msg = str(e.value)
    assert "\n" not in msg
    for w in (path, name, tuple(got[name].shape), tuple(want[name].shape)):
        assert str(w) in msg, (w, msg)


# 7. JSON errors name the file ---------------------------------------------------------------
def test_damaged_config_json_is_named(copy, capsys, no_training):
    (copy / "config.json").write_text('{"train": {"num_envs": 8,')
    before = snapshot(copy)
    rc, err = run_train(capsys, f"--workdir={copy}")
    assert rc == 2
    one_line_error(err, copy / "config.json", "not valid JSON")
    rc, err = run_eval(capsys, f"--workdir={copy}", "--only=figures")
    assert rc == 2
    one_line_error(err, copy / "config.json", "not valid JSON")
    assert snapshot(copy) == before


def test_torn_eval_metrics_json_is_reported_and_replaced(copy, capsys):
    (copy / "eval").mkdir()
    mpath = copy / "eval" / "metrics.json"
    mpath.write_text('{"metrics": {"curved_moderate": {"lear')
    rc, err = run_eval(capsys, f"--workdir={copy}", "--only=figures")
    assert rc == 0, err
    assert err.startswith("warning: ") and "\n" not in err and str(mpath) in err, err
    results = json.loads(mpath.read_text())
    assert "fig6_learning_curves.png" in results["files"]
    assert sorted(p.name for p in (copy / "eval").iterdir()) == sorted(
        results["files"] + ["metrics.json"]
    )
    # The next evaluation reads it back without a warning.
    rc, err = run_eval(capsys, f"--workdir={copy}", "--only=figures")
    assert rc == 0 and err == ""


def test_eval_config_overrides_go_to_their_own_folder(copy, capsys):
    """--config.KEY evaluates the trained networks under a changed config, --out names the
    folder; the overrides are recorded and DIR/eval is left alone."""
    args = ["--only=figures", "--out=eval_check", "--config.env.lane_change_check=true"]
    rc, err = run_eval(capsys, f"--workdir={copy}", *args)
    assert rc == 0, err
    res = json.loads((copy / "eval_check" / "metrics.json").read_text())
    assert res["config_overrides"] == {"env.lane_change_check": "true"}
    assert not (copy / "eval").exists()


@pytest.mark.parametrize(
    "arg, words",
    [
        ("--out=../elsewhere", ["out='../elsewhere'", "a plain folder name"]),
        ("--out=", ["out=''", "a plain folder name"]),
        ("--config.env.no_such_key=1", ["env.no_such_key"]),
        ("--config.env.lane_change_check=maybe", ["env.lane_change_check"]),
        ("--sweep_planners=learned,greedy", ["'greedy'", "rule-based", "IDM+MOBIL"]),
        ("--sweep_planners=learned,learned", ["('learned', 'learned')", "each once"]),
        ("--stress_variants=hard,fog", ["'fog'", "pedestrians", "each once"]),
        ("--stress_variants=hard,hard", ["('hard', 'hard')", "each once"]),
        ("--stress_planners=learned,fancy", ["'fancy'", "learned+check", "each once"]),
    ],
)
def test_eval_bad_out_or_override_is_one_line_error(arg, words, copy, capsys):
    before = snapshot(copy)
    rc, err = run_eval(capsys, f"--workdir={copy}", "--only=figures", arg)
    assert rc == 2
    one_line_error(err, *words)
    assert snapshot(copy) == before


@pytest.mark.parametrize("name", ["num_scenes", "curved_decisions"])
@pytest.mark.parametrize("value", ["abc", "0", "1.5"])
def test_eval_integer_options(name, value, tmp_path, capsys):
    rc, err = run_eval(capsys, f"--workdir={tmp_path}", f"--{name}={value}")
    assert rc == 2
    one_line_error(err, f"--{name}={value!r}", "an integer >= 1")


# 8. A torn metrics line of a checkpointed chunk ---------------------------------------------
def test_torn_metrics_line_of_a_checkpointed_chunk_is_put_back(ref, copy, capsys):
    """Killed after checkpoint 0 was saved, while its metrics line was being written."""
    shutil.rmtree(ckpt.step_dir(copy / "checkpoints", 1))
    for name in ("params.msgpack", "summary.json", "fig6_learning_curves.png"):
        (copy / name).unlink()
    line = (copy / "metrics.jsonl").read_text().splitlines()[0]
    (copy / "metrics.jsonl").write_text(line[: len(line) // 2])
    rc, err = run_train(capsys, f"--workdir={copy}")
    assert rc == 0, err
    assert strip(read(copy / "metrics.jsonl")) == strip(read(ref / "metrics.jsonl"))
    assert (copy / "params.msgpack").read_bytes() == (ref / "params.msgpack").read_bytes()


# 9. Duplicated options ------------------------------------------------------------------------
@pytest.mark.parametrize(
    "args, name",
    [
        (["--config.train.num_envs=64", "--config.train.num_envs=32"], "--config.train.num_envs"),
        (["--workdir=a", "--workdir=b"], "--workdir"),
        ([f"--config={SMOKE}", f"--config={SMOKE}"], "--config"),
    ],
)
def test_duplicated_options_are_errors(args, name, tmp_path, capsys):
    capsys.readouterr()
    rc = train_py.main(args)
    err = capsys.readouterr().err.strip()
    assert rc == 2
    one_line_error(err, name, "twice")
    rc, err = run_eval(capsys, f"--workdir={tmp_path}", "--num_scenes=1", "--num_scenes=2")
    assert rc == 2
    one_line_error(err, "--num_scenes", "twice")

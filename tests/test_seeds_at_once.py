"""A round's seeds in one program (``train.num_seeds``, issue 34): each seed's networks and the
config of the one-seed run it stands for are written, and evaluate as any workdir."""

import pathlib

import jax
import numpy as np

from jaxplan import config as cfglib
from jaxplan import experiment
from jaxplan.evaluation.run import load_workdir

ROOT = pathlib.Path(__file__).resolve().parent.parent
TWO = (f"--config={ROOT / 'configs' / 'smoke.py'}", "--config.train.num_seeds=2")


def test_each_seed_of_a_multi_seed_run_is_a_workdir(tmp_path):
    wd = tmp_path / "two"
    experiment.train(cfglib.parse_args(list(TWO))[0], wd, progress=False)
    assert (wd / "seeds" / "s0" / "params.msgpack").read_bytes() == (
        wd / "params.msgpack"
    ).read_bytes()
    cfgs, params = [], []
    for k in (0, 1):
        cfg, _, _, _, p = load_workdir(wd / "seeds" / f"s{k}")
        cfgs.append(cfg)
        params.append(p)
    assert [c.seed for c in cfgs] == [0, 1] and {c.train.num_seeds for c in cfgs} == {1}
    # The two seeds trained different networks.
    a, b = (np.concatenate([np.ravel(x) for x in jax.tree.leaves(p)]) for p in params)
    assert a.shape == b.shape and not np.array_equal(a, b)
    # Seed 1 stands for the one-seed run of seed 1: the same config (but num_seeds), and the
    # same networks but for the drift of the vmapped program's float rounding over 40 PPO
    # updates (measured: a mean |difference| well below the one between two seeds).
    one = cfglib.parse_args([TWO[0], "--config.seed=1"])[0]
    assert cfglib.to_json(one) == cfglib.to_json(cfgs[1])
    experiment.train(one, tmp_path / "one", progress=False)
    _, _, _, _, p1 = load_workdir(tmp_path / "one")
    c = np.concatenate([np.ravel(x) for x in jax.tree.leaves(p1)])
    same, other = float(np.abs(b - c).mean()), float(np.abs(a - b).mean())
    print(f"mean |seed 1 - one-seed run| {same:.2e}, |seed 0 - seed 1| {other:.2e}")
    assert same < 0.2 * other, (same, other)

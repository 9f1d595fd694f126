"""The seed aggregation of section-4 results (jaxplan.evaluation.seeds) on hand-made files."""

import json

import numpy as np
import pytest

from jaxplan.evaluation import seeds


def _write(tmp_path, name, metrics):
    d = tmp_path / name / "eval"
    d.mkdir(parents=True)
    (d / "metrics.json").write_text(json.dumps({"metrics": metrics, "files": []}))
    return tmp_path / name


def test_mean_spread_and_missing_entries(tmp_path):
    speeds = [8.0, 9.5, 11.0]
    dirs = [
        _write(
            tmp_path,
            f"s{i}",
            {
                "curved_moderate": {"learned": {"mean_speed": v, "collision": float(i == 2)}},
                # random scenes store {"mean", "std"} over scenes: the mean counts.
                "random": {"learned": {"reward": {"mean": 1.0 + 0.1 * i, "std": 0.3}}},
                # present in one run only: dropped (statistics over the same seeds).
                **({"extra": {"learned": {"jerk": 3.0}}} if i == 0 else {}),
            },
        )
        for i, v in enumerate(speeds)
    ]
    agg = seeds.aggregate(seeds.load(dirs))
    sp = agg["curved_moderate"]["learned"]["mean_speed"]
    assert sp["n"] == 3 and (sp["min"], sp["max"]) == (8.0, 11.0)
    assert sp["mean"] == pytest.approx(9.5) and sp["std"] == pytest.approx(np.std(speeds))
    assert agg["curved_moderate"]["learned"]["collision"]["mean"] == pytest.approx(1 / 3)
    assert agg["random"]["learned"]["reward"]["mean"] == pytest.approx(1.1)
    assert "extra" not in agg
    text = seeds.table(agg)
    assert "| curved_moderate | learned |" in text and "9.5 (8..11)" in text


def test_unevaluated_workdir_is_named(tmp_path, capsys):
    (tmp_path / "bare").mkdir()
    assert seeds.main([str(tmp_path / "bare")]) == 2
    err = capsys.readouterr().err
    assert "bare/eval/metrics.json does not exist" in err and "eval.py" in err
    assert seeds.main(["--bogus"]) == 2

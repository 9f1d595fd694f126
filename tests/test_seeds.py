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


def test_sweep_rise_by_hand():
    """A 2 x 2 sweep (lambda_e 0.1, 0.9 x lambda_c 0.1, 0.9): the mean speed over lambda_c at
    lambda_e = 0.1 is (10 + 12) / 2 = 11, at 0.9 (13 + 14.5) / 2 = 13.75, a rise of 25%."""
    sw = {"lambda_e": [0.1, 0.1, 0.9, 0.9], "mean_speed": [10.0, 12.0, 13.0, 14.5]}
    grid, per = seeds.speed_by_lambda_e(sw)
    assert list(grid) == [0.1, 0.9] and [list(p) for p in per] == [[10.0, 12.0], [13.0, 14.5]]
    means, mono, rise = seeds.sweep_rise(sw)
    assert list(means) == [11.0, 13.75] and mono and abs(rise - 0.25) < 1e-12
    means, mono, rise = seeds.sweep_rise({**sw, "mean_speed": [12.0, 12.0, 11.0, 11.0]})
    assert not mono and abs(rise - (11.0 / 12.0 - 1.0)) < 1e-12
    assert np.isnan(seeds.sweep_rise({**sw, "mean_speed": [0.0, 0.0, 1.0, 1.0]})[2])


@pytest.mark.parametrize(
    "speeds, jerks, met",
    [
        ((5.0, 6.0, 7.0), (1.0, 2.0, 3.0), True),  # cautious, moderate, agile in order
        ((6.26, 6.26, 6.26), (2.98, 2.98, 2.98), False),  # three styles driving alike
        ((5.0, 6.0, 6.0), (1.0, 2.0, 3.0), False),  # agile only as fast as moderate
        ((5.0, 6.0, 7.0), (2.0, 2.0, 3.0), False),  # cautious only as smooth as moderate
        ((5.0, 6.0, 7.0), (3.0, 2.0, 1.0), False),  # agile the smoothest
    ],
)
def test_curved_style_order_is_strict(speeds, jerks, met, tools_module):
    """Table 2's order (agile fastest, cautious smoothest, moderate between) is met only
    strictly: styles that drive alike, as one trained network did (6.26 m/s, jerk 2.98 each),
    are not in order."""
    m = {
        f"curved_{s}": {"learned": {"mean_speed": v, "jerk": j, "collision": 0, "final_s": 500.0}}
        for s, v, j in zip(("cautious", "moderate", "agile"), speeds, jerks, strict=True)
    }
    out = tools_module("section4_targets").check({"metrics": m})
    assert out["curved: agile fastest, cautious smoothest"][1] is met

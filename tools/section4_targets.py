"""Issue 9's section-4 targets, checked on evaluated workdirs (one per seed), with the spread.

    PYTHONPATH=. python tools/section4_targets.py runs/s4/default_s0 runs/s4/default_s1 ...
        [--eval=NAME]

Reads each ``DIR/eval/metrics.json`` (written by ``eval.py``; ``DIR/NAME/`` with ``--eval``,
for ``eval.py --out=NAME``) and prints, per target, the value
of every seed and whether it is met:

* curved scenario (Table 2): every style collision-free and past the end of the road's second
  parked car (station 185 m + a car length); every style collision-free at the end of the road
  (``final_s`` >= the road length ``eval.py`` records); agile fastest, cautious smoothest,
  moderate between, all strictly (styles that drive alike are not in order);
* interaction scenario (Table 3): no collision; the three phases of section 4.2 (follow from
  the start, one lane change, keep the new lane: ``metrics.phases``); the learned action
  increment >= 30% below the rule-based planner's;
* random scenes: learned collisions <= 0.1% and <= IDM+MOBIL's; mean eq. 21 reward above both
  baselines;
* style sweep: mean speed monotone in lambda_e, and >= 15% apart between lambda_e = 0.1 and 0.9
  (with the baselines' rise beside it where ``eval.py --sweep_planners`` swept them too).
"""

from __future__ import annotations

import json
import pathlib
import sys

from jaxplan.evaluation.seeds import sweep_rise

PAST_SECOND_CAR = 185.0 + 4.5  # the curved scenario's second parked car, plus its length [m]
STYLES = ("cautious", "moderate", "agile")


def _mean(v):
    return v["mean"] if isinstance(v, dict) else v


def check(metrics: dict) -> dict[str, tuple[str, bool]]:
    """{target: (the numbers, met)} for one evaluated workdir's metrics.json."""
    m, out = metrics["metrics"], {}
    cur = {s: m[f"curved_{s}"]["learned"] for s in STYLES if f"curved_{s}" in m}
    if cur:
        far = {s: c["final_s"] for s, c in cur.items()}
        ok = all(c["collision"] == 0 and far[s] >= PAST_SECOND_CAR for s, c in cur.items())
        out["curved: every style collision-free past both parked cars"] = (
            ", ".join(f"{s} final_s {far[s]:.0f} m" for s in cur),
            ok,
        )
        road = metrics.get("curved", {}).get("road_length_m")
        if road is not None:  # metrics.json written before eval.py recorded it: not checked
            ok = all(c["collision"] == 0 and far[s] >= road for s, c in cur.items())
            out["curved: every style collision-free to the end of the road"] = (
                f"road {road:.0f} m in {metrics['curved']['duration_s']:.0f} s: "
                + ", ".join(f"{s} {far[s]:.0f} m" for s in cur),
                ok,
            )
        sp = {s: c["mean_speed"] for s, c in cur.items()}
        jk = {s: c["jerk"] for s, c in cur.items()}
        # Strict: three styles that drive alike (equal speeds, equal jerk) are not in order.
        order = (
            sp["agile"] > sp["moderate"] > sp["cautious"]
            and jk["cautious"] < jk["moderate"] < jk["agile"]
        )
        out["curved: agile fastest, cautious smoothest"] = (
            ", ".join(f"{s} {sp[s]:.2f} m/s jerk {jk[s]:.2f}" for s in cur),
            bool(order),
        )
    if "interaction" in m:
        it = m["interaction"]
        ratio = it["learned"]["action_increment"] / it["rule-based"]["action_increment"]
        out["interaction: no collision"] = (
            f"learned collision {it['learned']['collision']:.0f}",
            it["learned"]["collision"] == 0,
        )
        ph = metrics.get("interaction_phases", {}).get("learned")
        if ph is not None:  # metrics.json written before eval.py recorded them: not checked
            out["interaction: follow, change, keep"] = (
                f"follow {ph['follow_s']:.1f} s, change from {ph['change_start_s']:.1f} s, keep "
                f"from {ph['keep_from_s']:.1f} s, {ph['lane_changes']:.0f} change(s)",
                ph["three_phases"] == 1.0,
            )
        out["interaction: increment >= 30% below rule-based"] = (
            f"learned {it['learned']['action_increment']:.3f} / rule-based "
            f"{it['rule-based']['action_increment']:.3f} = {ratio:.2f}",
            ratio <= 0.7,
        )
    if "random" in m:
        r = {k: {n: _mean(v) for n, v in p.items()} for k, p in m["random"].items()}
        c_l, c_i = r["learned"]["collision"], r["IDM+MOBIL"]["collision"]
        out["random: collisions <= 0.1% and <= IDM+MOBIL"] = (
            f"learned {100 * c_l:.2f}%, IDM+MOBIL {100 * c_i:.2f}%",
            c_l <= 0.001 and c_l <= c_i,
        )
        w = r["learned"]["reward"]
        best = max(r["rule-based"]["reward"], r["IDM+MOBIL"]["reward"])
        out["random: reward above both baselines"] = (
            f"learned {w:.3f}, rule-based {r['rule-based']['reward']:.3f}, IDM+MOBIL "
            f"{r['IDM+MOBIL']['reward']:.3f}",
            w > best,
        )
    if "sweep" in metrics:
        means, mono, rise = sweep_rise(metrics["sweep"])
        text = f"{means[0]:.2f} -> {means[-1]:.2f} m/s ({100 * rise:+.1f}%), monotone {mono}"
        # The baselines swept on the same scenes (eval.py --sweep_planners), for reference.
        for name, sw in metrics.get("sweep_baselines", {}).items():
            b_means, b_mono, b_rise = sweep_rise(sw)
            text += f"; {name} {100 * b_rise:+.1f}%, monotone {b_mono}"
        out["sweep: speed monotone in lambda_e, >= 15% apart"] = (text, mono and rise >= 0.15)
    return out


def main(argv: list[str]) -> dict:
    name = next((a.split("=", 1)[1] for a in argv if a.startswith("--eval=")), "eval")
    argv = [a for a in argv if not a.startswith("--")]
    per = {wd: check(json.loads((pathlib.Path(wd) / name / "metrics.json").read_text()))
           for wd in argv}  # fmt: skip
    targets = list(next(iter(per.values())))
    for t in targets:
        met = [per[wd][t][1] for wd in argv if t in per[wd]]
        print(f"{t}: met in {sum(met)} of {len(met)} seeds")
        for wd in argv:
            if t in per[wd]:
                print(f"    {wd}: {per[wd][t][0]}")
    return per


if __name__ == "__main__":
    main(sys.argv[1:])

"""Statistics of trial tables: closed-form Wilson values, S on constructed tables, the
paired bootstrap, the per-factor summary."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest

from finevla_policy.eval.stats import paired_bootstrap, steerability, summarize, wilson


def test_wilson_closed_form():
    r = wilson(5, 10)
    assert r.rate == 0.5
    assert r.lo == pytest.approx(0.2366, abs=1e-4) and r.hi == pytest.approx(0.7634, abs=1e-4)
    z = wilson(0, 10)
    assert z.lo == 0.0 and z.hi == pytest.approx(0.2775, abs=1e-4)
    assert wilson(10, 10).hi == pytest.approx(1.0) and wilson(10, 10).lo == pytest.approx(0.7225, abs=1e-4)
    assert np.isnan(wilson(0, 0).rate)


def _trials(follow_a, follow_b, task="FineVLA-Color-v1", pair=("red", "blue"),
            factor="colour", credit=1.0) -> pl.DataFrame:
    rows = []
    for e, (fa, fb) in enumerate(zip(follow_a, follow_b)):
        for v, f in zip(pair, (fa, fb)):
            rows.append({"trial_id": f"{task}/{v}/{e}", "task": task, "task_name": "color",
                         "variant": v, "factor": factor, "ood": False, "episode": e,
                         "scene_seed": 100 + e, "mode": "fg", "guidance": 1.0,
                         "instruction": v, "pair": "|".join(pair), "steps": 10,
                         "seconds": 1.0, "success_end": bool(f), "success_once": bool(f),
                         "credit": credit if f else 0.25, "critical_done": bool(f),
                         "followed": bool(f), "reading": "", "subgoals": "[]",
                         "policy_seconds": 0.1, "env_seconds": 0.9, "error": ""})
    return pl.DataFrame(rows)


def test_steerability_perfect_blind_and_inverted():
    rng = np.random.default_rng(0)
    assert steerability(_trials([1] * 8, [1] * 8), ("red", "blue"), rng)["S"] == 1.0
    # ignores language: in every scene it does the same thing for A and B
    blind = steerability(_trials([1, 0] * 4, [0, 1] * 4), ("red", "blue"), rng)
    assert blind["S"] == 0.0 and blind["lo"] <= 0.0 <= blind["hi"]
    inverted = steerability(_trials([0] * 8, [0] * 8), ("red", "blue"), rng)
    assert inverted["S"] == -1.0


def test_paired_bootstrap_sees_a_real_difference_and_no_difference():
    a = _trials([0, 1, 0, 0, 1, 0, 0, 0] * 3, [0, 0, 1, 0, 0, 0, 1, 0] * 3)
    b = _trials([1] * 24, [1, 1, 1, 0] * 6)
    d = paired_bootstrap(a, b)
    assert d["diff"] > 0.5 and d["lo"] > 0 and d["p_le_0"] == 0.0
    same = paired_bootstrap(a, a)
    assert same["diff"] == 0.0 and same["lo"] == 0.0 == same["hi"]


def test_summary_per_factor_and_ood():
    t = pl.concat([_trials([1, 1, 0, 1], [1, 0, 1, 1]),
                   _trials([1, 1, 1, 1], [0, 0, 0, 0], task="FineVLA-Rotate-v1",
                           pair=("cw", "ccw"), factor="rotation")])
    ood = t.head(2).with_columns(pl.lit("FineVLA-Arm-v1").alias("task"),
                                 pl.lit("left_to_right_zone").alias("variant"),
                                 pl.lit(True).alias("ood"), pl.lit("arm").alias("factor"),
                                 pl.lit(None, pl.String).alias("pair"),
                                 pl.lit(False).alias("followed"))
    s = summarize(pl.concat([t, ood]))
    (g,) = s["groups"]
    assert g["factors"]["colour"]["followed"]["rate"] == 0.75
    assert g["factors"]["colour"]["S"] == pytest.approx(0.5)
    assert g["factors"]["rotation"]["S"] == pytest.approx(0.0)
    assert g["ood"]["n"] == 2 and g["ood"]["followed"]["rate"] == 0.0
    assert "arm" not in g["factors"]  # OOD trials are reported apart, not as the ID factor
    assert [r["ood"] for r in g["tasks"]].count(True) == 1


def test_wilson_bounds_never_cross_the_rate():
    # at k = 0 the closed form's lower bound is a rounding error above 0 (2.8e-17 for n = 12)
    for n in range(1, 200):
        for k in (0, 1, n - 1, n):
            r = wilson(max(0, k), n)
            assert r.lo <= r.rate <= r.hi


def test_factor_plot_draws_zero_rates():
    from finevla_policy.eval.suite import factors_png

    z = wilson(0, 12)
    rate = {"k": 0, "n": 12, "rate": 0.0, "lo": 2.8e-17, "hi": z.hi}  # as an older summary has it
    summary = {"groups": [{"mode": "fg", "guidance": 1.0,
                           "factors": {"colour": {"followed": rate}}}]}
    assert factors_png(summary)[:8] == b"\x89PNG\r\n\x1a\n"


def _with_readings(t: pl.DataFrame, readings: list[str]) -> pl.DataFrame:
    return t.with_columns(pl.Series("reading", readings))


def test_steerability_among_decided_trials():
    from finevla_policy.eval.stats import steerability_decided

    rng = np.random.default_rng(0)
    # a language-blind policy that does *a* variant in half the scenes (always red) and
    # fails the rest: plain S is -0.5, among decided trials it is 0
    t = _trials([1, 0, 1, 0], [0, 0, 0, 0])
    t = _with_readings(t, ["red_cube", "red_cube", "None", "None"] * 2)
    assert steerability(t, ("red", "blue"), rng)["S"] == pytest.approx(-0.5)
    d = steerability_decided(t, ("red", "blue"))
    assert d["S"] == pytest.approx(0.0) and d["n"] == 4
    # a steerable policy that often fails: plain S is 0, decided S is 1
    s = _with_readings(_trials([1, 1, 0, 0], [1, 1, 0, 0]),
                       ["red_cube", "blue_cube"] * 2 + ["None"] * 4)
    assert steerability(s, ("red", "blue"), rng)["S"] == pytest.approx(0.0)
    assert steerability_decided(s, ("red", "blue"))["S"] == pytest.approx(1.0)
    # nothing decided for one variant: NaN, and the summary carries it per task and as a mean
    none = _with_readings(_trials([0, 0], [0, 0]), ["None"] * 4)
    assert np.isnan(steerability_decided(none, ("red", "blue"))["S"])
    (g,) = summarize(s)["groups"]
    assert g["S_decided_mean"] == pytest.approx(1.0)
    assert g["tasks"][0]["steerability_decided"]["S"] == pytest.approx(1.0)


def _credit_trials(credit: np.ndarray) -> pl.DataFrame:
    """One colour task, scenes of two trials (red, blue) with the given subgoal credit."""
    n = len(credit)
    return pl.DataFrame({"task": ["FineVLA-Color-v1"] * n, "variant": ["red", "blue"] * (n // 2),
                         "episode": np.repeat(np.arange(n // 2), 2), "mode": ["fg"] * n,
                         "guidance": [1.0] * n, "credit": credit.astype(float)})


def test_replicate_bootstrap_covers_the_training_run():
    from finevla_policy.eval.stats import replicate_bootstrap

    rng = np.random.default_rng(3)
    base = rng.uniform(0.2, 0.6, 200)  # 100 scenes
    a = [_credit_trials(base), _credit_trials(base)]
    # one run per side: the same point as the paired scene bootstrap, a similar interval
    one = replicate_bootstrap(a[:1], [_credit_trials(base + 0.1)], "credit")
    ref = paired_bootstrap(a[0], _credit_trials(base + 0.1), "credit")
    assert one["diff"] == pytest.approx(ref["diff"]) == pytest.approx(0.1)
    assert one["scenes"] == ref["scenes"] == 100 and one["n"] == 200
    # every seed of b does 10 points better in every scene: recovered, and beyond chance
    same = replicate_bootstrap(a, [_credit_trials(base + 0.1)] * 3, "credit")
    assert same["diff"] == pytest.approx(0.1) and same["lo"] == pytest.approx(0.1)
    assert same["p_le_0"] == 0.0 and same["runs_b"] == 3
    # one lucky seed (+30 points), one unlucky (-25): seed 0 alone looks certain, the runs
    # together are a coin flip, and the interval says so
    lucky, unlucky = _credit_trials(base + 0.3), _credit_trials(base - 0.25)
    alone = paired_bootstrap(a[0], lucky, "credit")
    assert alone["lo"] > 0.25
    both = replicate_bootstrap(a, [lucky, unlucky], "credit")
    assert both["diff"] == pytest.approx(0.025)
    assert both["lo"] < 0 < both["hi"] and both["hi"] - both["lo"] > 0.4
    assert both["per_run_b"] == pytest.approx([base.mean() + 0.3, base.mean() - 0.25])
    # only the trials every run ran count (a run with fewer scenes trims the others)
    short = replicate_bootstrap(a, [lucky.head(100), unlucky], "credit")
    assert short["scenes"] == 50 and short["n"] == 100
    assert replicate_bootstrap([], [lucky], "credit")["n"] == 0

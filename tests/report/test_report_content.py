"""Report collection and findings: every section from a data root, missing stages said as
such, the curve's shape and the issue's targets from the evaluation summaries."""

from __future__ import annotations

import json

import numpy as np
import polars as pl
from report_fixture import add_training_run, build_data_root

from finevla_pipeline.report import findings, plots
from finevla_pipeline.report.collect import collect
from finevla_pipeline.report.render import write_report
from finevla_policy.eval.stats import summarize


def test_collect_and_write_every_section(tmp_path):
    root = build_data_root(tmp_path / "data")
    r = collect(root, ["sim"])
    (d,) = r["data"]
    assert (d["episodes_in"], d["kept"], d["rejected"]) == (6, 5, 1)
    assert d["rejected_by_reason"] == {"too_short": 1}
    assert d["clusters"] == 2 and d["representatives"] == 3
    assert d["raw_words_mean"] == 3.0 and d["fg_words_mean"] == 22.0
    assert d["provenance"] == {"propagated": 2, "verified": 3}
    assert d["verdicts"]["object_identity"] == {"fail": 1, "pass": 4}
    assert len(r["evaluations"]) == 6 and r["bench"] and r["dedupe"]
    paths = write_report(r, tmp_path / "report")
    html = paths["html"].read_text()
    for sid in ("data", "dedupe", "mixtures", "steerability", "bench"):
        assert f'<section id="{sid}">' in html
    assert "http://" not in html and "https://" not in html  # nothing to fetch
    rep = json.loads(paths["json"].read_text())
    assert len(rep["table"]["rows"]) == 12 and rep["table"]["tasks"] == ["color", "rotate"]
    # S among decided trials beside the plain S: the steerability table, the per-factor
    # table, the curve and both forms of the raw-only zero target
    assert "S decided [95%]" in html and "Steerability per factor" in html
    for row in rep["table"]["rows"]:
        d = row["decided"]
        assert d["lo"] <= d["hi"] and d["S"] is not None and row["S"] is not None
    ft = rep["factor_table"]
    assert ft["factors"] == ["colour", "rotation"] and len(ft["rows"]) == 12
    assert all(c["decided"]["lo"] is not None for r in ft["rows"] for c in r["cells"])
    metrics = {h: [t.get("metric") for t in rep["targets"] if t["head"] == h]
               for h in ("oft", "flow")}
    assert all(m.count("S") == 1 and m.count("S_decided") == 2 for m in metrics.values())
    diff = [t for t in rep["targets"] if t["target"].startswith("FG-only minus raw-only")]
    assert len(diff) == 2 and all(t["passed"] is None and "[" in t["value"] for t in diff)
    series = plots.curve_series(r["evaluations"])
    dec = [c for c in series if c["what"] == "S_decided"]
    assert {c["head"] for c in dec} == {"oft", "flow"} and all(len(c["x"]) == 3 for c in dec)
    assert all(min(c["err"][0]) >= 0 for c in dec)  # bars from the interval around the mean


def test_old_summary_gets_decided_stats_from_its_trials_or_says_missing(tmp_path):
    root = build_data_root(tmp_path / "data")
    for path in (root / "eval").glob("*/*/summary.json"):
        s = json.loads(path.read_text())
        for g in s["groups"]:  # as a summary written before S_decided had an interval
            g.pop("S_decided_mean_ci")
            for f in g["factors"].values():
                f.pop("S_decided")
        path.write_text(json.dumps(s))
    (root / "eval" / "fg_only" / "oft" / "trials.parquet").unlink()
    ev = {(e["ratio"], e["head"]): e for e in collect(root, ["sim"])["evaluations"]}
    fresh = summarize(pl.read_parquet(root / "eval" / "raw_only" / "oft" / "trials.parquet"))
    g, f = ev["raw_only", "oft"]["summary"]["groups"][0], fresh["groups"][0]
    assert g["S_decided_from"] == "trials.parquet"
    assert g["S_decided_mean_ci"] == f["S_decided_mean_ci"] and g["S_mean"] == f["S_mean"]
    gone = ev["fg_only", "oft"]["summary"]["groups"][0]
    assert "S_decided_mean_ci" not in gone and ev["fg_only", "oft"]["trials"] is None
    table = findings.steer_table(list(ev.values()))
    cell = next(r["decided"] for r in table["rows"] if r["checkpoint"] == "fg_only / oft")
    assert cell["lo"] is None and cell["note"] == "not in this summary"
    html = write_report(collect(root, ["sim"]), tmp_path / "report")["html"].read_text()
    assert 'title="not in this summary">n/a' in html


def test_missing_stages_are_reported_not_fatal(tmp_path):
    r = collect(tmp_path, ["sim"])
    html = write_report(r, tmp_path / "report")["html"].read_text()
    assert "No policy evaluations materialized" in html
    assert "No benchmark scores materialized" in html


PLAIN = "S of raw-only is within its interval of 0 (plain S, every trial)"
DECIDED = "S of raw-only is within its interval of 0 (S among decided trials)"


def _evals(scores: dict[str, float], follow: dict[str, float], s: dict[str, tuple],
           decided: dict[str, tuple] | None = None):
    out = []
    for k, score in scores.items():
        rate = {"k": 5, "n": 10, "rate": 0.5, "lo": 0.2, "hi": 0.8}
        g = {"mode": "fg", "guidance": 1.0, "score_id": score, "follow_factor_mean": follow[k],
             "S_mean": s[k][0], "S_mean_lo": s[k][1], "S_mean_hi": s[k][2],
             "id": {"success": rate}, "tasks": []}
        if decided and k in decided:
            m, lo, hi = decided[k]
            g["S_decided_mean_ci"] = {"mean": m, "lo": lo, "hi": hi, "pairs": 2, "excluded": [],
                                      "reason": None if lo is not None else "no pair decided"}
        raw = {**g, "mode": "raw", "id": {"success": {**rate, "rate": score / 2}}}
        out.append({"ratio": k, "head": "oft", "summary": {"groups": [g, raw]}})
    return out


def test_curve_shape_and_targets():
    ev = _evals({"raw_only": 0.4, "1:2": 0.7, "fg_only": 0.5},
                {"raw_only": 0.5, "1:2": 0.9, "fg_only": 0.85},
                {"raw_only": (0.02, -0.1, 0.15), "1:2": (0.8, 0.6, 0.9),
                 "fg_only": (0.7, 0.5, 0.8)}, decided={"raw_only": (0.4, 0.1, 0.7)})
    assert "inverted U" in findings.curve_shape(ev, "oft")
    t = {x["target"]: x for x in findings.targets(ev, "oft")}
    assert t["FG-only beats raw-only on factor follow rate by >= 30 points"]["passed"]
    assert t[PLAIN]["passed"] and t[PLAIN]["metric"] == "S"
    assert t[DECIDED]["passed"] is False and t[DECIDED]["metric"] == "S_decided"
    assert t[DECIDED]["value"] == "S_decided = 0.40 [0.10, 0.70], 2 pairs"
    for dec, want in (((0.0, -0.2, 0.0), True), ((None, None, None), None)):
        one = _evals({"raw_only": 0.4}, {"raw_only": 0.5}, {"raw_only": (0.3, 0.1, 0.5)},
                     decided={"raw_only": dec})
        z = {x["target"]: x for x in findings.targets(one, "oft")}
        assert not z[PLAIN]["passed"] and z[DECIDED]["passed"] is want
    assert t["best mixture's raw-instruction success >= raw-only's"]["passed"]
    flat = _evals({"raw_only": 0.4, "1:2": 0.5, "fg_only": 0.6},
                  {"raw_only": 0.5, "1:2": 0.6, "fg_only": 0.6},
                  {"raw_only": (0.3, 0.1, 0.5), "1:2": (0.4, 0.2, 0.6),
                   "fg_only": (0.5, 0.3, 0.7)})
    assert "no inverted U" in findings.curve_shape(flat, "oft")
    t = {x["target"]: x for x in findings.targets(flat, "oft")}
    assert not t["FG-only beats raw-only on factor follow rate by >= 30 points"]["passed"]
    assert not t[PLAIN]["passed"]
    assert t[DECIDED]["passed"] is None and "not in this summary" in t[DECIDED]["value"]


def test_nothing_decided_is_said_not_drawn(tmp_path):
    # a policy that never does either variant (the smoke chain's 30-step models): every
    # S_decided is undefined; the report says why instead of drawing or passing anything
    root = build_data_root(tmp_path / "data")
    for d in (root / "eval").glob("*/*"):
        t = pl.read_parquet(d / "trials.parquet").with_columns(pl.lit("None").alias("reading"))
        t.write_parquet(d / "trials.parquet")
        s = json.loads((d / "summary.json").read_text())
        (d / "summary.json").write_text(json.dumps({**s, **summarize(t)}))
    r = collect(root, ["sim"])
    rep = json.loads(write_report(r, tmp_path / "report")["json"].read_text())
    assert all(row["decided"]["lo"] is None and "no pair" in row["decided"]["note"]
               for row in rep["table"]["rows"])
    assert not [c for c in plots.curve_series(r["evaluations"]) if c["what"] == "S_decided"]
    dec = [t for t in rep["targets"] if t.get("metric") == "S_decided"]
    assert len(dec) == 4 and all(t["passed"] is None and "undefined" in t["value"] for t in dec)


def test_curve_shape_reads_the_intervals():
    def ev(scores: dict[str, tuple[float, float, float]]):
        return [{"ratio": k, "head": "oft", "summary": {"groups": [
            {"mode": "fg", "guidance": 1.0, "score_id": m,
             "id": {"credit": {"mean": m, "lo": lo, "hi": hi}}}]}}
            for k, (m, lo, hi) in scores.items()]

    flat_top = ev({"raw_only": (0.26, 0.2, 0.3), "4:1": (0.642, 0.57, 0.72),
                   "fg_only": (0.637, 0.56, 0.71)})  # the 30-demo sweep's top: a 0.5-point gap
    assert "flat at the top, not an inverted U" in findings.curve_shape(flat_top, "oft")
    peak = ev({"raw_only": (0.26, 0.2, 0.3), "1:1": (0.8, 0.72, 0.88),
               "fg_only": (0.5, 0.42, 0.58)})
    assert "an inverted U like the paper's" in findings.curve_shape(peak, "oft")


def test_curve_shape_pairs_the_scenes(tmp_path):
    # with trials tables the peak is tested by the paired bootstrap over shared scenes: the
    # same summaries read "inverted U" when the peak wins scene by scene and "flat at the top"
    # when the two checkpoints do the same in every scene
    rng = np.random.default_rng(0)

    def trials(name: str, credit: np.ndarray) -> str:
        n = len(credit)
        t = pl.DataFrame({"task": ["FineVLA-Color-v1"] * n, "variant": ["red", "blue"] * (n // 2),
                          "episode": np.repeat(np.arange(n // 2), 2), "mode": ["fg"] * n,
                          "guidance": [1.0] * n, "ood": [False] * n, "error": [None] * n,
                          "pair": ["red|blue"] * n,
                          "credit": credit.astype(float)})
        p = tmp_path / f"{name}.parquet"
        t.write_parquet(p)
        return str(p)

    base = rng.uniform(0.2, 0.6, 100)
    def ev(peak_credit: np.ndarray):
        rows = {"raw_only": base * 0.5, "1:1": peak_credit, "fg_only": base}
        return [{"ratio": k, "head": "oft", "trials": trials(k, c), "summary": {"groups": [
            {"mode": "fg", "guidance": 1.0, "score_id": float(c.mean()),
             "id": {"credit": {"mean": float(c.mean()), "lo": 0.0, "hi": 1.0}}}]}}
            for k, c in rows.items()]

    peak = findings.curve_shape(ev(base + 0.1), "oft")  # every scene 10 points higher
    assert "an inverted U like the paper's" in peak and "over 50 shared scenes" in peak
    assert "paired difference +10.0 [+10.0, +10.0]" in peak and "not the training run" in peak
    noisy = base + rng.choice([-0.3, 0.32], 100)  # a higher mean, by chance
    flat = findings.curve_shape(ev(noisy), "oft")
    assert noisy.mean() > base.mean() and "flat at the top, not an inverted U" in flat


def test_training_runs_are_read_tabled_and_drawn(tmp_path):
    root = build_data_root(tmp_path / "data")
    for seed, fp in ((1, 0.6), (2, 0.95)):
        add_training_run(root, "fg_only", "flow", seed, fp, 0.7)
    (root / "policies" / "fg_only" / "flow").mkdir(parents=True)
    (root / "policies" / "fg_only" / "flow" / "config.json").write_text(
        json.dumps({"train": {"seed": 0}}))
    r = collect(root, ["sim"])
    ev = {(e["ratio"], e["head"]): e for e in r["evaluations"]}
    assert len(r["evaluations"]) == 6  # the seeds/ folders are runs of a checkpoint, not checkpoints
    reps = ev[("fg_only", "flow")]["replicates"]
    assert [x["seed"] for x in reps] == [0, 1, 2]
    assert reps[0]["summary"] is ev[("fg_only", "flow")]["summary"]
    assert [x["seed"] for x in ev[("fg_only", "oft")]["replicates"]] == [None]
    rep = json.loads(write_report(r, tmp_path / "report")["json"].read_text())
    (row,) = rep["seed_table"]
    assert row["checkpoint"] == "fg_only / flow" and [c["seed"] for c in row["runs"]] == [0, 1, 2]
    fg = [next(g for g in x["summary"]["groups"] if g["mode"] == "fg") for x in reps]
    rates = [g["id"]["success"]["rate"] for g in fg]
    assert row["success"]["mean"] == np.mean(rates) and row["success"]["max"] == max(rates)
    html = (tmp_path / "report" / "index.html").read_text()
    assert "Training runs: the same mixture, other trainer seeds" in html
    xs, ys = plots.seed_points(r["evaluations"], "flow")
    assert xs == [6, 6, 6] and ys == rates and plots.seed_points(r["evaluations"], "oft") == ([], [])
    follow = next(t for t in rep["targets"] if t["head"] == "flow" and "follow rate" in t["target"])
    per_run = ", ".join(f"{100 * g['follow_factor_mean']:.1f}" for g in fg)
    assert f"(mean over training runs: fg_only {per_run}; raw_only" in follow["value"]


def test_curve_shape_over_training_runs(tmp_path):
    # a peak that one seed shows and another seed reverses is not an inverted U; a peak that
    # every seed shows is, and the sentence says which interval it is
    rng = np.random.default_rng(0)
    base = rng.uniform(0.2, 0.6, 100)

    def run(name: str, credit: np.ndarray, seed: int) -> dict:
        n = len(credit)
        t = pl.DataFrame({"task": ["FineVLA-Color-v1"] * n, "variant": ["red", "blue"] * (n // 2),
                          "episode": np.repeat(np.arange(n // 2), 2), "mode": ["fg"] * n,
                          "guidance": [1.0] * n, "ood": [False] * n, "error": [None] * n,
                          "pair": ["red|blue"] * n, "credit": credit.astype(float)})
        p = tmp_path / f"{name}_{seed}.parquet"
        t.write_parquet(p)
        return {"seed": seed, "trials": str(p), "summary": {"groups": [
            {"mode": "fg", "guidance": 1.0, "score_id": float(credit.mean()),
             "follow_factor_mean": 0.5, "id": {"success": {"rate": 0.5, "n": n},
                                               "credit": {"mean": float(credit.mean()),
                                                          "lo": 0.0, "hi": 1.0}}}]}}

    def ev(peak_runs: list[np.ndarray]):
        rows = {"raw_only": [base * 0.5], "1:1": peak_runs, "fg_only": [base, base]}
        out = []
        for k, cs in rows.items():
            reps = [run(k, c, i) for i, c in enumerate(cs)]
            out.append({"ratio": k, "head": "flow", "summary": reps[0]["summary"],
                        "trials": reps[0]["trials"], "replicates": reps})
        return out

    one_seed = ev([base + 0.2, base - 0.15])  # seed 0 alone: +20 in every scene
    flat = findings.curve_shape(one_seed, "flow")
    assert "flat at the top, not an inverted U" in flat
    assert "over 2 + 2 training runs and 50 shared scenes" in flat and "+2.5" in flat
    every = findings.curve_shape(ev([base + 0.1, base + 0.12]), "flow")
    assert "an inverted U like the paper's" in every
    assert "the interval covers the training runs and the scenes" in every
    assert len(findings.seed_table(one_seed)) == 2  # 1:1 and fg_only have two runs

"""Report collection and findings: every section from a data root, missing stages said as
such, the curve's shape and the issue's targets from the evaluation summaries."""

from __future__ import annotations

import json

from report_fixture import build_data_root

from finevla_pipeline.report import findings
from finevla_pipeline.report.collect import collect
from finevla_pipeline.report.render import write_report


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


def test_missing_stages_are_reported_not_fatal(tmp_path):
    r = collect(tmp_path, ["sim"])
    html = write_report(r, tmp_path / "report")["html"].read_text()
    assert "No policy evaluations materialized" in html
    assert "No benchmark scores materialized" in html


def _evals(scores: dict[str, float], follow: dict[str, float], s: dict[str, tuple]):
    out = []
    for k, score in scores.items():
        rate = {"k": 5, "n": 10, "rate": 0.5, "lo": 0.2, "hi": 0.8}
        g = {"mode": "fg", "guidance": 1.0, "score_id": score, "follow_factor_mean": follow[k],
             "S_mean": s[k][0], "S_mean_lo": s[k][1], "S_mean_hi": s[k][2],
             "id": {"success": rate}, "tasks": []}
        raw = {**g, "mode": "raw", "id": {"success": {**rate, "rate": score / 2}}}
        out.append({"ratio": k, "head": "oft", "summary": {"groups": [g, raw]}})
    return out


def test_curve_shape_and_targets():
    ev = _evals({"raw_only": 0.4, "1:2": 0.7, "fg_only": 0.5},
                {"raw_only": 0.5, "1:2": 0.9, "fg_only": 0.85},
                {"raw_only": (0.02, -0.1, 0.15), "1:2": (0.8, 0.6, 0.9),
                 "fg_only": (0.7, 0.5, 0.8)})
    assert "inverted U" in findings.curve_shape(ev, "oft")
    t = {x["target"]: x for x in findings.targets(ev, "oft")}
    assert t["FG-only beats raw-only on factor follow rate by >= 30 points"]["passed"]
    assert t["S of raw-only is within its interval of 0"]["passed"]
    assert t["best mixture's raw-instruction success >= raw-only's"]["passed"]
    flat = _evals({"raw_only": 0.4, "1:2": 0.5, "fg_only": 0.6},
                  {"raw_only": 0.5, "1:2": 0.6, "fg_only": 0.6},
                  {"raw_only": (0.3, 0.1, 0.5), "1:2": (0.4, 0.2, 0.6),
                   "fg_only": (0.5, 0.3, 0.7)})
    assert "no inverted U" in findings.curve_shape(flat, "oft")
    t = {x["target"]: x for x in findings.targets(flat, "oft")}
    assert not t["FG-only beats raw-only on factor follow rate by >= 30 points"]["passed"]
    assert not t["S of raw-only is within its interval of 0"]["passed"]

"""Score predictions: the long ``scores`` table and the per-caption ``judgements`` table.

``scores`` columns: ``model, track, extraction, judge, setting, metric, value, n, correct,
ci_low, ci_high``. ``track`` is ``vqa`` (metric ``overall``, the three axes ``grounding``,
``action``, ``state`` and the ten dimensions; one set per ``extraction`` strict/lenient;
Wilson 95% bounds on every accuracy, none on axes), ``caption`` (per ``judge`` and
``setting``: ``overall``, ``consistency``, ``coverage``, ``anti_hallucination``), ``text``
(per setting: ``bleu``, ``chrf`` 0-100, ``rouge_l``, ``cider_d``) and ``judge_agreement``
(per setting: ``agreement``, ``kappa``, ``h_mad`` of the structured vs the LLM judge).
Accuracies and caption metrics are fractions in [0, 1]; empty columns are "".
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import polars as pl

from finevla_pipeline.bench.extract import is_correct
from finevla_pipeline.bench.items import CaptionItem, VQAItem
from finevla_pipeline.bench.judges import Judge, Judgement, agreement
from finevla_pipeline.bench.scoring import (
    CaptionMetrics,
    caption_metrics,
    mean_metrics,
    vqa_scores,
)
from finevla_pipeline.bench.textmetrics import text_metrics

SCORE_SCHEMA = {"model": pl.String, "track": pl.String, "extraction": pl.String,
                "judge": pl.String, "setting": pl.String, "metric": pl.String,
                "value": pl.Float64, "n": pl.Int64, "correct": pl.Int64,
                "ci_low": pl.Float64, "ci_high": pl.Float64}
JUDGEMENT_SCHEMA = {"model": pl.String, "item_id": pl.String, "setting": pl.String,
                    "judge": pl.String, "status": pl.String, "reason": pl.String,
                    "match": pl.Int64, "partial": pl.Int64, "contradiction": pl.Int64,
                    "omission": pl.Int64, "hallucinated": pl.Int64, "steps": pl.Int64,
                    "consistency": pl.Float64, "coverage": pl.Float64,
                    "anti_hallucination": pl.Float64, "overall": pl.Float64,
                    "labels_json": pl.String}


def _row(model: str, track: str, metric: str, value: float, **kw: Any) -> dict[str, Any]:
    return {"model": model, "track": track, "extraction": kw.get("extraction", ""),
            "judge": kw.get("judge", ""), "setting": kw.get("setting", ""), "metric": metric,
            "value": None if value is None or math.isnan(value) else float(value),
            "n": kw.get("n"), "correct": kw.get("correct"), "ci_low": kw.get("ci_low"),
            "ci_high": kw.get("ci_high")}


def vqa_score_rows(model: str, items: Sequence[VQAItem], preds: pl.DataFrame) -> list[dict]:
    """Every question counts: a question without a prediction row is wrong."""
    by_id = {r["question_id"]: r for r in preds.iter_rows(named=True)}
    rows = []
    for mode in ("strict", "lenient"):
        outcomes = [(q.dimension, is_correct((by_id.get(q.question_id) or {}).get(mode),
                                             q.answer, q.answer_type)) for q in items]
        s = vqa_scores(outcomes)
        for name, acc in [("overall", s.overall), *s.dimensions.items()]:
            lo, hi = acc.ci
            rows.append(_row(model, "vqa", name, acc.value, extraction=mode, n=acc.n,
                             correct=acc.correct, ci_low=None if math.isnan(lo) else lo,
                             ci_high=None if math.isnan(hi) else hi))
        rows += [_row(model, "vqa", axis, v, extraction=mode) for axis, v in s.axes.items()]
    return rows


@dataclass
class Judged:
    item: CaptionItem
    judge: str
    judgement: Judgement | None
    reason: str | None


def judge_captions(items: Sequence[CaptionItem], preds: pl.DataFrame, judges: Sequence[Judge]
                   ) -> list[Judged]:
    """Every caption item through every judge; a failed caption is judged as empty."""
    by_id = {r["item_id"]: r for r in preds.iter_rows(named=True)}
    out = []
    for it in items:
        p = by_id.get(it.item_id)
        steps = list(json.loads(p["steps_json"]).values()) if p and p["status"] == "ok" else []
        for j in judges:
            try:
                out.append(Judged(it, j.name, j.judge(it.facts, steps), None))
            except ValueError as err:  # JudgeReplyError, VLM errors are wrapped by the judge
                out.append(Judged(it, j.name, None, str(err)))
    return out


def judgement_rows(model: str, judged: Sequence[Judged]) -> list[dict]:
    rows = []
    for j in judged:
        base = {"model": model, "item_id": j.item.item_id, "setting": j.item.setting,
                "judge": j.judge}
        if j.judgement is None:
            rows.append({**base, "status": "failed", "reason": j.reason})
            continue
        c = j.judgement.counts()
        m = caption_metrics(c)
        rows.append({**base, "status": "ok", "reason": None, "match": c.match,
                     "partial": c.partial, "contradiction": c.contradiction,
                     "omission": c.omission, "hallucinated": c.hallucinated, "steps": c.steps,
                     "consistency": m.consistency, "coverage": m.coverage,
                     "anti_hallucination": m.anti_hallucination, "overall": m.overall,
                     "labels_json": json.dumps(j.judgement.labels, sort_keys=True)})
    return rows


def caption_score_rows(model: str, judged: Sequence[Judged], aggregate: str) -> list[dict]:
    rows = []
    for judge in sorted({j.judge for j in judged}):
        for setting in ("easy", "hard"):
            ok = [j.judgement for j in judged if j.judge == judge and j.item.setting == setting
                  and j.judgement is not None]
            if aggregate == "pooled" and ok:
                total = ok[0].counts()
                for x in ok[1:]:
                    total = total + x.counts()
                m: CaptionMetrics = caption_metrics(total)
            else:
                m = mean_metrics([caption_metrics(x.counts()) for x in ok])
            for name in ("overall", "consistency", "coverage", "anti_hallucination"):
                rows.append(_row(model, "caption", name, getattr(m, name), judge=judge,
                                 setting=setting, n=len(ok)))
    return rows


def agreement_rows(model: str, judged: Sequence[Judged]) -> list[dict]:
    names = sorted({j.judge for j in judged})
    if len(names) < 2:
        return []
    rows = []
    for setting in ("easy", "hard"):
        pairs: dict[str, dict[str, Judgement]] = {}
        for j in judged:
            if j.item.setting == setting and j.judgement is not None:
                pairs.setdefault(j.item.item_id, {})[j.judge] = j.judgement
        both = [p for p in pairs.values() if names[0] in p and names[1] in p]
        a = agreement([p[names[0]] for p in both], [p[names[1]] for p in both])
        for k in ("agreement", "kappa", "h_mad"):
            rows.append(_row(model, "judge_agreement", k, a[k], judge="+".join(names),
                             setting=setting, n=int(a["facts"])))
    return rows


def text_score_rows(model: str, items: Sequence[CaptionItem], preds: pl.DataFrame
                    ) -> list[dict]:
    by_id = {r["item_id"]: r for r in preds.iter_rows(named=True)}
    rows = []
    for setting in ("easy", "hard"):
        its = [i for i in items if i.setting == setting]
        cands, refs = [], []
        for it in its:
            p = by_id.get(it.item_id)
            steps = list(json.loads(p["steps_json"]).values()) if p and p["status"] == "ok" else []
            cands.append(" ".join(steps))
            refs.append(" ".join(it.reference_steps))
        for k, v in text_metrics(cands, refs).items():
            rows.append(_row(model, "text", k, v, setting=setting, n=len(its)))
    return rows


def score_model(model: str, vqa: Sequence[VQAItem], captions: Sequence[CaptionItem],
                vqa_preds: pl.DataFrame, caption_preds: pl.DataFrame, judges: Sequence[Judge],
                aggregate: str = "sample_mean") -> tuple[list[dict], list[dict]]:
    """(score rows, judgement rows) of one model."""
    judged = judge_captions(captions, caption_preds, judges)
    rows = vqa_score_rows(model, vqa, vqa_preds) + caption_score_rows(model, judged, aggregate)
    rows += agreement_rows(model, judged) + text_score_rows(model, captions, caption_preds)
    return rows, judgement_rows(model, judged)


def frame(rows: list[dict], schema: dict) -> pl.DataFrame:
    return pl.DataFrame(rows, schema=schema, orient="row") if rows else pl.DataFrame(schema=schema)


def wide_table(scores: pl.DataFrame, extraction: str = "strict", judge: str = "structured"
               ) -> str:
    """Markdown: models x (Overall, three axes, ten dimensions) and caption easy/hard x 4."""
    from finevla_pipeline.bench.facts import AXES, DIMENSIONS

    vqa_cols = ["overall", *AXES, *DIMENSIONS]
    cap_cols = [f"{s}:{m}" for s in ("easy", "hard")
                for m in ("overall", "consistency", "coverage", "anti_hallucination")]
    head = ["model", *vqa_cols, *cap_cols]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for model in scores["model"].unique(maintain_order=True).to_list():
        s = scores.filter(pl.col("model") == model)
        v = {r["metric"]: r["value"] for r in s.filter((pl.col("track") == "vqa") & (
            pl.col("extraction") == extraction)).iter_rows(named=True)}
        c = {f"{r['setting']}:{r['metric']}": r["value"] for r in s.filter(
            (pl.col("track") == "caption") & (pl.col("judge") == judge)).iter_rows(named=True)}
        cells = [model] + [_pct(v.get(k)) for k in vqa_cols] + [_pct(c.get(k)) for k in cap_cols]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _pct(x: float | None) -> str:
    return "–" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{100 * x:.1f}"

"""The baselines through the real predict + score path: the fact upper bound scores 100% on
both tracks, chance scores what chance should over many items, the signal annotator
abstains where it has no slot (a wrong answer, never a lost row)."""

from __future__ import annotations

import math

import polars as pl
import pytest
from bench_fixtures import sim_episodes

from finevla_pipeline.bench.answerers import ChanceAnswerer, FactAnswerer, SignalAnswerer
from finevla_pipeline.bench.evaluate import score_model
from finevla_pipeline.bench.judges import StructuredJudge
from finevla_pipeline.bench.predict import predict


def _items(eps):
    return [q for e in eps for q in e.questions], [c for e in eps for c in e.captions]


def _value(rows, **want):
    hit = [r for r in rows if all(r[k] == v for k, v in want.items())]
    assert len(hit) == 1, (want, hit)
    return hit[0]["value"]


def test_fact_upper_bound_scores_100_percent():
    eps = sim_episodes()
    vqa, caps = _items(eps)
    preds = predict(FactAnswerer(), eps)
    assert preds.vqa.height == len(vqa) and (preds.vqa["status"] == "ok").all()
    rows, judged = score_model("facts", vqa, caps, preds.vqa, preds.captions, [StructuredJudge()])
    for mode in ("strict", "lenient"):
        assert _value(rows, track="vqa", metric="overall", extraction=mode) == 1.0
    for setting in ("easy", "hard"):
        assert _value(rows, track="caption", metric="overall", setting=setting,
                      judge="structured") == pytest.approx(1.0)
    assert all(j["hallucinated"] == 0 for j in judged)


def test_chance_scores_near_chance_over_many_items():
    correct = expected = var = n = 0.0
    for seed in range(12):
        eps = sim_episodes(seed)
        vqa, _ = _items(eps)
        preds = predict(ChanceAnswerer(seed=seed), eps)
        got = dict(zip(preds.vqa["question_id"], preds.vqa["strict"], strict=True))
        for q in vqa:
            if q.answer_type == "multiple_choice":
                p = 1 / len(q.options)
            elif q.answer_type == "yes_no":
                p = 0.5
            else:
                p = 0.2 if int(q.answer) < 5 else 0.0
            expected += p
            var += p * (1 - p)
            correct += got[q.question_id] == q.answer
            n += 1
    assert n > 2000
    assert abs(correct - expected) < 4 * math.sqrt(var), (correct / n, expected / n)
    assert 0.2 < correct / n < 0.45


def test_signal_abstains_into_failed_rows_with_a_reason():
    eps = sim_episodes()
    drafts = {eps[0].episode_id: (["Move the gripper down.", "Close the gripper."],
                                  {"Step1": {"action_sequence": {"primitive": "approach"},
                                             "_span_s": [0.0, 1.0]},
                                   "Step2": {"action_sequence": {"primitive": "grasp"},
                                             "_span_s": [1.0, 1.6]}})}
    preds = predict(SignalAnswerer(drafts), eps)
    vqa, _ = _items(eps)
    assert preds.vqa.height == len(vqa)
    first = preds.vqa.filter(pl.col("episode_id") == eps[0].episode_id)
    assert first.filter(pl.col("status") == "ok").height >= 2  # the two primitives
    rest = preds.vqa.filter(pl.col("episode_id") != eps[0].episode_id)
    assert rest["reason"].str.ends_with(": no signal-annotator draft").all()
    assert (rest["status"] == "failed").all()

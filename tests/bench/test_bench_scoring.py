"""SPEC §8 arithmetic: the paper's own VQA table follows from its per-dimension rows and the
question counts; Wilson intervals; caption metrics and their zero cases."""

from __future__ import annotations

import math

import pytest

from finevla_pipeline.bench.scoring import (
    CaptionCounts,
    axis_scores,
    caption_metrics,
    vqa_scores,
    wilson,
)

# the paper's table "VQA question distribution across capability dimensions"
COUNTS = {"action_sequence": 218, "active_actor": 52, "body_motion": 10,
          "contact_approach": 155, "failure_recovery": 14, "final_configuration": 182,
          "initial_configuration": 77, "object_interaction": 26, "target_object": 85,
          "trajectory_orientation": 211}
# the paper's table "VQA benchmark results": Overall, then AA TO IC AS C&A T&O BM OI FC F&R
COLUMNS = ["active_actor", "target_object", "initial_configuration", "action_sequence",
           "contact_approach", "trajectory_orientation", "body_motion", "object_interaction",
           "final_configuration", "failure_recovery"]
PAPER = {
    "Qwen3-VL-Plus": (47.7, [57.7, 47.1, 44.2, 56.0, 45.2, 46.9, 60.0, 46.2, 39.6, 42.9]),
    "Qwen3.5-Plus": (55.9, [73.1, 60.0, 58.4, 56.6, 49.4, 53.8, 80.0, 38.5, 57.1, 42.9]),
    "Doubao-Seed-2.0-Pro": (58.5, [63.5, 55.3, 53.2, 62.4, 49.7, 58.8, 70.0, 53.8, 64.3, 50.0]),
    "Gemini-3.1-Pro": (59.6, [84.6, 60.0, 53.2, 65.1, 58.7, 51.7, 80.0, 50.0, 58.8, 57.1]),
    "GPT-5.4": (60.2, [84.6, 60.0, 49.4, 64.7, 60.7, 53.1, 80.0, 61.5, 59.9, 50.0]),
    "FineVLA-VLM": (68.2, [82.7, 65.9, 68.8, 70.6, 69.0, 63.0, 100.0, 61.5, 65.4, 78.6]),
}


def outcomes_from_row(row: list[float]) -> list[tuple[str, bool]]:
    """Question outcomes for a per-dimension row: each cell to the nearest whole count."""
    out = []
    for dim, pct in zip(COLUMNS, row, strict=True):
        n = COUNTS[dim]
        k = round(pct / 100 * n)
        out += [(dim, True)] * k + [(dim, False)] * (n - k)
    return out


def test_question_counts_total_1030():
    assert sum(COUNTS.values()) == 1030


@pytest.mark.parametrize("model", sorted(PAPER))
def test_overall_of_every_paper_row_is_the_accuracy_over_all_questions(model):
    overall, row = PAPER[model]
    s = vqa_scores(outcomes_from_row(row))
    assert s.overall.n == 1030
    assert round(100 * s.overall.value, 1) == overall
    for dim, pct in zip(COLUMNS, row, strict=True):  # the cells come back to 0.3 points
        assert abs(100 * s.dimensions[dim].value - pct) < 0.35, dim


def test_overall_is_not_the_mean_of_the_dimensions():
    overall, row = PAPER["FineVLA-VLM"]
    assert round(sum(row) / len(row), 1) != overall  # 72.6: the unweighted mean is wrong


def test_axes_are_unweighted_means_spec_example():
    _, row = PAPER["FineVLA-VLM"]
    s = vqa_scores(outcomes_from_row(row))
    assert round(100 * s.axes["action"], 1) == 75.7  # SPEC §8
    acc = dict(zip(COLUMNS, row, strict=True))
    assert math.isclose(100 * axis_scores({k: v / 100 for k, v in acc.items()})["grounding"],
                        (82.7 + 65.9 + 68.8) / 3)
    assert math.isclose(100 * axis_scores({k: v / 100 for k, v in acc.items()})["state"],
                        (61.5 + 65.4 + 78.6) / 3)


def test_axis_leaves_out_dimensions_without_questions():
    s = vqa_scores([("active_actor", True), ("target_object", False), ("target_object", False)])
    assert s.axes["grounding"] == pytest.approx(0.5)  # mean of 1.0 and 0.0; IC has none
    assert math.isnan(s.axes["state"])
    assert s.overall.value == pytest.approx(1 / 3)
    with pytest.raises(ValueError, match="unknown dimension 'colour'"):
        vqa_scores([("colour", True)])


def test_wilson_interval_known_values():
    lo, hi = wilson(8, 10)  # Wilson score interval, z = 1.96
    assert (round(lo, 4), round(hi, 4)) == (0.4902, 0.9433)
    lo, hi = wilson(0, 20)
    assert lo == 0.0 and round(hi, 4) == 0.1611
    assert wilson(5, 5)[1] == 1.0 and all(math.isnan(x) for x in wilson(0, 0))


def test_caption_metrics_formulas():
    m = caption_metrics(CaptionCounts(match=6, partial=2, contradiction=2, omission=10,
                                      hallucinated=1, steps=4))
    assert m.consistency == pytest.approx(7 / 10)  # (M + 0.5P) / A
    assert m.coverage == pytest.approx(7 / 20)  # (M + 0.5P) / G
    assert m.anti_hallucination == pytest.approx(0.75)
    assert m.overall == pytest.approx((0.7 + 0.35 + 0.75) / 3)


def test_caption_zero_cases():
    empty = caption_metrics(CaptionCounts(omission=5, steps=0))  # an empty caption
    assert (empty.consistency, empty.coverage, empty.anti_hallucination) == (0.0, 0.0, 0.0)
    silent = caption_metrics(CaptionCounts(omission=3, steps=2))  # says nothing about facts
    assert silent.consistency == 0.0 and silent.anti_hallucination == 1.0
    with pytest.raises(ValueError, match="G = 0"):
        caption_metrics(CaptionCounts(steps=3))
    with pytest.raises(ValueError, match="H \\(3\\) > S \\(2\\)"):
        caption_metrics(CaptionCounts(match=1, hallucinated=3, steps=2))

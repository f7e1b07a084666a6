"""Bench items from real sim ground truth: shuffling stable per question id and different
across ids, the correct option present exactly once, no answer in the question, JSONL."""

from __future__ import annotations

import re
from collections import Counter
from dataclasses import replace

from bench_fixtures import sim_facts

from finevla_pipeline.bench.facts import DIMENSIONS
from finevla_pipeline.bench.items import (
    LETTERS,
    caption_items,
    item_problems,
    item_rng,
    read_captions,
    read_vqa,
    vqa_items,
    write_jsonl,
)


def all_items(seed: int = 0):
    return [q for ep in sim_facts() for q in vqa_items(ep, seed, ep.target)]


def test_every_dimension_and_answer_type_is_asked():
    items = all_items()
    assert {q.dimension for q in items} == set(DIMENSIONS)
    assert {q.answer_type for q in items} == {"multiple_choice", "yes_no", "number"}
    assert len({q.question_id for q in items}) == len(items)


def test_shuffling_is_stable_per_question_id():
    a, b = all_items(), all_items()
    assert [(q.options, q.answer) for q in a] == [(q.options, q.answer) for q in b]
    assert [item_rng("sim/1#q01").random() for _ in range(3)] == \
        [item_rng("sim/1#q01").random() for _ in range(3)]


def test_shuffling_differs_across_ids_and_seeds():
    items = [q for q in all_items() if q.answer_type == "multiple_choice"]
    letters = Counter(q.answer for q in items)
    assert len(letters) >= 4 and max(letters.values()) < 0.5 * len(items), letters
    assert item_rng("sim/1#q01").random() != item_rng("sim/1#q02").random()
    other = {q.question_id: q.options for q in all_items(seed=7)
             if q.answer_type == "multiple_choice"}
    changed = sum(other.get(q.question_id) != q.options for q in items)
    assert changed > 0.5 * len(items)


def test_correct_option_present_exactly_once():
    for q in all_items():
        if q.answer_type == "multiple_choice":
            assert 4 <= len(q.options) <= 8, q
            assert len(set(q.options)) == len(q.options), q
            assert q.options.count(q.answer_text) == 1, q
            assert q.options[LETTERS.index(q.answer)] == q.answer_text
        elif q.answer_type == "yes_no":
            assert q.answer in ("yes", "no") and not q.options
        else:
            assert re.fullmatch(r"\d+", q.answer) and not q.options


def test_no_item_leaks_its_answer_in_the_question():
    for q in all_items():
        text = q.question.lower()
        if q.answer_type == "multiple_choice":
            assert not re.search(r"\b" + re.escape(q.answer_text.lower()) + r"\b", text), q
        elif q.answer_type == "number":  # times ("1.2 s") aside, no number in the question
            assert not re.findall(r"\d+", re.sub(r"\d+\.\d s\b", "", text)), q


def test_yes_no_statement_is_true_exactly_when_the_answer_is_yes():
    facts = {f.fact_id: f for ep in sim_facts() for f in ep.facts}
    for q in all_items():
        if q.answer_type == "yes_no":
            assert (q.answer_text == facts[q.fact_id].value) == (q.answer == "yes"), q


def test_items_keep_dimension_evidence_and_span():
    facts = {f.fact_id: f for ep in sim_facts() for f in ep.facts}
    for q in all_items():
        if q.fact_id in facts:
            f = facts[q.fact_id]
            assert (q.dimension, q.evidence, q.span_s) == (f.dimension, f.evidence, f.span_s)
            assert q.evidence.startswith("ground_truth.")


def test_jsonl_round_trip_is_byte_stable(tmp_path):
    eps = sim_facts()
    items = [q for ep in eps for q in vqa_items(ep, 0, ep.target, {"episode_index": 1})]
    caps = [c for ep in eps for c in caption_items(ep, ["Step one."])]
    p1 = write_jsonl((q.to_dict() for q in items), tmp_path / "vqa.jsonl")
    assert read_vqa(p1) == items
    p2 = write_jsonl((c.to_dict() for c in caps), tmp_path / "captions.jsonl")
    assert read_captions(p2) == caps
    assert {c.setting for c in caps} == {"easy", "hard"}
    assert all((c.instruction is None) == (c.setting == "hard") for c in caps)
    again = write_jsonl((q.to_dict() for q in items), tmp_path / "again.jsonl")
    assert again.read_bytes() == p1.read_bytes()


def test_item_problems_finds_each_kind_of_broken_item():
    items = all_items()
    assert item_problems(items) == []
    mc = next(q for q in items if q.answer_type == "multiple_choice")
    num = next(q for q in items if q.answer_type == "number")
    bad = [replace(mc, options=mc.options[:3]),
           replace(mc, question_id="x#q2", answer="A" if mc.answer != "A" else "B"),
           replace(mc, question_id="x#q3", question=f"Is it {mc.answer_text}?"),
           replace(num, question_id="x#q4", question=f"{num.question} ({num.answer})"),
           replace(mc, question_id="x#q5", answer_type="yes_no", answer="maybe")]
    got = item_problems(bad + [bad[-1]])
    assert [g.split(": ", 1)[1].split(" ")[0] for g in got] == \
        ["3", "answer", "the", "number", "yes_no", "duplicate", "yes_no"], got

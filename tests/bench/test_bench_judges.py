"""The structured judge's labels on hand-made caption / fact pairs: a left/right
contradiction, a colour swap, an omitted step, an invented step; the LLM judge's strict
schema; agreement of two judges. The free-text facts use the real MiniLM encoder."""

from __future__ import annotations

import pytest

from finevla_pipeline.bench.facts import AtomicFact
from finevla_pipeline.bench.judges import (
    Judgement,
    JudgeReplyError,
    StructuredJudge,
    agreement,
    align_steps,
    parse_judge_reply,
)


def fact(n: int, dim: str, slot: str, value: str, vocab: str, text: str,
         step: int | None = None) -> AtomicFact:
    return AtomicFact(f"ep#f{n:02d}", "ep", dim, slot, value, vocab, text, step, (0.0, 1.0), "hand")


FACTS = [
    fact(1, "target_object", "colour", "red", "colour", "The target object is red."),
    fact(2, "target_object", "category", "cube", "category", "The target object is a cube."),
    fact(3, "action_sequence", "primitive", "reach", "primitive", "Step 1: reach.", 1),
    fact(4, "active_actor", "arm", "right arm", "arm", "Step 1: the right arm acts.", 1),
    fact(5, "trajectory_orientation", "translation_direction", "down and left", "direction",
         "Step 1: the gripper moves down and left.", 1),
    fact(6, "action_sequence", "primitive", "grasp", "primitive", "Step 2: grasp.", 2),
    fact(7, "contact_approach", "contact_region", "side faces, near the top", "",
         "Step 2: the gripper contacts the object's side faces, near the top.", 2),
    fact(8, "action_sequence", "primitive", "lift", "primitive", "Step 3: lift.", 3),
    fact(9, "trajectory_orientation", "translation_direction", "up", "direction",
         "Step 3: the gripper moves up.", 3),
    fact(10, "action_sequence", "primitive", "carry", "primitive", "Step 4: carry.", 4),
    fact(11, "trajectory_orientation", "translation_direction", "right", "direction",
         "Step 4: the gripper moves right.", 4),
    fact(12, "action_sequence", "primitive", "release", "primitive", "Step 5: release.", 5),
    fact(13, "final_configuration", "relation", "inside the green zone", "relation",
         "At the end the red cube is inside the green zone."),
]
GOOD = ["The right arm reaches down and to the left toward the red cube.",
        "It grasps the cube by its side faces near the top.",
        "It lifts the cube straight up.",
        "It carries the cube to the right.",
        "It releases the cube inside the green zone."]


@pytest.fixture(scope="module")
def judge() -> StructuredJudge:
    return StructuredJudge()


def labels(j: Judgement) -> dict[int, str]:
    return {int(k.rsplit("f", 1)[1]): v for k, v in j.labels.items()}


def test_faithful_caption_matches_every_fact(judge):
    j = judge.judge(FACTS, GOOD)
    assert set(labels(j).values()) == {"match"}, labels(j)
    assert (j.hallucinated, j.steps) == (0, 5)


def test_left_right_contradiction(judge):
    cap = list(GOOD)
    cap[0] = "The left arm reaches down and to the left toward the red cube."
    cap[3] = "It carries the cube to the left."
    got = labels(judge.judge(FACTS, cap))
    assert got[4] == "contradiction" and got[11] == "contradiction"
    assert got[5] == "match" and got[10] == "match"  # the rest of those steps still holds


def test_colour_swap(judge):
    cap = [s.replace("red cube", "blue cube") for s in GOOD]
    got = labels(judge.judge(FACTS, cap))
    assert got[1] == "contradiction" and got[2] == "match"


def test_omitted_step(judge):
    cap = [GOOD[0], GOOD[1], GOOD[3], GOOD[4]]  # no lift
    j = judge.judge(FACTS, cap)
    got = labels(j)
    assert got[8] == "omission" and got[9] == "omission"
    assert got[10] == "match" and j.hallucinated == 0
    m = j.counts()
    assert m.omission == 2 and m.contradiction == 0


def test_invented_step(judge):
    cap = GOOD[:3] + ["Then it pushes the blue cube forward."] + GOOD[3:]
    j = judge.judge(FACTS, cap)
    assert (j.hallucinated, j.steps, j.hallucinated_steps) == (1, 6, (3,))
    assert set(labels(j).values()) == {"match"}


def test_free_text_fact_by_similarity(judge):
    cap = list(GOOD)
    cap[1] = "It grasps the cube around the middle height of its sides."
    got = labels(judge.judge(FACTS, cap))
    assert got[7] != "match"
    cap[1] = "It grasps the cube."
    assert labels(judge.judge(FACTS, cap))[7] == "omission"


def test_alignment_lets_one_caption_step_cover_consecutive_gt_steps():
    assert align_steps(["reach", "grasp", "lift"], ["Reach the cube, grasp it and lift it."]) \
        == [0, 0, 0]
    assert align_steps(["reach", "lift"], ["Lift it.", "Reach it."]) in ([None, 0], [1, None])


def test_llm_judge_reply_schema_is_strict():
    facts = FACTS[:2]
    ok = ('{"facts": [{"fact_id": "ep#f01", "label": "match", "evidence": "red"}, '
          '{"fact_id": "ep#f02", "label": "omission", "evidence": ""}], '
          '"hallucinated_actions": ["pushes"]}')
    j = parse_judge_reply(ok, facts, 3)
    assert j.labels == {"ep#f01": "match", "ep#f02": "omission"} and j.hallucinated == 1
    bad = {
        "not labelled": ok.replace(', {"fact_id": "ep#f02", "label": "omission", "evidence": ""}', ""),
        "label must be": ok.replace('"omission"', '"missing"'),
        "unknown or repeated": ok.replace("ep#f02", "ep#f01"),
        "needs a 'facts' list": '{"labels": []}',
        "no JSON object": "I think it matches.",
    }
    for why, text in bad.items():
        with pytest.raises(JudgeReplyError, match=why):
            parse_judge_reply(text, facts, 3)
    with pytest.raises(JudgeReplyError, match="> 0 steps"):
        parse_judge_reply(ok, facts, 0)


def test_agreement_of_two_judges():
    a = [Judgement({"x": "match", "y": "omission", "z": "match"}, 0, 3)]
    b = [Judgement({"x": "match", "y": "partial", "z": "match"}, 1, 3)]
    got = agreement(a, b)
    assert got["agreement"] == pytest.approx(2 / 3, abs=1e-4) and got["h_mad"] == 1.0
    assert got["kappa"] < got["agreement"]
    assert agreement(a, a)["kappa"] == 1.0

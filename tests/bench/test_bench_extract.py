"""Answer extraction on a table of tricky replies: strict vs lenient."""

from __future__ import annotations

import pytest

from finevla_pipeline.bench.extract import is_correct, normalise, reply_answers

OPTS = ("left arm", "right arm", "both arms", "neither")

# (raw answer, answer type, strict, lenient)
TABLE = [
    ("B", "multiple_choice", "B", "B"),
    (" B ", "multiple_choice", "B", "B"),
    ("b", "multiple_choice", None, "B"),
    ("b)", "multiple_choice", None, "B"),
    ("(B)", "multiple_choice", None, "B"),
    ("Answer: (B)", "multiple_choice", None, "B"),
    ("The answer is C.", "multiple_choice", None, "C"),
    ("B because A is wrong", "multiple_choice", None, "B"),
    ("B. right arm", "multiple_choice", None, "B"),
    ("<think>A looks plausible, but no.</think>C", "multiple_choice", None, "C"),
    ("right arm", "multiple_choice", None, "B"),
    ("I", "multiple_choice", None, None),  # not an option letter of four
    ("E", "multiple_choice", None, None),
    ("maybe", "multiple_choice", None, None),
    ("yes", "yes_no", "yes", "yes"),
    ("No.", "yes_no", "no", "no"),
    ("YES", "yes_no", "yes", "yes"),
    ("Yes, the gripper is closed.", "yes_no", None, "yes"),
    ("true", "yes_no", None, "yes"),
    ("<think>it opens</think> no", "yes_no", None, "no"),
    ("unclear", "yes_no", None, None),
    ("3", "number", "3", "3"),
    ("90.0", "number", "90", "90"),
    ("3 attempts", "number", None, "3"),
    ("90°", "number", None, "90"),
    ("about 45 degrees", "number", None, "45"),
    ("two", "number", None, "2"),
    ("<think>1 or 2?</think>2", "number", None, "2"),
    ("several", "number", None, None),
]


@pytest.mark.parametrize(("raw", "kind", "strict", "lenient"), TABLE)
def test_extraction_table(raw, kind, strict, lenient):
    assert normalise(raw, kind, OPTS, "strict") == strict
    assert normalise(raw, kind, OPTS, "lenient") == lenient


def test_lenient_never_loses_what_strict_reads():
    for raw, kind, strict, _ in TABLE:
        if strict is not None:
            assert normalise(raw, kind, OPTS, "lenient") == strict


def test_reply_parsing_strict_needs_json_lenient_reads_lines():
    ids = ["sim/1#q01", "sim/1#q02", "sim/1#q03"]
    js = '<think>hmm {"no": 1}</think>```json\n{"answers": {"sim/1#q01": "B", "sim/1#q02": "yes"}}\n```'
    assert reply_answers(js, ids, "strict") == {"sim/1#q01": "B", "sim/1#q02": "yes"}
    lines = "[sim/1#q01]: B\nsim/1#q02: no\nI skip the third."
    assert reply_answers(lines, ids, "strict") == {}
    assert reply_answers(lines, ids, "lenient") == {"sim/1#q01": "B", "sim/1#q02": "no"}
    assert reply_answers("garbage", ids, "lenient") == {}
    booleans = '{"answers": {"sim/1#q02": true, "sim/1#q03": {"answer": 2}}}'
    assert reply_answers(booleans, ids, "strict") == {"sim/1#q02": "yes", "sim/1#q03": "2"}


def test_correctness():
    assert is_correct("B", "B", "multiple_choice") and not is_correct(None, "B", "multiple_choice")
    assert is_correct("90", "90", "number") and not is_correct("45", "90", "number")
    assert not is_correct("no", "yes", "yes_no")

"""The oracle judges the words, not only the slots: flip one factor word in one step of a
draft it approved (left/right, red/blue, clockwise/counterclockwise, up/down,
forward/backward) and it must fail the draft, with the draft's slots and without them (the
text and its time span only, or the text alone).

The approved drafts are the signal annotator's wording of each ground-truth step (the
oracle's own renderer, text + slots + spans) over one scene per factor the sim suite varies,
plus hand-written text-only drafts."""

from __future__ import annotations

import copy
import re

import pytest
from gt_scenes import scenes

from finevla_pipeline.review import oracle

FLIPS = {"left": "right", "right": "left", "red": "blue", "blue": "red",
         "clockwise": "counterclockwise", "counterclockwise": "clockwise", "up": "down",
         "down": "up", "forward": "backward", "backward": "forward"}
_WORD = re.compile(r"\b(" + "|".join(FLIPS) + r")\b", re.IGNORECASE)

# text-only drafts a VLM might write (no slots, no spans), approved by the oracle
TEXT_DRAFTS = {
    "colour_red": ["Move the gripper down toward the red cube.", "Grasp the red cube.",
                   "Lift the red cube up.", "Carry it backward and to the left.",
                   "Lower it down into the green zone and let go."],
    "stack_red_on_blue": ["Grasp the red cube.", "Lift it up.",
                          "Stack it on top of the blue cube."],
    "rotate_ccw": ["Grasp the wooden bar.", "Lift the bar up.",
                   "Turn it counterclockwise by 90 degrees.", "Put it down and release it."],
    "arm_left": ["The left arm grasps the red cube.", "The left arm lifts it up.",
                 "The left arm carries it forward and left.",
                 "The left arm places it into the left zone."],
    "approach_left": ["The arm approaches the block from its left side.",
                      "It closes the gripper on the block.", "It lifts the block up."],
}


def rendered_draft(truth: oracle.Truth) -> tuple[dict[str, str], dict[str, dict]]:
    steps, slots = {}, {}
    for i, g in enumerate(truth.steps):
        steps[f"Step{i + 1}"] = oracle.render_gt_step(g, truth)
        slots[f"Step{i + 1}"] = oracle.render_gt_slots(g, truth, i + 1)
    return steps, slots


def _truths() -> dict[str, oracle.Truth]:
    out = {}
    for name, r in scenes().items():
        t = oracle.truth_from_row(r)
        assert t is not None
        out[name] = t
    return out


def mutations(steps: dict[str, str]):
    """Every single-word factor flip: (step key, word, mutated steps)."""
    for key, text in steps.items():
        for m in _WORD.finditer(text):
            w = m.group(1)
            new = FLIPS[w.lower()]
            new = new.capitalize() if w[0].isupper() else new
            out = dict(steps)
            out[key] = text[:m.start()] + new + text[m.end():]
            yield key, w, out


def _catch_rate(cases) -> tuple[int, int, list[str]]:
    caught, total, missed = 0, 0, []
    for name, truth, steps, slots in cases:
        j, corr = oracle.review_draft(steps, slots, truth)
        assert corr is None, (name, [f.message for f in j.findings])  # approved as written
        for key, w, mutated in mutations(steps):
            total += 1
            if oracle.judge(mutated, copy.deepcopy(slots), truth).failed:
                caught += 1
            else:
                missed.append(f"{name} {key} {w}: {mutated[key]}")
    return caught, total, missed


def _cases(with_slots: bool):
    for name, t in _truths().items():
        steps, slots = rendered_draft(t)
        if not with_slots:  # the text and its time span only, no factor slots
            slots = {k: {"_span_s": v["_span_s"]} for k, v in slots.items()}
        yield name, t, steps, slots
    if not with_slots:
        truths = _truths()
        for name, texts in TEXT_DRAFTS.items():
            yield f"{name}/text", truths[name], {f"Step{i + 1}": s for i, s in
                                                 enumerate(texts)}, None


@pytest.mark.parametrize("with_slots", [True, False], ids=["with-slots", "text-only"])
def test_single_word_factor_flips_are_caught(with_slots: bool) -> None:
    caught, total, missed = _catch_rate(_cases(with_slots))
    assert total >= 150, total  # the scenes give enough flips to measure 99 %
    rate = caught / total
    print(f"mutation catch rate ({'with' if with_slots else 'without'} slots): "
          f"{caught}/{total} = {rate:.3f}")
    assert rate >= 0.99, missed


def test_text_that_contradicts_its_own_slots_fails() -> None:
    t = _truths()["colour_red"]
    steps, slots = rendered_draft(t)
    # the slots say the transport goes backward and left, the text now says forward: both
    # the slots-vs-text and the text-vs-GT checks fail it, on motion direction only
    key = next(k for k, s in steps.items() if "backward" in s)
    steps[key] = steps[key].replace("backward", "forward")
    j = oracle.judge(steps, slots, t)
    assert j.failed == ["motion_direction"], [f.message for f in j.findings]
    assert any("its slots say" in f.message for f in j.findings)
    # a wrong colour in the text while the slots name the red cube: object identity
    steps, slots = rendered_draft(t)
    steps["Step3"] = steps["Step3"].replace("red cube", "blue cube")
    j = oracle.judge(steps, slots, t)
    assert j.failed == ["object_identity"], [f.message for f in j.findings]


def test_minor_axis_contradiction_fails_and_omission_passes() -> None:
    t = _truths()["colour_red"]
    steps, slots = rendered_draft(t)
    key = next(k for k, s in steps.items() if "backward" in s and "up" in s)
    # leaving the minor axis out is fine
    steps[key] = steps[key].replace("up and ", "")
    slots[key]["trajectory_orientation"]["translation_direction"].remove("up")
    assert oracle.review_draft(steps, slots, t)[1] is None
    # contradicting it is not, with or without slots
    steps[key] = steps[key].replace("backward and left", "backward and left and down")
    spans = {k: {"_span_s": v["_span_s"]} for k, v in slots.items()}
    assert oracle.judge(steps, spans, t).failed == ["motion_direction"]
    assert "motion_direction" in oracle.judge(steps, slots, t).failed


def test_recorded_tcp_judges_an_axis_the_gt_words_leave_out() -> None:
    """The GT step words name no lateral motion for the lift; the recorded TCP shows 3 cm to
    the left, so 'up and right' is wrong and 'up and left' is right."""
    import numpy as np

    t = _truths()["colour_red"]
    steps, slots = rendered_draft(t)
    lift = next(k for k, g in enumerate(t.steps) if g.name == "lift")
    g = t.steps[lift]
    tcp = np.zeros((t.steps[-1].end, 7))
    tcp[:, 6] = 1.0  # identity rotation
    for axis, metres in ((2, 0.08), (1, 0.03)):  # the lift: 8 cm up, 3 cm left
        tcp[g.start:g.end, axis] = np.linspace(0, metres, g.end - g.start)
        tcp[g.end:, axis] = metres
    t.tcp = {"main": tcp}
    spans = {k: {"_span_s": v["_span_s"]} for k, v in slots.items()}
    key = f"Step{lift + 1}"
    steps[key] = steps[key].replace("up about", "up and left about")
    assert oracle.review_draft(steps, spans, t)[1] is None
    steps[key] = steps[key].replace("up and left", "up and right")
    j = oracle.judge(steps, spans, t)
    assert j.failed == ["motion_direction"] and any("recorded" in f.message for f in j.findings)

"""Every content rule of SPEC §6 is present in both rendered prompts (single and multi view).

One test per (rule, view): the rendered system + user text must contain every phrase of the
rule (case and line breaks ignored). The multi-view rules (main view decides, wrist views
refine and lose conflicts) are pinned for the multi-view prompt only.
"""

from __future__ import annotations

import pytest

from finevla_pipeline.annotate.prompts import load_prompt

# SPEC §6, rule by rule -> phrases of assets/prompts/ (our own words) that state it
SPEC6_RULES: dict[str, tuple[str, ...]] = {
    "one step per visible physical movement": ("one step for every physical movement you can see",
                                               "do not merge two movements"),
    "new step when the primitive changes": (
        "start a new step whenever the movement primitive changes",),
    "new step when the target changes": ("whenever the target of the movement changes",),
    "new step when the contact state changes": ("whenever contact is made or broken",),
    "dimension 1 action": ("1. action:", "gripper or hand state"),
    "dimension 2 actor": ("2. actor:", "which arm or hand moves"),
    "dimension 3 target object": ("3. target object:",),
    "dimension 4 starting configuration": ("4. starting configuration:",),
    "dimension 5 final configuration": ("5. final configuration:",),
    "dimension 6 contact and approach": ("6. contact and approach:", "direction the hand comes"),
    "dimension 7 path and orientation": ("7. path and orientation:", "rotation with its direction"),
    "dimension 8 effects on other objects": ("8. effects on other objects:",),
    "dimension 9 failure and recovery": ("9. failure and recovery:", "retry"),
    "dimension 10 body motion": ("10. body motion:",),
    "dimensions only when visible": ("whenever it can be seen (skip anything that cannot be seen)",),
    "only visible facts": ("state only what is visible in the frames", "never guess"),
    "egocentric frame": ("in the robot's own frame", "left/right", "forward (away from the robot)",
                         "backward (toward the robot)", "up and down",
                         "never use the camera's or the viewer's left and right"),
    "short literal wording": ("short, literal, concrete wording",),
    "coordination only when both arms act": ("only when both arms move in the step",),
    "coordination: stabilize-and-act": ("one stabilizes while the other acts",),
    "coordination: simultaneous": ("both act simultaneously",),
    "coordination: sequential": ("they act sequentially",),
    "coordination: handoff": ("one hands the object to the other",),
    "output json object": ('{"step1": "...", "step2": "...", ...}', "nothing else",
                           "numbered from 1 without gaps"),
}
MULTI_VIEW_RULES: dict[str, tuple[str, ...]] = {
    "synchronized views, each labelled": ("synchronized cameras",
                                          "labelled with its camera and its time"),
    "main view decides boundaries, order, actor, results": (
        "the main view decides", "where steps start and end", "their order", "which arm acts",
        "what the result of each step is"),
    "wrist views refine only local detail": ("the wrist views only add local detail",
                                             "they never change the steps"),
    "wrist views lose any conflict": (
        "if a wrist view seems to disagree with the main view, follow the main view",),
}


def _text(name: str) -> str:
    values = {"task": "Pick up the cup.", "n_frames": 10, "fps": 4.0, "duration_s": "2.5"}
    if name == "fg_multi_view":
        values.update(n_views=3, views="main; wrist; wrist")
    system, user = load_prompt(name).render(**values)
    return " ".join(f"{system}\n{user}".lower().split())


@pytest.mark.parametrize("view", ["fg_single_view", "fg_multi_view"])
@pytest.mark.parametrize("rule", sorted(SPEC6_RULES))
def test_spec6_rule_in_prompt(rule, view):
    text = _text(view)
    for phrase in SPEC6_RULES[rule]:
        assert " ".join(phrase.split()) in text, (view, rule, phrase)


@pytest.mark.parametrize("rule", sorted(MULTI_VIEW_RULES))
def test_spec6_multi_view_rule(rule):
    text = _text("fg_multi_view")
    for phrase in MULTI_VIEW_RULES[rule]:
        assert phrase in text, (rule, phrase)


def test_single_view_prompt_is_one_camera_and_timestamped():
    text = _text("fg_single_view")
    assert "from one camera" in text and "labelled with its time in seconds" in text
    assert "main view" not in text and "wrist" not in text  # no multi-view rules leak in

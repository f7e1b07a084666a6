"""Schema records and validation errors; prompt files cover SPEC §6 and render strictly."""

from __future__ import annotations

import json

import pytest

from finevla_pipeline.annotate.prompts import VARIANTS, PromptError, load_prompt, prompt_version
from finevla_pipeline.annotate.schema import (
    Draft,
    SchemaError,
    Step,
    count_words,
    load_schema,
    parse_steps,
    validate_draft,
)
from finevla_pipeline.annotate.vlm import JSONExtractError, extract_json


def test_ten_dimensions_with_their_slots():
    s = load_schema()
    assert list(s.dimensions) == [
        "action_sequence", "active_actor", "target_object", "initial_configuration",
        "final_configuration", "contact_approach", "trajectory_orientation",
        "object_interaction", "failure_recovery", "body_motion"]
    assert s.slot("trajectory_orientation", "rotation_direction").values == (
        "clockwise", "counterclockwise")
    assert "handoff" in s.slot("active_actor", "coordination").values


def test_slot_errors_are_precise():
    d = Draft("sim/3", (
        Step("The arm approaches.", {"action_sequence": {"primitive": "approach"}}, 0.0, 1.0),
        Step("It turns.", {"trajectory_orientation": {"rotation_direction": "cw",
                                                      "rotation_angle_deg": 400},
                           "colour": {"x": 1}, "active_actor": {"hand": "left"}}, 0.5, 2.0),
    ))
    with pytest.raises(SchemaError) as e:
        validate_draft(d)
    errs = e.value.errors
    assert "sim/3: Step2.slots.trajectory_orientation.rotation_direction: unknown value 'cw'; " \
           "expected one of clockwise, counterclockwise" in errs
    assert "sim/3: Step2.slots.trajectory_orientation.rotation_angle_deg: 400 > maximum 360" in errs
    assert any(x.startswith("sim/3: Step2.slots.colour: unknown dimension") for x in errs)
    assert any(x.startswith("sim/3: Step2.slots.active_actor.hand: unknown slot") for x in errs)
    assert any("start_s (0.5) before the previous step's end (1.0)" in x for x in errs)


def test_steps_json_round_trip_and_errors():
    d = Draft("x/0", (Step("Reach."), Step("Grasp the red cube.")))
    assert d.steps_json() == {"Step1": "Reach.", "Step2": "Grasp the red cube."}
    assert parse_steps(d.steps_json()) == ["Reach.", "Grasp the red cube."]
    assert parse_steps({"Step2": "b", "Step1": "a"}) == ["a", "b"]  # key order does not matter
    with pytest.raises(SchemaError, match="missing Step2"):
        parse_steps({"Step1": "a", "Step3": "c"})
    with pytest.raises(SchemaError, match="'step_1': unexpected key"):
        parse_steps({"step_1": "a"})
    with pytest.raises(SchemaError, match="Step1: expected a non-empty string"):
        parse_steps({"Step1": ""})
    with pytest.raises(SchemaError, match="expected exactly 3 steps"):
        parse_steps({"Step1": "a", "Step2": "b"}, expected_steps=3)
    with pytest.raises(SchemaError, match="expected a JSON object"):
        parse_steps(["Step1"])
    assert count_words("The left arm's gripper re-grasps it.") == 6


@pytest.mark.parametrize("text", [
    '{"Step1": "a", "Step2": "b"}',
    '<think>I think {"Step1": "wrong"} is</think>{"Step1": "a", "Step2": "b"}',
    'reasoning...</think>\n```json\n{"Step1": "a", "Step2": "b"}\n```',
    'Here it is:\n```\n{"Step1": "a", "Step2": "b",}\n```\nHope it helps.',
    "{'Step1': 'a', 'Step2': 'b'}",
    'Sure. {"Step1": "a", "Step2": "b"} Anything else?',
    '{"Step1": "a", "Step2": "b"}<think>unfinished',
    '{\u201cStep1\u201d: \u201ca\u201d, \u201cStep2\u201d: \u201cb\u201d}',
])
def test_extract_json_survives_fences_thinking_and_prose(text):
    assert extract_json(text) == {"Step1": "a", "Step2": "b"}


def test_extract_json_braces_inside_strings():
    assert extract_json('x {"Step1": "turn {a} by 90}"} y') == {"Step1": "turn {a} by 90}"}
    with pytest.raises(JSONExtractError, match="no JSON object"):
        extract_json("Step1: the arm moves")


def test_prompt_files_cover_spec_6():
    single = " ".join(load_prompt("fg_single_view").render(
        task="Pick up the cup.", n_frames=10, fps=4.0, duration_s="2.5"))
    multi = " ".join(load_prompt("fg_multi_view").render(
        task="t", n_frames=10, fps=4.0, duration_s="2.5", n_views=3, views="MAIN; WRIST"))
    for text in (single, multi):
        low = text.lower()
        for phrase in ("one step for every physical movement", "primitive changes",
                       "contact is made or", "only what is visible", "robot's own frame",
                       "forward", "backward", "short, literal", "stabilizes while the other",
                       "simultaneously", "sequentially", "hands the object",
                       '{"step1": "...", "step2": "...", ...}'):
            assert phrase in " ".join(low.split()), (phrase, text[:80])
        for dim in ("actor", "target object", "starting configuration", "final configuration",
                    "contact and approach", "path and orientation", "effects on other objects",
                    "failure and recovery", "body motion"):
            assert dim in low
    assert "MAIN view decides" in multi
    assert "wrist views only add local detail" in " ".join(multi.lower().split())


def test_prompt_placeholders_are_strict_and_versions_tagged():
    with pytest.raises(PromptError, match=r"fg_single_view.md: placeholder \$n_frames"):
        load_prompt("fg_single_view").render(task="x")
    for name in VARIANTS:
        assert load_prompt(name).tag.startswith(f"{name}@v1+")
    assert prompt_version("fg_single_view", "hybrid_skeleton").count("@v1+") == 2
    with pytest.raises(PromptError, match="prompt file not found"):
        load_prompt("nope")


def test_caption_prompts_ask_for_one_step():
    for name, hint in (("caption_easy", "15 words"), ("caption_hard", "approaches the object")):
        _, user = load_prompt(name).render(task="Pick up the cup.")
        assert hint in " ".join(user.split()) and '{"Step1":' in user
    json.dumps(load_prompt("repair").render(previous="x", error="y", count_rule=""))

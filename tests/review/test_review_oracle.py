# ruff: noqa: C408  (the GT fact tables read best as keyword dicts)
"""The sim oracle reviewer: closed-form drafts judged against structured ground truth
(``steps`` facts in the ten dimensions), approved or corrected on exactly the dimension that
is wrong, keeping the wording of the right steps; store integration; non-sim refusal."""

from __future__ import annotations

import copy
import json
import re

import polars as pl
import pytest

from finevla_pipeline.review import oracle
from finevla_pipeline.review import pipeline as review_pipeline
from finevla_pipeline.review.importer import import_drafts

FPS = 10


def _facts(name, arm="main", *, dirs="stationary", extent=0.0, yaw=0.0, grip="open",
           approach="n/a", contact="none", relation="on the table", held=False,
           failure="none", attempt=1, colour="red", category="cube"):
    rot = "none" if abs(yaw) < 10 else ("counter-clockwise" if yaw > 0 else "clockwise")
    return {
        "action_sequence": {"primitive": name, "gripper_state": grip},
        "active_actor": {"arm": {"left": "left arm", "right": "right arm"}.get(arm,
                                                                                "single arm")},
        "target_object": {"category": category, "colour": colour, "shape": category},
        "contact_approach": {"approach_direction": approach, "contact_region": contact},
        "trajectory_orientation": {"translation_direction": dirs, "extent_m": extent,
                                   "rotation_direction": rot, "rotation_angle_deg": yaw},
        "failure_recovery": {"failure_type": failure, "retry": failure != "none" or attempt > 1,
                             "attempt_count": attempt},
        "final_configuration": {"relation": relation,
                                "attachment": "held in the gripper" if held else "free"},
    }


SIDE = "side faces, near the top"
# (name, start, end, facts kwargs): a pick-and-place of the red cube into the green zone
PICK_PLACE = [
    ("approach", 0, 10, dict(dirs="down and forward and right", extent=0.15, yaw=50.0,
                             approach="from above")),
    ("descend", 10, 15, dict(dirs="down", extent=0.05, approach="from above")),
    ("grasp", 15, 20, dict(grip="closing", contact=SIDE, held=True, approach="from above")),
    ("lift", 20, 25, dict(dirs="up", extent=0.08, grip="closed", contact=SIDE, held=True,
                          relation="lifted in the air")),
    ("transport", 25, 35, dict(dirs="up and backward (toward the robot) and left", extent=0.22,
                               grip="closed", contact=SIDE, held=True,
                               relation="lifted in the air")),
    ("lower", 35, 43, dict(dirs="down", extent=0.09, grip="closed", contact=SIDE, held=True,
                           relation="inside the green zone")),
    ("release", 43, 49, dict(grip="opening", relation="inside the green zone")),
    ("retreat", 49, 54, dict(dirs="up", extent=0.08, relation="inside the green zone")),
]


def gt_row(spec=PICK_PLACE, arm="main", episode_index=0, objects=("red_cube", "blue_cube"),
           zones=("zone",)):
    steps = [{"name": n, "arm": arm, "start": a, "end": b, "facts": _facts(n, arm, **kw)}
             for n, a, b, kw in spec]
    return {"episode_index": episode_index, "fps": FPS, "steps": json.dumps(steps),
            "objects": list(objects), "scene": json.dumps({"zones": {z: [0, 0] for z in zones}}),
            "fg_instruction": "Pick up the red cube and place it in the green zone."}


def truth(**kw) -> oracle.Truth:
    t = oracle.truth_from_row(gt_row(**kw))
    assert t is not None
    return t


def _slot(prim, span, *, grip=None, dirs=None, ext=None, rot=None, deg=None, actor="arm",
          approach=None, **extra):
    s = {"_span_s": list(span), "action_sequence": {"primitive": prim},
         "active_actor": {"actor": actor}}
    if grip:
        s["action_sequence"]["gripper_state"] = grip
    traj = {}
    if dirs:
        traj.update(translation_direction=dirs, extent_m=ext)
    if rot:
        traj.update(rotation_direction=rot, rotation_axis="vertical", rotation_angle_deg=deg)
    if traj:
        s["trajectory_orientation"] = traj
    if approach:
        s["contact_approach"] = {"approach_direction": approach}
    s.update(extra)
    return s


# a rich signal draft of PICK_PLACE, right on every dimension (wording of the signal annotator)
GOOD_STEPS = {
    "Step1": "The arm moves right and forward and down about 10 cm toward the red cube, "
             "rotating counterclockwise about the vertical axis by about 39 degrees.",
    "Step2": "The arm moves down about 5 cm toward the red cube, coming in moving down for the "
             "final approach.",
    "Step3": "The arm closes its gripper on the red cube.",
    "Step4": "The arm lifts the red cube up about 8 cm.",
    "Step5": "The arm moves the red cube backward and left about 22 cm.",
    "Step6": "The arm lowers and places the red cube down about 9 cm into the green zone.",
    "Step7": "The arm opens its gripper and lets go of the red cube.",
    "Step8": "The arm moves up about 8 cm away from the red cube.",
}
GOOD_SLOTS = {
    "Step1": _slot("approach", (0.1, 0.9), grip="open", dirs=["right", "forward", "down"],
                   ext=0.1, rot="counterclockwise", deg=39.0),
    "Step2": _slot("approach", (1.0, 1.4), grip="open", dirs=["down"], ext=0.05,
                   approach="down"),
    "Step3": _slot("grasp", (1.5, 1.6), grip="closing"),
    "Step4": _slot("lift", (2.1, 2.4), grip="closed", dirs=["up"], ext=0.08),
    "Step5": _slot("move", (2.5, 3.4), grip="closed", dirs=["backward", "left"], ext=0.22),
    "Step6": _slot("place", (3.6, 4.2), grip="closed", dirs=["down"], ext=0.09),
    "Step7": _slot("release", (4.3, 4.7), grip="opening"),
    "Step8": _slot("retreat", (4.9, 5.3), grip="open", dirs=["up"], ext=0.08),
}


def good():
    return copy.deepcopy(GOOD_STEPS), copy.deepcopy(GOOD_SLOTS)


def _failed_only(j, dim):
    assert j.failed == [dim], (j.failed, [f.message for f in j.findings])


def _kept_except(c, steps, changed: set[str]):
    final = c.steps
    assert len(final) == len(steps)
    for i, key in enumerate(steps):
        if key in changed:
            assert final[i] != steps[key]
        else:
            assert final[i] == steps[key], key


def test_correct_rich_draft_is_approved_as_written() -> None:
    steps, slots = good()
    j, c = oracle.review_draft(steps, slots, truth())
    assert c is None, [f.message for f in j.findings]
    assert set(j.verdicts.values()) <= {"pass", "na"}
    for dim in ("temporal_order", "object_identity", "contact_region", "motion_direction",
                "state_transition", "hallucinated_events"):
        assert j.verdicts[dim] == "pass", dim


def test_yaw_alignment_during_approach_is_not_a_rotation_claim() -> None:
    steps, slots = good()
    # a 20-degree clockwise yaw while descending, where the GT names no rotation
    slots["Step2"]["trajectory_orientation"].update(
        rotation_direction="clockwise", rotation_axis="vertical", rotation_angle_deg=20.0)
    steps["Step2"] += " rotating clockwise about the vertical axis by about 20 degrees"
    j, c = oracle.review_draft(steps, slots, truth())
    assert c is None and j.verdicts["motion_direction"] == "pass"
    # rotations about other axes are not judged against the GT's yaw
    slots["Step2"]["trajectory_orientation"].update(rotation_axis="lateral",
                                                    rotation_angle_deg=110.0)
    assert oracle.review_draft(steps, slots, truth())[1] is None
    # minor axes left out, and the draft's own step boundaries, are fine
    slots["Step1"]["trajectory_orientation"]["translation_direction"] = ["forward"]
    assert oracle.review_draft(steps, slots, truth())[1] is None


def test_wrong_colour_is_corrected_on_object_identity_only() -> None:
    steps, slots = good()
    steps["Step3"] = "The arm closes its gripper on the blue cube."
    j, c = oracle.review_draft(steps, slots, truth())
    _failed_only(j, "object_identity")
    _kept_except(c, steps, {"Step3"})
    assert "red cube" in c.steps[2] and "side faces near the top" in c.steps[2]
    assert any("Step3" in n and "blue cube" in n for n in c.notes)
    # a colour that exists nowhere in the scene fails too
    steps["Step3"] = "The arm closes its gripper on the purple cube."
    _failed_only(oracle.judge(steps, slots, truth()), "object_identity")


def test_wrong_arm_is_corrected_on_actor_identity_only() -> None:
    spec = [(n, a, b, {**kw, "relation": kw.get("relation", "").replace("green", "left")})
            for n, a, b, kw in PICK_PLACE]
    t = truth(spec=spec, arm="left", objects=("cube",), zones=("left_zone", "right_zone"))
    steps, slots = good()
    for k in steps:
        steps[k] = steps[k].replace("The arm", "The left arm").replace("green zone",
                                                                        "left zone")
        slots[k]["active_actor"]["actor"] = "left_arm"
    assert oracle.review_draft(steps, slots, t)[1] is None
    steps["Step4"] = steps["Step4"].replace("The left arm", "The right arm")
    slots["Step4"]["active_actor"]["actor"] = "right_arm"
    j, c = oracle.review_draft(steps, slots, t)
    _failed_only(j, "actor_identity")
    _kept_except(c, steps, {"Step4"})
    assert c.steps[3].startswith("The left arm lifts the red cube up about 8 cm")


def test_wrong_rotation_direction_is_corrected_on_motion_direction_only() -> None:
    steps, slots = good()
    steps["Step1"] = steps["Step1"].replace("counterclockwise", "clockwise")
    slots["Step1"]["trajectory_orientation"]["rotation_direction"] = "clockwise"
    j, c = oracle.review_draft(steps, slots, truth())
    _failed_only(j, "motion_direction")
    _kept_except(c, steps, {"Step1"})
    assert "counterclockwise about the vertical axis by about 50 degrees" in c.steps[0]


def test_wrong_translation_direction_fails_on_the_dominant_axis() -> None:
    steps, slots = good()
    slots["Step5"]["trajectory_orientation"]["translation_direction"] = ["forward", "left"]
    steps["Step5"] = steps["Step5"].replace("backward", "forward")
    j, c = oracle.review_draft(steps, slots, truth())
    _failed_only(j, "motion_direction")
    _kept_except(c, steps, {"Step5"})


def test_hallucinated_step_is_dropped_on_hallucinated_events_only() -> None:
    steps, slots = good()
    texts = list(steps.values())
    sl = list(slots.values())
    texts.insert(5, "The arm rotates the red cube clockwise about the vertical axis by about "
                    "80 degrees.")
    sl.insert(5, _slot("rotate", (3.45, 3.5), grip="closed", rot="clockwise", deg=80.0))
    steps = {f"Step{i + 1}": t for i, t in enumerate(texts)}
    slots = {f"Step{i + 1}": s for i, s in enumerate(sl)}
    j, c = oracle.review_draft(steps, slots, truth())
    _failed_only(j, "hallucinated_events")
    assert c.steps == list(GOOD_STEPS.values())
    assert any(n.startswith("dropped Step6") for n in c.notes)


def test_missed_grasp_read_as_release_fails_state_transition() -> None:
    spec = PICK_PLACE[:3] + [
        ("retry", 20, 28, dict(dirs="up", extent=0.08, grip="opening", failure="missed grasp")),
        ("descend", 28, 33, dict(dirs="down", extent=0.08, approach="from above", attempt=2)),
        ("grasp", 33, 38, dict(grip="closing", contact=SIDE, held=True, attempt=2)),
    ]
    t = truth(spec=spec)
    steps = {"Step1": "The arm moves down about 15 cm toward the red cube.",
             "Step2": "The arm closes its gripper on the red cube.",
             "Step3": "The arm opens its gripper again; the grasp of the red cube did not hold.",
             "Step4": "The arm moves up about 8 cm.",
             "Step5": "The arm moves down about 8 cm toward the red cube.",
             "Step6": "The arm closes its gripper on the red cube again (attempt 2)."}
    slots = {"Step1": _slot("approach", (0.0, 1.4), dirs=["down"], ext=0.15),
             "Step2": _slot("grasp", (1.5, 1.6), grip="closing"),
             "Step3": _slot("release", (2.0, 2.2), grip="opening",
                            failure_recovery={"retry": True, "failure_type": "missed_grasp"}),
             "Step4": _slot("retreat", (2.3, 2.7), grip="open", dirs=["up"], ext=0.08),
             "Step5": _slot("approach", (2.8, 3.2), grip="open", dirs=["down"], ext=0.08),
             "Step6": _slot("grasp", (3.3, 3.4), grip="closing",
                            failure_recovery={"retry": True, "attempt": 2})}
    assert oracle.review_draft(steps, slots, t)[1] is None
    steps["Step3"] = "The arm opens its gripper and lets go of the red cube."
    slots["Step3"].pop("failure_recovery")
    j, c = oracle.review_draft(steps, slots, t)
    _failed_only(j, "state_transition")
    _kept_except(c, steps, {"Step3"})
    assert "did not hold" in c.steps[2]
    steps["Step6"] = steps["Step6"].replace("attempt 2", "attempt 3")
    slots["Step6"]["failure_recovery"]["attempt"] = 3
    assert "state_transition" in oracle.judge(steps, slots, t).failed


def test_text_drafts_without_spans_are_aligned_by_order() -> None:
    t = truth()
    ok = {"Step1": "Move the gripper above the red cube.", "Step2": "Grasp the red cube.",
          "Step3": "Lift it.", "Step4": "Place it in the green zone."}
    j, c = oracle.review_draft(ok, None, t)
    assert c is None, [f.message for f in j.findings]
    j = oracle.judge({"Step1": "Lift the red cube.", "Step2": "Then grasp it from above.",
                      "Step3": "Place it in the green zone."}, None, t)
    assert "temporal_order" in j.failed
    j = oracle.judge({"Step1": "Grasp the red cube.", "Step2": "Place it in the left zone."},
                     None, truth(zones=("left_zone", "right_zone")))
    assert j.failed == ["state_transition"]  # GT: inside the green zone


def test_oracle_in_the_store_approves_or_corrects_and_refuses_real_sources(env) -> None:
    sim_dir = env.root.raw_dataset_dir("sim")
    # the conftest drafts' spans are [0.6 k, 0.6 k + 0.6] s
    spec = [("approach", 0, 6, dict(dirs="down", extent=0.1, approach="from above")),
            ("grasp", 6, 12, dict(grip="closing", contact=SIDE, held=True)),
            ("lift", 12, 14, dict(dirs="up", extent=0.05, grip="closed", held=True,
                                  relation="lifted in the air")),
            ("transport", 14, 17, dict(dirs="backward (toward the robot)", extent=0.1,
                                       grip="closed", held=True, relation="lifted in the air")),
            ("lower", 17, 19, dict(dirs="down", extent=0.05, grip="closed", held=True,
                                   relation="inside the green zone")),
            ("release", 19, 20, dict(grip="opening", relation="inside the green zone"))]
    rows = [gt_row(spec=spec, episode_index=i) for i in range(4)]
    pl.DataFrame(rows).write_parquet(sim_dir / oracle.GROUND_TRUTH_FILE)
    store = env.store()
    report = review_pipeline.import_source(store, env.cfg, env.cfg.source("sim"))
    assert report["inserted"] == 3
    assert report["oracle"]["approved"] == 1 and report["oracle"]["corrected"] == 2
    items = {it.episode_id: it for it in store.queue(source="sim", status=None)}
    assert items["sim/0"].decision == "approved" and items["sim/0"].reviewer == oracle.ORACLE
    wrong = items["sim/1"]  # drafted the blue cube
    assert wrong.decision == "corrected" and wrong.reviewer == oracle.ORACLE
    v = wrong.verdicts
    assert v["object_identity"] == "fail" and v["hallucinated_events"] == "pass"
    assert wrong.final_steps["Step2"] == "Place it in the green zone."  # kept
    assert "red cube" in wrong.final_steps["Step1"] and "object_identity" in wrong.note
    short = items["sim/2"]  # "Reach the red cube." "Lift it.": the grasp and release missing
    assert short.verdicts["state_transition"] == "fail"
    fs = list(short.final_steps.values())
    assert fs[0] == "Reach the red cube." and "Lift it." in fs
    # the signal annotator's wording ("on" / "around" the object)
    assert any(re.search(r"closes its gripper (?:on|around) the red cube", s) for s in fs)
    assert any("lets go of the red cube" in s for s in fs)
    # the real source is never touched, and the oracle refuses it outright
    import_drafts(store, env.root, "g1")
    with pytest.raises(oracle.OracleError, match="simulated"):
        oracle.review_source(store, "g1", "lerobot", env.dataset_dir)
    assert review_pipeline.import_source(store, env.cfg, env.cfg.source("g1")).get("oracle") is None
    assert {it.status for it in store.queue(source="g1", status=None)} == {"pending"}
    assert all(it.reviewer != oracle.ORACLE for it in store.queue(source="g1", status=None))


def test_episodes_without_structured_facts_are_left_pending(env) -> None:
    sim_dir = env.root.raw_dataset_dir("sim")
    bare = json.dumps([{"name": "grasp", "arm": "main", "start": 0, "end": 8, "facts": {}}])
    pl.DataFrame({"episode_index": [0, 1, 2, 3], "steps": [bare] * 4}).write_parquet(
        sim_dir / oracle.GROUND_TRUTH_FILE)
    store = env.store()
    report = review_pipeline.import_source(store, env.cfg, env.cfg.source("sim"))
    assert report["oracle"]["no_truth"] == 3 and report["oracle"]["approved"] == 0
    assert {it.status for it in store.queue(source="sim", status=None)} == {"pending"}


def _tilt_truth(axis="forward", direction="clockwise") -> oracle.Truth:
    """PICK_PLACE whose lift is the Pose task's tilt: the GT (generator >= 4) records the
    measured horizontal axis and the direction about it."""
    row = gt_row()
    steps = json.loads(row["steps"])
    steps[3]["name"] = "tilt"
    steps[3]["facts"]["trajectory_orientation"].update(
        rotation_axis=axis, rotation_direction=direction, rotation_angle_deg=80.0)
    row["steps"] = json.dumps(steps)
    t = oracle.truth_from_row(row)
    assert t is not None
    return t


def test_tilt_about_a_horizontal_axis_is_judged_against_the_recorded_axis() -> None:
    steps, slots = good()
    slots["Step4"]["action_sequence"]["primitive"] = "rotate"
    slots["Step4"]["trajectory_orientation"] = {
        "translation_direction": ["up"], "extent_m": 0.08, "rotation_axis": "forward",
        "rotation_direction": "clockwise", "rotation_angle_deg": 80.0}
    steps["Step4"] = ("The arm turns the red cube clockwise about the forward axis by about "
                      "80 degrees, moving up about 8 cm.")
    j, c = oracle.review_draft(steps, slots, _tilt_truth())
    assert c is None and j.verdicts["motion_direction"] == "pass", [f.message for f in j.findings]
    # the other direction about the same axis, or another horizontal axis, is wrong
    wrong_dir = oracle.judge(steps, slots, _tilt_truth(direction="counter-clockwise"))
    assert "motion_direction" in wrong_dir.failed
    assert "motion_direction" in oracle.judge(steps, slots, _tilt_truth(axis="lateral")).failed

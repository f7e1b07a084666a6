"""The one typed reader of the sim ground truth (``finevla_policy.sim.recording``): typed
records, missing columns left empty, bad input named by file, episode and column."""

from __future__ import annotations

import json

import polars as pl
import pytest
from gt_scenes import scenes

from finevla_policy.sim.recording import GROUND_TRUTH_FILE, load_ground_truth
from finevla_policy.vocab import OPPOSITE, direction_words, displacement_words, norm_rotation


def test_typed_records_and_defaults(tmp_path) -> None:
    rows = [{**scenes()["arm_left"], "detected": json.dumps({"lifted_object": "cube"})},
            {"episode_index": 7, "steps": None}]  # an older, hand-made row
    pl.DataFrame(rows).write_parquet(tmp_path / GROUND_TRUTH_FILE)
    t = load_ground_truth(tmp_path)
    rec = t[0]
    assert rec.episode_id == "sim/0" and rec.variant == "left" and rec.target == "cube"
    assert rec.lifted_object == "cube" and rec.zones == ("left_zone", "right_zone")
    assert rec.steps[0].name == "approach" and rec.steps[0].arm == "left"
    assert rec.steps[-1].facts["final_configuration"]["relation"] == "inside the left zone"
    bare = t[7]
    assert bare.steps == () and bare.variant is None and bare.labels == {} and bare.fps == 10.0


def test_bad_input_is_named(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="no ground-truth table"):
        load_ground_truth(tmp_path)
    pl.DataFrame({"episode_index": [3], "labels": ["{not json"]}).write_parquet(
        tmp_path / GROUND_TRUTH_FILE)
    with pytest.raises(ValueError, match=r"episode 3: column 'labels' is not JSON"):
        load_ground_truth(tmp_path)
    pl.DataFrame({"episode": [3]}).write_parquet(tmp_path / GROUND_TRUTH_FILE)
    with pytest.raises(ValueError, match="needs an episode_index column"):
        load_ground_truth(tmp_path)


def test_one_direction_vocabulary() -> None:
    assert direction_words("up and backward (toward the robot) and left") == (
        "up", "backward", "left")
    assert displacement_words([0.05, -0.02, -0.1]) == ("down", "forward", "right")
    assert all(OPPOSITE[OPPOSITE[w]] == w for w in OPPOSITE)
    assert norm_rotation("counter-clockwise") == "counterclockwise"
    assert norm_rotation("none") is None and norm_rotation("tilt about x") == "other"

"""``finevla sources inspect``: format detection, exact topic tables, and suggested source
blocks that load as a valid config (field maps for named and unnamed dimensions)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from finevla_pipeline.config import load_config, load_preset
from finevla_pipeline.sources.h5_layouts import write_aloha, write_libero
from finevla_pipeline.sources.inspect import inspect_path, main, render
from finevla_pipeline.sources.robot_bags import BagSpec, write_bag
from finevla_pipeline.sources.suggest import suggest_from_names

REAL = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "real"

# Reachy2 as LeRobot's reachy2 robot names its features: a 3-dof neck (head), two 7-joint
# arms with a gripper each, a mobile base commanded in velocity
REACHY2 = (["neck_yaw.pos", "neck_pitch.pos", "neck_roll.pos"]
           + [f"{s}_{j}.pos" for s in ("r", "l") for j in
              ("shoulder_pitch", "shoulder_roll", "elbow_yaw", "elbow_pitch", "wrist_roll",
               "wrist_pitch", "wrist_yaw", "gripper")]
           + ["mobile_base.vx", "mobile_base.vy", "mobile_base.vtheta"])


def _loads(tmp_path: Path, block: dict):
    """The suggested block, pasted into a config file, loads and validates."""
    cfg = tmp_path / "finevla.yaml"
    cfg.write_text(yaml.safe_dump({"data_root": str(tmp_path / "data"), "sources": [block]}))
    return load_config(cfg)


def test_real_bag_report_has_exact_counts_and_types(capsys):
    bag = REAL / "ros2_mcap" / "talker"
    if not bag.is_dir():
        pytest.skip(f"real ROS 2 bags not found at {bag.parent}")
    assert main(["inspect", str(bag), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["format"] == "mcap"
    rows = {r[0]: r[1:4] for r in rep["rows"]}
    assert rows == {"/topic": ["std_msgs/msg/String", "cdr", "10"],
                    "/rosout": ["rcl_interfaces/msg/Log", "cdr", "10"],
                    "/parameter_events": ["rcl_interfaces/msg/ParameterEvent", "cdr", "0"]}
    assert "messages: 20, all decoded: 20" in rep["summary"]


def test_robot_bag_suggestion_is_a_working_source_block(tmp_path):
    bag = write_bag(tmp_path / "bags" / "ep0", BagSpec(seconds=1.0))
    rep = inspect_path(tmp_path / "bags")
    mc = rep.block["mcap"]
    assert mc["cameras"] == {"camera": "/camera/image_raw/compressed"}
    assert mc["task_topic"] == "/task" and mc["fps"] == 30
    assert {"topic": "/joint_command", "width": 8} in mc["action"]
    assert bag.name in rep.summary[0]
    cfg = _loads(tmp_path, rep.block)
    kinds = [s.kind for s in cfg.field_map(cfg.sources[0]).slices]
    assert sorted(kinds) == ["eef", "gripper", "joint"]
    assert "suggested source block" in render(rep)


def test_hdf5_suggestions_name_the_matching_presets(tmp_path):
    rep = inspect_path(write_libero(tmp_path / "libero" / "demo.hdf5", n_demos=1, length=5))
    assert rep.block["preset"] == "libero_panda" and rep.block["hdf5"]["layout"] == "robomimic"
    assert "task" not in rep.block["hdf5"]  # LIBERO records its instruction
    _loads(tmp_path, rep.block)
    write_aloha(tmp_path / "aloha", n_episodes=1, length=5, compress=True)
    rep = inspect_path(tmp_path / "aloha")
    assert rep.block["preset"] == "aloha_14" and rep.block["hdf5"]["cameras"] == {
        "top": "observations/images/top"}
    assert any(r[0] == "compress_len" for r in rep.rows)
    _loads(tmp_path, rep.block)


def test_lerobot_names_give_the_g1_layout(tmp_path):
    g1 = REAL / "g1_pick_bottle_v21"
    if not (g1 / "meta" / "info.json").is_file():
        pytest.skip(f"real G1 data not found at {g1}")
    rep = inspect_path(g1)
    got = [(s["arm"], s["kind"], s["state"]["start"], s["state"]["stop"])
           for s in rep.block["field_map"]["slices"]]
    want = [(s.arm, s.kind, s.state.start, s.state.stop) for s in load_preset("g1_inspire_26").slices]
    assert got == want
    assert rep.block["main_camera"] == "observation.images.cam_high"
    _loads(tmp_path, rep.block)


def test_null_names_get_a_placeholder_and_a_pointer_to_the_docs(tmp_path):
    from finevla_pipeline.sources.synthetic import SyntheticSpec, write_dataset

    ds = write_dataset(tmp_path / "syn", SyntheticSpec(n_episodes=1, length=10))
    rep = inspect_path(ds)
    assert rep.block["field_map"]["slices"][0]["state"] == {"start": 0, "stop": 14,
                                                            "tag": "abs_joint"}
    assert any("names are null" in n and "canonicalization.md" in n for n in rep.notes)
    _loads(tmp_path, rep.block)


def test_reachy2_names_map_head_arms_grippers_and_base():
    fm, _notes = suggest_from_names(REACHY2, REACHY2, len(REACHY2), len(REACHY2))
    got = [(s["name"], s["arm"], s["kind"], s["state"]["start"], s["state"]["stop"])
           for s in fm["slices"]]
    assert got == [("head_joints", "head", "joint", 0, 3),
                   ("right_arm", "right", "joint", 3, 10),
                   ("right_gripper", "right", "gripper", 10, 11),
                   ("left_arm", "left", "joint", 11, 18),
                   ("left_gripper", "left", "gripper", 18, 19),
                   ("base_joints", "base", "joint", 19, 22)]
    assert all(s["action"]["start"] == s["state"]["start"] for s in fm["slices"])


def test_the_finevla_command_inspects_from_the_shell(tmp_path):
    write_aloha(tmp_path / "aloha", n_episodes=1, length=5)
    finevla = str(Path(sys.executable).with_name("finevla"))
    out = subprocess.run([finevla, "sources", "inspect", str(tmp_path / "aloha")],
                         capture_output=True, text=True, timeout=300, check=False)
    assert out.returncode == 0, out.stderr
    assert "format: hdf5" in out.stdout and "preset: aloha_14" in out.stdout
    bad = subprocess.run([finevla, "sources", "inspect", str(tmp_path / "nothing")],
                         capture_output=True, text=True, timeout=300, check=False)
    assert bad.returncode == 1 and "nothing: not found" in bad.stderr

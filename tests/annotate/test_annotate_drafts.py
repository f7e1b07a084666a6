"""The drafts table, its metadata, the asset, the CLI, and the real G1 data (joint-only)."""

from __future__ import annotations

import json
import re

import numpy as np
import polars as pl
import pytest
import yaml
from annotate_synth import PICK_PLACE, PICK_PLACE_PRIMS, Seg, episode, to_frames

from finevla_pipeline.annotate.drafts import SCHEMA, DraftContext, draft_all, jobs_from_tables
from finevla_pipeline.annotate.kinematic import annotate_signals, signals_from_frames
from finevla_pipeline.annotate.render import skeleton_draft
from finevla_pipeline.annotate.schema import validate_draft
from finevla_pipeline.config import load_config, load_preset
from finevla_pipeline.storage import DataRoot, write_parquet

DIRECTIONS = re.compile(r"\b(forward|backward|up|down|clockwise|counterclockwise|above|"
                        r"below|toward the (?:left|right))\b", re.IGNORECASE)
FIELD_MAP = {"slices": [
    {"name": "main_eef", "arm": "main", "kind": "eef",
     "state": {"start": 0, "stop": 7, "tag": "abs_quat"},
     "action": {"start": 0, "stop": 7, "tag": "abs_quat"}},
    {"name": "main_gripper", "arm": "main", "kind": "gripper",
     "state": {"start": 7, "stop": 8, "tag": "abs_joint"},
     "action": {"start": 7, "stop": 8, "tag": "abs_joint"}}]}


def _variants():
    rot = [Seg("move", (0, 0, -0.1)), Seg("close"), Seg("move", (0, 0, 0.1)),
           Seg("move", yaw_deg=90, seconds=1.5), Seg("move", (0, 0, -0.1)), Seg("open")]
    return [PICK_PLACE, rot, PICK_PLACE, [Seg("move", (0, 0, 0), seconds=1.0)]]


@pytest.fixture
def sim_root(tmp_path):
    """A data root with canonical frames and representatives of 4 synthetic episodes."""
    frames = pl.concat([to_frames(episode({"main": segs}, eid=f"sim/{i}"), i, source="sim")
                        for i, segs in enumerate(_variants())])
    reps = pl.DataFrame({"episode_id": [f"sim/{i}" for i in range(4)] + ["sim/9"],
                         "task": ["Put the cube in the green zone."] * 5,
                         "cluster": [0, 1, 0, 2, 3], "rank": [0, 0, 1, 0, 0],
                         "is_representative": [True, True, False, True, True],
                         "cluster_size": [2, 1, 2, 1, 1]})
    root = DataRoot(tmp_path / "data")
    write_parquet(frames, root.canonical_frames("sim"))
    write_parquet(reps, root.reps("sim"))
    cfg = {"data_root": str(root.root), "sources": [
        {"name": "sim", "format": "maniskill", "field_map": FIELD_MAP}]}
    path = tmp_path / "finevla.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path, root


def test_drafts_table_rows_for_every_representative(sim_root):
    from finevla_pipeline.annotate.pipeline import build_drafts

    cfg_path, _ = sim_root
    cfg = load_config(cfg_path)
    df, summary = build_drafts(cfg, cfg.source("sim"))
    assert dict(df.schema) == SCHEMA
    assert df["episode_id"].to_list() == ["sim/0", "sim/1", "sim/3", "sim/9"]  # sim/2 not a rep
    st = dict(zip(df["episode_id"], df["status"], strict=True))
    assert st == {"sim/0": "ok", "sim/1": "ok", "sim/3": "failed", "sim/9": "failed"}
    reasons = dict(zip(df["episode_id"], df["reason"], strict=True))
    assert reasons["sim/3"] == "no movement found in the signals"
    assert "no canonical frames" in reasons["sim/9"]
    ok = df.filter(pl.col("status") == "ok").row(0, named=True)
    steps, slots = json.loads(ok["steps_json"]), json.loads(ok["slots_json"])
    assert list(steps) == [f"Step{i}" for i in range(1, len(PICK_PLACE_PRIMS) + 1)]
    assert slots["Step1"]["action_sequence"]["primitive"] == "approach"
    assert slots["Step1"]["_span_s"][0] < slots["Step2"]["_span_s"][0]
    assert ok["annotator"] == "kinematic" and ok["prompt_version"] == "kinematic@v1"
    assert summary["episodes"] == 4 and summary["ok"] == 2 and summary["failed"] == 2
    assert summary["avg_words_raw"] == 7.0
    assert summary["density_ratio"] == pytest.approx(summary["avg_words_fg"] / 7.0, abs=0.01)
    assert summary["prompt_tokens"] == 0 and summary["vlm_calls"] == 0


def test_asset_materializes_without_an_endpoint(sim_root, dagster_home):
    import dagster as dg

    from finevla_pipeline.assets.annotate import annotation_drafts
    from finevla_pipeline.assets.common import FineVLAResource

    cfg_path, root = sim_root
    res = dg.materialize([annotation_drafts], partition_key="sim",
                         resources={"finevla": FineVLAResource(config_path=str(cfg_path))},
                         instance=dg.DagsterInstance.get())
    assert res.success
    mat = res.asset_materializations_for_node("annotation_drafts")[0]
    meta = {k: v.value for k, v in mat.metadata.items()}
    assert meta["ok"] == 2 and meta["failed"] == 2 and meta["density_ratio"] > 3
    df = pl.read_parquet(root.drafts("sim"))
    assert df.height == 4


def test_cli_drafts_and_prompt(sim_root, capsys):
    from finevla_pipeline.annotate.cli import main

    cfg_path, root = sim_root
    out = root.root / "drafts" / "cli.parquet"
    assert main(["--config", str(cfg_path), "drafts", "--source", "sim", "--out", str(out)]) == 1
    printed = json.loads(capsys.readouterr().out)
    assert printed["ok"] == 2 and pl.read_parquet(out).height == 4
    assert main(["--config", str(cfg_path), "episode", "--source", "sim", "--episode", "1"]) == 0
    row = json.loads(capsys.readouterr().out)
    assert "counterclockwise" in json.dumps(row["steps_json"])
    assert main(["prompt", "fg_multi_view"]) == 0
    assert "MAIN view decides" in capsys.readouterr().out
    assert main(["--config", str(cfg_path), "drafts", "--source", "sim", "--mode", "vlm"]) == 2
    assert "needs a vlm endpoint" in capsys.readouterr().err


def test_jobs_attach_privileged_object_names():
    sig = episode({"main": PICK_PLACE}, eid="sim/0")
    frames = to_frames(sig, 0, source="sim")
    reps = pl.DataFrame({"episode_id": ["sim/0"], "task": ["t"]})
    jobs = jobs_from_tables(reps, frames, {"sim/0": {"target": "red cube"}})
    fm = load_config_free_field_map()
    df = draft_all(jobs, DraftContext(fm))
    assert "the red cube" in df["steps_json"][0] or "red cube" in df["steps_json"][0]


def load_config_free_field_map():
    from finevla_pipeline.config import FieldMap

    return FieldMap.model_validate(FIELD_MAP)


def _g1_canonical(g1_dir, episode_index: int) -> pl.DataFrame:
    """Canonical rows of one real G1 episode (joints as is; hands mapped to [0, 1], 0 = open)."""
    fm = load_preset("g1_inspire_26")
    raw = pl.read_parquet(g1_dir / "data" / "chunk-000" / f"episode_{episode_index:06d}.parquet")
    st = np.asarray(raw["observation.state"].to_list(), float)
    ac = np.asarray(raw["action"].to_list(), float)
    cols = {"episode_id": [f"g1/{episode_index}"] * raw.height,
            "episode_index": [episode_index] * raw.height,
            "frame_index": raw["frame_index"].to_list(), "timestamp": raw["timestamp"].to_list()}
    for sl in fm.slices:
        for role, arr, ref in (("state", st, sl.state), ("action", ac, sl.action)):
            v = arr[:, ref.start:ref.stop]
            if sl.kind == "gripper":
                v = np.clip((v - sl.gripper_open) / (sl.gripper_closed - sl.gripper_open), 0, 1)
            cols[f"{role}.{sl.name}"] = v.tolist()
    return pl.DataFrame(cols), fm


def test_real_g1_joint_only_drafts_invent_no_directions(g1_v21):
    rows = []
    for ep in range(0, 12, 3):
        frames, fm = _g1_canonical(g1_v21, ep)
        sig = signals_from_frames(frames, fm)
        steps = annotate_signals(sig)
        d = skeleton_draft(sig.episode_id, steps)
        validate_draft(d)
        rows.append((ep, steps, d))
        text = json.dumps(d.steps_json())
        assert not DIRECTIONS.search(text), text
        slots = json.dumps(d.slots_json())
        for never in ("translation_direction", "approach_direction", "rotation_direction"):
            assert never not in slots
    # the right hand picks the bottle: every episode has a right-arm grasp
    for ep, steps, _ in rows:
        grasps = [s for s in steps if s.primitive == "grasp"]
        assert grasps and all("right" in s.actors for s in grasps), (ep, steps)


def test_privileged_target_from_the_sim_detector(tmp_path):
    """The sim side table's ``detected`` record (sim state: the object actually lifted)
    names the target; a source without a side table gets none; bad JSON names the field."""
    import json

    import polars as pl
    import pytest

    from finevla_pipeline.annotate.pipeline import privileged_objects

    assert privileged_objects(tmp_path, "sim") == {}
    pl.DataFrame({
        "episode_index": [0, 1, 2],
        "detected": [json.dumps({"lifted_object": "red_cube"}),
                     json.dumps({"lifted_object": None}), ""],
    }).write_parquet(tmp_path / "ground_truth.parquet")
    assert privileged_objects(tmp_path, "sim") == {"sim/0": {"target": "red cube"}}
    pl.DataFrame({"episode_index": [0], "detected": ["{not json"]}).write_parquet(
        tmp_path / "ground_truth.parquet")
    with pytest.raises(ValueError, match="detected"):
        privileged_objects(tmp_path, "sim")

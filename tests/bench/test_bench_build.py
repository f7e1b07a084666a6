"""Which episodes become bench items: verified (not propagated) records of the bench split;
a real source's facts are its draft slots, only where the reviewer approved the draft as
written; every candidate keeps a row with its reason. Real tables written with the review
stage's own schema, real config loading."""

from __future__ import annotations

import datetime as dt
import json

import polars as pl
import pytest
import yaml

from finevla_pipeline.bench.build import build_bench, write_bench
from finevla_pipeline.config import load_config
from finevla_pipeline.review.propagate import VERIFIED_SCHEMA
from finevla_pipeline.storage import DataRoot, write_parquet

SLOTS = {"Step1": {"_span_s": [0.0, 1.2],
                   "action_sequence": {"primitive": "approach", "gripper_state": "open"},
                   "active_actor": {"actor": "right_arm"},
                   "trajectory_orientation": {"translation_direction": ["forward", "down"]},
                   "contact_approach": {"approach_direction": "down"}},
         "Step2": {"_span_s": [1.2, 2.0],
                   "action_sequence": {"primitive": "grasp", "gripper_state": "closing"},
                   "active_actor": {"actor": "right_arm"}},
         "Step3": {"_span_s": [2.0, 3.5],
                   "action_sequence": {"primitive": "lift", "gripper_state": "closed"},
                   "active_actor": {"actor": "left_arm"},
                   "trajectory_orientation": {"translation_direction": ["up"]}}}


def verified_row(idx: int, decision: str, provenance: str) -> dict:
    row = {k: None for k in VERIFIED_SCHEMA}
    row.update(episode_id=f"g1/{idx}", source="g1", episode_index=idx, task="pick the bottle",
               steps_json=json.dumps({"Step1": "Reach forward and down.", "Step2": "Grasp.",
                                      "Step3": "Lift."}), n_steps=3, decision=decision,
               reviewer="alice", provenance=provenance,
               verified_at=dt.datetime(2026, 1, 1, tzinfo=dt.UTC))
    return row


@pytest.fixture
def cfg(tmp_path):
    (tmp_path / "g1").mkdir()
    path = tmp_path / "finevla.yaml"
    path.write_text(yaml.safe_dump({
        "data_root": "data",
        "sources": [{"name": "g1", "format": "lerobot", "path": str(tmp_path / "g1"),
                     "preset": "g1_inspire_26"}],
        "train": {"bench_split": {"fraction": 0.0, "episodes": ["g1/0", "g1/1", "g1/2"]}}}))
    cfg = load_config(path)
    root = DataRoot(cfg.root)
    rows = [verified_row(0, "approved", "verified"), verified_row(1, "corrected", "verified"),
            verified_row(2, "approved", "propagated"), verified_row(3, "approved", "verified")]
    write_parquet(pl.DataFrame(rows, schema=VERIFIED_SCHEMA, orient="row"), root.verified("g1"))
    write_parquet(pl.DataFrame({"episode_id": [f"g1/{i}" for i in range(4)],
                                "slots_json": [json.dumps(SLOTS)] * 4}), root.drafts("g1"))
    write_parquet(pl.DataFrame({"episode_id": [f"g1/{i}" for i in range(4)],
                                "episode_index": list(range(4)), "length": [40] * 4,
                                "fps": [10.0] * 4, "cameras": [["observation.images.cam"]] * 4,
                                "dataset_dir": [str(tmp_path / "g1")] * 4}),
                  root.raw_index("g1"))
    return cfg


def test_only_verified_approved_bench_episodes_give_items(cfg, tmp_path):
    b = build_bench(cfg)
    m = {r["episode_id"]: r for r in b.episodes.iter_rows(named=True)}
    assert set(m) == {"g1/0", "g1/1"}  # g1/2 propagated, g1/3 not in the split
    assert m["g1/0"]["included"] and m["g1/0"]["n_questions"] == len(b.vqa) > 0
    assert not m["g1/1"]["included"] and "not verified as drafted" in m["g1/1"]["reason"]
    assert {q.episode_id for q in b.vqa} == {"g1/0"}
    assert all(q.evidence.startswith(("verified slots Step", "action_sequence.primitive"))
               for q in b.vqa)
    arm = [q for q in b.vqa if q.slot == "actor"]  # right arm, then the left arm
    assert [q.answer_type for q in arm] == ["yes_no", "yes_no"]
    assert [q.span_s for q in arm] == [(0.0, 1.2), (2.0, 3.5)]
    approach = next(q for q in b.vqa if q.slot == "approach_direction")
    assert approach.answer_text == "from above"  # travel down into contact
    assert b.captions[0].reference_steps == ("Reach forward and down.", "Grasp.", "Lift.")
    assert b.vqa[0].video["frames"] == 40
    meta = write_bench(b, tmp_path / "items")
    assert meta["skipped"] == {m["g1/1"]["reason"]: 1}
    assert (tmp_path / "items" / "vqa.jsonl").read_text().count("\n") == len(b.vqa)


def test_missing_verified_table_names_the_asset(cfg):
    DataRoot(cfg.root).verified("g1").unlink()
    with pytest.raises(FileNotFoundError, match="materialize verified_annotations for "
                                                "partition 'g1'"):
        build_bench(cfg)

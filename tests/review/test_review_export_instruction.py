"""The export's ``instruction`` option (raw | fg | both): what ``task`` holds afterwards, through
``export_fg``, the ``finevla review export --instruction`` CLI and the asset's run config.
(Training on an export with ``lerobot-train``: tests/e2e/test_lerobot_train_export.py.)"""

from __future__ import annotations

import dagster as dg
import pytest
from test_review_verified import _approve_g1

from finevla_pipeline.assets.common import FineVLAResource
from finevla_pipeline.assets.review import fg_lerobot_dataset, review_queue, verified_annotations
from finevla_pipeline.review import pipeline as review_pipeline
from finevla_pipeline.review.export import export_fg, task_text
from finevla_pipeline.review.importer import import_drafts

RAW = "put the red cube in the green zone"


def _load(root):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    return LeRobotDataset("finevla/g1_fg", root=root)


def test_task_text() -> None:
    assert task_text("Pick the cup.", "Reach it. Grasp it.", "raw") == "Pick the cup."
    assert task_text("Pick the cup.", "Reach it. Grasp it.", "fg") == "Reach it. Grasp it."
    assert task_text("Pick the cup.", "Reach it. Grasp it.", "both") == \
        "Pick the cup: Reach it. Grasp it."
    assert task_text("Pick the cup.", "", "fg") == "Pick the cup."  # unlabelled: unchanged
    assert task_text("", "Reach it.", "both") == "Reach it."


def test_export_instruction_both_and_invalid(env, tmp_path) -> None:
    store = env.store()
    import_drafts(store, env.root, "g1")
    _approve_g1(store)
    verified = review_pipeline.build_verified(store, env.cfg, env.cfg.source("g1"))
    with pytest.raises(ValueError, match="instruction must be one of"):
        export_fg(env.dataset_dir, verified, tmp_path / "bad", repo_id="finevla/g1_fg",
                  instruction="steps")
    assert not (tmp_path / "bad").exists()
    out = tmp_path / "both"
    counts = export_fg(env.dataset_dir, verified, out, repo_id="finevla/g1_fg",
                       instruction="both")
    assert counts["labelled_episodes"] == 2
    ds = _load(out)
    first, member, rejected = ds[0], ds[2 * 20], ds[20]
    assert first["task"] == f"{RAW}: {first['fg_instruction']}"
    assert first["raw_task"] == RAW and member["task"] == first["task"]
    assert rejected["task"] == RAW and rejected["fg_instruction"] == ""
    assert sorted(ds.meta.tasks.index) == sorted([RAW, first["task"]])
    assert ds.meta.total_tasks == 2
    # the source dataset is left untouched
    src = _load(env.dataset_dir)
    assert list(src.meta.tasks.index) == [RAW] and "raw_task" not in src.meta.features


def test_asset_config_instruction_fg(env, dagster_home) -> None:
    res = FineVLAResource(config_path=str(env.config_path))
    store = env.store()
    assets = [review_queue, verified_annotations, fg_lerobot_dataset]
    assert dg.materialize(assets, partition_key="g1", resources={"finevla": res},
                          selection=[review_queue]).success
    _approve_g1(store)
    out = dg.materialize(
        assets, partition_key="g1", resources={"finevla": res},
        selection=[verified_annotations, fg_lerobot_dataset],
        run_config={"ops": {"fg_lerobot_dataset": {"config": {"instruction": "fg"}}}})
    assert out.success
    mat = out.asset_materializations_for_node("fg_lerobot_dataset")[0]
    assert mat.metadata["instruction"].value == "fg"
    ds = _load(review_pipeline.export_dir(env.cfg, "g1") / "lerobot")
    assert ds[0]["task"] == ds[0]["fg_instruction"] != "" and ds[0]["raw_task"] == RAW
    assert ds[3 * 20]["task"] == RAW  # unlabelled member keeps the original task

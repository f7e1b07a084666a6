"""The FG export is usable by ``lerobot-train``: LeRobot's own training CLI, in a subprocess on
the CPU, trains a small ACT policy (no downloaded weights) on an export for two steps.

The export is built the way a team builds it: a small LeRobot v3.0 dataset with a video
(``LeRobotDataset.create``, the helper of tests/review/), drafts imported into a review store,
one representative corrected and approved (its cluster member is labelled by propagation, one
member stays unlabelled), then ``finevla review export``. Both the default export (``task``
untouched, FG text in ``fg_*`` string features) and ``--instruction fg`` (``task`` holds the FG
instruction, the original in ``raw_task``) are trained on, and so is a 1:1 training mixture
exported with ``finevla mixtures export`` (docs/mixtures.md), whose video is the source's file.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from review_helpers import review_helpers

REPO = Path(__file__).resolve().parents[2]
RAW_TASK = "put the red cube in the green zone"




def lerobot_train_cmd(dataset_root: Path, repo_id: str, output_dir: Path) -> list[str]:
    """The command documented in docs/review.md (Export), shrunk for a test."""
    exe = Path(sys.executable).with_name("lerobot-train")
    return [str(exe),
            f"--dataset.repo_id={repo_id}", f"--dataset.root={dataset_root}",
            "--policy.type=act", "--policy.pretrained_backbone_weights=null",
            "--policy.device=cpu", "--policy.push_to_hub=false",
            # a tiny ACT: the point is the data path, not the model
            "--policy.dim_model=64", "--policy.n_heads=2", "--policy.dim_feedforward=128",
            "--policy.n_encoder_layers=1", "--policy.n_vae_encoder_layers=1",
            "--policy.chunk_size=10", "--policy.n_action_steps=10",
            "--wandb.enable=false", "--steps=2", "--batch_size=2", "--num_workers=0",
            "--save_checkpoint=false", "--log_freq=1",
            f"--output_dir={output_dir}"]


@pytest.fixture(scope="module")
def exports(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from finevla_pipeline.cli import main
    from finevla_pipeline.config import load_config
    from finevla_pipeline.review.dimensions import DIMENSION_KEYS
    from finevla_pipeline.review.importer import import_drafts
    from finevla_pipeline.review.store import ReviewStore
    from finevla_pipeline.storage import DataRoot

    h = review_helpers()
    tmp = tmp_path_factory.mktemp("fg_train")
    ds = h.make_dataset(tmp / "g1_dataset")
    cfg_path = tmp / "finevla.yaml"
    cfg_path.write_text(yaml.safe_dump({
        "data_root": "data",
        "sources": [{"name": "g1", "format": "lerobot", "path": str(ds),
                     "preset": "g1_inspire_26", "propagate_max_distance": 1.0}],
        "train": {"bench_split": {"fraction": 0.0}}}))
    cfg = load_config(cfg_path)
    h.write_tables(DataRoot(cfg.root), "g1", ds)
    store = ReviewStore.from_config(cfg)
    try:
        import_drafts(store, DataRoot(cfg.root), "g1")
        rep = {it.episode_id: it for it in store.queue(source="g1", status=None)}["g1/0"]
        steps = list(rep.draft_steps.values())
        steps[1] = "Grasp the red cube from above."
        assert store.decide(rep.id, "alice", "correct", base_version=rep.version, steps=steps,
                            verdicts={k: "pass" for k in DIMENSION_KEYS}).ok
        _mixture_inputs(cfg, store)
    finally:
        store.dispose()
    out = {}
    for mode in ("raw", "fg"):
        out[mode] = tmp / f"export_{mode}"
        assert main(["review", "--config", str(cfg_path), "export", "g1", "--out",
                     str(out[mode]), "--instruction", mode]) == 0
    out["mix"] = tmp / "export_mix_1-1"
    assert main(["mixtures", "--config", str(cfg_path), "build", "--ratio", "1:1"]) == 0
    assert main(["mixtures", "--config", str(cfg_path), "export", "--ratio", "1:1", "--out",
                 str(out["mix"])]) == 0
    return out


def _mixture_inputs(cfg, store) -> None:
    """The mixture's inputs next to the raw index: the verified table built from the store
    (as verified_annotations does) and a canonical episode table with every episode kept
    (this dataset's 2-D state fits no canonical field map)."""
    import polars as pl

    from finevla_pipeline.review import pipeline as review_pipeline
    from finevla_pipeline.storage import DataRoot, write_parquet

    root = DataRoot(cfg.root)
    write_parquet(review_pipeline.build_verified(store, cfg, cfg.source("g1")), root.verified("g1"))
    n = 4
    write_parquet(pl.DataFrame({"episode_id": [f"g1/{i}" for i in range(n)],
                                "kept": [True] * n, "reason": [None] * n},
                               schema_overrides={"reason": pl.String}),
                  root.canonical_episodes("g1"))


def _train(dataset_root: Path, output_dir: Path) -> str:
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1",
           "WANDB_MODE": "disabled", "CUDA_VISIBLE_DEVICES": "", "OMP_NUM_THREADS": "2",
           "HF_HOME": str(output_dir.parent / "hf_home"), "TOKENIZERS_PARALLELISM": "false"}
    proc = subprocess.run(lerobot_train_cmd(dataset_root, "finevla/g1_fg", output_dir),
                          check=False, env=env, capture_output=True, text=True, timeout=300,
                          cwd=output_dir.parent)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-6000:]
    return log


def _assert_trained(log: str, frames: int = 80, episodes: int = 4) -> None:
    assert f"dataset.num_frames={frames}" in log and f"dataset.num_episodes={episodes}" in log, \
        log[-3000:]
    steps = re.findall(r"step:(\d+) smpl:(\d+) .*?loss:([0-9.]+)", log)
    assert [s for s, _, _ in steps] == ["1", "2"], log[-3000:]
    assert all(float(loss) >= 0 for _, _, loss in steps)
    assert "End of training" in log


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_lerobot_train_on_default_export(exports, tmp_path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("finevla/g1_fg", root=exports["raw"])
    assert ds[0]["task"] == RAW_TASK
    assert ds[0]["fg_instruction"].startswith("Move the gripper above the red cube. Grasp the "
                                              "red cube from above.")
    assert "raw_task" not in ds.meta.features
    _assert_trained(_train(exports["raw"], tmp_path / "train"))


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_lerobot_train_on_fg_instruction_export(exports, tmp_path) -> None:
    """``--instruction fg``: the language ``lerobot-train`` feeds a policy (``task``) is the FG
    instruction for labelled episodes; the original task is kept in ``raw_task``."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    frames = review_helpers().FRAMES
    ds = LeRobotDataset("finevla/g1_fg", root=exports["fg"])
    first, member, unlabelled = ds[0], ds[2 * frames + 1], ds[3 * frames]
    assert first["task"] == first["fg_instruction"] != ""
    assert first["task"].startswith("Move the gripper above the red cube.")
    assert first["raw_task"] == RAW_TASK
    assert member["fg_provenance"] == "propagated" and member["task"] == member["fg_instruction"]
    assert unlabelled["fg_instruction"] == "" and unlabelled["task"] == RAW_TASK
    assert ds.meta.total_tasks == 2  # the FG instruction (eps 0, 2) + the raw task (eps 1, 3)
    _assert_trained(_train(exports["fg"], tmp_path / "train"))


@pytest.mark.slow
@pytest.mark.timeout(300)
def test_lerobot_train_on_mixture_export(exports, tmp_path) -> None:
    """``finevla mixtures export --ratio 1:1``: the FG episode (the approved representative)
    carries half of the frames, each raw episode an eighth; the video is the source's file,
    linked, not re-encoded."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    frames = review_helpers().FRAMES
    root = exports["mix"]
    ds = LeRobotDataset("finevla/g1_fg", root=root)
    kinds = [ds[int(ds.meta.episodes[e]["dataset_from_index"])]["instruction_kind"]
             for e in range(ds.num_episodes)]
    assert kinds.count("fg") == kinds.count("raw") == 4  # 4 copies of the one FG row
    fg = ds[0]
    assert fg["source_episode_id"] == "g1/0" and fg["task"].startswith(
        "Move the gripper above the red cube. Grasp the red cube from above.")
    assert fg["raw_task"] == RAW_TASK and ds[4 * frames]["task"] == RAW_TASK
    video = next(root.glob("videos/*/chunk-000/file-000.mp4"))
    src = next((exports["raw"].parent / "g1_dataset").glob("videos/*/chunk-000/file-000.mp4"))
    assert video.stat().st_ino == src.stat().st_ino or video.resolve() == src.resolve()
    # a frame of the linked video decodes to the source's frame
    ref = LeRobotDataset("finevla/g1_src", root=exports["raw"].parent / "g1_dataset")
    assert (ds[3]["observation.images.cam"] - ref[3]["observation.images.cam"]).abs().max() \
        < 1e-6
    _assert_trained(_train(root, tmp_path / "train"), frames=8 * frames, episodes=8)

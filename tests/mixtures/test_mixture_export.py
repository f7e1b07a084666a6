"""The LeRobot export of a mixture on a small real LeRobot v3.0 dataset with a video
(``LeRobotDataset.create``, tests/review's helper), and the CLI's errors. The upstream tables
(raw index, canonical episodes, verified FG) are hand-written stand-ins of the DAG's."""

from __future__ import annotations

import json
from pathlib import Path

import dagster as dg
import numpy as np
import polars as pl
import pytest
import yaml
from review_helpers import review_helpers

from finevla_pipeline.cli import main
from finevla_pipeline.mixtures.export import export_copies
from finevla_pipeline.storage import DataRoot, write_parquet

REPO = Path(__file__).resolve().parents[2]
RAW = "put the red cube in the green zone"




def test_export_copies_match_weights_per_frame() -> None:
    m = pl.DataFrame({"weight": [0.5, 0.25, 0.25], "length": [20, 40, 20],
                      "instruction_kind": ["fg", "raw", "raw"]})
    copies, k = export_copies(m)
    frames = copies * m["length"].to_numpy()
    assert np.allclose(frames / frames.sum(), m["weight"].to_numpy())
    assert k == 1 and copies.tolist() == [4, 1, 2]  # per-frame weights 1/40, 1/160, 1/80


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mix_export")
    ds = review_helpers().make_dataset(tmp / "dataset")
    cfg = tmp / "finevla.yaml"
    cfg.write_text(yaml.safe_dump({
        "data_root": str(tmp / "data"),
        "sources": [{"name": "g1", "format": "lerobot", "path": str(ds),
                     "preset": "g1_inspire_26"}],
        "train": {"bench_split": {"fraction": 0.0}, "held_out": {"episodes": ["g1/3"]}}}))
    root = DataRoot(tmp / "data")
    eids = [f"g1/{i}" for i in range(4)]
    write_parquet(pl.DataFrame({"episode_id": eids, "episode_index": list(range(4)),
                                "task": [RAW] * 4, "length": [20] * 4,
                                "dataset_dir": [str(ds)] * 4}), root.raw_index("g1"))
    write_parquet(pl.DataFrame({"episode_id": eids, "kept": [True, True, False, True],
                                "reason": [None, None, "black video", None]}),
                  root.canonical_episodes("g1"))
    write_parquet(pl.DataFrame({
        "episode_id": ["g1/0", "g1/1"], "provenance": ["verified", "propagated"],
        "steps_json": [json.dumps({"Step1": "Reach the red cube", "Step2": "Grasp it"}),
                       json.dumps({"Step1": "Push the cube"})]}), root.verified("g1"))
    assert main(["mixtures", "--config", str(cfg), "build", "--ratio", "1:2", "--ratio",
                 "fg_only"]) == 0
    return cfg, ds, tmp


def test_export_loads_and_references_the_source_video(setup) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    cfg, src_dir, tmp = setup
    out = tmp / "out_1-2"
    assert main(["mixtures", "--config", str(cfg), "export", "--ratio", "1:2", "--out",
                 str(out)]) == 0
    ds = LeRobotDataset("finevla/g1_mix", root=out)
    src = LeRobotDataset("finevla/g1_src", root=src_dir)
    # 1:2 over FG {g1/0} and raw {g1/0, g1/1} (g1/2 gated, g1/3 held out): weights 1/3 each
    eps = [ds[int(ds.meta.episodes[e]["dataset_from_index"])] for e in range(ds.num_episodes)]
    got = sorted((f["source_episode_id"], f["instruction_kind"]) for f in eps)
    assert got == [("g1/0", "fg"), ("g1/0", "raw"), ("g1/1", "raw")]
    fg = next(f for f in eps if f["instruction_kind"] == "fg")
    assert fg["task"] == "Reach the red cube. Grasp it." and fg["raw_task"] == RAW
    assert ds.meta.total_tasks == 2 and ds.num_frames == 60
    video = next(out.glob("videos/*/chunk-000/file-000.mp4"))
    source_video = next(src_dir.glob("videos/*/chunk-000/file-000.mp4"))
    assert video.stat().st_ino == source_video.stat().st_ino  # linked, not re-encoded
    # an exported g1/1 frame decodes to the source's g1/1 frame, state and image
    e1 = next(e for e in range(ds.num_episodes) if eps[e]["source_episode_id"] == "g1/1")
    a = ds[int(ds.meta.episodes[e1]["dataset_from_index"]) + 5]
    b = src[int(src.meta.episodes[1]["dataset_from_index"]) + 5]
    assert np.array_equal(a["observation.state"].numpy(), b["observation.state"].numpy())
    assert (a["observation.images.cam"] - b["observation.images.cam"]).abs().max() < 1e-6
    stats = json.loads((out / "meta" / "stats.json").read_text())
    assert stats["observation.state"]["count"] == [60]


def test_export_instruction_both_alias(setup) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    cfg, _src, tmp = setup
    out = tmp / "out_both"
    assert main(["mixtures", "--config", str(cfg), "export", "--instruction", "both",
                 "--out", str(out)]) == 0
    ds = LeRobotDataset("finevla/g1_mix", root=out)
    assert ds.num_episodes == 1  # fg_only, FG set representatives: g1/0 only
    assert ds[0]["task"] == f"{RAW}: Reach the red cube. Grasp it."


def test_cli_errors(setup, capsys) -> None:
    cfg, _src, tmp = setup
    assert main(["mixtures", "--config", str(cfg), "export", "--ratio", "4:1", "--out",
                 str(tmp / "x")]) == 2
    err = capsys.readouterr().err
    assert "mixtures/4:1/manifest.parquet: not found" in err and "training_mixtures" in err
    assert main(["mixtures", "--config", str(cfg), "build", "--ratio", "4-1"]) == 2
    assert "ratio '4-1': expected" in capsys.readouterr().err
    assert not (tmp / "x").exists()


def test_asset_names_the_missing_input(tmp_path, dagster_home) -> None:
    from finevla_pipeline.assets.common import FineVLAResource
    from finevla_pipeline.assets.mixtures import fg_fraction_matches, training_mixtures

    cfg = tmp_path / "finevla.yaml"
    cfg.write_text(yaml.safe_dump({"data_root": str(tmp_path / "data"), "sources": [
        {"name": "sim", "format": "maniskill", "preset": "maniskill_panda_eef"}]}))
    res = dg.materialize([training_mixtures, fg_fraction_matches], partition_key="1:2",
                         resources={"finevla": FineVLAResource(config_path=str(cfg))},
                         raise_on_error=False)
    assert not res.success
    failure = next(e for e in res.all_events if e.is_step_failure)
    msg = str(failure.event_specific_data.error)
    assert "raw/sim/index.parquet: not found; materialize raw_episodes for source " \
           "partition 'sim'" in msg

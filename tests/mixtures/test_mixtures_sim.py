"""``training_mixtures`` on real DAG output (a small sim_bimanual source, see conftest): every
ratio materializes with a passing FG-fraction check, the OOD variant never appears, the
check fails on a manifest with wrong weights, pairing mode, and the LeRobot export."""

from __future__ import annotations

import json

import dagster as dg
import numpy as np
import polars as pl
import pytest
from conftest import SIM_SOURCE, write_sim_config

from finevla_pipeline.assets.common import FineVLAResource
from finevla_pipeline.assets.mixtures import fg_fraction_matches, training_mixtures
from finevla_pipeline.config import load_config
from finevla_pipeline.mixtures import RATIO_KEYS, load_manifest, load_stats, parse_ratio
from finevla_pipeline.storage import write_parquet

pytestmark = [pytest.mark.slow, pytest.mark.sim]


def _materialize(sim_dag, key: str, **kw) -> dg.ExecuteInProcessResult:
    res = FineVLAResource(config_path=str(sim_dag.config_path))
    with dg.instance_for_test() as instance:
        return dg.materialize([training_mixtures, fg_fraction_matches], partition_key=key,
                              instance=instance, resources={"finevla": res}, **kw)


def _ground_truth(sim_dag) -> pl.DataFrame:
    index = pl.read_parquet(sim_dag.data_root / "raw" / SIM_SOURCE / "index.parquet")
    from finevla_policy.sim.recording import read_ground_truth

    return read_ground_truth(index["dataset_dir"][0])


DAGSTER_KEYS = ("raw_only", "1:2", "fg_only")  # through Dagster; the rest via the library


@pytest.fixture(scope="module")
def materialized(sim_dag) -> dict[str, dg.ExecuteInProcessResult]:
    from finevla_pipeline.mixtures.build import write_mixture

    cfg = load_config(sim_dag.config_path)
    for key in set(RATIO_KEYS) - set(DAGSTER_KEYS):
        mix, _ = write_mixture(cfg, key)
        assert mix.check.passed, key
    return {key: _materialize(sim_dag, key) for key in DAGSTER_KEYS}


def test_every_ratio_materializes_with_a_passing_check(sim_dag, materialized) -> None:
    for key in RATIO_KEYS:
        m = load_manifest(sim_dag.data_root, key)
        fg_share = float(m.filter(pl.col("instruction_kind") == "fg")["weight"].sum())
        assert fg_share == pytest.approx(parse_ratio(key).fg_fraction)
    for key, res in materialized.items():
        assert res.success, key
        checks = res.get_asset_check_evaluations()
        assert [c.passed for c in checks] == [True], key
        meta = checks[0].metadata
        assert abs(meta["observed_fg_fraction"].value - meta["configured_fg_fraction"].value) \
            <= 0.02
        mat = res.asset_materializations_for_node("training_mixtures")[0].metadata
        assert "| fg |" in mat["instruction_lengths"].value or key == "raw_only"
        m = load_manifest(sim_dag.data_root, key)
        assert list(m.columns[:5]) == ["episode_id", "source", "instruction_kind",
                                       "instruction", "weight"]
        assert m["weight"].sum() == pytest.approx(1.0)


def test_ood_variant_never_appears(sim_dag, materialized) -> None:
    gt = _ground_truth(sim_dag)
    ood = set(gt.filter(pl.col("variant") == "left_to_right_zone")["episode_id"])
    assert len(ood) == 1
    for key in RATIO_KEYS:
        m = load_manifest(sim_dag.data_root, key)
        assert not ood & set(m["episode_id"]), key
        eps = pl.read_parquet(sim_dag.data_root / "mixtures" / key / "episodes.parquet")
        held = eps.filter(pl.col("excluded") == "held out: variant left_to_right_zone")
        assert set(held["episode_id"]) == ood
    # raw mixtures still hold every other kept episode
    raw = load_manifest(sim_dag.data_root, "raw_only")
    assert set(raw["episode_id"]) == set(gt["episode_id"]) - ood


def test_stats_report_lengths_in_words_and_tokens(sim_dag, materialized) -> None:
    s = load_stats(sim_dag.data_root, "1:2")
    fg, raw = s["lengths"]["fg"], s["lengths"]["raw"]
    assert fg["rows"] >= 1 and raw["rows"] == s["episodes"]
    assert fg["words"]["mean"] > raw["words"]["mean"] and fg["tokens"]["mean"] > \
        fg["words"]["mean"]  # word pieces: more tokens than words
    assert fg["truncated_at_48"] >= fg["truncated_at_77"]
    assert raw["truncated_at_48"] == 0
    assert s["check"]["passed"] and s["mode"] == "sampling"


def test_check_fails_on_a_wrong_manifest(sim_dag, materialized) -> None:
    path = sim_dag.data_root / "mixtures" / "1:4" / "manifest.parquet"  # library-written
    good = pl.read_parquet(path)
    try:  # 1:1 weights under the 1:4 key
        fg = good["instruction_kind"] == "fg"
        w = np.where(fg, 0.5 / fg.sum(), 0.5 / (~fg).sum())
        write_parquet(good.with_columns(weight=pl.Series(w)), path)
        # the check alone, on the written file (Dagster takes a check-only partitioned run's
        # partition from the tag, not from partition_key)
        res = FineVLAResource(config_path=str(sim_dag.config_path))
        with dg.instance_for_test() as instance:
            res = dg.materialize([training_mixtures, fg_fraction_matches], instance=instance,
                                 tags={"dagster/partition": "1:4"}, resources={"finevla": res},
                                 selection=dg.AssetSelection.checks(fg_fraction_matches),
                                 raise_on_error=False)
        assert not res.asset_materializations_for_node("training_mixtures")
        checks = res.get_asset_check_evaluations()
        assert [c.passed for c in checks] == [False]
        assert checks[0].metadata["observed_fg_fraction"].value == pytest.approx(0.5, abs=0.02)
    finally:
        write_parquet(good, path)


def test_pairing_mode_on_sim(sim_dag, tmp_path) -> None:
    from finevla_pipeline.mixtures.build import build_mixture

    cfg = load_config(write_sim_config(tmp_path / "finevla.yaml", sim_dag.data_root,
                                       {"mode": "pairing", "fg_set": "verified"}))
    mix = build_mixture(cfg, "1:2")
    assert mix.check.passed and mix.stats["mode"] == "pairing"
    per_ep = mix.manifest.group_by("episode_id").agg(pl.col("weight").sum())["weight"]
    assert np.allclose(per_ep.to_numpy(), 1 / per_ep.len())  # trajectories uniform
    fg_eps = mix.manifest.filter(pl.col("has_fg"))
    share = fg_eps.filter(pl.col("instruction_kind") == "fg")["weight"].sum() / \
        fg_eps["weight"].sum()
    assert share == pytest.approx(1 / 3)


@pytest.fixture(scope="module")
def sim_export(sim_dag, materialized, tmp_path_factory):
    from finevla_pipeline.cli import main

    out = tmp_path_factory.mktemp("sim_export") / "export_1-2"
    assert main(["mixtures", "--config", str(sim_dag.config_path), "export", "--ratio", "1:2",
                 "--out", str(out)]) == 0
    return out


def test_export_loads_with_lerobot_dataset(sim_dag, sim_export) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    out = sim_export
    ds = LeRobotDataset("finevla/sim_mix", root=out)
    summary = json.loads((out / "meta" / "finevla_mixture.json").read_text())
    assert ds.num_episodes == summary["episodes"] and ds.num_frames == summary["frames"]
    assert abs(summary["fg_frame_fraction"] - 1 / 3) <= 0.02
    m = load_manifest(sim_dag.data_root, "1:2")
    texts = {(r["episode_id"], r["instruction_kind"]): r["instruction"]
             for r in m.iter_rows(named=True)}
    kinds = []
    src = LeRobotDataset("finevla/sim_src", root=_dataset_dir(sim_dag))
    for ep in range(ds.num_episodes):
        first = ds[int(ds.meta.episodes[ep]["dataset_from_index"])]
        key = (first["source_episode_id"], first["instruction_kind"])
        assert first["task"] == texts[key]
        kinds.append(first["instruction_kind"])
        if ep < 3:  # the frames are the source episode's frames
            src_ep = int(key[0].split("/")[1])
            ref = src[int(src.meta.episodes[src_ep]["dataset_from_index"])]
            for k in ("observation.state", "action", "observation.environment_state"):
                assert np.array_equal(first[k].numpy(), ref[k].numpy()), k
    assert set(kinds) == {"fg", "raw"}
    ood = set(_ground_truth(sim_dag).filter(pl.col("variant") == "left_to_right_zone")
              ["episode_id"])
    exported = set(ds.hf_dataset.unique("source_episode_id"))
    assert exported == set(m["episode_id"]) and not ood & exported


@pytest.mark.timeout(300)
def test_lerobot_train_on_sim_mixture_export(sim_export, tmp_path) -> None:
    """``lerobot-train`` (a tiny ACT on state + object state, no camera) trains 2 steps on the
    exported mixture, with the same command as tests/e2e/test_lerobot_train_export.py."""
    import importlib.util
    import os
    import re
    import subprocess
    from pathlib import Path

    e2e = Path(__file__).resolve().parents[1] / "e2e" / "test_lerobot_train_export.py"
    spec = importlib.util.spec_from_file_location("finevla_e2e_lerobot_train", e2e)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1",
           "WANDB_MODE": "disabled", "CUDA_VISIBLE_DEVICES": "", "OMP_NUM_THREADS": "2",
           "HF_HOME": str(tmp_path / "hf_home"), "TOKENIZERS_PARALLELISM": "false"}
    proc = subprocess.run(mod.lerobot_train_cmd(sim_export, "finevla/sim_mix", tmp_path / "out"),
                          env=env, capture_output=True, text=True, timeout=280, check=False,
                          cwd=tmp_path)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, log[-5000:]
    frames = json.loads((sim_export / "meta" / "finevla_mixture.json").read_text())["frames"]
    assert f"dataset.num_frames={frames}" in log
    assert [s for s, _ in re.findall(r"step:(\d+) smpl:\d+ .*?loss:([0-9.]+)", log)] == \
        ["1", "2"] and "End of training" in log


def _dataset_dir(sim_dag):
    index = pl.read_parquet(sim_dag.data_root / "raw" / SIM_SOURCE / "index.parquet")
    return index["dataset_dir"][0]

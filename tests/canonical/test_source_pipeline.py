# ruff: noqa: F811  -- pytest fixtures imported from ingest_helpers
"""canonicalize_source: tables, every episode once, bad input rejected with a reason, recovery."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import polars as pl
import pytest
from ingest_helpers import (  # noqa: F401 -- fixtures
    copy_ds,
    data_file,
    edit_vectors,
    g1_converted,
    synthetic_ds,
    synthetic_video_ds,
)

from finevla_pipeline.canonical import checks
from finevla_pipeline.canonical.pipeline import EPISODE_SCHEMA, canonicalize_source, frame_schema
from finevla_pipeline.config import FieldMap, SliceSpec, Thresholds, VecRef, load_preset
from finevla_pipeline.sources.lerobot import build_index
from finevla_pipeline.sources.synthetic import SyntheticSpec, default_field_map, episode_vectors

TH = Thresholds(min_seconds=1.0)
FM = default_field_map()


def run(ds: Path, fm: FieldMap = FM, th: Thresholds = TH, source: str = "s"):
    index = build_index(ds, source)
    frames, episodes = canonicalize_source(ds, index, fm, th, source, progress=False)
    ok, meta = checks.episodes_complete(index, episodes, frames)
    assert ok, meta
    return frames, episodes


def test_tables_and_known_motion(synthetic_ds: Path) -> None:
    frames, episodes = run(synthetic_ds)
    assert episodes.schema == pl.Schema(EPISODE_SCHEMA)
    assert dict(frames.schema) == frame_schema(FM)
    assert episodes["kept"].all() and frames.height == 4 * 40
    assert frames.select("episode_index", "frame_index").rows() == sorted(
        frames.select("episode_index", "frame_index").rows())
    _, canon = episode_vectors(SyntheticSpec(n_episodes=4, length=40), 1, 40)
    ep1 = frames.filter(pl.col("episode_index") == 1)
    np.testing.assert_allclose(ep1["state.eef"].to_numpy(), canon["eef"], atol=1e-5)
    np.testing.assert_allclose(ep1["action.arm"].to_numpy()[:-1], canon["arm"][1:], atol=1e-5)
    assert checks.unit_quaternions(frames, FM)[0] and checks.all_finite(frames)[0]
    assert episodes["mean_sq_jerk"].is_not_null().all()
    assert set(episodes["video_status"]) == {"none"}


def test_deterministic(synthetic_ds: Path, tmp_path: Path) -> None:
    a, b = run(synthetic_ds), run(synthetic_ds)
    for x, y, name in ((a[0], b[0], "f"), (a[1], b[1], "e")):
        x.write_parquet(tmp_path / f"{name}1.parquet")
        y.write_parquet(tmp_path / f"{name}2.parquet")
        assert (tmp_path / f"{name}1.parquet").read_bytes() == \
            (tmp_path / f"{name}2.parquet").read_bytes()


def test_video_gate_rejects_black_episode(synthetic_video_ds: Path) -> None:
    frames, episodes = run(synthetic_video_ds)
    assert episodes["kept"].to_list() == [True, False, True]
    assert episodes["reason_code"].to_list() == [None, "black_segment", None]
    assert sorted(frames["episode_index"].unique()) == [0, 2]


def test_missing_video_rejects_and_recovers(synthetic_video_ds: Path, tmp_path: Path) -> None:
    ds = copy_ds(synthetic_video_ds, tmp_path / "ds")
    mp4 = next((ds / "videos").rglob("*.mp4"))
    saved = mp4.read_bytes()
    mp4.unlink()
    frames, episodes = run(ds)
    assert not episodes["kept"].any() and frames.height == 0
    assert set(episodes["reason_code"]) == {"video_missing"}
    assert all(str(mp4) in r for r in episodes["reason"])
    mp4.write_bytes(saved)
    assert run(ds)[1]["kept"].to_list() == [True, False, True]


def test_corrupt_parquet_rejects_with_file_and_recovers(synthetic_ds: Path, tmp_path: Path) -> None:
    ds = copy_ds(synthetic_ds, tmp_path / "ds")
    path = data_file(ds)
    good = path.read_bytes()
    path.write_bytes(good[: len(good) // 3])
    frames, episodes = run(ds)
    assert episodes.height == 4 and not episodes["kept"].any() and frames.height == 0
    assert set(episodes["reason_code"]) == {"data_unreadable"}
    assert all(str(path) in r for r in episodes["reason"])
    path.write_bytes(good)
    assert run(ds)[1]["kept"].all()


def test_nan_in_state_rejects_one_episode(synthetic_ds: Path, tmp_path: Path) -> None:
    ds = copy_ds(synthetic_ds, tmp_path / "ds")
    saved = data_file(ds).read_bytes()

    def poison(a: np.ndarray) -> np.ndarray:
        a[5, 2] = np.nan
        return a

    edit_vectors(ds, "observation.state", 2, poison)
    frames, episodes = run(ds)
    assert episodes["kept"].to_list() == [True, True, False, True]
    reason = episodes["reason"][2]
    assert reason.startswith("canonicalization:") and "NaN" in reason and "'s/2'" in reason
    assert "observation.state[0:6]" in reason and "frame 5" in reason
    assert checks.all_finite(frames)[0]
    data_file(ds).write_bytes(saved)
    assert run(ds)[1]["kept"].all()


def test_zero_norm_quaternion_rejects(synthetic_ds: Path, tmp_path: Path) -> None:
    ds = copy_ds(synthetic_ds, tmp_path / "ds")

    def zero_quat(a: np.ndarray) -> np.ndarray:
        a[3, 10:14] = 0.0
        return a

    edit_vectors(ds, "observation.state", 0, zero_quat)
    _, episodes = run(ds)
    assert episodes["kept"].to_list() == [False, True, True, True]
    assert "observation.state[7:14]" in episodes["reason"][0]
    assert "norm" in episodes["reason"][0].lower()


def test_vector_width_mismatch_rejects_and_recovers(synthetic_ds: Path) -> None:
    wide = FieldMap(slices=[*FM.slices, SliceSpec(
        name="extra", kind="joint", state=VecRef(start=14, stop=15, tag="abs_joint"))])
    frames, episodes = run(synthetic_ds, wide)
    assert not episodes["kept"].any() and frames.height == 0
    assert all("vector width: expected 15 (field map), got 14" in r for r in episodes["reason"])
    assert run(synthetic_ds, FM)[1]["kept"].all()  # the fixed field map recovers


def test_unknown_tag_fails_at_config_load(tmp_path: Path) -> None:
    from finevla_pipeline.config import ConfigError, load_config

    cfg = tmp_path / "bad.yaml"
    cfg.write_text("""
sources:
  - name: s
    format: lerobot
    path: /x
    field_map:
      slices:
        - {name: arm, kind: joint, state: {start: 0, stop: 6, tag: abs_foo}}
""")
    with pytest.raises(ConfigError) as err:
        load_config(cfg)
    msg = str(err.value)
    assert str(cfg) in msg and "source 's'" in msg and "abs_foo" in msg


def test_real_g1(g1_converted: Path) -> None:
    fm = load_preset("g1_inspire_26")
    frames, episodes = run(g1_converted, fm, Thresholds(), "g1")
    assert episodes.height == 12 and episodes["kept"].all(), episodes["reason"].to_list()
    assert frames.height == 3649
    hands = frames["state.left_hand"].to_numpy()
    assert hands.min() >= 0.0 and hands.max() <= 1.0
    assert checks.all_finite(frames)[0]

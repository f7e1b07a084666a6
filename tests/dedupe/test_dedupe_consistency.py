"""Action–state consistency gate: planted inconsistent episodes are rejected, clean kept."""

from __future__ import annotations

import numpy as np
import polars as pl
import pytest
from dedupe_synth import EEF_FIELD_MAP, canonical_tables, strategy_episode

from finevla_pipeline.config import DTWSpec, FieldMap, Thresholds
from finevla_pipeline.dedupe.consistency import consistency_gate


def _episodes(n: int = 30, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    return [strategy_episode(rng, k % 4) for k in range(n)]


def _planted() -> tuple[pl.DataFrame, pl.DataFrame, set[str]]:
    eps = _episodes()
    # 1) actions from another episode (other strategy, resampled to this length)
    st, _ = eps[3]
    other = eps[6][1]
    idx = np.linspace(0, len(other) - 1, len(st)).round().astype(int)
    eps[3] = (st, other[idx])
    # 2) wrong rotation convention: the action quaternion was wxyz but read as xyzw
    st, ac = eps[11]
    ac = ac.copy()
    ac[:, 3:7] = np.roll(ac[:, 3:7], 1, axis=1)
    ac[:, 3:7] *= np.where(ac[:, 6:7] < 0, -1.0, 1.0)
    eps[11] = (st, ac)
    frames, episodes = canonical_tables("syn", eps, ["t"] * len(eps))
    return frames, episodes, {"syn/3", "syn/11"}


def test_planted_inconsistent_rejected_clean_kept() -> None:
    frames, episodes, bad = _planted()
    out, info = consistency_gate(frames, episodes, EEF_FIELD_MAP, Thresholds(), DTWSpec())
    rejected = set(out.filter(~pl.col("kept"))["episode_id"].to_list())
    assert rejected == bad, info
    # here median + 5*MAD is tiny, so the floor (Thresholds.consistency_floor) decides
    assert info["threshold_source"].startswith("floor (median + 5*MAD") and info["judged"] == 30
    assert info["threshold"] == Thresholds().consistency_floor
    assert info["rejected"] == 2 and info["threshold"] > info["median"]
    row = out.filter(pl.col("episode_id") == "syn/11").row(0, named=True)
    assert row["reason"].startswith("action_state_inconsistent: dtw=")
    assert f"> threshold={info['threshold']:.6g}" in row["reason"]
    assert row["reason_code"] == "action_state_inconsistent"
    assert out["consistency_dtw"].null_count() == 0
    assert out.height == episodes.height  # nothing dropped


def test_config_threshold_and_already_rejected() -> None:
    frames, episodes, _ = _planted()
    episodes = episodes.with_columns(
        pl.when(pl.col("episode_id") == "syn/0").then(False).otherwise(pl.col("kept"))
        .alias("kept"),
        pl.when(pl.col("episode_id") == "syn/0").then(pl.lit("black_segment: 40%"))
        .otherwise(pl.col("reason")).alias("reason"))
    out, info = consistency_gate(frames, episodes, EEF_FIELD_MAP, Thresholds(consistency=1e9))
    assert info["threshold_source"] == "config" and info["rejected"] == 0
    r0 = out.filter(pl.col("episode_id") == "syn/0").row(0, named=True)
    assert r0["reason"] == "black_segment: 40%" and r0["consistency_dtw"] is None


def test_no_slice_with_both_is_skipped_with_reason() -> None:
    fm = FieldMap.model_validate({"slices": [
        {"name": "arm", "kind": "eef", "action": {"start": 0, "stop": 7, "tag": "abs_quat"}},
        {"name": "grip", "kind": "gripper", "state": {"start": 7, "stop": 8, "tag": "abs_joint"}},
    ]})
    frames, episodes, _ = _planted()
    out, info = consistency_gate(frames, episodes.drop("consistency_dtw"), fm, Thresholds())
    assert info["skipped"].startswith("no slice has both an action and a state")
    assert info["skipped_slices"] == {"arm": "no state", "grip": "no action"}
    assert out["kept"].all() and "consistency_dtw" in out.columns


def test_partial_slices_and_length_one_episode() -> None:
    fm = FieldMap.model_validate({"slices": [
        {"name": "arm", "kind": "eef", "state": {"start": 0, "stop": 7, "tag": "abs_quat"},
         "action": {"start": 0, "stop": 7, "tag": "abs_quat"}},
        {"name": "grip", "kind": "gripper", "state": {"start": 7, "stop": 8, "tag": "abs_joint"}},
    ]})
    eps = _episodes(10)
    eps.append((eps[0][0][:1], eps[0][1][:1]))  # one frame: nothing to compare
    frames, episodes = canonical_tables("syn", eps, ["t"] * len(eps))
    out, info = consistency_gate(frames.drop("action.grip"), episodes, fm, Thresholds())
    assert info["slices"] == ["arm"] and info["skipped_slices"] == {"grip": "no action"}
    assert info["too_short"] == ["syn/10"] and info["judged"] == 10
    assert out.filter(pl.col("episode_id") == "syn/10")["kept"].item() is True


def test_non_finite_frames_fail_loudly() -> None:
    frames, episodes, _ = _planted()
    arr = np.stack(frames["state.arm"].to_numpy()).copy()
    arr[5, 0] = np.nan
    frames = frames.with_columns(pl.Series("state.arm", arr, dtype=pl.Array(pl.Float64, 7)))
    msg = r"episode syn/0 has a non-finite value in state.arm at frame_index 5"
    with pytest.raises(ValueError, match=msg):
        consistency_gate(frames, episodes, EEF_FIELD_MAP, Thresholds())


def test_clean_source_keeps_everything_despite_tiny_mad() -> None:
    """Perfectly consistent episodes (distances ~1e-9) are all kept: MAD ~ 0 must not make
    median + k*MAD reject the ones a hair above the median."""
    eps = _episodes()
    frames, episodes = canonical_tables("syn", eps, ["t"] * len(eps))
    out, info = consistency_gate(frames, episodes, EEF_FIELD_MAP, Thresholds(), DTWSpec())
    assert info["rejected"] == 0 and out["kept"].all(), info
    strict = Thresholds(consistency_floor=0.0)
    _out2, info2 = consistency_gate(frames, episodes, EEF_FIELD_MAP, strict, DTWSpec())
    assert info2["threshold_source"] == "median + 5*MAD"

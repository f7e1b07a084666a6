# ruff: noqa: F811  -- pytest fixtures imported from ingest_helpers
"""Broken input of issue 12: every case is a rejection with its reason (or a clear error
naming the file), never a crash, and never silently accepted."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import polars as pl
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from ingest_helpers import (  # noqa: F401 -- fixtures
    copy_ds,
    data_file,
    g1_subset_v21,
    synthetic_ds,
    synthetic_video_ds,
)

from finevla_pipeline.canonical import checks
from finevla_pipeline.canonical.pipeline import canonicalize_source, frame_schema
from finevla_pipeline.config import Thresholds
from finevla_pipeline.sources.lerobot import (
    SourceError,
    build_index,
    check_contiguous,
    prepare_lerobot,
)
from finevla_pipeline.sources.synthetic import default_field_map

TH = Thresholds(min_seconds=1.0)
FM = default_field_map()


def run(ds: Path) -> tuple[pl.DataFrame, pl.DataFrame]:
    index = build_index(ds, "s")
    frames, episodes = canonicalize_source(ds, index, FM, TH, "s", progress=False)
    ok, meta = checks.episodes_complete(index, episodes, frames)
    assert ok, meta
    return frames, episodes


def rewrite(ds: Path, fn) -> None:
    path = data_file(ds)
    pq.write_table(fn(pq.read_table(path)), path)


def set_column(table: pa.Table, key: str, values) -> pa.Table:
    idx = table.schema.get_field_index(key)
    return table.set_column(idx, key, pa.array(values, table.schema.field(key).type))


def test_checks_accept_an_empty_frames_table() -> None:
    empty = pl.DataFrame(schema=frame_schema(FM))
    episodes = pl.DataFrame(schema={"episode_id": pl.String, "length": pl.Int64})
    assert checks.all_finite(empty) == (True, {"bad_frames": 0, "bad_episodes": []})
    assert checks.unit_quaternions(empty, FM)[0]
    assert checks.frames_ordered(episodes, empty)[0]


def test_duplicate_episode_index_rejects_both_episodes(synthetic_ds: Path,
                                                       tmp_path: Path) -> None:
    ds = copy_ds(synthetic_ds, tmp_path / "ds")
    ep = pq.read_table(data_file(ds)).column("episode_index").to_numpy()
    rewrite(ds, lambda t: set_column(t, "episode_index", np.where(ep == 1, 0, ep)))
    frames, episodes = run(ds)
    assert episodes["kept"].to_list() == [False, False, True, True]
    assert episodes["reason_code"][0] == "row_count"
    assert "80 rows" in episodes["reason"][0] and "length 40" in episodes["reason"][0]
    assert episodes["reason_code"][1] == "data_unreadable"  # no rows left for episode 1
    assert checks.frames_ordered(episodes, frames)[0]


def test_repeated_frame_index_and_backward_timestamps_reject(synthetic_ds: Path,
                                                             tmp_path: Path) -> None:
    ds = copy_ds(synthetic_ds, tmp_path / "ds")
    t = pq.read_table(data_file(ds))
    ep = t.column("episode_index").to_numpy()
    fi = t.column("frame_index").to_numpy().copy()
    ts = t.column("timestamp").to_numpy().copy()
    fi[np.flatnonzero(ep == 1)[5]] = 4  # frame 4 twice, frame 5 missing
    ts[np.flatnonzero(ep == 2)[7]] = ts[np.flatnonzero(ep == 2)[6]]  # time stands still
    rewrite(ds, lambda tb: set_column(set_column(tb, "frame_index", fi), "timestamp", ts))
    _, episodes = run(ds)
    assert episodes["kept"].to_list() == [True, False, False, True]
    assert episodes["reason_code"].to_list()[1:3] == ["frame_order", "frame_order"]
    assert "frame_index" in episodes["reason"][1] and "timestamps" in episodes["reason"][2]


def test_frames_ordered_check_sees_interleaved_episodes() -> None:
    frames = pl.DataFrame({"episode_id": ["s/0"] * 4, "frame_index": [0, 0, 1, 1],
                           "timestamp": [0.0, 0.0, 0.1, 0.1]})
    episodes = pl.DataFrame({"episode_id": ["s/0"], "length": [2]})
    ok, meta = checks.frames_ordered(episodes, frames)
    assert not ok and meta["bad_episodes"] == ["s/0"]


def test_wrong_fps_in_info_is_rejected(synthetic_ds: Path, tmp_path: Path) -> None:
    ds = copy_ds(synthetic_ds, tmp_path / "ds")
    info_path = ds / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info["fps"] = 15  # the timestamps step 1/30 s
    info_path.write_text(json.dumps(info))
    _, episodes = run(ds)
    assert not episodes["kept"].any()
    assert set(episodes["reason_code"]) == {"fps_mismatch"}
    assert str(info_path) in episodes["reason"][0] and "30 fps" in episodes["reason"][0]


def test_fps_disagreeing_with_the_video_is_rejected(synthetic_video_ds: Path,
                                                    tmp_path: Path) -> None:
    ds = copy_ds(synthetic_video_ds, tmp_path / "ds")
    info_path = ds / "meta" / "info.json"
    info = json.loads(info_path.read_text())
    info["fps"] = 15  # timestamps rewritten to agree; the mp4 still runs at 30 fps
    info_path.write_text(json.dumps(info))
    ts = pq.read_table(data_file(ds)).column("timestamp").to_numpy() * 2
    rewrite(ds, lambda t: set_column(t, "timestamp", ts))
    _, episodes = run(ds)
    assert not episodes["kept"].any()
    assert set(episodes["reason_code"]) == {"fps_mismatch"}
    assert ".mp4 runs at 30 fps" in episodes["reason"][0]


def test_ragged_vector_rows_reject_only_their_episode(synthetic_ds: Path,
                                                      tmp_path: Path) -> None:
    ds = copy_ds(synthetic_ds, tmp_path / "ds")
    t = pq.read_table(data_file(ds))
    ep = t.column("episode_index").to_numpy()
    rows = t.column("observation.state").to_pylist()
    bad_row = int(np.flatnonzero(ep == 2)[3])
    rows[bad_row] = rows[bad_row][:-1]
    idx = t.schema.get_field_index("observation.state")
    t = t.set_column(idx, "observation.state", pa.array(rows, pa.list_(pa.float32())))
    pq.write_table(t, data_file(ds))
    _, episodes = run(ds)
    assert episodes["kept"].to_list() == [True, True, False, True]
    reason = episodes["reason"][2]
    assert reason.startswith("data_unreadable:") and str(data_file(ds)) in reason
    assert "episode 2" in reason and "'observation.state'" in reason and "ragged" in reason


def test_contiguity_error_names_the_missing_indices() -> None:
    with pytest.raises(SourceError, match=r"missing \[2\], repeated \[1\]"):
        check_contiguous([0, 1, 1], Path("meta/episodes"))
    with pytest.raises(SourceError, match=r"missing \[1, 2\], repeated \[\]"):
        check_contiguous([0, 5, 6], Path("meta/episodes"))


def test_garbage_v21_video_fails_before_conversion_naming_it(tmp_path: Path) -> None:
    src = g1_subset_v21(tmp_path / "g1_v21", n=2)
    mp4 = src / "videos" / "chunk-000" / "observation.images.cam_high" / "episode_000001.mp4"
    mp4.write_bytes(b"\x00not an mp4\x00" * 1000)
    with pytest.raises(SourceError) as err:
        prepare_lerobot(src, tmp_path / "out", "test/g1")
    assert str(mp4) in str(err.value) and "episode 1" in str(err.value)
    assert "cannot be decoded" in str(err.value)
    assert not (tmp_path / "out").exists()

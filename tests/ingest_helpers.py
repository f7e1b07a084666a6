"""Helpers and shared fixtures for the ingest/canonical tests (import the fixtures you use)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import yaml

from finevla_pipeline.sources.synthetic import SyntheticSpec, write_dataset

REPO = Path(__file__).resolve().parent.parent
G1_V21 = REPO.parent / "shared" / "data" / "real" / "g1_pick_bottle_v21"
SKIP_G1 = f"real G1 data not found at {G1_V21} (needs a copy of shared/ at ../shared)"


def need_g1() -> Path:
    if not (G1_V21 / "meta" / "info.json").is_file():
        pytest.skip(SKIP_G1)
    return G1_V21


def g1_subset_v21(dst: Path, n: int = 3) -> Path:
    """A v2.1 copy of the first ``n`` G1 episodes (fast conversions in tests)."""
    src = need_g1()
    (dst / "meta").mkdir(parents=True)
    info = json.loads((src / "meta" / "info.json").read_text())
    eps = [json.loads(line) for line in (src / "meta" / "episodes.jsonl").read_text().splitlines()][:n]
    info.update(total_episodes=n, total_frames=sum(e["length"] for e in eps), total_videos=n,
                splits={"train": f"0:{n}"})
    (dst / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    (dst / "meta" / "episodes.jsonl").write_text("".join(json.dumps(e) + "\n" for e in eps))
    stats = (src / "meta" / "episodes_stats.jsonl").read_text().splitlines()[:n]
    (dst / "meta" / "episodes_stats.jsonl").write_text("\n".join(stats) + "\n")
    shutil.copy(src / "meta" / "tasks.jsonl", dst / "meta" / "tasks.jsonl")
    for i in range(n):
        for rel in (f"data/chunk-000/episode_{i:06d}.parquet",
                    f"videos/chunk-000/observation.images.cam_high/episode_{i:06d}.mp4"):
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(src / rel, dst / rel)
    return dst


def field_map_yaml(fm) -> dict:
    return fm.model_dump(mode="json")


def write_config(path: Path, data_root: Path, sources: list[dict]) -> Path:
    path.write_text(yaml.safe_dump({"data_root": str(data_root), "sources": sources}))
    return path


def data_file(dataset_dir: Path) -> Path:
    return dataset_dir / "data" / "chunk-000" / "file-000.parquet"


def edit_vectors(dataset_dir: Path, key: str, episode: int, fn) -> None:
    """Rewrite ``key`` of one episode's rows in the v3.0 data file with ``fn(array)``."""
    path = data_file(dataset_dir)
    table = pq.read_table(path)
    ep = table.column("episode_index").to_numpy()
    col = table.column(key).combine_chunks()
    width = col.type.list_size
    arr = col.flatten().to_numpy(zero_copy_only=False).reshape(len(col), width).copy()
    arr[ep == episode] = fn(arr[ep == episode])
    new = pa.FixedSizeListArray.from_arrays(pa.array(arr.ravel(), col.type.value_type), width)
    table = table.set_column(table.schema.get_field_index(key), key, new)
    pq.write_table(table, path)


@pytest.fixture(scope="session")
def synthetic_video_ds(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A pristine v3.0 dataset: 3 episodes x 45 frames (1.5 s) with video; episode 1 black.
    Copy it before modifying it (see :func:`copy_ds`)."""
    out = tmp_path_factory.mktemp("synthetic") / "video3"
    return write_dataset(out, SyntheticSpec(n_episodes=3, length=45, video=True,
                                            black_episodes=(1,)))


@pytest.fixture(scope="session")
def synthetic_ds(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A pristine v3.0 dataset without video: 4 episodes x 40 frames."""
    out = tmp_path_factory.mktemp("synthetic") / "plain4"
    return write_dataset(out, SyntheticSpec(n_episodes=4, length=40))


@pytest.fixture(scope="session")
def g1_converted(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The full real G1 dataset converted to v3.0 once per session."""
    from finevla_pipeline.sources.lerobot import prepare_lerobot

    src = need_g1()
    return prepare_lerobot(src, tmp_path_factory.mktemp("g1") / "dataset", "test/g1").dataset_dir


def copy_ds(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def finite(x: np.ndarray) -> bool:
    return bool(np.isfinite(x).all())

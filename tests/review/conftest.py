"""Fixtures of the review tests: a tiny LeRobot v3.0 dataset with video, a config with a
simulated and a real source, drafts/clusters/raw-index tables, a store and a live server."""

from __future__ import annotations

import json
import shutil
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl
import pytest
import yaml

from finevla_pipeline.config import Config, load_config
from finevla_pipeline.review.store import ReviewStore
from finevla_pipeline.storage import DataRoot, write_parquet

FPS = 10
N_EPISODES = 4
FRAMES = 20
CAM = "observation.images.cam"


def make_dataset(root: Path, n_episodes: int = N_EPISODES, frames: int = FRAMES) -> Path:
    """A LeRobot v3.0 dataset (several episodes in one mp4) made with LeRobotDataset.create."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    feats = {
        "observation.state": {"dtype": "float32", "shape": (2,), "names": None},
        "action": {"dtype": "float32", "shape": (2,), "names": None},
        CAM: {"dtype": "video", "shape": (64, 64, 3), "names": ["height", "width", "channels"]},
    }
    ds = LeRobotDataset.create("local/review_test", fps=FPS, features=feats, root=root,
                               use_videos=True)
    for ep in range(n_episodes):
        for i in range(frames):
            img = np.full((64, 64, 3), 40, dtype=np.uint8)
            x = 4 + i * 2
            img[20:40, x:x + 12] = (220, 60 + 40 * ep, 60)  # a square moving right
            ds.add_frame({"observation.state": np.array([i, ep], np.float32),
                          "action": np.array([i + 1, ep], np.float32), CAM: img,
                          "task": "put the red cube in the green zone"})
        ds.save_episode()
    ds.finalize()
    return root


@pytest.fixture(scope="session")
def dataset_template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_dataset(tmp_path_factory.mktemp("tmpl") / "dataset")


DRAFTS = {
    0: {"Step1": "Move the gripper above the red cube.", "Step2": "Grasp the red cube.",
        "Step3": "Place it in the green zone."},
    1: {"Step1": "Grasp the blue cube.", "Step2": "Place it in the green zone."},
    2: {"Step1": "Reach the red cube.", "Step2": "Lift it."},
    3: {"Step1": "Push the red cube forward."},
}


@dataclass
class Env:
    cfg: Config
    root: DataRoot
    dataset_dir: Path
    config_path: Path

    def store(self) -> ReviewStore:
        return ReviewStore.from_config(self.cfg)


def write_tables(root: DataRoot, source: str, dataset_dir: Path) -> None:
    eids = [f"{source}/{i}" for i in range(N_EPISODES)]
    write_parquet(pl.DataFrame({
        "episode_id": eids, "episode_index": list(range(N_EPISODES)),
        "task": ["put the red cube in the green zone"] * N_EPISODES,
        "raw_instruction": ["put the red cube in the green zone"] * N_EPISODES,
        "length": [FRAMES] * N_EPISODES, "fps": [float(FPS)] * N_EPISODES,
        "cameras": [[CAM]] * N_EPISODES, "video_status": ["ok"] * N_EPISODES,
        "dataset_dir": [str(dataset_dir)] * N_EPISODES}), root.raw_index(source))
    spans = {f"Step{k + 1}": {"_span_s": [k * 0.6, k * 0.6 + 0.6]} for k in range(3)}
    write_parquet(pl.DataFrame({
        "episode_id": eids, "source": [source] * N_EPISODES,
        "annotator": ["vlm"] * N_EPISODES, "model": ["test-double"] * N_EPISODES,
        "prompt_version": ["v1"] * N_EPISODES,
        "steps_json": [json.dumps(DRAFTS[i]) for i in range(N_EPISODES)],
        "slots_json": [json.dumps(spans)] * N_EPISODES,
        "status": ["ok", "ok", "ok", "failed"], "reason": [None, None, None, "bad json"]}),
        root.drafts(source))
    write_parquet(pl.concat([canonical_frames(f"{source}/{i}", i, "right" if i == 3 else "left")
                             for i in range(N_EPISODES)]), root.canonical_frames(source))
    # cluster A: rep 0 with members 2 (close) and 3 (far); cluster B: rep 1 alone
    write_parquet(pl.DataFrame({
        "episode_id": eids, "task": ["t"] * N_EPISODES, "cluster": [0, 1, 0, 0],
        "cluster_size": [3, 1, 3, 3], "is_representative": [True, True, False, False],
        "dist_to_rep": [0.0, 0.0, 0.5, 5.0]}), root.clusters(source))


def canonical_frames(eid: str, idx: int, arm: str = "left", frames: int = FRAMES
                     ) -> pl.DataFrame:
    """Canonical rows (the g1_inspire_26 field map) of one arm reaching, closing its hand,
    moving back and opening it; the other arm still (what the facts gate reads)."""
    t = np.arange(frames)
    reach = np.clip(t / 8, 0, 1) - np.clip((t - 11) / 7, 0, 1)
    hand = np.clip((t - 8) / 2, 0, 1) - np.clip((t - 15) / 2, 0, 1)
    moving = {"arm": np.outer(reach * 0.8, np.ones(7)), "hand": np.outer(hand, np.ones(6))}
    cols: dict[str, list] = {"episode_id": [eid] * frames, "episode_index": [idx] * frames,
                             "frame_index": t.tolist(), "timestamp": (t / FPS).tolist()}
    for side in ("left", "right"):
        for part, width in (("arm", 7), ("hand", 6)):
            v = moving[part] if side == arm else np.zeros((frames, width))
            cols[f"state.{side}_{part}"] = cols[f"action.{side}_{part}"] = v.tolist()
    return pl.DataFrame(cols)


@pytest.fixture
def env(tmp_path: Path, dataset_template: Path) -> Env:
    ds = tmp_path / "g1_dataset"
    shutil.copytree(dataset_template, ds)
    sim_ds = tmp_path / "data" / "raw" / "sim" / "dataset"
    shutil.copytree(dataset_template, sim_ds)
    cfg_path = tmp_path / "finevla.yaml"
    cfg_path.write_text(yaml.safe_dump({
        "data_root": "data",
        "sources": [
            {"name": "sim", "format": "maniskill", "preset": "g1_inspire_26"},
            {"name": "g1", "format": "lerobot", "path": str(ds), "preset": "g1_inspire_26",
             "propagate_max_distance": 1.0},
        ],
        "review": {"lease_minutes": 20.0},
    }))
    cfg = load_config(cfg_path)
    root = DataRoot(cfg.root)
    write_tables(root, "g1", ds)
    write_tables(root, "sim", sim_ds)
    return Env(cfg, root, ds, cfg_path)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Server:
    url: str
    store: ReviewStore
    env: Env


@pytest.fixture
def server(env: Env):
    import uvicorn

    from finevla_pipeline.review.app import create_app
    from finevla_pipeline.review.importer import import_drafts
    from finevla_pipeline.review.security import add_reviewer

    store = env.store()
    import_drafts(store, env.root, "g1")
    add_reviewer(store, "alice", "alice-password", with_token=False)
    add_reviewer(store, "bob", "bob-password-1")
    port = free_port()
    srv = uvicorn.Server(uvicorn.Config(create_app(store), host="127.0.0.1", port=port,
                                        log_level="warning", lifespan="off"))
    th = threading.Thread(target=srv.run, daemon=True)
    th.start()
    for _ in range(200):
        if srv.started:
            break
        time.sleep(0.02)
    assert srv.started, "uvicorn did not start"
    yield Server(f"http://127.0.0.1:{port}", store, env)
    srv.should_exit = True
    th.join(timeout=10)
    store.dispose()

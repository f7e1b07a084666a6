"""Generate a source's sim dataset (the pipeline's entry point), cached by config hash.

``generate_dataset(spec, out_dir)`` writes a LeRobot v3.0 dataset into ``out_dir`` with
``ground_truth.parquet`` beside ``meta/`` and ``finevla_sim.json`` (the hash, the tasks and
the success figures). When ``out_dir`` already holds a dataset of the same hash it is
returned untouched. Episode ``e`` of every variant of a task uses the same scene seed, so
variants are paired in the same scene.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from finevla_policy.sim.tasks import CONTROL_FREQ, TaskSpec, Variant, select_tasks

GENERATOR_VERSION = 4  # bump when demos, the recorded layout or the GT facts change
MANIFEST = "finevla_sim.json"


@dataclass(frozen=True)
class EpisodePlan:
    task: TaskSpec
    variant: Variant
    scene_seed: int
    strategy_seed: tuple[int, ...]


def scene_seed(seed: int, task_index: int, episode: int) -> int:
    """The scene seed of episode ``episode`` of the ``task_index``-th task (all its variants)."""
    return int(seed) * 100_003 + task_index * 10_007 + episode


def plan_episodes(spec) -> list[EpisodePlan]:
    """Every episode the spec asks for, in recording order (task, episode, variant)."""
    tasks = select_tasks(list(spec.tasks))
    kinds = {t.source_kind for t in tasks}
    if len(kinds) > 1:
        raise ValueError(f"sim tasks {[t.name for t in tasks]} mix one- and two-arm tasks; a "
                         "source has one field map: give them separate sources")
    plans = []
    for ti, task in enumerate(tasks):
        for e in range(spec.episodes_per_variant):
            scene = scene_seed(spec.seed, ti, e)
            for vi, var in enumerate(task.variants):
                plans.append(EpisodePlan(task, var, scene, (int(spec.seed), ti, vi, e)))
    return plans


def spec_hash(spec, source: str) -> str:
    from finevla_policy.storage import content_hash

    return content_hash("finevla-sim", GENERATOR_VERSION, source, spec.model_dump(mode="json"))


def cached(out_dir: Path, digest: str) -> bool:
    m = Path(out_dir) / MANIFEST
    if not m.is_file():
        return False
    try:
        return json.loads(m.read_text()).get("hash") == digest
    except (json.JSONDecodeError, OSError):
        return False


def generate_dataset(spec, out_dir: Path, *, source: str = "sim", progress: bool = True) -> Path:
    """Generate (or reuse) the dataset of a ``format: maniskill`` source. Returns ``out_dir``."""
    from finevla_policy.storage import atomic_dir, write_json

    out_dir = Path(out_dir)
    digest = spec_hash(spec, source)
    if cached(out_dir, digest):
        return out_dir
    plans = plan_episodes(spec)
    if not plans:
        raise ValueError(f"source {source!r}: the sim spec asks for no episodes "
                         f"(episodes_per_variant={spec.episodes_per_variant})")
    t0 = time.perf_counter()
    with atomic_dir(out_dir) as tmp:
        rows = _record(plans, spec, tmp / "ds", source, progress)
        check_video_segments(tmp / "ds")
        for p in (tmp / "ds").iterdir():
            p.rename(tmp / p.name)
        (tmp / "ds").rmdir()
        from finevla_policy.sim.recording import write_ground_truth

        write_ground_truth(rows, tmp)
        write_json(_manifest(digest, spec, source, rows, time.perf_counter() - t0), tmp / MANIFEST)
    return out_dir


ENCODER_QUEUE_FRAMES = 100_000  # > any episode's length: the encoder never drops a frame


def check_video_segments(dataset_dir: Path) -> None:
    """Every episode's video segment must hold exactly its frames (``to - from == length /
    fps``); raise naming the episode otherwise, so a generated dataset never ships a
    recording with lost frames."""
    import polars as pl

    info = json.loads((dataset_dir / "meta" / "info.json").read_text())
    fps = float(info["fps"])
    keys = [k for k, f in info["features"].items() if f.get("dtype") == "video"]
    if not keys:
        return
    meta = pl.read_parquet(sorted((dataset_dir / "meta" / "episodes").rglob("*.parquet")))
    for row in meta.iter_rows(named=True):
        for k in keys:
            frames = round((row[f"videos/{k}/to_timestamp"] - row[f"videos/{k}/from_timestamp"])
                           * fps)
            if frames != int(row["length"]):
                raise RuntimeError(f"{dataset_dir}: episode {row['episode_index']}: video {k} "
                                   f"has {frames} frames, the episode {row['length']} "
                                   "(the encoder lost frames)")


def _quiet_writers() -> None:
    """Silence per-episode progress bars of ``datasets`` and the video encoder's log."""
    import logging
    import os

    import datasets

    os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1: errors only

    datasets.disable_progress_bars()
    try:
        import av

        av.logging.set_level(av.logging.ERROR)
    except (ImportError, AttributeError):
        pass
    logging.getLogger("mani_skill").setLevel(logging.ERROR)


def _record(plans: list[EpisodePlan], spec, root: Path, source: str, progress: bool):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from tqdm import tqdm

    from finevla_policy.sim.envs import make_env
    from finevla_policy.sim.recording import add_demo, features, ground_truth_row
    from finevla_policy.sim.rollout import run_demo
    from finevla_policy.sim.scripted import sample_strategy

    _quiet_writers()
    cams = list(spec.cameras)
    bimanual = plans[0].task.bimanual
    ds = LeRobotDataset.create(repo_id=f"finevla/{source}", fps=CONTROL_FREQ, root=root,
                               features=features(bimanual, cams, spec.image_size),
                               robot_type="panda_bimanual" if bimanual else "panda",
                               use_videos=bool(cams), streaming_encoding=bool(cams),
                               # offline generation has no real-time limit: LeRobot's
                               # streaming encoder drops frames when its queue is full (it did
                               # on 2 loaded cores), so let the queue hold a whole episode
                               encoder_queue_maxsize=ENCODER_QUEUE_FRAMES)
    retry_rate = float(spec.options.get("retry_rate", 0.15))
    envs: dict[str, Any] = {}
    rows = []
    bar = tqdm(plans, desc=f"sim {source}", unit="demo", disable=not progress)
    try:
        for i, plan in enumerate(bar):
            env = envs.get(plan.task.env_id)
            if env is None:
                for old in envs.values():
                    old.close()
                envs.clear()
                env = envs[plan.task.env_id] = make_env(plan.task.env_id, cameras=cams,
                                                        image_size=spec.image_size)
            rng = np.random.default_rng(plan.strategy_seed)
            st = sample_strategy(plan.task, plan.variant, rng, retry_rate=retry_rate)
            demo = run_demo(env, plan.variant, plan.scene_seed, strategy=st, cameras=tuple(cams))
            add_demo(ds, demo, cams)
            rows.append(ground_truth_row(demo, source, i))
            bar.set_postfix(task=plan.task.name, ok=f"{np.mean([r['success'] for r in rows]):.2f}")
    finally:
        for env in envs.values():
            env.close()
        ds.finalize()
    return rows


def _manifest(digest: str, spec, source: str, rows: list[dict], seconds: float) -> dict:
    per_variant: dict[str, list[bool]] = {}
    for r in rows:
        per_variant.setdefault(f"{r['task']}/{r['variant']}", []).append(r["success"])
    return {"hash": digest, "generator_version": GENERATOR_VERSION, "source": source,
            "spec": spec.model_dump(mode="json"), "episodes": len(rows),
            "frames": int(sum(r["length"] for r in rows)), "seconds": round(seconds, 2),
            "success_rate": {k: float(np.mean(v)) for k, v in sorted(per_variant.items())}}

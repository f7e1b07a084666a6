"""PNG frame strips of recorded episodes (a quick visual check of a dataset).

Frames come from the dataset's video when it has one; a state-only dataset is replayed in
the sim from its ground truth (same seed and strategy give the same demo) with a camera.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from finevla_policy.sim.recording import read_ground_truth


def _pick_frames(length: int, n: int) -> list[int]:
    return sorted({round(x) for x in np.linspace(0, length - 1, n)})


def _step_at(row: dict, t: int) -> str:
    name = ""
    for s, nm in zip(row["step_starts"], row["step_names"]):
        if t >= s:
            name = nm
    return name


def frames_from_dataset(dataset_dir: Path, episode: int, camera: str | None,
                        idx: list[int]) -> tuple[list[np.ndarray], str] | None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("finevla/sim", root=dataset_dir, episodes=[episode])
    keys = list(ds.meta.video_keys)
    if not keys:
        return None
    key = f"observation.images.{camera}" if camera else keys[0]
    if key not in keys:
        raise ValueError(f"{dataset_dir}: no camera {key!r}; has {keys}")
    out = []
    for t in idx:
        img = ds[t][key]  # episode-filtered: index t is the t-th frame of the episode
        out.append((img.permute(1, 2, 0).numpy() * 255).clip(0, 255).astype(np.uint8))
    return out, key.rsplit(".", 1)[-1]


def frames_from_replay(row: dict, camera: str | None, size: int,
                       idx: list[int]) -> tuple[list[np.ndarray], str]:
    from finevla_policy.sim.envs import make_env
    from finevla_policy.sim.rollout import run_demo
    from finevla_policy.sim.scripted import Strategy

    cam = camera or "base_camera"
    env = make_env(row["task"], cameras=[cam], image_size=size)
    try:
        st = Strategy(**json.loads(row["strategy"]))
        demo = run_demo(env, row["variant"], int(row["seed"]), strategy=st, cameras=(cam,))
    finally:
        env.close()
    return [demo.images[cam][min(t, demo.length - 1)] for t in idx], cam


def frame_strip(dataset_dir: str | Path, episode: int, out: str | Path | None = None, *,
                n_frames: int = 8, camera: str | None = None, size: int = 160) -> Path:
    """Write ``n_frames`` evenly spaced frames of ``episode`` side by side, labelled."""
    import cv2

    dataset_dir = Path(dataset_dir)
    gt = read_ground_truth(dataset_dir).filter(episode_index=episode)
    if gt.height == 0:
        raise KeyError(f"{dataset_dir}: no episode {episode} in the ground truth")
    row = gt.row(0, named=True)
    idx = _pick_frames(int(row["length"]), n_frames)
    got = frames_from_dataset(dataset_dir, episode, camera, idx)
    frames, cam = got if got is not None else frames_from_replay(row, camera, size, idx)
    tiles = []
    for t, img in zip(idx, frames):
        tile = cv2.resize(img, (size, size), interpolation=cv2.INTER_NEAREST)
        band = np.full((22, size, 3), 255, np.uint8)
        cv2.putText(band, f"{t} {_step_at(row, t)}", (3, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (0, 0, 0), 1, cv2.LINE_AA)
        tiles.append(np.concatenate([band, tile], axis=0))
    strip = np.concatenate(tiles, axis=1)
    title = np.full((24, strip.shape[1], 3), 235, np.uint8)
    text = (f"{row['episode_id']}  {row['task']} / {row['variant']}  "
            f"success={row['success']}  {cam}  | {row['fg_instruction']}")
    cv2.putText(title, text[:160], (4, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1,
                cv2.LINE_AA)
    strip = np.concatenate([title, strip], axis=0)
    out = Path(out) if out else dataset_dir / "renders" / f"episode_{episode}.png"
    out.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(out), cv2.cvtColor(strip, cv2.COLOR_RGB2BGR))
    return out

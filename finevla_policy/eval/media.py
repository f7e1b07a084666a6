"""A few short rollout videos (animated GIF, plays in any browser) and thumbnails (PNG).

A trial is re-run with one camera (rendering costs ~5x a state-only step), so only a few
are recorded; the trial is deterministic per seed, so the video shows the scored rollout.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from finevla_policy.eval.protocol import EnvAdapter, EvalConfig, Policy, TrialResult, TrialSpec
from finevla_policy.storage import write_bytes


def gif_bytes(frames: list[np.ndarray], fps: float = 10.0, every: int = 2) -> bytes:
    from PIL import Image

    imgs = [Image.fromarray(f) for f in frames[::every]] or [Image.new("RGB", (8, 8))]
    buf = io.BytesIO()
    imgs[0].save(buf, format="GIF", save_all=True, append_images=imgs[1:], loop=0,
                 duration=int(1000 * every / fps), optimize=False)
    return buf.getvalue()


def thumbnail_bytes(frames: list[np.ndarray], n: int = 4) -> bytes:
    """A strip of ``n`` frames evenly spaced over the rollout, as PNG."""
    from PIL import Image

    if not frames:
        frames = [np.zeros((8, 8, 3), np.uint8)]
    pick = np.linspace(0, len(frames) - 1, min(n, len(frames))).round().astype(int)
    strip = np.concatenate([frames[i] for i in pick], axis=1)
    buf = io.BytesIO()
    Image.fromarray(strip).save(buf, format="PNG")
    return buf.getvalue()


def record_trial(policy: Policy, adapter: EnvAdapter, spec: TrialSpec, cfg: EvalConfig,
                 out_dir: str | Path, camera: str = "base_camera",
                 image_size: int = 128) -> tuple[TrialResult, dict[str, Path]]:
    """Run ``spec`` with ``camera`` and write ``<name>.gif`` and ``<name>.png`` into
    ``out_dir`` (name from the trial id)."""
    from finevla_policy.eval.rollout import run_trial
    from finevla_policy.sim.envs import make_env

    env = make_env(spec.task, cameras=(camera,), image_size=image_size)
    frames: list[np.ndarray] = []
    try:
        res = run_trial(env, policy, adapter, spec, cfg, frames=frames, camera=camera)
    finally:
        env.close()
    name = spec.trial_id.replace("/", "__")
    out = Path(out_dir)
    paths = {"gif": write_bytes(gif_bytes(frames), out / f"{name}.gif"),
             "png": write_bytes(thumbnail_bytes(frames), out / f"{name}.png")}
    return res, paths

"""Tiny synthetic training sets of the policy tests."""

from __future__ import annotations

import numpy as np

from finevla_policy.data import EpisodeArrays, ManifestRow, TrainingSet
from finevla_policy.toy import opposite_instructions_set  # noqa: F401 (the tests' import)


def smooth_set(n_eps: int = 3, n_frames: int = 16, seed: int = 0) -> TrainingSet:
    """Deterministic smooth trajectories: action = next state's first two dims."""
    rng = np.random.default_rng(seed)
    eps = []
    for e in range(n_eps):
        t = np.linspace(0, 1, n_frames + 1, dtype=np.float32)[:, None]
        phase = rng.uniform(0, np.pi)
        traj = np.concatenate([np.sin(3 * t + phase), np.cos(2 * t + phase), t], 1)
        eps.append(EpisodeArrays(f"toy/{e}", traj[:-1].astype(np.float32),
                                 traj[1:, :2].astype(np.float32)))
    rows = [ManifestRow(e, "trace the curve", 1.0, "raw") for e in range(n_eps)]
    return TrainingSet(eps, rows, {}, ["a0", "a1"], "toy")


def image_only_set(size: int = 64, n_frames: int = 12, camera: str = "cam") -> TrainingSet:
    """Two episodes with the same states and the same instruction; only the camera tells
    them apart: a red square (episode 0, action -1) or a blue one (episode 1, action +1),
    drawn at a position that moves from frame to frame on a noisy grey background."""
    rng = np.random.default_rng(0)
    state = np.tile(np.array([[0.2, -0.1, 0.5]], np.float32), (n_frames, 1))
    state = state + np.linspace(0, 0.1, n_frames, dtype=np.float32)[:, None]
    eps = []
    for e, colour in enumerate(((220, 30, 30), (30, 30, 220))):
        img = rng.integers(90, 140, (n_frames, 3, size, size)).astype(np.uint8)
        side = size // 3
        for t in range(n_frames):
            y, x = rng.integers(0, size - side, 2)
            img[t, :, y:y + side, x:x + side] = np.array(colour, np.uint8)[:, None, None]
        action = np.full((n_frames, 2), -1.0 if e == 0 else 1.0, np.float32)
        eps.append(EpisodeArrays(f"toy/{e}", state.copy(), action, {camera: img}))
    rows = [ManifestRow(0, "move the cube", 0.5, "fg"), ManifestRow(1, "move the cube", 0.5, "fg")]
    return TrainingSet(eps, rows, {"proprio": [0, 2], "object": [2, 3]}, ["a0", "a1"], "toy")

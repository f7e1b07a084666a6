"""Tiny synthetic training sets with a known answer, for checks that a policy learns (the
device check, the learning tests)."""

from __future__ import annotations

import numpy as np

from finevla_policy.data import EpisodeArrays, ManifestRow, TrainingSet

LEFT, RIGHT = "push the cube to the left", "push the cube to the right"


def opposite_instructions_set(n_frames: int = 12) -> TrainingSet:
    """Two episodes in the *same* states; "push the cube to the left" goes -1 on both
    action dims, "push the cube to the right" goes +1 (steerability in miniature: only the
    instruction tells them apart)."""
    state = np.tile(np.array([[0.2, -0.1, 0.5]], np.float32), (n_frames, 1))
    state = state + np.linspace(0, 0.1, n_frames, dtype=np.float32)[:, None]
    left = np.full((n_frames, 2), -1.0, np.float32)
    eps = [EpisodeArrays("toy/0", state, left), EpisodeArrays("toy/1", state.copy(), -left)]
    rows = [ManifestRow(0, LEFT, 0.5, "fg"), ManifestRow(1, RIGHT, 0.5, "fg")]
    return TrainingSet(eps, rows, {"proprio": [0, 2], "object": [2, 3]}, ["a0", "a1"], "toy")

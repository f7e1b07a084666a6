"""In-memory chunk sampler: the training loop's data path.

Everything the loop needs sits in a few contiguous arrays (normalised state and action of
all frames, episode offsets/lengths, per-row draw probabilities, the cached instruction
features), so drawing a batch is a handful of vectorised numpy gathers: no per-sample
Python, no video decoding, no worker processes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from finevla_policy.data import TrainingSet
from finevla_policy.model import Batch
from finevla_policy.normalize import QuantileNorm
from finevla_policy.text import TextFeatures


@dataclass(frozen=True)
class TextTable:
    """Features of the unique instructions, row i = ``instructions[i]``."""

    instructions: list[str]
    tokens: torch.Tensor  # [U, L, 384]
    mask: torch.Tensor  # [U, L]
    pooled: torch.Tensor  # [U, 384]
    lengths: np.ndarray  # [U] real tokens per instruction

    @classmethod
    def from_features(cls, instructions: list[str], f: TextFeatures) -> TextTable:
        return cls(list(instructions), torch.from_numpy(f.tokens), torch.from_numpy(f.mask),
                   torch.from_numpy(f.pooled), f.mask.sum(1).astype(np.int64))

    def index(self) -> dict[str, int]:
        return {t: i for i, t in enumerate(self.instructions)}


class ChunkSampler:
    """Draws (manifest row by weight, uniform frame of its episode) -> state at the frame and
    the next H actions (``valid`` False past the episode end, where the last action
    repeats)."""

    def __init__(self, ts: TrainingSet, episodes: list[int], state_norm: QuantileNorm,
                 action_norm: QuantileNorm, text: TextTable, chunk_len: int,
                 images: list[np.ndarray] | None = None) -> None:
        """``images`` (camera path): per episode of ``ts``, its frames' image inputs
        [T, C, ...] (uint8 frames or cached features, C cameras); gathered per batch."""
        if not episodes:
            raise ValueError("ChunkSampler: no episodes selected")
        keep = sorted(set(episodes))
        pos = {e: i for i, e in enumerate(keep)}
        eps = [ts.episodes[e] for e in keep]
        # numpy, not torch: a numpy gather of uint8 frames [B, C, 3, S, S] ran ~10x faster
        # than torch's advanced indexing here (1.5 vs 16 ms for 64 frames of 128 px)
        self._images = None if images is None else np.concatenate([images[e] for e in keep])
        self.state = state_norm.normalize(np.concatenate([e.state for e in eps]))
        self.action = action_norm.normalize(np.concatenate([e.action for e in eps]))
        lengths = np.array([len(e.state) for e in eps], np.int64)
        offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        rows = [r for r in ts.rows if r.episode in pos]
        if not rows or sum(r.weight for r in rows) <= 0:
            raise ValueError(f"ChunkSampler: no manifest rows with weight > 0 for episodes "
                             f"{[ts.episodes[e].episode_id for e in keep[:5]]}...")
        tix = text.index()
        self.row_ep = np.array([pos[r.episode] for r in rows], np.int64)
        self.row_text = np.array([tix[r.instruction] for r in rows], np.int64)
        w = np.array([r.weight for r in rows], np.float64)
        self.cdf = np.cumsum(w / w.sum())
        self.cdf[-1] = 1.0
        self.lengths, self.offsets = lengths, offsets
        self.text = text
        self.chunk = np.arange(chunk_len, dtype=np.int64)
        self._state_t = torch.from_numpy(self.state)
        self._action_t = torch.from_numpy(self.action)

    @property
    def n_frames(self) -> int:
        return int(self.lengths.sum())

    def sample_indices(self, rng: np.random.Generator, batch_size: int):
        """(frame rows [B], chunk rows [B, H], valid [B, H], instruction rows [B]); frame
        rows index the concatenated frames of the selected episodes (in episode order)."""
        row = np.searchsorted(self.cdf, rng.random(batch_size), side="right")
        row = np.minimum(row, len(self.cdf) - 1)
        ep = self.row_ep[row]
        n = self.lengths[ep]
        frame = np.minimum((rng.random(batch_size) * n).astype(np.int64), n - 1)
        steps = frame[:, None] + self.chunk[None]
        valid = steps < n[:, None]
        idx = np.minimum(steps, n[:, None] - 1) + self.offsets[ep][:, None]
        return self.offsets[ep] + frame, idx, valid, self.row_text[row]

    def sample(self, rng: np.random.Generator, batch_size: int) -> Batch:
        return self._gather(*self.sample_indices(rng, batch_size))

    def _gather(self, frame_idx, chunk_idx, valid, text_idx) -> Batch:
        ti = torch.from_numpy(text_idx)
        width = int(self.text.lengths[text_idx].max())
        frames = torch.from_numpy(frame_idx)
        return Batch(
            state=self._state_t[frames],
            text=self.text.tokens[ti, :width],
            text_mask=self.text.mask[ti, :width],
            pooled=self.text.pooled[ti],
            action=self._action_t[torch.from_numpy(chunk_idx)],
            valid=torch.from_numpy(valid),
            images=None if self._images is None else torch.from_numpy(self._images[frame_idx]),
        )

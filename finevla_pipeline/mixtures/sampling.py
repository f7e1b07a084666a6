"""Drawing from a manifest, and the FG-fraction check of SPEC §9.

:func:`draw_epoch` is a seeded systematic (low-variance) sampler: one uniform offset, ``n``
evenly spaced points on the cumulative weights, the drawn rows shuffled. Every row is drawn
``floor`` or ``ceil`` of ``n * weight`` times, so it is exact in expectation like i.i.d.
draws, and the rows are laid out with the FG rows (then the raw rows of episodes that have
an FG instruction) in one block each, so the FG share of an epoch is within ``1/n`` of the
configured one. An epoch is one draw per frame of the mixture's episodes unless
``train.epoch_draws`` says otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import polars as pl

from finevla_pipeline.mixtures.manifest import expected_fg_fraction
from finevla_pipeline.mixtures.ratios import Ratio

TOLERANCE = 0.02  # two percentage points


def _block_order(manifest: pl.DataFrame) -> np.ndarray:
    """Row positions with FG rows first, then raw rows of FG episodes, then the rest."""
    key = manifest.with_row_index("_i").with_columns(
        _k=pl.when(pl.col("instruction_kind") == "fg").then(0)
        .when(pl.col("has_fg")).then(1).otherwise(2))
    return key.sort("_k", "_i")["_i"].to_numpy()


def draw_epoch(manifest: pl.DataFrame, n: int, seed: int) -> np.ndarray:
    """``n`` row positions of ``manifest`` drawn by their ``weight`` (seeded, shuffled)."""
    if n <= 0:
        raise ValueError(f"draw_epoch: n must be > 0, got {n}")
    if manifest.height == 0:
        raise ValueError("draw_epoch: empty manifest")
    w = manifest["weight"].to_numpy().astype(np.float64)
    if not np.isfinite(w).all() or (w < 0).any() or w.sum() <= 0:
        raise ValueError("draw_epoch: weights must be finite, >= 0 and not all 0")
    order = _block_order(manifest)
    cum = np.cumsum(w[order]) / w.sum()
    rng = np.random.default_rng(seed)
    points = (rng.random() + np.arange(n)) / n
    drawn = order[np.minimum(np.searchsorted(cum, points, side="right"), len(order) - 1)]
    return rng.permutation(drawn)


def draw_iid(manifest: pl.DataFrame, n: int, seed: int) -> np.ndarray:
    """``n`` independent draws by ``weight`` (the plain multinomial a trainer may use)."""
    w = manifest["weight"].to_numpy().astype(np.float64)
    return np.random.default_rng(seed).choice(manifest.height, size=n, p=w / w.sum())


def epoch_size(manifest: pl.DataFrame, epoch_draws: int | None) -> int:
    """``epoch_draws`` or the number of frames of the manifest's episodes."""
    if epoch_draws:
        return int(epoch_draws)
    eps = manifest.unique("episode_id")
    return max(int(eps["length"].sum()), 1)


def observed_fg_fraction(manifest: pl.DataFrame, drawn: np.ndarray, mode: str) -> float:
    """FG share of the drawn rows (pairing: among draws of episodes that have FG)."""
    kinds = manifest["instruction_kind"].to_numpy()[drawn]
    if mode == "pairing":
        kinds = kinds[manifest["has_fg"].to_numpy()[drawn]]
    return float(np.mean(kinds == "fg")) if len(kinds) else 0.0


@dataclass(frozen=True)
class FractionCheck:
    """Outcome of the simulated-epoch check."""

    passed: bool
    configured: float
    observed: float
    weights_give: float
    draws: int
    seed: int
    mode: str

    def as_metadata(self) -> dict[str, float | int | str]:
        return {"configured_fg_fraction": round(self.configured, 6),
                "observed_fg_fraction": round(self.observed, 6),
                "weights_fg_fraction": round(self.weights_give, 6),
                "draws": self.draws, "seed": self.seed, "mode": self.mode,
                "tolerance": TOLERANCE}


def check_fraction(manifest: pl.DataFrame, ratio: Ratio, mode: str, seed: int,
                   epoch_draws: int | None = None) -> FractionCheck:
    """Draw one epoch with ``seed``; pass if the observed FG fraction is within 2 points of
    a/(a+b) (pairing mode: the per-trajectory fraction)."""
    n = epoch_size(manifest, epoch_draws)
    observed = observed_fg_fraction(manifest, draw_epoch(manifest, n, seed), mode)
    configured = ratio.fg_fraction
    return FractionCheck(abs(observed - configured) <= TOLERANCE, configured, observed,
                         expected_fg_fraction(manifest, mode), n, seed, mode)

"""Quantile normalisation of state and action, fitted on the training data.

``x_norm = 2 (x - q_lo) / (q_hi - q_lo) - 1`` per dimension (q_lo, q_hi = 1st / 99th
percentile), so the bulk of the data lies in [-1, 1]; not clipped. Dimensions whose range
is below ``eps`` (constants) keep scale 1 around q_lo.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class QuantileNorm:
    lo: np.ndarray  # Float[np.ndarray, "D"]
    hi: np.ndarray  # Float[np.ndarray, "D"]

    @classmethod
    def fit(cls, x: np.ndarray, q: float = 0.01, eps: float = 1e-6) -> QuantileNorm:
        x = np.asarray(x, np.float64)
        lo = np.quantile(x, q, axis=0)
        hi = np.quantile(x, 1 - q, axis=0)
        flat = (hi - lo) < eps
        hi = np.where(flat, lo + 2.0, hi)  # scale 1: x_norm = x - lo - 1
        return cls(lo.astype(np.float32), hi.astype(np.float32))

    @property
    def scale(self) -> np.ndarray:
        return (self.hi - self.lo) / 2.0

    def normalize(self, x: np.ndarray) -> np.ndarray:
        return ((x - self.lo) / self.scale - 1.0).astype(np.float32)

    def denormalize(self, x: np.ndarray) -> np.ndarray:
        return ((x + 1.0) * self.scale + self.lo).astype(np.float32)

    def to_dict(self) -> dict[str, list[float]]:
        return {"lo": self.lo.tolist(), "hi": self.hi.tolist()}

    @classmethod
    def from_dict(cls, d: dict, where: str = "normalisation stats") -> QuantileNorm:
        try:
            lo = np.asarray(d["lo"], np.float32)
            hi = np.asarray(d["hi"], np.float32)
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{where}: expected lists 'lo' and 'hi' ({exc})") from exc
        if lo.shape != hi.shape or lo.ndim != 1 or not (hi > lo).all():
            raise ValueError(f"{where}: 'lo' {lo.shape} / 'hi' {hi.shape} must be 1-D, "
                             "same length, hi > lo")
        return cls(lo, hi)

"""Agglomerative clustering of one task's DTW matrix (SPEC §4).

Average linkage (scipy) on the condensed matrix; ``k`` is chosen at the largest relative gap
``(h[i+1] − h[i]) / h[i]`` between consecutive merge heights, ignoring gaps whose lower
height is zero. Edge cases, each with its reason in :class:`Clustering`:

- 1 trajectory: one cluster.
- 2 trajectories: one cluster (a single merge height has no gap to compare; both become
  representatives of that cluster anyway).
- fewer than two positive merge heights (identical trajectories, all-zero heights), or no
  gap larger than zero: one cluster.

Labels are 0..k-1, ordered by cluster size (largest first), then by the smallest member
index, so they are stable for a given matrix.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.spatial.distance import squareform


@dataclass(frozen=True)
class Clustering:
    labels: np.ndarray  # Int[np.ndarray, "N"], 0..k-1
    k: int
    heights: np.ndarray  # Float[np.ndarray, "N-1"], merge heights in merge order
    cut_height: float | None  # None: nothing was cut
    rule: str  # how k was chosen


def check_matrix(M: np.ndarray, what: str = "distance matrix") -> np.ndarray:
    M = np.asarray(M, np.float64)
    if M.ndim != 2 or M.shape[0] != M.shape[1]:
        raise ValueError(f"{what}: expected a square matrix, got shape {M.shape}")
    if not np.isfinite(M).all():
        i, j = np.argwhere(~np.isfinite(M))[0]
        raise ValueError(f"{what}: non-finite entry at [{i}, {j}]")
    if not np.array_equal(M, M.T) or np.any(np.diag(M) != 0) or np.any(M < 0):
        raise ValueError(f"{what}: must be symmetric, non-negative, with a zero diagonal")
    return M


def choose_cut(heights: np.ndarray) -> tuple[int | None, str]:
    """Index ``i`` of the merge after which to cut (k = N − (i+1)), or None for one cluster."""
    h = np.asarray(heights, np.float64)
    if h.size < 2:
        return None, "fewer than 3 trajectories: one cluster"
    lower, upper = h[:-1], h[1:]
    valid = lower > 0
    if np.count_nonzero(h > 0) < 2 or not valid.any():
        return None, "fewer than two positive merge heights: one cluster"
    gaps = np.where(valid, (upper - lower) / np.where(valid, lower, 1.0), -np.inf)
    i = int(np.argmax(gaps))
    if gaps[i] <= 0:
        return None, "no positive gap between merge heights: one cluster"
    return i, (f"largest relative gap {gaps[i]:.4g} between heights {lower[i]:.4g} "
               f"and {upper[i]:.4g}")


def _relabel(raw: np.ndarray) -> np.ndarray:
    groups = sorted({int(v) for v in raw}, key=lambda g: (-np.count_nonzero(raw == g),
                                                          int(np.argmax(raw == g))))
    remap = {g: k for k, g in enumerate(groups)}
    return np.asarray([remap[int(v)] for v in raw], np.int64)


def cluster_matrix(M: np.ndarray) -> Clustering:
    """Cluster one task's N×N DTW matrix."""
    M = check_matrix(M)
    n = M.shape[0]
    if n == 0:
        raise ValueError("distance matrix: no trajectories to cluster")
    if n == 1:
        return Clustering(np.zeros(1, np.int64), 1, np.zeros(0), None, "one trajectory")
    Z = linkage(squareform(M, checks=False), method="average")
    heights = Z[:, 2].copy()
    i, rule = choose_cut(heights)
    if i is None:
        return Clustering(np.zeros(n, np.int64), 1, heights, None, rule)
    cut = 0.5 * (heights[i] + heights[i + 1])
    labels = _relabel(fcluster(Z, t=cut, criterion="distance"))
    return Clustering(labels, int(labels.max()) + 1, heights, float(cut), rule)


def medoid(M: np.ndarray, members: np.ndarray) -> int:
    """Member index with the smallest sum of distances to the other members (ties: first)."""
    sub = M[np.ix_(members, members)]
    return int(members[int(np.argmin(sub.sum(axis=1)))])

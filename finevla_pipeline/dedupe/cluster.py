"""Agglomerative clustering of one task's DTW matrix (SPEC §4).

Average linkage (scipy) on the condensed matrix. Two cut rules (``ClusterSpec.cut``):

- ``paper`` (SPEC §4): ``k`` at the largest relative gap ``(h[i+1] − h[i]) / h[i]`` between
  consecutive merge heights, ignoring gaps whose lower height is a duplicate height (at most
  ``dup_rtol`` × the largest height: exact and near-exact copies merge there, and a 1e-8
  height would otherwise read as an enormous gap).
- ``nested`` (default): the paper cut, then inside each cluster, recursively, the largest
  relative gap of its own dendrogram among the cuts that leave at least two sub-clusters of
  ``min_size`` members; the cluster splits there when that gap is at least ``nested_gap``.
  One global cut finds one level of structure: a failed-grasp retry (gripper weight 100)
  dwarfs the 45–90 deg differences between grasp strategies, so the paper cut stops at
  retry / no retry. Chosen on planted strategies and the sim suite
  (``benchmarks/bench_cluster_rules.py``, docs/dedupe.md "Clusters"): inside one planted
  strategy the largest admissible gap was mostly below 1.25 (2 of 80 groups above 2, where
  the yaw slop drawn happened to be bimodal), between strategies at least 2.5; the sim's
  upright/lying split sits at 1.31. Splitting too much costs review work; splitting too
  little leaves a variant without a representative.

Edge cases, each with its reason in :class:`Clustering`:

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
from typing import Literal

import numpy as np
from scipy.cluster.hierarchy import fcluster, linkage
from scipy.spatial.distance import squareform


@dataclass(frozen=True)
class ClusterSpec:
    """How a task's dendrogram is cut (``dtw:`` in the config: ``cut``, ``nested_gap``,
    ``min_cluster_size``)."""

    cut: Literal["nested", "paper"] = "nested"
    nested_gap: float = 1.25
    min_size: int = 2
    dup_rtol: float = 1e-6

    def __post_init__(self) -> None:
        if self.cut not in ("nested", "paper"):
            raise ValueError(f"ClusterSpec.cut must be 'nested' or 'paper', got {self.cut!r}")
        if not self.nested_gap > 0 or self.min_size < 1:
            raise ValueError(f"ClusterSpec: nested_gap ({self.nested_gap}) must be > 0 and "
                             f"min_size ({self.min_size}) >= 1")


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


def choose_cut(heights: np.ndarray, dup_tol: float = 0.0) -> tuple[int | None, str]:
    """Index ``i`` of the merge after which to cut (k = N − (i+1)), or None for one cluster.
    Heights ``<= dup_tol`` are duplicate merges: never the lower side of a gap."""
    h = np.asarray(heights, np.float64)
    if h.size < 2:
        return None, "fewer than 3 trajectories: one cluster"
    lower, upper = h[:-1], h[1:]
    valid = lower > dup_tol
    if np.count_nonzero(h > dup_tol) < 2 or not valid.any():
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


def _dup_tol(heights: np.ndarray, spec: ClusterSpec) -> float:
    return spec.dup_rtol * float(heights.max()) if heights.size else 0.0


def admissible_cut(Z: np.ndarray, spec: ClusterSpec) -> tuple[float, np.ndarray | None]:
    """Largest relative gap of one dendrogram among the cuts leaving at least two clusters
    of ``spec.min_size`` members (lower height above the duplicate tolerance), and its
    labels; ``(0.0, None)`` when no cut qualifies."""
    h = Z[:, 2]
    n = h.size + 1
    if n < 2 * spec.min_size:
        return 0.0, None
    tol = _dup_tol(h, spec)
    best, labels = 0.0, None
    for i in range(n - 2):
        lo, hi = h[i], h[i + 1]
        if lo <= tol or (hi - lo) / lo <= best:
            continue
        lab = fcluster(Z, t=0.5 * (lo + hi), criterion="distance")
        if np.count_nonzero(np.bincount(lab) >= spec.min_size) >= 2:
            best, labels = float((hi - lo) / lo), lab
    return best, labels


def _refine(M: np.ndarray, members: np.ndarray, spec: ClusterSpec, depth: int = 0
            ) -> list[np.ndarray]:
    """``members`` split recursively while their own admissible gap passes ``nested_gap``."""
    if members.size < 2 * spec.min_size or depth >= 8:
        return [members]
    sub = M[np.ix_(members, members)]
    gap, lab = admissible_cut(linkage(squareform(sub, checks=False), method="average"), spec)
    if lab is None or gap < spec.nested_gap:
        return [members]
    out: list[np.ndarray] = []
    for g in np.unique(lab):
        out.extend(_refine(M, members[lab == g], spec, depth + 1))
    return out


def cluster_matrix(M: np.ndarray, spec: ClusterSpec | None = None) -> Clustering:
    """Cluster one task's N×N DTW matrix with ``spec``'s cut rule (default: nested)."""
    spec = spec or ClusterSpec()
    M = check_matrix(M)
    n = M.shape[0]
    if n == 0:
        raise ValueError("distance matrix: no trajectories to cluster")
    if n == 1:
        return Clustering(np.zeros(1, np.int64), 1, np.zeros(0), None, "one trajectory")
    Z = linkage(squareform(M, checks=False), method="average")
    heights = Z[:, 2].copy()
    i, rule = choose_cut(heights, _dup_tol(heights, spec))
    cut = None if i is None else float(0.5 * (heights[i] + heights[i + 1]))
    top = (np.ones(n, np.int64) if cut is None
           else fcluster(Z, t=cut, criterion="distance"))
    if spec.cut == "paper":
        labels = _relabel(top)
        return Clustering(labels, int(labels.max()) + 1, heights, cut, f"paper: {rule}")
    raw = np.zeros(n, np.int64)
    parts = [p for g in np.unique(top) for p in _refine(M, np.flatnonzero(top == g), spec)]
    for k, p in enumerate(parts):
        raw[p] = k
    labels = _relabel(raw)
    k = int(labels.max()) + 1
    extra = len(parts) - len(np.unique(top))
    return Clustering(labels, k, heights, cut, f"nested: {rule}; {extra} nested split(s) "
                                               f"at gap >= {spec.nested_gap:g}")


def medoid(M: np.ndarray, members: np.ndarray) -> int:
    """Member index with the smallest sum of distances to the other members (ties: first)."""
    sub = M[np.ix_(members, members)]
    return int(members[int(np.argmin(sub.sum(axis=1)))])

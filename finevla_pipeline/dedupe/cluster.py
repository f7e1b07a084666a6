"""Agglomerative clustering of one task's DTW matrix (SPEC §4).

Average linkage (scipy) on the condensed matrix. Two cut rules (``ClusterSpec.cut``):

- ``paper`` (SPEC §4): ``k`` at the largest relative gap ``(h[i+1] − h[i]) / h[i]`` between
  consecutive merge heights, ignoring gaps whose lower height is a duplicate height (at most
  ``dup_rtol`` × the largest height: exact and near-exact copies merge there, and a 1e-8
  height would otherwise read as an enormous gap).
- ``nested`` (default): the paper cut, then inside each cluster, recursively, the largest
  relative gap of its own dendrogram among the admissible cuts (every sub-cluster has at
  least ``min_size`` members, and they merge at a height of at least ``nested_min_height``);
  the cluster splits there when that gap is at least ``nested_gap``. One global cut finds
  one level of structure: a failed-grasp retry (gripper weight 100) dwarfs the 45–90 deg
  differences between grasp strategies, so the paper cut stops at retry / no retry. Chosen
  on planted strategies and the sim suite (``benchmarks/bench_cluster_rules.py``,
  docs/dedupe.md "Clusters"): the relative gap alone does not separate a strategy's own
  slop from a strategy change (inside one planted strategy it reached 2.8 where the drawn
  yaw slop was bimodal, between strategies it was at least 2.5), but the height does: the
  largest split height inside one strategy was 0.23, the smallest between two 0.77 (a mean
  path cost of 0.4 is e.g. 23 deg of wrist rotation along the whole path).

Signal facts (``ClusterSpec.split_facts``, on by default; applied after either cut): given
one key per member (the factors an instruction can name, read from the episode's own
signals by the propagation gate's ``review.label_facts.signal_facts``; see
:func:`finevla_pipeline.dedupe.pipeline.fact_key`), every cluster is split into its
members' distinct keys, so no cluster mixes strategies the instruction can name. A member
without facts (``None``: the annotator failed) stays with the others of its cluster that
have none. Before the split, DTW clusters whose members all share one known key are merged
(``merge_uniform``): the facts say one label fits them all (on the sim suite: two DTW
shapes of one top approach, 1.2–1.9 apart; six Pose demos that the paper cut split into
five at their own slop, merge heights 0.08, 0.22, 0.39, 0.40, 0.93). This also undoes a
paper-cut split: on the real G1 recordings every member has the same few observable facts
(right arm, no held turn or tilt, no retry), so its two DTW clusters (7 and 5) become one.
The action-only DTW cannot see which of two cubes at random positions moved, nor a 90 deg
tilt next to a retry; the facts can.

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

from collections.abc import Hashable, Sequence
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
    nested_min_height: float = 0.4
    dup_rtol: float = 1e-6
    split_facts: bool = True
    merge_uniform: bool = True

    def __post_init__(self) -> None:
        if self.cut not in ("nested", "paper"):
            raise ValueError(f"ClusterSpec.cut must be 'nested' or 'paper', got {self.cut!r}")
        if not self.nested_gap > 0 or self.min_size < 1 or not self.nested_min_height >= 0:
            raise ValueError(f"ClusterSpec: nested_gap ({self.nested_gap}) must be > 0, "
                             f"min_size ({self.min_size}) >= 1 and nested_min_height "
                             f"({self.nested_min_height}) >= 0")


@dataclass(frozen=True)
class Clustering:
    labels: np.ndarray  # Int[np.ndarray, "N"], 0..k-1
    k: int
    heights: np.ndarray  # Float[np.ndarray, "N-1"], merge heights in merge order
    cut_height: float | None  # None: nothing was cut
    rule: str  # how k was chosen
    top: np.ndarray | None = None  # the paper cut's labels (what the nested cut refined)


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
    """Largest relative gap of one dendrogram among the admissible cuts, and its labels;
    ``(0.0, None)`` when no cut qualifies. Admissible: every resulting cluster has at least
    ``spec.min_size`` members, the lower height is above the duplicate tolerance and the
    upper height (where the clusters would merge) is at least ``spec.nested_min_height``."""
    h = Z[:, 2]
    n = h.size + 1
    if n < 2 * spec.min_size:
        return 0.0, None
    tol = _dup_tol(h, spec)
    best, labels = 0.0, None
    for i in range(n - 2):
        lo, hi = h[i], h[i + 1]
        if lo <= tol or hi < spec.nested_min_height or (hi - lo) / lo <= best:
            continue
        lab = fcluster(Z, t=0.5 * (lo + hi), criterion="distance")
        if np.bincount(lab)[1:].min() >= spec.min_size:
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


def split_by_facts(labels: np.ndarray, keys: Sequence[Hashable | None],
                   merge_uniform: bool = True, parents: np.ndarray | None = None
                   ) -> tuple[np.ndarray, int]:
    """Each cluster of ``labels`` split into its members' distinct ``keys`` (None is a key
    like any other); relabelled by size. With ``merge_uniform``, clusters whose members all
    share one known key are first merged with the other clusters of that same uniform key
    and the same parent (``parents``: one label per member, the cut the clusters refine;
    None: one parent): a refinement the facts do not support at all is undone (a
    non-uniform cluster is kept apart: there the DTW corroborates a difference the facts
    may have misread). Returns the labels and the change in the number of clusters."""
    labels = np.asarray(labels)
    if len(keys) != labels.size:
        raise ValueError(f"split_by_facts: {len(keys)} fact keys for {labels.size} members")
    parent = np.zeros(labels.size, np.int64) if parents is None else np.asarray(parents)
    base = {int(c): int(c) for c in np.unique(labels)}
    if merge_uniform:
        owner: dict[tuple[int, Hashable], int] = {}
        for c in base:
            idx = np.flatnonzero(labels == c)
            ks = {keys[i] for i in idx}
            if len(ks) == 1 and None not in ks:
                base[c] = owner.setdefault((int(parent[idx[0]]), ks.pop()), c)
    groups: dict[tuple[int, Hashable], int] = {}
    raw = np.asarray([groups.setdefault((base[int(c)], k), len(groups))
                      for c, k in zip(labels.tolist(), keys, strict=True)], np.int64)
    return _relabel(raw), len(groups) - len(base)


def cluster_matrix(M: np.ndarray, spec: ClusterSpec | None = None,
                   fact_keys: Sequence[Hashable | None] | None = None) -> Clustering:
    """Cluster one task's N×N DTW matrix with ``spec``'s cut rule (default: nested), then,
    when ``fact_keys`` are given and ``spec.split_facts``, split by the members' facts."""
    spec = spec or ClusterSpec()
    cl = _cut(check_matrix(M), spec)
    if fact_keys is None or not spec.split_facts:
        return cl
    labels, extra = split_by_facts(cl.labels, fact_keys, spec.merge_uniform)
    return Clustering(labels, int(labels.max()) + 1, cl.heights, cl.cut_height,
                      f"{cl.rule}; {extra:+d} cluster(s) by signal facts", cl.top)


def _cut(M: np.ndarray, spec: ClusterSpec) -> Clustering:
    n = M.shape[0]
    if n == 0:
        raise ValueError("distance matrix: no trajectories to cluster")
    if n == 1:
        return Clustering(np.zeros(1, np.int64), 1, np.zeros(0), None, "one trajectory",
                          np.zeros(1, np.int64))
    Z = linkage(squareform(M, checks=False), method="average")
    heights = Z[:, 2].copy()
    i, rule = choose_cut(heights, _dup_tol(heights, spec))
    cut = None if i is None else float(0.5 * (heights[i] + heights[i + 1]))
    top = (np.ones(n, np.int64) if cut is None
           else fcluster(Z, t=cut, criterion="distance"))
    if spec.cut == "paper":
        labels = _relabel(top)
        return Clustering(labels, int(labels.max()) + 1, heights, cut, f"paper: {rule}", labels)
    raw = np.zeros(n, np.int64)
    parts = [p for g in np.unique(top) for p in _refine(M, np.flatnonzero(top == g), spec)]
    for k, p in enumerate(parts):
        raw[p] = k
    labels = _relabel(raw)
    k = int(labels.max()) + 1
    extra = len(parts) - len(np.unique(top))
    return Clustering(labels, k, heights, cut, f"nested: {rule}; {extra} nested split(s) "
                                               f"at gap >= {spec.nested_gap:g}", _relabel(top))


def medoid(M: np.ndarray, members: np.ndarray) -> int:
    """Member index with the smallest sum of distances to the other members (ties: first)."""
    sub = M[np.ix_(members, members)]
    return int(members[int(np.argmin(sub.sum(axis=1)))])

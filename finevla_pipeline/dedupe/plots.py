"""Clustering figure per task (the paper's clustering figure): the DTW matrix ordered by
cluster next to a 2-D MDS embedding of the same distances, coloured by cluster."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from sklearn.manifold import MDS

from finevla_pipeline.storage import write_bytes


def classical_mds(M: np.ndarray) -> np.ndarray:
    """Torgerson's classical MDS in 2-D: the top two eigenvectors of the double-centred
    squared distances, negative eigenvalues clipped to 0 (a nearly 1-D or all-zero matrix
    gives a zero second axis, never NaN)."""
    n = M.shape[0]
    J = np.eye(n) - 1.0 / n
    B = -0.5 * J @ (M ** 2) @ J
    w, v = np.linalg.eigh((B + B.T) / 2)
    top = np.argsort(w)[::-1][:2]
    return v[:, top] * np.sqrt(np.clip(w[top], 0.0, None))


def mds_embedding(M: np.ndarray, seed: int = 0) -> np.ndarray:
    """2-D metric MDS (SMACOF, fixed random_state) of a precomputed distance matrix,
    started from the classical solution; the classical one where SMACOF gives non-finite
    coordinates (seen with sklearn's own classical init on nearly 1-D matrices)."""
    n = M.shape[0]
    if n < 3:
        return np.c_[np.arange(n, dtype=float), np.zeros(n)]
    x0 = classical_mds(M)
    if not np.any(M > 0):
        return x0
    xy = _smacof(M, x0, seed)
    return xy if np.isfinite(xy).all() else x0


def _smacof(M: np.ndarray, x0: np.ndarray, seed: int) -> np.ndarray:
    mds = MDS(n_components=2, metric="precomputed", random_state=seed, n_init=1)
    return mds.fit_transform(M, init=x0)


def cluster_figure(M: np.ndarray, labels: np.ndarray, is_rep: np.ndarray, title: str
                   ) -> bytes:
    """PNG bytes of the two-panel figure."""
    order = np.lexsort((np.arange(len(labels)), labels))
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(10, 4.4), dpi=100)
    im = ax0.imshow(M[np.ix_(order, order)], cmap="viridis", interpolation="nearest")
    bounds = np.flatnonzero(np.diff(labels[order])) + 0.5
    for b in bounds:
        ax0.axhline(b, color="w", lw=0.8)
        ax0.axvline(b, color="w", lw=0.8)
    ax0.set_title("DTW distance (ordered by cluster)")
    ax0.set_xlabel("trajectory")
    ax0.set_ylabel("trajectory")
    fig.colorbar(im, ax=ax0, fraction=0.046, pad=0.04)
    xy = mds_embedding(M)
    cmap = plt.get_cmap("tab10")
    for c in range(int(labels.max()) + 1):
        sel = labels == c
        ax1.scatter(xy[sel, 0], xy[sel, 1], s=22, color=cmap(c % 10), label=f"cluster {c}")
        rep = sel & is_rep
        ax1.scatter(xy[rep, 0], xy[rep, 1], s=120, marker="*", color=cmap(c % 10),
                    edgecolors="k", linewidths=0.7)
    ax1.set_title("MDS of the same distances (★ representative)")
    if labels.max() < 10:
        ax1.legend(fontsize=7, loc="best")
    fig.suptitle(title[:90], fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", metadata={"Software": None})
    plt.close(fig)
    return buf.getvalue()


def write_cluster_figure(path: Path, M: np.ndarray, labels: np.ndarray, is_rep: np.ndarray,
                         title: str) -> Path:
    return write_bytes(cluster_figure(M, labels, is_rep, title), path)

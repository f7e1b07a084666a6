"""The DTW driver: packs sequences, generates/loads the kernel for a ``FrameCost`` and runs
blocks of pairs on a thread pool; the public distance functions."""

from __future__ import annotations

import functools
import hashlib
import importlib.util
import os
import sys
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from finevla_pipeline.dedupe.dtw.cost import HAS_RSQRT14, LANES, T_QUAT, T_QUAT_LIBM, FrameCost
from finevla_pipeline.dedupe.dtw.ir import ROTATIONS
from finevla_pipeline.dedupe.dtw.templates import (
    _FAST_DEFS,
    _KERNEL_TEMPLATE,
    _ROW_EXACT,
    _RUN_EXACT,
    _cost_block,
    _tile,
)


def _cache_dir() -> Path:
    root = os.environ.get("FINEVLA_CACHE_DIR") or "~/.cache/finevla"
    return Path(root).expanduser() / "dtw_kernels"


_KERNELS: dict[tuple, object] = {}


@functools.cache
def _package_hash() -> str:
    """Hash of this package's sources (computed once, on the first kernel build): a change
    to any emitter or template gives generated kernels new names."""
    h = hashlib.sha256()
    for p in sorted(Path(__file__).parent.glob("*.py")):
        h.update(p.name.encode() + p.read_bytes())
    return h.hexdigest()[:16]


def _kernel(cost: FrameCost, rotation: str = "dot"):
    """The compiled ``run_blocks`` for this cost layout (generated and imported once).
    ``rotation`` is the fast path's rotation-term form (``ir._QuatOps``; only the A/B of
    ``benchmarks/bench_dtw.py`` asks for another)."""
    if rotation not in ROTATIONS:
        raise ValueError(f"DTW rotation form must be one of {ROTATIONS}, got {rotation!r}")
    kinds, starts, widths, weights = cost.terms
    terms = [(int(k), int(s), int(w), float(wt))
             for k, s, w, wt in zip(kinds, starts, widths, weights, strict=True)]
    # the fast path needs the vector-IR cost (no libm arccos there): else the exact body
    mode = "fast" if cost.sqrt == "fast" and T_QUAT_LIBM not in kinds else "ieee"
    qst = [s for k, s, _w, _wt in terms if k == T_QUAT] if (mode, rotation) == ("fast", "dot") \
        else []
    vw = cost.vector_lanes
    key = (tuple(terms), mode, vw, cost.l2_sqrt, rotation)
    if key not in _KERNELS:
        src = _KERNEL_TEMPLATE.format(terms=terms, vw=vw, policy=cost.l2_sqrt, qst=qst,
                                      rotation=rotation,
                                      wide="wide_vectors_512" if vw == 8 else "wide_vectors_off",
                                      dtw_hash=_package_hash(), fast=mode == "fast",
                                      variant=f"lanes={vw} rsqrt14={HAS_RSQRT14} "
                                              f"l2sqrt={cost.l2_sqrt} rotation={rotation}",
                                      defs=_FAST_DEFS.format(tile=_tile(cost.dim + len(qst)))
                                      if mode == "fast" else
                                      _ROW_EXACT.format(cost=_cost_block(terms))
                                      + _RUN_EXACT)
        _KERNELS[key] = _import_kernel(src)
    return _KERNELS[key]


def _import_kernel(src: str):
    """Write the generated source under the cache dir (atomically, once) and import it."""
    digest = hashlib.sha256((src + str(LANES)).encode()).hexdigest()[:16]
    path = _cache_dir() / f"k_{digest}.py"
    if not path.is_file() or path.read_text() != src:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(src)
        os.replace(tmp, path)
    name = f"finevla_dtw_kernel_{digest}"
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ImportError(f"cannot load the generated DTW kernel {path}")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod.run_blocks


def _pack(seqs: Sequence[np.ndarray], cost: FrameCost, what: str) -> tuple[np.ndarray, ...]:
    arrs = []
    for k, s in enumerate(seqs):
        a = np.asarray(s, dtype=np.float64)
        if a.ndim == 1:
            a = a[:, None]
        if a.ndim != 2 or a.shape[0] < 1:
            raise ValueError(f"{what}[{k}]: expected a (T, D) array with T >= 1, got shape "
                             f"{np.shape(s)}")
        if a.shape[1] < cost.dim:
            raise ValueError(f"{what}[{k}]: frames have {a.shape[1]} dims, the frame cost "
                             f"needs {cost.dim}")
        if not np.isfinite(a).all():
            bad = np.argwhere(~np.isfinite(a))[0]
            raise ValueError(f"{what}[{k}]: non-finite value at frame {bad[0]}, dim {bad[1]}")
        arrs.append(a)
    lens = np.asarray([a.shape[0] for a in arrs], np.int64)
    offs = np.zeros(len(arrs), np.int64)
    if len(arrs) > 1:
        offs[1:] = np.cumsum(lens)[:-1]
    dim = max(cost.dim, 1)
    F = (np.ascontiguousarray(np.concatenate([a[:, :dim] for a in arrs]))
         if arrs else np.zeros((0, dim)))
    return F, offs, lens


def _n_threads(threads: int | None) -> int:
    if threads is None:
        threads = int(os.environ.get("FINEVLA_DTW_THREADS") or 0) or (os.cpu_count() or 1)
    return max(1, int(threads))


def pair_distances(seqs: Sequence[np.ndarray], pa: np.ndarray, pb: np.ndarray,
                   cost: FrameCost, *, threads: int | None = None,
                   what: str = "seqs", rotation: str = "dot") -> tuple[np.ndarray, np.ndarray]:
    """Raw DTW distance and path length of the pairs ``(seqs[pa[k]], seqs[pb[k]])``.
    ``rotation`` (fast path only) is for the benchmark's A/B of rotation-term forms."""
    F, offs, lens = _pack(seqs, cost, what)
    pa = np.ascontiguousarray(pa, np.int64)
    pb = np.ascontiguousarray(pb, np.int64)
    npairs = pa.shape[0]
    outD = np.zeros(npairs)
    outL = np.zeros(npairs)
    if npairs == 0:
        return outD, outL.astype(np.int64)
    # similar lengths share a block: sort pairs by (rows, cols) so padding stays small
    order = np.lexsort((lens[pb], lens[pa]))
    spa, spb = pa[order], pb[order]
    nblocks = -(-npairs // LANES)
    nt = min(_n_threads(threads), nblocks)
    run_blocks = _kernel(cost, rotation)
    sD = np.zeros(npairs)
    sL = np.zeros(npairs)
    chunks = np.linspace(0, nblocks, min(nblocks, nt * 8) + 1).astype(np.int64)

    def work(c: int) -> None:
        run_blocks(F, offs, lens, spa, spb, chunks[c], chunks[c + 1], sD, sL)

    if nt == 1:
        for c in range(len(chunks) - 1):
            work(c)
    else:
        with ThreadPoolExecutor(nt) as ex:
            list(ex.map(work, range(len(chunks) - 1)))
    outD[order] = sD
    outL[order] = sL
    return outD, outL.astype(np.int64)


def dtw(x: np.ndarray, y: np.ndarray, cost: FrameCost) -> tuple[float, int]:
    """Raw cumulative DTW cost of ``x`` (T, D) vs ``y`` (U, D) and the optimal path length."""
    d, L = pair_distances([x, y], np.array([0]), np.array([1]), cost, threads=1, what="(x, y)")
    return float(d[0]), int(L[0])


def distance_matrix(seqs: Sequence[np.ndarray], cost: FrameCost, *,
                    threads: int | None = None) -> np.ndarray:
    """N×N path-length-normalised DTW distances: symmetric, zero diagonal, float64.

    Entry ``[a, b]`` (a < b) is ``dtw(seqs[a], seqs[b]) / path_length``.
    """
    n = len(seqs)
    out = np.zeros((n, n))
    if n < 2:
        _pack(seqs, cost, "seqs")  # still validate
        return out
    pa, pb = np.triu_indices(n, k=1)
    d, L = pair_distances(seqs, pa, pb, cost, threads=threads)
    out[pa, pb] = d / L
    out[pb, pa] = out[pa, pb]
    return out


def cross_distance(a_seqs: Sequence[np.ndarray], b_seqs: Sequence[np.ndarray],
                   cost: FrameCost, *, threads: int | None = None) -> np.ndarray:
    """len(a)×len(b) path-length-normalised distances, entry ``[k, l] = dtw(a[k], b[l]) / L``."""
    na, nb_ = len(a_seqs), len(b_seqs)
    if na == 0 or nb_ == 0:
        return np.zeros((na, nb_))
    pa, pb = np.meshgrid(np.arange(na), np.arange(nb_) + na, indexing="ij")
    d, L = pair_distances(list(a_seqs) + list(b_seqs), pa.ravel(), pb.ravel(), cost,
                          threads=threads, what="a_seqs+b_seqs")
    return (d / L).reshape(na, nb_)


def paired_distance(xs: Sequence[np.ndarray], ys: Sequence[np.ndarray], cost: FrameCost, *,
                    threads: int | None = None) -> np.ndarray:
    """Normalised ``dtw(xs[k], ys[k]) / L`` for each k (action-vs-state use)."""
    if len(xs) != len(ys):
        raise ValueError(f"paired_distance: {len(xs)} xs but {len(ys)} ys")
    n = len(xs)
    if n == 0:
        return np.zeros(0)
    d, L = pair_distances(list(xs) + list(ys), np.arange(n), np.arange(n) + n, cost,
                          threads=threads, what="xs+ys")
    return d / L


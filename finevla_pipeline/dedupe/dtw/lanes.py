"""numba helpers shared by the generated kernels: the polynomial arccos, aligned work
buffers, the block gather (with the fast path's per-frame quaternion norms), the store of
finished pairs, and the flat work-buffer layout constants."""

from __future__ import annotations

import numba as nb
import numpy as np

from finevla_pipeline.dedupe.dtw.cost import (
    _A0,
    _A1,
    _A2,
    _A3,
    _A4,
    _A5,
    _A6,
    _A7,
    DOT_REL_TOL,
    LANES,
)
from finevla_pipeline.dedupe.dtw.sqrt import _fma, _sqrt


@nb.njit(cache=True, nogil=True, inline="always")
def _acos_series(a: float) -> float:
    """The A&S 4.4.46 polynomial ``P(a)`` with ``arccos(a) = sqrt(1 - a) * P(a)``."""
    p = _A7
    p = p * a + _A6
    p = p * a + _A5
    p = p * a + _A4
    p = p * a + _A3
    p = p * a + _A2
    p = p * a + _A1
    return p * a + _A0


@nb.njit(cache=True, nogil=True, inline="always")
def acos_poly(a: float) -> float:
    """arccos(a) for 0 <= a <= 1, |error| <= 2e-8 rad (A&S 4.4.46)."""
    return _sqrt(1.0 - a) * _acos_series(a)


@nb.njit(cache=True, nogil=True, inline="always")
def acos_half_chord(r: float) -> float:
    """arccos(1 − r) for 0 <= r <= 1 as ``√r · P(1 − r)`` (the polynomial of ``acos_poly``):
    ``r = 0`` gives exactly 0."""
    return _sqrt(r) * _acos_series(1.0 - r)


# All hot-loop indices are uint64: numba wraps negative signed indices with a select, which
# LLVM's loop vectorizer reports as an "unsafe indirect dependence" and refuses to vectorize.
# Work buffers are flat: ``X[(t*S + d)*W + lane]`` (frame stride S: the frame's D dims, then
# on the fast path's dot form per quaternion term a ‖q‖² slot and, in X only, per quaternion
# term the row's fallback threshold: ``_norms``) and one record of ``_NF`` lane-vectors per
# column ``j`` in ``B``: D/L of the even row, D/L of the odd row, the costs of the even row and
# of the odd row.
_U0 = np.uint64(0)
_U1 = np.uint64(1)
_UW = np.uint64(LANES)
_NF = 6
_UR = np.uint64(_NF * LANES)
_FD0, _FL0, _FD1, _FL1, _FC0, _FC1 = (np.uint64(k * LANES) for k in range(_NF))


@nb.njit(cache=True, nogil=True)
def _gather(F, offs, lens, idx, buf, stride, rows):
    """buf[(t*stride + d)*W + lane] = frame t of sequence idx[lane] for t < rows (zero past
    its end), d < F's dims. Frame-major, lanes innermost: each frame's lane vectors are
    written whole while in L1."""
    dim = F.shape[1]
    Ff = F.reshape(-1)
    src = np.empty(LANES, np.int64)
    for t in range(rows):
        o = np.uint64(t * stride * LANES)
        for ln in range(LANES):
            s = idx[ln]
            src[ln] = (offs[s] + t) * dim if t < lens[s] else -1
        for d in range(dim):
            od = o + np.uint64(d * LANES)
            for ln in range(_UW):
                f = src[ln]
                buf[od + ln] = Ff[f + d] if f >= 0 else 0.0


@nb.njit(cache=True, nogil=True)
def _norms(buf, rows, stride, dim, qst, nlen, top, is_x):
    """The fast path's dot-form slots (``ir._QuatOps``) of the first ``rows`` frames.

    Slot ``dim + q`` (right after the frame's dims) gets ``‖q‖²`` of the quaternion at dims ``qst[q]..+3``,
    summed like the kernel's dot product (one multiply, then FMAs in dim order), so it
    equals the kernel's ``q·q`` bit for bit; padding frames (``t >= nlen[lane]``) get 1, or
    their zero quaternions would send their cells down the kernel's slow near-zero branch
    (their values are never read). Y (``is_x`` false) records each lane's largest norm in
    ``top``; X then gets, in slot ``dim + len(qst) + q``, the row's fallback threshold
    ``DOT_REL_TOL·(‖x‖² + top)``, never below ``DOT_REL_TOL·(‖x‖² + ‖y‖²)`` for any
    column, so the kernel's test is one compare against a register."""
    nq = qst.shape[0]
    if not is_x:
        top[:, :] = 1.0  # the padding frames' norm
    for t in range(rows):
        o = t * stride * LANES
        for q in range(nq):
            b = np.uint64(o + qst[q] * LANES)  # unsigned: no wraparound selects, vectorizes
            on = np.uint64(o + (dim + q) * LANES)
            th = on + _UW * np.uint64(nq)
            for ln in range(_UW):
                x0 = buf[b + ln]
                x1 = buf[b + _UW + ln]
                x2 = buf[b + 2 * _UW + ln]
                x3 = buf[b + 3 * _UW + ln]
                nrm = _fma(x3, x3, _fma(x2, x2, _fma(x1, x1, x0 * x0)))
                nrm = nrm if t < nlen[ln] else 1.0
                buf[on + ln] = nrm
                if is_x:
                    buf[th + ln] = DOT_REL_TOL * (nrm + top[q, ln])
                else:
                    top[q, ln] = max(top[q, ln], nrm)


@nb.njit(cache=True, nogil=True)
def _work_buffers(lens, sx, sy):
    """The per-thread work buffers of both kernels: frames ``X`` (one zero row past the
    longest sequence: row n's cost), ``Y``, the column records ``B``, the tile edge ``E``
    (per row: D and L of the column left of the tile) and the lane index vectors.

    X, Y, B and E are carved from one allocation, each starting on a 4 KB page boundary:
    their relative offsets modulo 4096 then no longer depend on where the allocator put
    each buffer (with separate allocations the fast kernel's speed varied by up to ~6 %
    from one process to the next, store/load 4K aliasing between the B records and the
    Y frames)."""
    maxlen = 1
    for s in range(lens.shape[0]):
        maxlen = max(maxlen, lens[s])
    sizes = ((maxlen + 1) * sx * LANES, maxlen * sy * LANES, (maxlen + 1) * _NF * LANES,
             maxlen * 2 * LANES)
    total = 0
    for n in sizes:
        total += (n + 511) // 512 * 512  # 512 float64 = one page
    buf = np.zeros(total + 512)
    o = ((4096 - buf.ctypes.data % 4096) % 4096) // 8
    X = buf[o:o + sizes[0]]
    o += (sizes[0] + 511) // 512 * 512
    Y = buf[o:o + sizes[1]]
    o += (sizes[1] + 511) // 512 * 512
    B = buf[o:o + sizes[2]]
    o += (sizes[2] + 511) // 512 * 512
    E = buf[o:o + sizes[3]]
    idx = np.full((5, LANES), -1, np.int64)  # row 4: the X sequences now in X
    return X, Y, B, E, idx


@nb.njit(cache=True, nogil=True)
def _load_block(F, offs, lens, pa, pb, blk, idx, X, Y, sx, sy, qst):
    """Lanes of block ``blk``: pair indices into ``idx[0]``/``idx[1]``, lengths into
    ``idx[2]``/``idx[3]``, frames gathered into ``X``/``Y`` (with the dot form's slots,
    ``_norms``, when ``qst`` names quaternion starts); returns the block's (rows, cols). A
    short last block repeats its last pair. Pairs sorted by length often keep the same X
    sequences for several blocks: X is then not gathered again (``idx[4]``: what X holds)."""
    npairs = pa.shape[0]
    n = 0
    m = 0
    for ln in range(LANES):
        p = min(blk * LANES + ln, npairs - 1)
        idx[0, ln] = pa[p]
        idx[1, ln] = pb[p]
        idx[2, ln] = lens[pa[p]]
        idx[3, ln] = lens[pb[p]]
        n = max(n, idx[2, ln])
        m = max(m, idx[3, ln])
    same = True
    for ln in range(LANES):
        same = same and idx[4, ln] == idx[0, ln]
    if not same:
        _gather(F, offs, lens, idx[0], X, sx, n + 1)
        idx[4, :] = idx[0, :]
    _gather(F, offs, lens, idx[1], Y, sy, m)
    if qst.shape[0]:
        top = np.empty((qst.shape[0], LANES))
        dim = F.shape[1]
        _norms(Y, m, sy, dim, qst, idx[3], top, False)
        _norms(X, n + 1, sx, dim, qst, idx[2], top, True)
    return n, m


@nb.njit(cache=True, nogil=True)
def _store_finished(B, i, j0, j1, idx, blk, fd, fl, outD, outL, diag=False):
    """After row ``i`` of the columns ``j0..j1−1``: the lanes whose pair ends in that row
    and in those columns store their distance and path length. ``diag``: field ``fl``
    counts the path's diagonal steps K, counting the step from ``(−1, −1)`` (the fast
    path), so the length of a path ending at ``(T−1, U−1)`` is ``T + U − K``."""
    npairs = outD.shape[0]
    for ln in range(LANES):
        if i == idx[2, ln] - 1 and j0 < idx[3, ln] <= j1:
            p = blk * LANES + ln
            if p < npairs:
                r = np.uint64(idx[3, ln]) * _UR
                outD[p] = B[r + fd + np.uint64(ln)]
                k = B[r + fl + np.uint64(ln)]
                outL[p] = idx[2, ln] + idx[3, ln] - k if diag else k


@nb.njit(cache=True, nogil=True)
def _init_top(B, j0, j1):
    """Row −1 of the records ``j0..j1`` (record j holds column j − 1): ``D(−1, −1) = 0``,
    ``D(−1, j) = inf``, path length 0, in the even-row fields."""
    for j in range(j0, j1 + 1):
        for ln in range(LANES):
            B[j * _NF * LANES + ln] = np.inf if j > 0 else 0.0
            B[j * _NF * LANES + LANES + ln] = 0.0

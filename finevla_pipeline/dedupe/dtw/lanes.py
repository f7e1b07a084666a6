"""numba helpers shared by the generated kernels: the polynomial arccos, aligned buffers,
the block gather, and the flat work-buffer layout constants."""

from __future__ import annotations

import numba as nb
import numpy as np

from finevla_pipeline.dedupe.dtw.cost import _A0, _A1, _A2, _A3, _A4, _A5, _A6, _A7, LANES
from finevla_pipeline.dedupe.dtw.sqrt import _sqrt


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
# Work buffers are flat: ``X[(t*D + d)*W + lane]`` and one record of ``_NF`` lane-vectors per
# column ``j`` in ``B``: D/L of the even row, D/L of the odd row, the costs of the even row and
# of the odd row.
_U0 = np.uint64(0)
_U1 = np.uint64(1)
_UW = np.uint64(LANES)
_NF = 6
_UR = np.uint64(_NF * LANES)
_FD0, _FL0, _FD1, _FL1, _FC0, _FC1 = (np.uint64(k * LANES) for k in range(_NF))


@nb.njit(cache=True, nogil=True)
def _zeros64(n):
    """Zeroed float64 buffer whose data starts on a 64-byte (cache-line) boundary: the lane
    vectors are then whole cache lines (an allocator's 16-byte alignment splits every 512-bit
    load across two lines, which cost up to 1.7x in the kernels)."""
    buf = np.zeros(n + 8)
    o = ((64 - buf.ctypes.data % 64) % 64) // 8
    return buf[o:o + n]


@nb.njit(cache=True, nogil=True)
def _gather(F, offs, lens, idx, buf, dim):
    """buf[(t*dim + d)*W + lane] = frame t of sequence idx[lane] (zero past its end)."""
    buf[:] = 0.0
    for ln in range(LANES):
        s = idx[ln]
        o = offs[s]
        for t in range(lens[s]):
            for d in range(dim):
                buf[(t * dim + d) * LANES + ln] = F[o + t, d]


@nb.njit(cache=True, nogil=True)
def _load_block(F, offs, lens, pa, pb, blk, ia, ib, na, nbv, X, Y, dim):
    """Lanes of block ``blk``: pair indices into ``ia``/``ib``, lengths into ``na``/``nbv``,
    frames gathered into ``X``/``Y``; returns the block's (rows, cols). A short last block
    repeats its last pair."""
    npairs = pa.shape[0]
    n = 0
    m = 0
    for ln in range(LANES):
        p = min(blk * LANES + ln, npairs - 1)
        ia[ln] = pa[p]
        ib[ln] = pb[p]
        na[ln] = lens[pa[p]]
        nbv[ln] = lens[pb[p]]
        n = max(n, na[ln])
        m = max(m, nbv[ln])
    _gather(F, offs, lens, ia, X, dim)
    _gather(F, offs, lens, ib, Y, dim)
    return n, m



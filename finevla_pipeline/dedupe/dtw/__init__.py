"""Numba DTW kernels (SPEC §3): frame costs, single pairs, N×N and cross distance matrices.

Recursion ``D(i,j) = c(x_i, y_j) + min(D(i-1,j-1), D(i-1,j), D(i,j-1))`` with ``D(-1,-1) = 0``.
Ties between predecessors go to the diagonal first, then to ``(i-1, j)``, then to ``(i, j-1)``;
the warping-path length is carried along with the cumulative cost, so memory per pair is
O(length), never O(T×U).

Speed: pairs are independent while one pair's recursion is sequential, so the kernel runs
``LANES`` pairs at once in the SIMD lanes of one loop. Pairs are sorted by length so a block
pads little; sequences are gathered into structure-of-arrays blocks ``X[t, d, lane]``
(64-byte aligned). Two code paths, chosen by ``FrameCost.sqrt``:

- ``"fast"`` (default): the cost row and the recursion are one column loop written directly
  as vector IR (``make_row_ir``/``_emit_cost``): 512-bit vectors for these functions only
  (``"prefer-vector-width"="512"`` function attribute), the left neighbour carried in
  registers, column tiles so the working set stays in L1, the row's x frame loaded once,
  FMAs in the cost terms, square roots as a ``vrsqrt14pd`` seed plus Newton steps on the
  FMA ports (arccos radicand: one step, rel. error < 6e-9; L2 norms: to ~1 ulp) shared with
  the divider's IEEE ``vsqrtpd``. Results match the float64 reference to ~1e-15 relative
  (Euclidean/L2 terms) and < 4e-8 rad per cell in the rotation term (see docs/dedupe.md, "Speed").
- ``"ieee"``: numba lane loops with no ``fastmath`` and IEEE square roots, bit-identical to
  the float64 reference (tests/dedupe/dedupe_reference.py). No reassociation on the
  loop-carried min chain in either path (it put FMAs on the chain and was 3x slower).

The rotation term uses a polynomial arccos of the half chord (Abramowitz & Stegun 4.4.46, |error| <= 2.2e-8
rad on [0, 1]) instead of libm, which does not vectorize; ``FrameCost(acos="libm")`` selects
libm (``4·asin(√(r/2))``, scalar, slower, always the ``"ieee"`` path). Identical and
sign-flipped quaternions cost exactly 0 in every mode (the half-chord form, ``cost.py``).
The fast path gets the half chord from the dot product and per-frame norms computed at the
gather (``‖x‖² + ‖y‖² − 2|x·y|``, exactly 0 on duplicates); cells where that would cancel
(rotations under ~3e-6 rad) need the exact chord: the column loop keeps each row's smallest
value and, where it is under the threshold, the row's costs are computed again with a
per-cell test, the rows after it in the exact chord form (``ir._QuatOps``,
``cost.DOT_REL_TOL``).

Layers: ``cost`` (the frame-cost model and its knobs: ``FrameCost.vector_bits``,
``FrameCost.l2_sqrt``), ``sqrt`` + ``ir`` (LLVM IR emitters), ``lanes`` (numba helpers and
the work-buffer layout), ``templates`` (generated kernel sources), ``driver`` (packing,
kernel cache, threads, the public functions).
"""

from __future__ import annotations

from finevla_pipeline.dedupe.dtw.cost import (
    ACOS_COEFFS,
    LANES,
    T_L2,
    T_MEANABS,
    T_QUAT,
    T_QUAT_LIBM,
    CostSlice,
    FrameCost,
)
from finevla_pipeline.dedupe.dtw.driver import (
    cross_distance,
    distance_matrix,
    dtw,
    pair_distances,
    paired_distance,
)
from finevla_pipeline.dedupe.dtw.ir import _fsqrt_lanes
from finevla_pipeline.dedupe.dtw.lanes import acos_half_chord, acos_poly

__all__ = [
    "ACOS_COEFFS", "LANES", "T_L2", "T_MEANABS", "T_QUAT", "T_QUAT_LIBM", "CostSlice",
    "FrameCost", "_fsqrt_lanes", "acos_half_chord", "acos_poly", "cross_distance",
    "distance_matrix", "dtw", "pair_distances", "paired_distance",
]

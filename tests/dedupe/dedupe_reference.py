"""Plain-numpy twin of finevla_pipeline.dedupe.dtw (the slow reference of the fast kernel).

Full (T+1)×(U+1) cumulative matrix, then a backtrack from the last cell choosing the
predecessor with the smallest cumulative cost (ties: diagonal, then (i-1, j), then (i, j-1)).
The frame cost is evaluated with the same float64 operations in the same order as the
bit-exact kernel (``FrameCost(sqrt="ieee")``: sums in dim order from 0.0; mean as sum times
1/width; the half-chord rotation term with the same polynomial), so its results are bit-identical;
the default fast kernel matches within the tolerances in tests/dedupe/test_dedupe_dtw.py.
"""

from __future__ import annotations

import math

import numpy as np

from finevla_pipeline.dedupe.dtw import ACOS_COEFFS, T_L2, T_MEANABS, T_QUAT, FrameCost


def acos_poly_ref(a: float) -> float:
    p = ACOS_COEFFS[7]
    for c in ACOS_COEFFS[6::-1]:
        p = p * a + c
    return math.sqrt(1.0 - a) * p


def acos_half_chord_ref(r: float) -> float:
    """arccos(1 - r) as sqrt(r) * P(1 - r), the kernels' polynomial."""
    a = 1.0 - r
    p = ACOS_COEFFS[7]
    for c in ACOS_COEFFS[6::-1]:
        p = p * a + c
    return math.sqrt(r) * p


def half_chord_ref(x: np.ndarray, y: np.ndarray, st: int) -> float:
    """r = min(||y - x||^2, ||y + x||^2) / 2 (= 1 - |<x, y>| for unit quaternions)."""
    m = p = 0.0
    for d in range(st, st + 4):
        e = float(y[d]) - float(x[d])
        m = m + e * e
        e = float(y[d]) + float(x[d])
        p = p + e * e
    return min(m, p) * 0.5


def frame_cost_ref(x: np.ndarray, y: np.ndarray, cost: FrameCost) -> float:
    c = 0.0
    for kind, st, wd, wt in zip(*cost.terms, strict=True):
        st, wd, wt = int(st), int(wd), float(wt)
        if kind == T_L2:
            s = 0.0
            for d in range(st, st + wd):
                e = float(y[d]) - float(x[d])
                s = s + e * e
            c = c + wt * math.sqrt(s)
        elif kind == T_MEANABS:
            s = 0.0
            for d in range(st, st + wd):
                s = s + abs(float(y[d]) - float(x[d]))
            c = c + wt * (s * (1.0 / float(wd)))
        else:
            r = half_chord_ref(x, y, st)
            c = c + (wt * 2.0 * acos_half_chord_ref(r) if kind == T_QUAT
                     else wt * 4.0 * math.asin(math.sqrt(r * 0.5)))
    return c


def dtw_ref(x: np.ndarray, y: np.ndarray, cost: FrameCost) -> tuple[float, int]:
    n, m = len(x), len(y)
    D = np.full((n + 1, m + 1), np.inf)
    D[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            D[i, j] = frame_cost_ref(x[i - 1], y[j - 1], cost) + min(
                D[i - 1, j - 1], D[i - 1, j], D[i, j - 1])
    i, j, length = n, m, 1
    while (i, j) != (1, 1):
        cand = [(D[i - 1, j - 1], i - 1, j - 1), (D[i - 1, j], i - 1, j), (D[i, j - 1], i, j - 1)]
        best = min(c[0] for c in cand)
        _, i, j = next(c for c in cand if c[0] == best)
        length += 1
    return float(D[n, m]), length


def all_paths_min(x: np.ndarray, y: np.ndarray, cost: FrameCost) -> float:
    """Brute force over every warping path (tiny inputs only)."""
    n, m = len(x), len(y)
    best = math.inf

    def walk(i: int, j: int, acc: float) -> None:
        nonlocal best
        acc += frame_cost_ref(x[i], y[j], cost)
        if (i, j) == (n - 1, m - 1):
            best = min(best, acc)
            return
        if i + 1 < n and j + 1 < m:
            walk(i + 1, j + 1, acc)
        if i + 1 < n:
            walk(i + 1, j, acc)
        if j + 1 < m:
            walk(i, j + 1, acc)

    walk(0, 0, 0.0)
    return best

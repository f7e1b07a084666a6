"""The fast path's rotation term (issue 14): the dot form with per-frame norms and its
near-zero fallback to the exact chord, against the float64 reference and the other forms."""

from __future__ import annotations

import numpy as np
import pytest
from dedupe_reference import dtw_ref

from finevla_pipeline.dedupe.dtw import FrameCost, distance_matrix, dtw, pair_distances

ROT_CELL_TOL = 2e-8  # the fast path's stated per-cell bound (docs/dedupe.md, "Accuracy")
EEF = FrameCost.eef()


def _rotate(q: np.ndarray, angle: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Each unit quaternion of ``q`` (xyzw) composed with a rotation by ``angle`` rad."""
    axis = rng.normal(size=(len(q), 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    h = angle[:, None] / 2
    r = np.hstack([axis * np.sin(h), np.cos(h)])
    x1, y1, z1, w1 = q.T
    x2, y2, z2, w2 = r.T
    return np.stack([w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2, w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                     w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2, w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2],
                    axis=1)


def _cell_pairs(n: int, seed: int, scale: tuple[float, float] = (1.0, 1.0)):
    """``n`` one-frame pairs (distance = one cell's cost) whose rotations differ by angles
    log-uniform in [1e-12, 1] rad, half of them sign-flipped, norms scaled by ``scale``."""
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    p = _rotate(q, 10.0 ** rng.uniform(-12, 0, n), rng)
    p *= np.where(rng.random(n) < 0.5, -1.0, 1.0)[:, None]
    q *= rng.uniform(*scale, (n, 1))
    p *= rng.uniform(*scale, (n, 1))
    xs = [np.concatenate([[0.0, 0, 0], q[k], [0.0]])[None] for k in range(n)]
    ys = [np.concatenate([[0.0, 0, 0], p[k], [0.0]])[None] for k in range(n)]
    return xs, ys


def _cells(xs, ys, cost: FrameCost, rotation: str = "dot") -> np.ndarray:
    n = len(xs)
    d, _ = pair_distances(xs + ys, np.arange(n), np.arange(n) + n, cost, threads=1,
                          rotation=rotation)
    return d


@pytest.mark.parametrize("scale", [(1.0, 1.0), (0.5, 2.0)])
def test_dot_form_within_the_cell_tolerance_at_every_angle(scale) -> None:
    """Per cell, from 1e-12 rad to 1 rad (where the dot form's cancellation would cost up
    to ~6e-8 rad without the fallback) and for non-unit quaternions: the fast kernel equals
    the reference's exact chord within the stated 2e-8; the old dot form does not."""
    xs, ys = _cell_pairs(600, 7, scale)
    ref = np.array([dtw_ref(x, y, EEF)[0] for x, y in zip(xs, ys, strict=True)])
    fast = _cells(xs, ys, EEF)
    assert np.max(np.abs(fast - ref)) <= ROT_CELL_TOL
    assert np.max(np.abs(_cells(xs, ys, EEF, "chord") - ref)) <= ROT_CELL_TOL
    if scale == (1.0, 1.0):  # the test can fail: the pre-issue-14 form misses near 0
        assert np.max(np.abs(_cells(xs, ys, EEF, "legacy") - ref)) > ROT_CELL_TOL


def test_forms_agree_on_matrices_and_only_the_new_ones_are_exact_on_duplicates() -> None:
    """Mixed lengths (blocks pad), duplicates and sign-flipped duplicates: the dot and chord
    forms agree within the tolerance and give exactly 0 on duplicates; the old form
    (``rotation="legacy"``, kept only as the benchmark's baseline) does not."""
    rng = np.random.default_rng(3)
    seqs = []
    for _ in range(20):
        T = int(rng.integers(3, 30))
        q = np.cumsum(rng.normal(0, 0.05, (T, 4)), axis=0) + [0, 0, 0, 1.0]
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        seqs.append(np.hstack([rng.random((T, 3)), q, rng.random((T, 1))]))
    flipped = seqs[4].copy()
    flipped[:, 3:7] *= -1
    seqs += [seqs[4].copy(), flipped]
    n = len(seqs)
    pa, pb = np.triu_indices(n, 1)
    out = {}
    for rot in ("dot", "chord", "legacy"):
        d, L = pair_distances(seqs, pa, pb, EEF, threads=2, rotation=rot)
        out[rot] = d / L
    assert np.max(np.abs(out["dot"] - out["chord"])) <= ROT_CELL_TOL
    dup = [k for k, (a, b) in enumerate(zip(pa, pb, strict=True))
           if {a, b} <= {4, n - 2, n - 1}]
    assert len(dup) == 3
    assert np.all(out["dot"][dup] == 0.0) and np.all(out["chord"][dup] == 0.0)
    assert np.all(out["legacy"][dup] > 0.0)
    M = distance_matrix(seqs, EEF)
    assert np.array_equal(M[pa, pb], out["dot"])


@pytest.mark.parametrize("arms", [1, 2])
def test_near_zero_rotations_in_later_rows_are_rechecked(arms: int) -> None:
    """The row loop does not test each cell for a near-zero rotation: it keeps the row's
    smallest ``m`` and, where that is under a lane's threshold, computes the row's costs
    again with the per-cell test. Pairs whose frames differ by rotations from 1e-12 rad to
    1 rad in every row (other lanes of the same blocks far from zero; frames in- and
    out-of-step, so the paths leave the diagonal) match the reference within the per-cell
    bound, with the path length; without the recheck the cells under ~1e-7 rad miss it
    by orders of magnitude (or are NaN at m <= 0)."""
    rng = np.random.default_rng(11)
    cost = FrameCost.eef(n_arms=arms)
    xs, ys = [], []
    for k in range(40):
        T = int(rng.integers(2, 12))
        x = rng.random((T, cost.dim))
        y = x.copy() if k % 3 else rng.random((T + int(rng.integers(0, 3)), cost.dim))
        for s in cost.slices:
            if s.kind != "eef":
                continue
            q = rng.normal(size=(T, 4))
            q /= np.linalg.norm(q, axis=1, keepdims=True)
            x[:, s.start + 3:s.start + 7] = q
            if k % 3:  # near-duplicate rotations, log-uniform angles, sign flips
                p = _rotate(q, 10.0 ** rng.uniform(-12, 0, T), rng)
                y[:, s.start + 3:s.start + 7] = p * np.where(rng.random((T, 1)) < .5, -1, 1)
            else:
                q2 = rng.normal(size=(len(y), 4))
                y[:, s.start + 3:s.start + 7] = q2 / np.linalg.norm(q2, axis=1, keepdims=True)
        xs.append(x)
        ys.append(y)
    n = len(xs)
    d, L = pair_distances(xs + ys, np.arange(n), np.arange(n) + n, cost, threads=1)
    for k in range(n):
        d_ref, L_ref = dtw_ref(xs[k], ys[k], cost)
        assert L[k] == L_ref
        assert abs(d[k] - d_ref) <= 1e-13 * d_ref + arms * L_ref * ROT_CELL_TOL, (k, d[k], d_ref)


def test_constant_orientations_cost_exactly_nothing_in_every_row() -> None:
    """Every frame with the same quaternion (a controller that holds the orientation): each
    cell is near zero, so after the first row the kernel runs the rows in the exact chord
    form (``templates``: ``row_near``) and the rotation term is exactly 0 everywhere: the
    distances equal, bit for bit, those with ``w_rot = 0``; other rotations in the same
    blocks keep their cost."""
    rng = np.random.default_rng(5)
    q = np.array([0.1, 0.7, 0.1, 0.7]) / np.linalg.norm([0.1, 0.7, 0.1, 0.7])
    seqs = []
    for k in range(24):
        T = int(rng.integers(20, 90))
        x = np.hstack([np.cumsum(rng.normal(0, .01, (T, 3)), 0), np.tile(q, (T, 1)),
                       rng.random((T, 1))])
        if k % 6 == 5:  # a few sequences that do rotate
            x[:, 3:7] = _rotate(x[:, 3:7], np.linspace(0, 1, T), rng)
        seqs.append(x)
    n = len(seqs)
    pa, pb = np.triu_indices(n, 1)
    d, L = pair_distances(seqs, pa, pb, EEF, threads=1)
    d0, L0 = pair_distances(seqs, pa, pb, EEF.with_weights(1.0, 0.0, 100.0), threads=1)
    const = (pa % 6 != 5) & (pb % 6 != 5)
    assert const.sum() == 190 and np.array_equal(d[const], d0[const])
    assert np.array_equal(L[const], L0[const]) and np.all(d[~const] > d0[~const])
    for k in np.flatnonzero(~const)[:8]:
        d_ref, L_ref = dtw_ref(seqs[pa[k]], seqs[pb[k]], EEF)
        assert L[k] == L_ref and abs(d[k] - d_ref) <= 1e-13 * d_ref + L_ref * ROT_CELL_TOL


def test_zero_quaternions_cost_a_finite_value_and_zero_against_themselves() -> None:
    """All-zero quaternion frames (bad data) must not give NaN: the dot form sends them to
    the chord (m = 0 <= threshold), whose rsqrt seed is floored."""
    x = np.zeros((5, 8))
    x[:, :3] = np.arange(15.0).reshape(5, 3)
    y = x.copy()
    y[2, 3:7] = [0.0, 0.0, 0.0, 1.0]
    assert dtw(x, x, EEF) == (0.0, 5)
    d, _ = dtw(x, y, EEF)
    d_ref, _ = dtw_ref(x, y, EEF)
    assert np.isfinite(d) and abs(d - d_ref) <= 5 * ROT_CELL_TOL


def test_unknown_rotation_form_is_refused() -> None:
    x = np.zeros((2, 8))
    with pytest.raises(ValueError, match="rotation form"):
        pair_distances([x, x], np.array([0]), np.array([1]), EEF, rotation="atan2")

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

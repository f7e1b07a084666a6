"""DTW kernels vs the plain-numpy reference: exact parity, matrix invariants, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from dedupe_reference import all_paths_min, dtw_ref

from finevla_pipeline.dedupe.dtw import (
    CostSlice,
    FrameCost,
    acos_poly,
    cross_distance,
    distance_matrix,
    dtw,
    paired_distance,
)

COSTS = {
    "eef": FrameCost.eef(),
    "eef_libm": FrameCost.eef(acos="libm"),
    "euclid": FrameCost.euclidean(8),
    "two_arm_eef": FrameCost.eef(n_arms=2, gripper_dims=2),
    "joint": FrameCost((CostSlice("joint", 0, 7, "left"), CostSlice("joint", 7, 7, "right"),
                        CostSlice("gripper", 14, 6, "left"), CostSlice("gripper", 20, 6, "right"))),
}


def _seq(rng: np.random.Generator, T: int, cost: FrameCost, quantised: bool = False) -> np.ndarray:
    x = rng.random((T, cost.dim))
    for s in cost.slices:
        if s.kind == "eef":
            q = rng.normal(size=(T, 4))
            q /= np.linalg.norm(q, axis=1, keepdims=True)
            x[:, s.start + 3:s.start + 7] = q * np.sign(q[:, 3:4] + 1e-12)
    if quantised:  # few distinct values: many exact ties in the cumulative matrix
        x = np.round(x * 2) / 2
    return x


@pytest.mark.parametrize("name", sorted(COSTS))
def test_pair_parity_exact(name: str) -> None:
    cost = COSTS[name]
    rng = np.random.default_rng(hash(name) % 2**32)
    for _ in range(6):
        x = _seq(rng, int(rng.integers(1, 14)), cost)
        y = _seq(rng, int(rng.integers(1, 14)), cost)
        d, L = dtw(x, y, cost)
        d_ref, L_ref = dtw_ref(x, y, cost)
        assert d == d_ref and L == L_ref, (name, d, d_ref, L, L_ref)
        assert max(len(x), len(y)) <= L <= len(x) + len(y) - 1


def test_ties_parity_and_brute_force() -> None:
    cost = FrameCost.euclidean(2)
    rng = np.random.default_rng(3)
    for _ in range(20):
        x = _seq(rng, int(rng.integers(1, 6)), cost, quantised=True)
        y = _seq(rng, int(rng.integers(1, 6)), cost, quantised=True)
        d, L = dtw(x, y, cost)
        assert (d, L) == dtw_ref(x, y, cost)
        assert math.isclose(d, all_paths_min(x, y, cost), rel_tol=1e-12, abs_tol=1e-12)


def test_identical_sequences_diagonal_path() -> None:
    x = np.zeros((7, 3))  # every cell costs 0: all paths tie, the diagonal must win
    d, L = dtw(x, x, FrameCost.euclidean(3))
    assert d == 0.0 and L == 7


@pytest.mark.parametrize("name", ["eef", "joint"])
def test_distance_matrix_parity_and_invariants(name: str) -> None:
    cost = COSTS[name]
    rng = np.random.default_rng(11)
    # more sequences than lanes, with unequal lengths, so blocks mix lengths and pad
    seqs = [_seq(rng, int(rng.integers(1, 12)), cost) for _ in range(23)]
    M = distance_matrix(seqs, cost, threads=2)
    assert M.dtype == np.float64 and M.shape == (23, 23)
    assert np.array_equal(M, M.T) and np.all(np.diag(M) == 0.0) and np.all(M >= 0)
    for a, b in [(0, 1), (3, 17), (5, 22), (20, 21)]:
        d, L = dtw_ref(seqs[a], seqs[b], cost)
        assert M[a, b] == d / L
    assert np.array_equal(M, distance_matrix(seqs, cost, threads=1))


def test_cross_and_paired() -> None:
    cost = COSTS["eef"]
    rng = np.random.default_rng(5)
    A = [_seq(rng, int(rng.integers(2, 9)), cost) for _ in range(5)]
    B = [_seq(rng, int(rng.integers(2, 9)), cost) for _ in range(19)]
    C = cross_distance(A, B, cost)
    assert C.shape == (5, 19)
    for k, l_ in [(0, 0), (4, 18), (2, 7)]:
        d, L = dtw_ref(A[k], B[l_], cost)
        assert C[k, l_] == d / L
    P = paired_distance(A, B[:5], cost)
    assert np.array_equal(P, np.diag(C[:, :5]))


def test_acos_poly_error_below_1e7() -> None:
    a = np.concatenate([np.linspace(0.0, 1.0, 200001), 1.0 - np.logspace(-16, -1, 2000)])
    err = max(abs(acos_poly(float(v)) - math.acos(float(v))) for v in a[::7])
    assert err < 1e-7, err


def test_poly_vs_libm_distance_accuracy() -> None:
    rng = np.random.default_rng(2)
    seqs = [_seq(rng, int(rng.integers(5, 40)), COSTS["eef"]) for _ in range(12)]
    fast = distance_matrix(seqs, COSTS["eef"])
    exact = distance_matrix(seqs, COSTS["eef_libm"])
    # per cell the rotation term differs by < 2·w_rot·2e-8; the mean along a path too
    assert np.max(np.abs(fast - exact)) < 1e-7


def test_length_one_and_edge_sizes() -> None:
    cost = FrameCost.euclidean(1)
    x = np.array([[0.0]])
    y = np.array([[1.0], [2.0], [3.0]])
    assert dtw(x, y, cost) == (6.0, 3)
    assert dtw(y, x, cost) == (6.0, 3)
    assert distance_matrix([x], cost).shape == (1, 1)
    assert distance_matrix([], cost).shape == (0, 0)
    assert cross_distance([], [x], cost).shape == (0, 1)


def test_bad_input_names_the_sequence() -> None:
    cost = FrameCost.euclidean(2)
    good = np.zeros((4, 2))
    bad = good.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"seqs\[1\]: non-finite value at frame 2, dim 1"):
        distance_matrix([good, bad], cost)
    with pytest.raises(ValueError, match="frames have 1 dims, the frame cost needs 2"):
        distance_matrix([good, np.zeros((3, 1))], cost)
    with pytest.raises(ValueError, match="T >= 1"):
        distance_matrix([good, np.zeros((0, 2))], cost)
    with pytest.raises(ValueError, match="eef needs 7 dims"):
        CostSlice("eef", 0, 6)

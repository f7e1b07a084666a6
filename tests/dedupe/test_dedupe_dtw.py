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

_JOINT = (CostSlice("joint", 0, 7, "left"), CostSlice("joint", 7, 7, "right"),
          CostSlice("gripper", 14, 6, "left"), CostSlice("gripper", 20, 6, "right"))
COSTS = {  # default sqrt="fast": parity within tolerance; *_ieee: bit-exact path
    "eef": FrameCost.eef(),
    "eef_libm": FrameCost.eef(acos="libm"),
    "euclid": FrameCost.euclidean(8),
    "two_arm_eef": FrameCost.eef(n_arms=2, gripper_dims=2),
    "joint": FrameCost(_JOINT),
    "eef_ieee": FrameCost.eef(sqrt="ieee"),
    "euclid_ieee": FrameCost.euclidean(8, sqrt="ieee"),
    "two_arm_eef_ieee": FrameCost.eef(n_arms=2, gripper_dims=2, sqrt="ieee"),
    "joint_ieee": FrameCost(_JOINT, sqrt="ieee"),
}
# per-cell bound of the fast path's rotation term vs the reference's polynomial arccos with
# an IEEE sqrt: 2·w_rot·(π/2)·6e-9 (one Newton step on the rsqrt14 seed) -> < 2e-8 per cell
ROT_CELL_TOL = 2e-8


def _exact(cost: FrameCost) -> bool:
    return cost.sqrt == "ieee" or cost.acos == "libm"


def assert_close(cost: FrameCost, d: float, d_ref: float, L: int) -> None:
    """Fast path vs the float64 reference: 1e-13 relative for L2/mean-|Δ| terms, plus the
    rotation term's per-cell bound times the path length."""
    if _exact(cost):
        assert d == d_ref, (d, d_ref)
        return
    n_rot = sum(1 for s in cost.slices if s.kind == "eef")
    tol = 1e-13 * abs(d_ref) + 1e-300 + n_rot * cost.w_rot * ROT_CELL_TOL * L
    assert abs(d - d_ref) <= tol, (d, d_ref, abs(d - d_ref), tol)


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
def test_pair_parity(name: str) -> None:
    """Raw distance: bit-exact on the ieee path, within tolerance on the fast path; path
    length exact on both (random inputs have no near-ties)."""
    cost = COSTS[name]
    rng = np.random.default_rng(int.from_bytes(name.encode(), "little") % 2**32)
    for _ in range(8):
        x = _seq(rng, int(rng.integers(1, 14)), cost)
        y = _seq(rng, int(rng.integers(1, 14)), cost)
        d, L = dtw(x, y, cost)
        d_ref, L_ref = dtw_ref(x, y, cost)
        assert L == L_ref, (name, L, L_ref)
        assert_close(cost, d, d_ref, L)
        assert max(len(x), len(y)) <= L <= len(x) + len(y) - 1


@pytest.mark.parametrize("sqrt", ["ieee", "fast"])
def test_ties_parity_and_brute_force(sqrt: str) -> None:
    cost = FrameCost.euclidean(2, sqrt=sqrt)
    rng = np.random.default_rng(3)
    for _ in range(20):
        x = _seq(rng, int(rng.integers(1, 6)), cost, quantised=True)
        y = _seq(rng, int(rng.integers(1, 6)), cost, quantised=True)
        d, L = dtw(x, y, cost)
        d_ref, L_ref = dtw_ref(x, y, cost)
        if sqrt == "ieee":  # exact ties: same predecessor choices as the reference
            assert (d, L) == (d_ref, L_ref)
        else:  # a 1-ulp root may break an exact tie the other way: distance still optimal
            assert math.isclose(d, d_ref, rel_tol=1e-14, abs_tol=1e-300)
            assert max(len(x), len(y)) <= L <= len(x) + len(y) - 1
        assert math.isclose(d, all_paths_min(x, y, cost), rel_tol=1e-12, abs_tol=1e-12)


@pytest.mark.parametrize("sqrt", ["ieee", "fast"])
def test_identical_sequences_diagonal_path(sqrt: str) -> None:
    x = np.zeros((7, 3))  # every cell costs 0: all paths tie, the diagonal must win
    d, L = dtw(x, x, FrameCost.euclidean(3, sqrt=sqrt))
    assert d == 0.0 and L == 7
    rng = np.random.default_rng(4)
    y = _seq(rng, 9, COSTS["eef"])
    assert dtw(y, y, FrameCost.euclidean(8, sqrt=sqrt)) == (0.0, 9)  # sqrt(0) is exactly 0
    # the half-chord rotation term: identical quaternions cost exactly 0 (the dot form
    # |q·q| rounds to 1 - ulp and cost ~1e-8 per frame, which the cut read as a gap)
    assert dtw(y, y, FrameCost.eef(sqrt=sqrt)) == (0.0, 9)


@pytest.mark.parametrize("name", sorted(COSTS))
def test_identical_and_sign_flipped_quaternions_cost_exactly_zero(name: str) -> None:
    """Every mode (fast/ieee, poly/libm, 256/512-bit): a sequence against itself, and
    against itself with every quaternion negated (the same rotation), is exactly 0, and so is
    every duplicate pair in a matrix."""
    cost = COSTS[name]
    rng = np.random.default_rng(21)
    y = _seq(rng, 13, cost)
    flipped = y.copy()
    for s in cost.slices:
        if s.kind == "eef":
            flipped[:, s.start + 3:s.start + 7] *= -1.0
    assert dtw(y, y, cost)[0] == 0.0
    assert dtw(y, flipped, cost)[0] == 0.0
    seqs = [_seq(rng, int(rng.integers(4, 12)), cost) for _ in range(5)]
    M = distance_matrix(seqs + [seqs[2].copy(), seqs[2].copy()], cost)
    assert M[2, 5] == M[2, 6] == M[5, 6] == 0.0
    narrow = FrameCost(cost.slices, w_pos=cost.w_pos, w_rot=cost.w_rot, w_grip=cost.w_grip,
                       acos=cost.acos, sqrt=cost.sqrt, vector_bits=256)
    assert dtw(y, flipped, narrow)[0] == 0.0


def test_half_chord_keeps_the_dot_form_values() -> None:
    """Off the duplicates, the rotation term equals today's 2·arccos(|q_x·q_y|) to within
    the fast path's stated per-cell tolerance (and libm to ~1e-12)."""
    rng = np.random.default_rng(5)
    for _ in range(200):
        qa, qb = rng.normal(size=4), rng.normal(size=4)
        qa /= np.linalg.norm(qa)
        qb = qa + rng.normal(scale=10.0 ** rng.uniform(-6, 0), size=4)
        qb /= np.linalg.norm(qb)
        x = np.concatenate([[0, 0, 0], qa, [0]])[None]
        y = np.concatenate([[0, 0, 0], qb, [0]])[None]
        dot_form = 2.0 * math.acos(min(abs(float(qa @ qb)), 1.0))
        for name in ("eef", "eef_ieee"):
            assert abs(dtw(x, y, COSTS[name])[0] - dot_form) < ROT_CELL_TOL + 5e-8
        assert abs(dtw(x, y, COSTS["eef_libm"])[0] - dot_form) < 1e-7


def test_fast_sqrt_accuracy() -> None:
    """The Newton-refined rsqrt14 square root (L2 terms) is within 1 ulp of IEEE sqrt."""
    import numba as nb

    from finevla_pipeline.dedupe.dtw import LANES, _fsqrt_lanes

    @nb.njit
    def f(a):
        for k in range(0, a.shape[0], LANES):
            _fsqrt_lanes(a, np.uint64(k))

    rng = np.random.default_rng(0)
    x = rng.random(LANES * 4000) * 10.0 ** rng.integers(-280, 280, LANES * 4000)
    x[:LANES] = 0.0
    x[LANES:2 * LANES] = 1.0 - np.logspace(-16, -1, LANES)
    y = x.copy()
    f(y)
    r = np.sqrt(x)
    assert np.all(y[:LANES] == 0.0)
    assert np.max(np.abs(y - r)[LANES:] / r[LANES:]) <= 2.5e-16


@pytest.mark.parametrize("name", ["eef", "joint", "eef_ieee", "joint_ieee"])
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
        if _exact(cost):
            assert M[a, b] == d / L
        else:
            assert_close(cost, M[a, b] * L, d, L)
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
        assert_close(cost, C[k, l_] * L, d, L)
    P = paired_distance(A, B[:5], cost)
    assert np.array_equal(P, np.diag(C[:, :5]))


def test_acos_poly_error_below_1e7() -> None:
    a = np.concatenate([np.linspace(0.0, 1.0, 200001), 1.0 - np.logspace(-16, -1, 2000)])
    err = max(abs(acos_poly(float(v)) - math.acos(float(v))) for v in a[::7])
    assert err < 1e-7, err


def test_fast_vs_ieee_on_long_sequences() -> None:
    """Long, smooth sequences (many column tiles, padded lanes of unequal length): the fast
    path's normalised distances equal the bit-exact path's within the stated tolerances."""
    rng = np.random.default_rng(8)
    seqs = []
    for _ in range(21):
        T = int(rng.integers(30, 90))
        p = np.cumsum(rng.normal(0, 0.01, (T, 3)), axis=0)
        q = np.cumsum(rng.normal(0, 0.02, (T, 4)), axis=0) + np.array([0, 0, 0, 1.0])
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        g = (np.arange(T) > T // 2).astype(float)[:, None]
        seqs.append(np.hstack([p, q, g]))
    e_fast = distance_matrix(seqs, FrameCost.euclidean(8))
    e_ieee = distance_matrix(seqs, FrameCost.euclidean(8, sqrt="ieee"))
    off = ~np.eye(len(seqs), dtype=bool)
    assert np.max(np.abs(e_fast - e_ieee)[off] / e_ieee[off]) < 1e-13
    q_fast = distance_matrix(seqs, FrameCost.eef())
    q_ieee = distance_matrix(seqs, FrameCost.eef(sqrt="ieee"))
    assert np.max(np.abs(q_fast - q_ieee)) < ROT_CELL_TOL  # normalised: per-cell bound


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

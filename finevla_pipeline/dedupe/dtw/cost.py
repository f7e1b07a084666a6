"""The DTW frame-cost model (SPEC §3): slices of a frame vector, weights, compiled terms.

The rotation term is the geodesic ``2·arccos(|q_x·q_y|)`` written through the half chord:
for unit quaternions ``1 − |q_x·q_y| = min(‖q_x − q_y‖², ‖q_x + q_y‖²) / 2 =: r``, so
``arccos(|q_x·q_y|) = √r · P(1 − r)`` (A&S 4.4.46). The chord is a sum of squared
elementwise differences, so identical (and sign-flipped) quaternions give ``r = 0`` and a
cost of exactly 0, where the dot product of a unit quaternion with itself rounds to one ulp
below 1 and gave ~1e-8 per frame. Elsewhere the values equal the dot form to rounding
(``r <= 1`` up to an ulp for unit quaternions, so nothing is clipped).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from fractions import Fraction
from typing import Literal

import numpy as np
from llvmlite import binding as llvm

LANES = 16  # pairs per SIMD block (8 float64 = one AVX-512 register, two AVX2 registers)

# term kinds of the compiled frame cost
T_L2 = 0  # weight * ||y - x||_2 over a span of dims
T_QUAT = 1  # weight * 2 * arccos(|<q_x, q_y>|) via the half chord r, polynomial arccos
T_MEANABS = 2  # weight * mean |y - x| over a span of dims
T_QUAT_LIBM = 3  # as T_QUAT with libm: weight * 4 * asin(sqrt(r / 2))

# Abramowitz & Stegun 4.4.46: acos(a) = sqrt(1 - a) * P(a), 0 <= a <= 1, |err| <= 2e-8
ACOS_COEFFS = (
    1.5707963050, -0.2145988016, 0.0889789874, -0.0501743046,
    0.0308918810, -0.0170881256, 0.0066700901, -0.0012624911,
)
_A0, _A1, _A2, _A3, _A4, _A5, _A6, _A7 = ACOS_COEFFS


def _half_chord_coeffs() -> tuple[float, ...]:
    """``Q(m) = P(1 − m/2)`` expanded in ``m`` (exact rationals, rounded once): the fast
    path evaluates ``arccos(1 − m/2) = √(m/2)·Q(m)`` from ``m = 2r`` without forming
    ``1 − m/2`` (one FMA less per vector; Q's coefficients are small, so Horner in m stays
    within ~2e-16 of Horner of P in 1 − m/2 on m ∈ [0, 2])."""
    q = [Fraction(0)] * len(ACOS_COEFFS)
    for k, c in enumerate(ACOS_COEFFS):
        for j in range(k + 1):
            q[j] += Fraction(c) * math.comb(k, j) * Fraction(-1, 2) ** j
    return tuple(float(v) for v in q)


HALF_CHORD_COEFFS = _half_chord_coeffs()
# the fast path's dot form falls back to the exact chord where m <= DOT_REL_TOL·(|x|^2 + |y|^2)
# (the cancellation error there would exceed ~1.5e-9 rad; see ir._QuatOps)
DOT_REL_TOL = 1e-12

_CPU = llvm.get_host_cpu_features()
HAS_AVX512F = bool(_CPU.get("avx512f", False))
HAS_RSQRT14 = bool(_CPU.get("avx512vl", False))


@dataclass(frozen=True)
class CostSlice:
    """One block of frame dims: ``joint`` (L2, w_pos), ``eef`` (pos 3 + quat_xyzw 4: L2 w_pos
    + geodesic w_rot) or ``gripper`` (mean |Δ| over its dims, w_grip)."""

    kind: Literal["joint", "eef", "gripper"]
    start: int
    width: int
    arm: str = "main"
    name: str = ""

    def __post_init__(self) -> None:
        if self.kind == "eef" and self.width != 7:
            raise ValueError(f"cost slice {self.name or self.start}: eef needs 7 dims "
                             f"(x, y, z, qx, qy, qz, qw), got {self.width}")
        if self.width < 1 or self.start < 0:
            raise ValueError(f"cost slice {self.name or self.start}: start ({self.start}) "
                             f"must be >= 0 and width ({self.width}) >= 1")


@dataclass(frozen=True)
class FrameCost:
    """Per-frame cost of SPEC §3: per-slice layout of a frame vector plus the weights.

    Joint frames: ``w_pos·‖j_x − j_y‖₂ + w_grip·|g_x − g_y|``; EEF frames add
    ``w_rot·2·arccos(|q_x·q_y|)`` (dot clipped to [0, 1]); a multi-dim gripper costs the mean
    |Δ| over its dims; several arms sum their terms. Joint values must already be min-max
    normalised (``finevla_pipeline.dedupe.sequences`` does that per task group).

    ``sqrt="fast"`` (default) is the fast kernel (FMAs, Newton-refined square roots, within
    documented tolerances of the float64 reference); ``sqrt="ieee"`` the bit-exact one.
    """

    slices: tuple[CostSlice, ...]
    w_pos: float = 1.0
    w_rot: float = 1.0
    w_grip: float = 100.0
    acos: Literal["poly", "libm"] = "poly"
    sqrt: Literal["fast", "ieee"] = "fast"
    vector_bits: Literal[0, 256, 512] = 0  # fast path vector width; 0: 512 with AVX-512F
    l2_sqrt: Literal["auto", "alt", "ieee", "newton"] = "auto"  # fast path L2 square roots
    _terms: tuple[np.ndarray, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.slices:
            raise ValueError("FrameCost needs at least one slice")
        for name in ("w_pos", "w_rot", "w_grip"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"FrameCost.{name} must be finite and >= 0, got {v}")
        if self.sqrt not in ("fast", "ieee"):
            raise ValueError(f"FrameCost.sqrt must be 'fast' or 'ieee', got {self.sqrt!r}")
        if self.acos not in ("poly", "libm"):
            raise ValueError(f"FrameCost.acos must be 'poly' or 'libm', got {self.acos!r}")
        if self.vector_bits not in (0, 256, 512):
            raise ValueError(f"FrameCost.vector_bits must be 0 (auto), 256 or 512, got "
                             f"{self.vector_bits!r}")
        if self.l2_sqrt not in ("auto", "alt", "ieee", "newton"):
            raise ValueError(f"FrameCost.l2_sqrt must be auto, alt, ieee or newton, got "
                             f"{self.l2_sqrt!r}")
        object.__setattr__(self, "slices", tuple(self.slices))
        kinds, starts, widths, weights = [], [], [], []
        quat = T_QUAT if self.acos == "poly" else T_QUAT_LIBM
        for s in self.slices:
            if s.kind == "joint":
                parts = [(T_L2, s.start, s.width, self.w_pos)]
            elif s.kind == "eef":
                parts = [(T_L2, s.start, 3, self.w_pos), (quat, s.start + 3, 4, self.w_rot)]
            else:
                parts = [(T_MEANABS, s.start, s.width, self.w_grip)]
            for k, st, w, wt in parts:
                kinds.append(k), starts.append(st), widths.append(w), weights.append(wt)
        object.__setattr__(self, "_terms", (
            np.asarray(kinds, np.int64), np.asarray(starts, np.int64),
            np.asarray(widths, np.int64), np.asarray(weights, np.float64)))

    @property
    def dim(self) -> int:
        return max(s.start + s.width for s in self.slices)

    @property
    def terms(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(kind, start, width, weight) arrays of the compiled cost terms, in sum order."""
        return self._terms  # type: ignore[return-value]

    @property
    def vector_lanes(self) -> int:
        """float64 lanes per vector of the fast path: 8 (512-bit) or 4 (256-bit)."""
        bits = self.vector_bits or (512 if HAS_AVX512F else 256)
        return 8 if bits == 512 and HAS_AVX512F else 4

    @classmethod
    def euclidean(cls, dim: int, weight: float = 1.0, sqrt: str = "fast") -> FrameCost:
        """Plain ``weight·‖x − y‖₂`` over all dims (dtaidistance's
        ``inner_dist='euclidean'``)."""
        return cls((CostSlice("joint", 0, dim),), w_pos=weight, sqrt=sqrt)  # type: ignore[arg-type]

    @classmethod
    def eef(cls, n_arms: int = 1, w_pos: float = 1.0, w_rot: float = 1.0,
            w_grip: float = 100.0, gripper_dims: int = 1, acos: str = "poly",
            sqrt: str = "fast") -> FrameCost:
        """Per arm: ``[x, y, z, qx, qy, qz, qw, g_1..g_k]``."""
        slices, off = [], 0
        for a in range(n_arms):
            slices.append(CostSlice("eef", off, 7, arm=str(a)))
            off += 7
            if gripper_dims:
                slices.append(CostSlice("gripper", off, gripper_dims, arm=str(a)))
                off += gripper_dims
        return cls(tuple(slices), w_pos=w_pos, w_rot=w_rot, w_grip=w_grip,
                   acos=acos, sqrt=sqrt)  # type: ignore[arg-type]

    def with_weights(self, w_pos: float, w_rot: float, w_grip: float) -> FrameCost:
        return FrameCost(self.slices, w_pos=w_pos, w_rot=w_rot, w_grip=w_grip, acos=self.acos,
                         sqrt=self.sqrt, vector_bits=self.vector_bits, l2_sqrt=self.l2_sqrt)



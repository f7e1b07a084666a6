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

The rotation term uses a polynomial arccos (Abramowitz & Stegun 4.4.46, |error| <= 2.2e-8
rad on [0, 1]) instead of libm, which does not vectorize; ``FrameCost(acos="libm")`` selects
libm's arccos (scalar, slower, always the ``"ieee"`` path).
"""

from __future__ import annotations

import hashlib
import importlib.util
import math
import os
import sys
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numba as nb
import numpy as np
from llvmlite import binding as llvm
from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic

LANES = 16  # pairs per SIMD block (8 float64 = one AVX-512 register, two AVX2 registers)

# term kinds of the compiled frame cost
T_L2 = 0  # weight * ||y - x||_2 over a span of dims
T_QUAT = 1  # weight * 2 * arccos(min(|<q_x, q_y>|, 1)), polynomial arccos
T_MEANABS = 2  # weight * mean |y - x| over a span of dims
T_QUAT_LIBM = 3  # as T_QUAT with libm arccos

# Abramowitz & Stegun 4.4.46: acos(a) = sqrt(1 - a) * P(a), 0 <= a <= 1, |err| <= 2e-8
ACOS_COEFFS = (
    1.5707963050, -0.2145988016, 0.0889789874, -0.0501743046,
    0.0308918810, -0.0170881256, 0.0066700901, -0.0012624911,
)
_A0, _A1, _A2, _A3, _A4, _A5, _A6, _A7 = ACOS_COEFFS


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
                         sqrt=self.sqrt)


# --------------------------------------------------------------------------- kernels


@intrinsic
def _sqrt(typingctx, x):
    """IEEE sqrt as the ``llvm.sqrt.f64`` intrinsic: exact like libm's, but vectorizable
    (numba's ``math.sqrt`` is a libm call the loop vectorizer refuses)."""
    if not isinstance(x, types.Float):
        return None

    def codegen(context, builder, signature, args):
        fn = builder.module.declare_intrinsic("llvm.sqrt", [ir.DoubleType()])
        return builder.call(fn, [builder.fpext(args[0], ir.DoubleType())
                                 if x.bitwidth < 64 else args[0]])

    return types.float64(x), codegen


_HAS_RSQRT14 = bool(llvm.get_host_cpu_features().get("avx512vl", False))
_TINY = 1e-300  # rsqrt seed argument floor: sqrt(0) stays exactly 0 (x * finite seed)


_WIDE = os.environ.get("FINEVLA_DTW_WIDE", "1") != "0" and bool(
    llvm.get_host_cpu_features().get("avx512f", False))

_VW = 8 if _WIDE else 4  # float64 lanes per vector in the IR-built fast-sqrt code


@intrinsic
def _wide_vectors(typingctx):
    """Marks the calling function ``"prefer-vector-width"="512"`` (and 512-bit vectors
    legal): LLVM's x86 tuning prefers 256 bits process-wide, but the attribute is read per
    function, so only these DTW kernels use zmm registers. A no-op without AVX-512F or with
    ``FINEVLA_DTW_WIDE=0``."""

    def codegen(context, builder, signature, args):
        if _WIDE:
            attrs = builder.function.attributes
            set.add(attrs, '"prefer-vector-width"="512"')
            set.add(attrs, '"min-legal-vector-width"="512"')
        return context.get_dummy_value()

    return types.none(), codegen


def _ieee_vsqrt(builder, x, vt):
    fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(vt, [vt]),
                                        f"llvm.sqrt.v{vt.count}f64")
    return builder.call(fn, [x])


def _rsqrt_newton(builder, x, vt):
    """The shared start of the fast square roots: the ``vrsqrt14pd`` seed ``r`` of
    ``max(x, tiny)``, ``s = x·r``, ``h = r/2`` and the Newton residual ``e = 0.5 − s·h``.
    Returns ``(fma, s, h, e)``."""
    n = vt.count
    fma = cgutils.get_or_insert_function(builder.module, ir.FunctionType(vt, [vt, vt, vt]),
                                         f"llvm.fma.v{n}f64")
    rsq = cgutils.get_or_insert_function(
        builder.module, ir.FunctionType(vt, [vt, vt, ir.IntType(8)]),
        f"llvm.x86.avx512.rsqrt14.pd.{64 * n}")

    def splat(v):
        return ir.Constant(vt, [ir.Constant(ir.DoubleType(), v)] * n)

    half, tiny = splat(0.5), splat(_TINY)
    xs = builder.select(builder.fcmp_ordered(">", x, tiny), x, tiny)
    r = builder.call(rsq, [xs, splat(0.0), ir.Constant(ir.IntType(8), 0xFF)])
    sq = builder.fmul(x, r)  # x = 0 -> 0
    h = builder.fmul(half, r)
    e = builder.call(fma, [builder.fneg(sq), h, half])  # 0.5 - s*h
    return fma, sq, h, e


def _vsqrt_ir(builder, x, vt):
    """IR of the fast sqrt of a ``<4 x double>`` ``x >= 0``: ``vrsqrt14pd`` seed (relative
    error < 2⁻¹⁴), one coupled Newton–Raphson (Goldschmidt) step for ``s ≈ √x`` and
    ``h ≈ 1/(2√x)``, then the residual correction ``s += (x − s²)·h`` (all FMA). Within 1 ulp
    of the IEEE sqrt (max relative error 2.2e-16 measured on 10⁵ values over 60 decades;
    0 stays exactly 0; an ``x`` below 1e-300 gives a value in [0, 1e-150]). Without
    AVX-512VL: the IEEE ``llvm.sqrt`` of the vector."""
    if not _HAS_RSQRT14:
        return _ieee_vsqrt(builder, x, vt)
    fma, sq, h, e = _rsqrt_newton(builder, x, vt)
    sq = builder.call(fma, [sq, e, sq])
    h = builder.call(fma, [h, e, h])
    d = builder.call(fma, [builder.fneg(sq), sq, x])  # x - s*s, exact
    return builder.call(fma, [d, h, sq])


def _lane_ptr(builder, data, off, k, vt):
    return builder.bitcast(builder.gep(data, [builder.add(off, ir.Constant(off.type, k))]),
                           vt.as_pointer())


@intrinsic
def _fsqrt_lanes(typingctx, arr, off):
    """In place ``arr[off:off+LANES] = fast_sqrt(arr[off:off+LANES])`` (see ``_vsqrt_ir``)."""
    if not (isinstance(arr, types.Array) and arr.dtype == types.float64
            and isinstance(off, types.Integer)):
        return None

    def codegen(context, builder, signature, args):
        ary = context.make_array(signature.args[0])(context, builder, value=args[0])
        vt = ir.VectorType(ir.DoubleType(), _VW)
        off_v = builder.zext(args[1], ir.IntType(64)) if args[1].type.width < 64 else args[1]
        for k in range(0, LANES, _VW):
            ptr = _lane_ptr(builder, ary.data, off_v, k, vt)
            builder.store(_vsqrt_ir(builder, builder.load(ptr, align=8), vt), ptr, align=8)
        return context.get_dummy_value()

    return types.none(arr, off), codegen


def _vsqrt_lo_ir(builder, x, vt):
    """Cheaper fast sqrt for the arccos radicand ``1 − a``: ``vrsqrt14pd`` seed and one
    Newton–Raphson step for ``√x`` only; relative error < 6e-9, i.e. < 1e-8 rad on the
    arccos (whose polynomial alone errs by up to 2.2e-8 rad)."""
    if not _HAS_RSQRT14:
        return _ieee_vsqrt(builder, x, vt)
    fma, sq, _h, e = _rsqrt_newton(builder, x, vt)
    return builder.call(fma, [sq, e, sq])


def _emit_cost(builder, terms, dX, dY, dB, xi_v, yo_v, off_v, xcache=None):
    """Vector IR of the frame costs of one column's ``LANES`` lanes:
    ``B[off + ln] = Σ_terms term(X[xi + d·W + ln], Y[yo + d·W + ln])`` (fast path: FMAs,
    the arccos weight folded into the polynomial, ``_vsqrt_ir`` for L2 norms,
    ``_vsqrt_lo_ir`` for the arccos radicand). Terms: T_L2, T_MEANABS, T_QUAT (no libm)."""
    vt = ir.VectorType(ir.DoubleType(), _VW)
    mod = builder.module
    fma = cgutils.get_or_insert_function(mod, ir.FunctionType(vt, [vt, vt, vt]),
                                         f"llvm.fma.v{_VW}f64")
    fabs = cgutils.get_or_insert_function(mod, ir.FunctionType(vt, [vt]),
                                          f"llvm.fabs.v{_VW}f64")

    def splat(v):
        return ir.Constant(vt, [ir.Constant(ir.DoubleType(), float(v))] * _VW)

    def ld(data, base, d, k):
        if data is dX and xcache is not None and (d, k) in xcache:
            return xcache[d, k]  # the row's x frame, loaded once before the column loop
        return builder.load(_lane_ptr(builder, data, base, d * LANES + k, vt), align=8)

    def add(c, a, b=None):
        if b is None:
            return a if c is None else builder.fadd(c, a)
        return builder.fmul(a, b) if c is None else builder.call(fma, [a, b, c])

    one = splat(1.0)
    policy = _L2SQ
    if policy == "auto":
        policy = "ieee" if any(t[0] == T_QUAT for t in terms) else "alt"
    for k in range(0, LANES, _VW):
        c = None
        n_l2 = 0
        for kind, st, wd, wt in terms:
            if kind == T_L2:
                acc = None
                for d in range(st, st + wd):
                    e = builder.fsub(ld(dY, yo_v, d, k), ld(dX, xi_v, d, k))
                    acc = builder.fmul(e, e) if acc is None else builder.call(fma, [e, e, acc])
                r = _l2_sqrt(builder, acc, vt, k // _VW, n_l2, policy)
                n_l2 += 1
                c = add(c, r) if wt == 1.0 else add(c, splat(wt), r)
            elif kind == T_MEANABS:
                acc = None
                for d in range(st, st + wd):
                    e = builder.call(fabs, [builder.fsub(ld(dY, yo_v, d, k), ld(dX, xi_v, d, k))])
                    acc = e if acc is None else builder.fadd(acc, e)
                c = add(c, acc, splat(wt / wd))
            elif kind == T_QUAT:
                q = None
                for d in range(st, st + 4):
                    xa, ya = ld(dX, xi_v, d, k), ld(dY, yo_v, d, k)
                    q = builder.fmul(xa, ya) if q is None else builder.call(fma, [xa, ya, q])
                a = builder.call(fabs, [q])
                a = builder.select(builder.fcmp_ordered("<", a, one), a, one)
                w2 = 2.0 * wt
                pv = splat(_A7 * w2)
                for coef in (_A6, _A5, _A4, _A3, _A2, _A1, _A0):
                    pv = builder.call(fma, [pv, a, splat(coef * w2)])
                c = add(c, pv, _vsqrt_lo_ir(builder, builder.fsub(one, a), vt))
            else:
                raise ValueError(f"fast DTW cost: unsupported term kind {kind}")
        builder.store(c, _lane_ptr(builder, dB, off_v, k, vt), align=8)


_L2SQ = os.environ.get("FINEVLA_DTW_L2SQ", "auto")  # auto | alt | ieee | newton


def _l2_sqrt(builder, x, vt, chunk, nth, policy):
    """Square root of an L2 radicand: the divider's ``vsqrtpd`` (IEEE, one uop, but ~16
    cycles per 512-bit vector) or ``_vsqrt_ir`` (Newton, ~11 uops on the two 512-bit FMA
    ports). ``alt`` gives every other vector to each unit; measured best: ``ieee`` when the
    layout has arccos terms (their Newton square root already loads the FMA ports), else
    ``alt`` (``auto`` picks so)."""
    use_ieee = (policy == "ieee" or (policy == "alt" and (chunk + nth) % 2 == 0)
                or not _HAS_RSQRT14)
    if use_ieee:
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(vt, [vt]),
                                            f"llvm.sqrt.v{vt.count}f64")
        return builder.call(fn, [x])
    return _vsqrt_ir(builder, x, vt)


def _u64(builder, v):
    return builder.zext(v, ir.IntType(64)) if v.type.width < 64 else v


def make_cost_vec(terms: tuple[tuple[int, int, int, float], ...]):
    """An intrinsic ``cost_vec(X, Y, B, xi, yo, off)``: ``_emit_cost`` for one column."""

    @intrinsic
    def cost_vec(typingctx, X, Y, B, xi, yo, off):
        def codegen(context, builder, signature, args):
            dX, dY, dB = (context.make_array(signature.args[k])(context, builder,
                                                                value=args[k]).data
                          for k in range(3))
            _emit_cost(builder, terms, dX, dY, dB, *(_u64(builder, a) for a in args[3:6]))
            return context.get_dummy_value()

        return types.none(X, Y, B, xi, yo, off), codegen

    return cost_vec


def make_row_ir(terms: tuple[tuple[int, int, int, float], ...]):
    """An intrinsic ``row_ir(X, Y, B, xi, m, dim, pd, pl, cd, cl, cc, cn)``: one row of the
    recursion (costs in field ``cc``) fused with the cost row of the next row (into ``cn``,
    ``_emit_cost``), written as an IR loop over the columns whose left neighbour ``D(i, j−1)``,
    ``L(i, j−1)`` stays in vector registers (a numba lane loop reloads it from the store of
    the previous column: a store-forwarding round trip on the loop-carried chain)."""

    @intrinsic
    def row_ir(typingctx, X, Y, B, E, xi, eo, j0, j1, dim, pd, pl, cd, cl, cc, cn):
        def codegen(context, builder, signature, args):
            dX, dY, dB, dE = (context.make_array(signature.args[k])(context, builder,
                                                                    value=args[k]).data
                              for k in range(4))
            xi_v, eo_v, j0_v, j1_v, dim_v, pd_v, pl_v, cd_v, cl_v, cc_v, cn_v = (
                _u64(builder, a) for a in args[4:15])
            i64 = ir.IntType(64)
            vt = ir.VectorType(ir.DoubleType(), _VW)

            def splat(v):
                return ir.Constant(vt, [ir.Constant(ir.DoubleType(), float(v))] * _VW)

            def ptr(base, k):
                return _lane_ptr(builder, dB, base, k, vt)

            ur = ir.Constant(i64, _NF * LANES)
            w = ir.Constant(i64, LANES)
            rec0 = builder.mul(j0_v, ur)  # record j0 holds column j0 - 1
            nk = LANES // _VW
            left = []
            for k in range(nk):  # column j0 - 1 of this row, from the tile edge E
                pD = _lane_ptr(builder, dE, eo_v, k * _VW, vt)
                pL = _lane_ptr(builder, dE, eo_v, LANES + k * _VW, vt)
                vD, vL = builder.load(pD, align=8), builder.load(pL, align=8)
                builder.store(vD, ptr(builder.add(rec0, cd_v), k * _VW), align=8)
                builder.store(vL, ptr(builder.add(rec0, cl_v), k * _VW), align=8)
                sD = cgutils.alloca_once(builder, vt)
                sL = cgutils.alloca_once(builder, vt)
                builder.store(vD, sD)
                builder.store(vL, sL)
                left.append((sD, sL, pD, pL))
            xcache = {}
            for kind, st, wd, _wt in terms:  # x_{i+1} is the same for every column
                for d in range(st, st + wd):
                    for k in range(0, LANES, _VW):
                        xcache[d, k] = builder.load(
                            _lane_ptr(builder, dX, xi_v, d * LANES + k, vt), align=8)
            with cgutils.for_range(builder, builder.sub(j1_v, j0_v)) as loop:
                jc = builder.add(loop.index, j0_v)
                a = builder.mul(jc, ur)
                b = builder.add(a, ur)
                yo = builder.mul(builder.mul(jc, dim_v), w)
                # next row's cost of column j-1 first: independent work for the core to
                # overlap with this column's compare/select/add chain
                _emit_cost(builder, terms, dX, dY, dB, xi_v, yo, builder.add(a, cn_v), xcache)
                for k in range(nk):
                    o = k * _VW
                    sD, sL = left[k][:2]
                    lf, llf = builder.load(sD), builder.load(sL)
                    dg = builder.load(ptr(builder.add(a, pd_v), o), align=8)
                    up = builder.load(ptr(builder.add(b, pd_v), o), align=8)
                    ldg = builder.load(ptr(builder.add(a, pl_v), o), align=8)
                    lup = builder.load(ptr(builder.add(b, pl_v), o), align=8)
                    cst = builder.load(ptr(builder.add(a, cc_v), o), align=8)
                    tdu = builder.fcmp_ordered("<=", dg, up)
                    t = builder.select(tdu, dg, up)
                    lt = builder.select(tdu, ldg, lup)
                    ttl = builder.fcmp_ordered("<=", t, lf)
                    dn = builder.fadd(cst, builder.select(ttl, t, lf))
                    ln_ = builder.fadd(builder.select(ttl, lt, llf), splat(1.0))
                    builder.store(dn, ptr(builder.add(b, cd_v), o), align=8)
                    builder.store(ln_, ptr(builder.add(b, cl_v), o), align=8)
                    builder.store(dn, sD)
                    builder.store(ln_, sL)
            for sD, sL, pD, pL in left:  # column j1 - 1: the next tile's edge
                builder.store(builder.load(sD), pD, align=8)
                builder.store(builder.load(sL), pL, align=8)
            return context.get_dummy_value()

        return types.none(X, Y, B, E, xi, eo, j0, j1, dim, pd, pl, cd, cl, cc, cn), codegen

    return row_ir


@nb.njit(cache=True, nogil=True, inline="always")
def acos_poly(a: float) -> float:
    """arccos(a) for 0 <= a <= 1, |error| <= 2e-8 rad (A&S 4.4.46)."""
    p = _A7
    p = p * a + _A6
    p = p * a + _A5
    p = p * a + _A4
    p = p * a + _A3
    p = p * a + _A2
    p = p * a + _A1
    p = p * a + _A0
    return _sqrt(1.0 - a) * p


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


# ------------------------------------------------------------- generated per-layout kernels
#
# The cost row is fused per frame layout: one lane loop evaluates every term of the frame
# cost with its accumulators in registers and stores the cost once. The loop body depends on
# the layout (which dims are L2, quaternion or mean-abs, with which weights), so its source
# is generated from ``FrameCost.terms`` into a small module under the kernel cache dir
# (``$FINEVLA_CACHE_DIR/dtw_kernels``, default ``~/.cache/finevla``) and imported, which keeps
# numba's on-disk cache working. Sums run in dim order, starting from 0.0, exactly as the
# float64 reference does.

_KERNEL_TEMPLATE = """\
# generated by finevla_pipeline.dedupe.dtw for terms {terms!r}; do not edit
# dtw.py {dtw_hash} {variant}
import math

import numba as nb
import numpy as np

from finevla_pipeline.dedupe.dtw import (
    LANES, _FC0, _FC1, _FD0, _FD1, _FL0, _FL1, _NF, _U0, _U1, _UR, _UW,
    _load_block, _zeros64, _sqrt, _wide_vectors, acos_poly, make_cost_vec, make_row_ir)

_cost_vec = make_cost_vec({terms!r}) if {fast!r} else None
_row_ir = make_row_ir({terms!r}) if {fast!r} else None


{defs}"""


def _cost_body_exact(terms: list[tuple[int, int, int, float]]) -> str:
    """Source of the fused lane-loop body: ``c`` = Σ_terms weight · term(x_i, y_j).

    Bit-identical to the reference's ``0.0 + …`` sums without the ``0.0 +``: every first
    summand is ``+0.0`` or positive (squares, absolute values, non-negative weights), or its
    zero sign is removed by ``abs`` (the quaternion dot). ``w·(2·a)`` is written ``(2w)·a``,
    exact because doubling is exact."""
    ind = " " * 12
    lines: list[str] = []

    def ref(arr: str, d: int) -> str:
        base = "xi" if arr == "X" else "yo"
        return f"{arr}[{base} + np.uint64({d}) * w + ln]"

    for t, (kind, st, wd, wt) in enumerate(terms):
        if kind in (T_L2, T_MEANABS):
            for k, d in enumerate(range(st, st + wd)):
                e = f"{ref('Y', d)} - {ref('X', d)}"
                acc = "" if k == 0 else f"s{t} + "
                if kind == T_L2:
                    lines.append(f"e = {e}")
                    lines.append(f"s{t} = {acc}e * e")
                else:
                    lines.append(f"s{t} = {acc}abs({e})")
            val = (f"{float(wt)!r} * _sqrt(s{t})" if kind == T_L2
                   else f"{float(wt)!r} * (s{t} * {1.0 / wd!r})")
        else:
            for k, d in enumerate(range(st, st + 4)):
                acc = "" if k == 0 else f"q{t} + "
                lines.append(f"q{t} = {acc}{ref('X', d)} * {ref('Y', d)}")
            fn = "acos_poly" if kind == T_QUAT else "math.acos"
            val = f"{2.0 * float(wt)!r} * {fn}(min(abs(q{t}), 1.0))"
        lines.append(f"c = {val}" if t == 0 else f"c = c + {val}")
    return "\n".join(ind + ln for ln in lines)


_RUN_EXACT = """\
@nb.njit(cache=True, nogil=True)
def run_blocks(F, offs, lens, pa, pb, b0, b1, outD, outL):
    maxlen = 1
    for s in range(lens.shape[0]):
        maxlen = max(maxlen, lens[s])
    dim = F.shape[1]
    udim = np.uint64(dim)
    X = _zeros64((maxlen + 1) * dim * LANES)  # one zero row past the end: row n's cost
    Y = _zeros64(maxlen * dim * LANES)
    B = _zeros64((maxlen + 1) * _NF * LANES)
    ia = np.empty(LANES, np.int64)
    ib = np.empty(LANES, np.int64)
    na = np.empty(LANES, np.int64)
    nbv = np.empty(LANES, np.int64)
    npairs = pa.shape[0]
    for blk in range(b0, b1):
        n, m = _load_block(F, offs, lens, pa, pb, blk, ia, ib, na, nbv, X, Y, dim)
        for j in range(m + 1):  # row -1: D(-1,-1) = 0, D(-1, j) = inf
            for ln in range(LANES):
                B[j * _NF * LANES + ln] = np.inf
                B[j * _NF * LANES + LANES + ln] = 0.0
        for ln in range(LANES):
            B[ln] = 0.0
        um = np.uint64(m)
        cost_row(X, Y, B, _U0, um, udim, _FC0)
        for i in range(n):
            xn = np.uint64(i + 1) * udim * _UW
            if i % 2 == 0:
                row(X, Y, B, xn, um, udim, _FD0, _FL0, _FD1, _FL1, _FC0, _FC1)
                fd, fl = _FD1, _FL1
            else:
                row(X, Y, B, xn, um, udim, _FD1, _FL1, _FD0, _FL0, _FC1, _FC0)
                fd, fl = _FD0, _FL0
            for ln in range(LANES):
                if i == na[ln] - 1:
                    p = blk * LANES + ln
                    if p < npairs:
                        r = np.uint64(nbv[ln]) * _UR
                        outD[p] = B[r + fd + np.uint64(ln)]
                        outL[p] = B[r + fl + np.uint64(ln)]
"""

_ROW_EXACT = """\
@nb.njit(cache=True, nogil=True)
def cost_row(X, Y, B, xi, m, dim, cn):
    _wide_vectors()
    w = _UW
    for j in range(_U0, m):
        r = j * _UR
        yo = j * dim * _UW
{cost}


@nb.njit(cache=True, nogil=True)
def row(X, Y, B, xi, m, dim, pd, pl, cd, cl, cc, cn):
    _wide_vectors()
    # recursion of row i (costs in field cc) with the cost row of row i+1 (into field cn)
    # in the same column loop: two independent lane loops, so the out-of-order core runs
    # the square roots of the one under the compare/select chain of the other
    w = _UW
    for ln in range(_UW):
        B[cd + ln] = np.inf
        B[cl + ln] = 0.0
    for j in range(_U1, m + _U1):
        a = (j - _U1) * _UR
        b = j * _UR
        r = a
        yo = (j - _U1) * dim * _UW
{cost}
        for ln in range(_UW):
            dg = B[a + pd + ln]
            up = B[b + pd + ln]
            lf = B[a + cd + ln]
            ldg = B[a + pl + ln]
            lup = B[b + pl + ln]
            llf = B[a + cl + ln]
            cst = B[a + cc + ln]
            tdu = dg <= up
            t = dg if tdu else up
            lt = ldg if tdu else lup
            ttl = t <= lf
            B[b + cd + ln] = cst + (t if ttl else lf)
            B[b + cl + ln] = (lt if ttl else llf) + 1.0


"""

_FAST_DEFS = """\
@nb.njit(cache=True, nogil=True)
def cost_tile(X, Y, B, j0, j1, dim, cn):
    _wide_vectors()
    for j in range(j0, j1):
        _cost_vec(X, Y, B, _U0, j * dim * _UW, j * _UR + cn)


@nb.njit(cache=True, nogil=True)
def row(X, Y, B, E, xi, eo, j0, j1, dim, pd, pl, cd, cl, cc, cn):
    # recursion of row i over the tile's columns fused with the cost of row i+1 there, one
    # vector-IR column loop; the tile's left edge column comes from and goes back to E
    _wide_vectors()
    _row_ir(X, Y, B, E, xi, eo, j0, j1, dim, pd, pl, cd, cl, cc, cn)


@nb.njit(cache=True, nogil=True)
def run_blocks(F, offs, lens, pa, pb, b0, b1, outD, outL):
    # column tiles of TILE columns, every row per tile: the tile's B records and Y frames
    # stay in L1 (a full row of both is ~350 KB for 16 lanes x 8 dims: L2-bandwidth bound)
    maxlen = 1
    for s in range(lens.shape[0]):
        maxlen = max(maxlen, lens[s])
    dim = F.shape[1]
    udim = np.uint64(dim)
    X = _zeros64((maxlen + 1) * dim * LANES)  # one zero row past the end: row n's cost
    Y = _zeros64(maxlen * dim * LANES)
    B = _zeros64((maxlen + 1) * _NF * LANES)
    E = _zeros64(maxlen * 2 * LANES)  # per row: D and L of the column left of the tile
    ia = np.empty(LANES, np.int64)
    ib = np.empty(LANES, np.int64)
    na = np.empty(LANES, np.int64)
    nbv = np.empty(LANES, np.int64)
    npairs = pa.shape[0]
    tile = {tile}
    for blk in range(b0, b1):
        n, m = _load_block(F, offs, lens, pa, pb, blk, ia, ib, na, nbv, X, Y, dim)
        for i in range(n):  # column -1: D = inf, L = 0
            for ln in range(LANES):
                E[2 * i * LANES + ln] = np.inf
                E[(2 * i + 1) * LANES + ln] = 0.0
        for j0 in range(0, m, tile):
            j1 = min(m, j0 + tile)
            for j in range(j0, j1 + 1):  # row -1: D(-1, j) = inf, D(-1, -1) = 0
                for ln in range(LANES):
                    B[j * _NF * LANES + ln] = np.inf if j > 0 else 0.0
                    B[j * _NF * LANES + LANES + ln] = 0.0
            uj0 = np.uint64(j0)
            uj1 = np.uint64(j1)
            cost_tile(X, Y, B, uj0, uj1, udim, _FC0)
            for i in range(n):
                xn = np.uint64(i + 1) * udim * _UW
                eo = np.uint64(2 * i * LANES)
                if i % 2 == 0:
                    row(X, Y, B, E, xn, eo, uj0, uj1, udim, _FD0, _FL0, _FD1, _FL1, _FC0, _FC1)
                    fd, fl = _FD1, _FL1
                else:
                    row(X, Y, B, E, xn, eo, uj0, uj1, udim, _FD1, _FL1, _FD0, _FL0, _FC1, _FC0)
                    fd, fl = _FD0, _FL0
                for ln in range(LANES):
                    if i == na[ln] - 1 and j0 < nbv[ln] <= j1:
                        p = blk * LANES + ln
                        if p < npairs:
                            r = np.uint64(nbv[ln]) * _UR
                            outD[p] = B[r + fd + np.uint64(ln)]
                            outL[p] = B[r + fl + np.uint64(ln)]
"""


def _tile(dim: int) -> int:
    """Columns per tile of the fast path: the tile's B records (768 B each) and Y frames
    (128·dim B each) in ~32 KB of L1."""
    return int(min(64, max(8, 32768 // (_NF * LANES * 8 + LANES * 8 * dim))))


def _cost_block(terms: list[tuple[int, int, int, float]]) -> str:
    """Source of the bit-exact cost block inside a column loop: stores ``B[r + cn + ln] = c``
    (the fast path's cost is the vector IR of ``make_cost_vec``/``make_row_ir``)."""
    ind = " " * 8
    return (f"{ind}for ln in range(_UW):\n{_cost_body_exact(terms)}\n"
            f"{ind}    B[r + cn + ln] = c")


def _cache_dir() -> Path:
    root = os.environ.get("FINEVLA_CACHE_DIR") or "~/.cache/finevla"
    return Path(root).expanduser() / "dtw_kernels"


_KERNELS: dict[tuple, object] = {}
_DTW_HASH = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:16]


def _kernel(cost: FrameCost):
    """The compiled ``run_blocks`` for this cost layout (generated and imported once)."""
    kinds, starts, widths, weights = cost.terms
    terms = [(int(k), int(s), int(w), float(wt))
             for k, s, w, wt in zip(kinds, starts, widths, weights, strict=True)]
    # the fast path needs the vector-IR cost (no libm arccos there): else the exact body
    mode = "fast" if cost.sqrt == "fast" and T_QUAT_LIBM not in kinds else "ieee"
    key = (tuple(terms), mode)
    if key not in _KERNELS:
        src = _KERNEL_TEMPLATE.format(terms=terms,
                                      dtw_hash=_DTW_HASH, fast=mode == "fast",
                                      variant=f"wide={_WIDE} rsqrt14={_HAS_RSQRT14} "
                                              f"l2sqrt={_L2SQ}",
                                      defs=_FAST_DEFS.format(tile=_tile(cost.dim))
                                      if mode == "fast" else
                                      _ROW_EXACT.format(cost=_cost_block(terms))
                                      + _RUN_EXACT)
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
        _KERNELS[key] = mod.run_blocks
    return _KERNELS[key]


# --------------------------------------------------------------------------- driver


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
                   what: str = "seqs") -> tuple[np.ndarray, np.ndarray]:
    """Raw DTW distance and path length of the pairs ``(seqs[pa[k]], seqs[pb[k]])``."""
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
    run_blocks = _kernel(cost)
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

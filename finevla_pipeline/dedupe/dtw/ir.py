"""LLVM IR emitters of the fast DTW path: vector square roots, the fused frame cost of one
column (``_emit_cost``) and the row-recursion column loop (``make_row_ir``), as numba
intrinsics. Vector width and the L2 square-root policy come from the ``FrameCost``."""

from __future__ import annotations

import math

from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic

from finevla_pipeline.dedupe.dtw.cost import (
    ACOS_COEFFS,
    HALF_CHORD_COEFFS,
    HAS_AVX512F,
    HAS_RSQRT14,
    LANES,
    T_L2,
    T_MEANABS,
    T_QUAT,
)
from finevla_pipeline.dedupe.dtw.lanes import _NF

_TINY = 1e-300  # rsqrt seed argument floor: sqrt(0) stays exactly 0 (x * finite seed)


_VW = 8 if HAS_AVX512F else 4  # default float64 lanes per vector (tests, _fsqrt_lanes)


def _mark_wide(builder) -> None:
    attrs = builder.function.attributes
    set.add(attrs, '"prefer-vector-width"="512"')
    set.add(attrs, '"min-legal-vector-width"="512"')


@intrinsic
def wide_vectors_512(typingctx):
    """Marks the calling function ``"prefer-vector-width"="512"`` (and 512-bit vectors
    legal): LLVM's x86 tuning prefers 256 bits process-wide, but the attribute is read per
    function, so only these DTW kernels use zmm registers (``FrameCost.vector_lanes == 8``)."""

    def codegen(context, builder, signature, args):
        _mark_wide(builder)
        return context.get_dummy_value()

    return types.none(), codegen


@intrinsic
def wide_vectors_off(typingctx):
    """The 256-bit twin of ``wide_vectors_512``: leaves LLVM's default vector width."""

    def codegen(context, builder, signature, args):
        return context.get_dummy_value()

    return types.none(), codegen


def _ieee_vsqrt(builder, x, vt):
    fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(vt, [vt]),
                                        f"llvm.sqrt.v{vt.count}f64")
    return builder.call(fn, [x])


def _rsqrt_newton(builder, x, vt, xs=None):
    """The shared start of the fast square roots: the ``vrsqrt14pd`` seed ``r`` of
    ``xs = max(x, tiny)`` (or of the caller's ``xs``, any positive value equal to ``x``
    where ``x > 0``), ``s = x·r``, ``h = r/2`` and the Newton residual ``e = 0.5 − s·h``.
    Returns ``(fma, s, h, e)``."""
    n = vt.count
    fma = cgutils.get_or_insert_function(builder.module, ir.FunctionType(vt, [vt, vt, vt]),
                                         f"llvm.fma.v{n}f64")
    rsq = cgutils.get_or_insert_function(
        builder.module, ir.FunctionType(vt, [vt, vt, ir.IntType(8)]),
        f"llvm.x86.avx512.rsqrt14.pd.{64 * n}")

    def splat(v):
        return ir.Constant(vt, [ir.Constant(ir.DoubleType(), v)] * n)

    half = splat(0.5)
    xs = _floor_tiny(builder, x, vt) if xs is None else xs
    r = builder.call(rsq, [xs, splat(0.0), ir.Constant(ir.IntType(8), 0xFF)])
    sq = builder.fmul(x, r)  # x = 0 -> 0
    h = builder.fmul(half, r)
    e = builder.call(fma, [builder.fneg(sq), h, half])  # 0.5 - s*h
    return fma, sq, h, e


def _rsqrt14(builder, x, vt):
    """The ``vrsqrt14pd`` estimate of ``1/√x`` (relative error < 2⁻¹⁴); without AVX-512VL
    ``1/sqrt(x)`` with the IEEE square root."""
    n = vt.count
    if not HAS_RSQRT14:
        one = ir.Constant(vt, [ir.Constant(ir.DoubleType(), 1.0)] * n)
        return builder.fdiv(one, _ieee_vsqrt(builder, x, vt))
    rsq = cgutils.get_or_insert_function(
        builder.module, ir.FunctionType(vt, [vt, vt, ir.IntType(8)]),
        f"llvm.x86.avx512.rsqrt14.pd.{64 * n}")
    zero = ir.Constant(vt, [ir.Constant(ir.DoubleType(), 0.0)] * n)
    return builder.call(rsq, [x, zero, ir.Constant(ir.IntType(8), 0xFF)])


def _floor_tiny(builder, x, vt):
    tiny = ir.Constant(vt, [ir.Constant(ir.DoubleType(), _TINY)] * vt.count)
    return builder.select(builder.fcmp_ordered(">", x, tiny), x, tiny)


def _vsqrt_ir(builder, x, vt):
    """IR of the fast sqrt of a ``<4 x double>`` ``x >= 0``: ``vrsqrt14pd`` seed (relative
    error < 2⁻¹⁴), one coupled Newton–Raphson (Goldschmidt) step for ``s ≈ √x`` and
    ``h ≈ 1/(2√x)``, then the residual correction ``s += (x − s²)·h`` (all FMA). Within 1 ulp
    of the IEEE sqrt (max relative error 2.2e-16 measured on 10⁵ values over 60 decades;
    0 stays exactly 0; an ``x`` below 1e-300 gives a value in [0, 1e-150]). Without
    AVX-512VL: the IEEE ``llvm.sqrt`` of the vector."""
    if not HAS_RSQRT14:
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


def _vsqrt_lo_ir(builder, x, vt, xs=None):
    """Cheaper fast sqrt for the arccos radicand ``1 − a``: ``vrsqrt14pd`` seed and one
    Newton–Raphson step for ``√x`` only; relative error < 6e-9, i.e. < 1e-8 rad on the
    arccos (whose polynomial alone errs by up to 2.2e-8 rad)."""
    if not HAS_RSQRT14:
        return _ieee_vsqrt(builder, x, vt)
    fma, sq, _h, e = _rsqrt_newton(builder, x, vt, xs)
    return builder.call(fma, [sq, e, sq])


def norm_slot0(terms) -> int:
    """Frame slot of the first quaternion norm ``‖q‖²`` (the gather stores one per T_QUAT
    term right after the frame's dims, then one fallback threshold per T_QUAT term;
    ``lanes._norms``)."""
    return max(st + wd for _k, st, wd, _w in terms)


def _emit_cost(builder, terms, dX, dY, dB, xi_v, yo_v, off_v, xcache=None, *, vw=_VW,
               policy="auto", rotation="dot", mins=None):
    """Vector IR of the frame costs of one column's ``LANES`` lanes:
    ``B[off + ln] = Σ_terms term(X[xi + d·W + ln], Y[yo + d·W + ln])`` (fast path: FMAs,
    the arccos weight folded into the polynomial, ``_vsqrt_ir`` for L2 norms,
    ``_vsqrt_lo_ir`` for the arccos radicand). Terms: T_L2, T_MEANABS, T_QUAT (no libm);
    ``rotation`` picks the T_QUAT form (``_QuatOps``). With ``mins`` (the row loop's
    ``{(k, q): alloca}``) the ``"dot"`` form is not checked per cell: each vector's ``m`` is
    min-accumulated there for the caller's one test after the loop (``_QuatOps``)."""
    vt = ir.VectorType(ir.DoubleType(), vw)
    mod = builder.module
    fma = cgutils.get_or_insert_function(mod, ir.FunctionType(vt, [vt, vt, vt]),
                                         f"llvm.fma.v{vw}f64")
    fabs = cgutils.get_or_insert_function(mod, ir.FunctionType(vt, [vt]),
                                          f"llvm.fabs.v{vw}f64")

    def splat(v):
        return ir.Constant(vt, [ir.Constant(ir.DoubleType(), float(v))] * vw)

    def ld(data, base, d, k):
        if data is dX and xcache is not None and (d, k) in xcache:
            return xcache[d, k]  # the row's x frame, loaded once before the column loop
        return builder.load(_lane_ptr(builder, data, base, d * LANES + k, vt), align=8)

    def add(c, a, b=None):
        if b is None:
            return a if c is None else builder.fadd(c, a)
        return builder.fmul(a, b) if c is None else builder.call(fma, [a, b, c])

    if policy == "auto":
        policy = "ieee" if any(t[0] == T_QUAT for t in terms) else "alt"
    norm_slot = norm_slot0(terms)
    n_quats = sum(1 for t in terms if t[0] == T_QUAT)
    for k in range(0, LANES, vw):
        c = None
        n_l2 = n_quat = 0
        for kind, st, wd, wt in terms:
            if kind == T_L2:
                acc = None
                for d in range(st, st + wd):
                    e = builder.fsub(ld(dY, yo_v, d, k), ld(dX, xi_v, d, k))
                    acc = builder.fmul(e, e) if acc is None else builder.call(fma, [e, e, acc])
                r = _l2_sqrt(builder, acc, vt, k // vw, n_l2, policy)
                n_l2 += 1
                c = add(c, r) if wt == 1.0 else add(c, splat(wt), r)
            elif kind == T_MEANABS:
                acc = None
                for d in range(st, st + wd):
                    e = builder.call(fabs, [builder.fsub(ld(dY, yo_v, d, k), ld(dX, xi_v, d, k))])
                    acc = e if acc is None else builder.fadd(acc, e)
                c = add(c, acc, splat(wt / wd))
            elif kind == T_QUAT:
                qv = _QuatOps(builder, vt, fma, fabs, lambda d, k=k: ld(dX, xi_v, d, k),
                              lambda d, k=k: ld(dY, yo_v, d, k))
                slots = (norm_slot + n_quat, norm_slot + n_quats + n_quat)
                acc = None if mins is None else mins.get((k, n_quat))
                c = add(c, *qv.term(st, wt, rotation, *slots, acc))
                n_quat += 1
            else:
                raise ValueError(f"fast DTW cost: unsupported term kind {kind}")
        builder.store(c, _lane_ptr(builder, dB, off_v, k, vt), align=8)


ROTATIONS = ("dot", "chord", "legacy")


class _QuatOps:
    """IR of the rotation term ``w·2·arccos(1 − r)``, ``m = 2r``, of one vector of lanes.

    ``rotation`` (the A/B of issue 14; the kernels use ``"dot"``):

    - ``"dot"``: ``m = ‖x‖² + ‖y‖² − 2|x·y|`` with the norms precomputed once per frame by
      the gather (``lanes._norms``, bit-equal to this dot product of a quaternion with
      itself): 4 FMAs for the dot instead of 16 for two chords. Algebraically the chord form
      ``min(‖y − x‖², ‖y + x‖²)``, unit or not; identical or negated quaternions give
      ``m = 2n − 2n = 0`` exactly. The subtraction cancels: ``m`` is off by up to ~9 ulp of
      ``s = ‖x‖² + ‖y‖²``, which moves the angle by ``w·9u·s/√m``; so where any lane has
      ``m <= DOT_REL_TOL·s`` (rotations under ~2.8e-6 rad, and every duplicate) that cell
      needs the exact chord (angle error then < 1.5e-9 rad above the threshold, none
      below). The threshold is per row and lane (``lanes._norms``: the bound with the
      lane's largest ‖y‖², never below ``DOT_REL_TOL·s``). Single columns (``cost_vec``)
      test each vector and branch to the chord; the row loop (``acc`` given) does not test
      cells: it keeps the row's smallest ``m`` (one ``vminpd`` per vector) and
      ``_any_small`` tells the caller, after the loop, to compute that row's costs again
      with ``cost_vec`` (``templates``; the next rows then run in the chord form until a
      row has no near-zero cell). The angle is ``√m·Q(m)`` (``cost.HALF_CHORD_COEFFS``)
      with ``√m`` as ``t·(3 − t·r)/2``, ``t = m·r``, the 1/2 in the polynomial; only the
      checked fallback floors the rsqrt seed's argument (``m = 0`` gives ``t = 0``).
    - ``"chord"``: ``min(‖y − x‖², ‖y + x‖²)`` for every cell (the first issue-14 form).
    - ``"legacy"``: the pre-issue-14 ``2 − 2·min(|x·y|, 1)``, not exactly 0 for identical
      quaternions: only a speed baseline for ``benchmarks/bench_dtw.py --ab``.
    """

    def __init__(self, builder, vt, fma, fabs, ldx, ldy):
        self.b, self.vt, self.fma, self.fabs, self.ldx, self.ldy = builder, vt, fma, fabs, ldx, ldy

    def splat(self, v):
        return ir.Constant(self.vt, [ir.Constant(ir.DoubleType(), float(v))] * self.vt.count)

    def dot(self, st):
        q = None
        for d in range(st, st + 4):
            xa, ya = self.ldx(d), self.ldy(d)
            q = self.b.fmul(xa, ya) if q is None else self.b.call(self.fma, [xa, ya, q])
        return q

    def chord(self, st):
        """``min(‖y − x‖², ‖y + x‖²)``: sums of squares, exactly 0 for ``y = ±x``."""
        b, dm, dp = self.b, None, None
        for d in range(st, st + 4):
            xa, ya = self.ldx(d), self.ldy(d)
            em, ep = b.fsub(ya, xa), b.fadd(ya, xa)
            dm = b.fmul(em, em) if dm is None else b.call(self.fma, [em, em, dm])
            dp = b.fmul(ep, ep) if dp is None else b.call(self.fma, [ep, ep, dp])
        return b.select(b.fcmp_ordered("<", dm, dp), dm, dp)

    def term(self, st, wt, rotation, slot, tslot, acc=None):
        """``(P, √·)`` whose product is the term (the caller adds it to the cost)."""
        b = self.b
        if rotation == "legacy":  # the pre-issue-14 instruction sequence, unchanged
            one = self.splat(1.0)
            a = b.call(self.fabs, [self.dot(st)])
            a = b.select(b.fcmp_ordered("<", a, one), a, one)
            return self.poly(a, ACOS_COEFFS, 2.0 * wt), _vsqrt_lo_ir(b, b.fsub(one, a), self.vt)
        if rotation == "chord":
            m = self.chord(st)
            if acc is not None:  # the near-zero row form of the dot kernels: tracks m too
                self.track(m, acc)
            return self.angle(m, wt)
        if acc is None:
            m, seed = self.dot_m(st, slot, tslot)
        else:  # unchecked: the row loop tests the accumulated minimum once, after the loop
            m = seed = self.dot_raw(st, slot)
            self.track(m, acc)
        # √m·P(m) as (P/2)·t·(3 − t·r), t = m·r, r ≈ 1/√m: one Newton step, the 1/2 folded
        # into the polynomial (3 operations after the seed; m = 0 gives t = 0, exactly 0)
        fma = self.fma
        r = _rsqrt14(b, seed, self.vt)
        t = b.fmul(m, r)
        e = b.call(fma, [b.fneg(t), r, self.splat(3.0)])
        return (self.poly(m, HALF_CHORD_COEFFS, wt * math.sqrt(0.5)), b.fmul(t, e))

    def track(self, m, acc):
        """``acc = min(acc, m)``, lane-wise (one ``vminpd``)."""
        b = self.b
        b.store(b.select(b.fcmp_ordered("<", m, b.load(acc)), m, b.load(acc)), acc)

    def dot_raw(self, st, slot):
        """``m = ‖x‖² + ‖y‖² − 2|x·y|`` from the gathered norms (no near-zero test)."""
        b = self.b
        s = b.fadd(self.ldx(slot), self.ldy(slot))
        return b.call(self.fma, [self.splat(-2.0), b.call(self.fabs, [self.dot(st)]), s])

    def dot_m(self, st, slot, tslot):
        """``m`` of the ``"dot"`` form (the exact chord where it is small) and the rsqrt
        seed's argument."""
        b = self.b
        m = self.dot_raw(st, slot)
        small = b.fcmp_ordered("<=", m, self.ldx(tslot))
        mask = b.bitcast(small, ir.IntType(self.vt.count))
        pre = b.block
        with b.if_then(b.icmp_unsigned("!=", mask, ir.Constant(mask.type, 0)), likely=False):
            exact = self.chord(st)
            exact_seed = _floor_tiny(b, exact, self.vt)
            then = b.block
        phi, phi_seed = b.phi(self.vt), b.phi(self.vt)
        for v, blk in ((m, pre), (exact, then)):
            phi.add_incoming(v, blk)
        for v, blk in ((m, pre), (exact_seed, then)):
            phi_seed.add_incoming(v, blk)
        return phi, phi_seed

    def poly(self, a, coeffs, w):
        """Horner of ``w·Σ coeffs[k]·a^k`` (the weight folded into the coefficients)."""
        pv = self.splat(coeffs[-1] * w)
        for coef in coeffs[-2::-1]:
            pv = self.b.call(self.fma, [pv, a, self.splat(coef * w)])
        return pv

    def angle(self, m, wt):
        """``(P, √m)`` with ``w·2·arccos(1 − m/2) = P·√m``: ``1 − m/2`` in one FMA, the
        weight and ``√(1/2)`` folded into the polynomial's coefficients (no clamp: ``m <= 2``
        up to rounding for unit quaternions); the caller adds the product."""
        b = self.b
        a = b.call(self.fma, [m, self.splat(-0.5), self.splat(1.0)])
        return self.poly(a, ACOS_COEFFS, 2.0 * wt * math.sqrt(0.5)), _vsqrt_lo_ir(b, m, self.vt)


def _l2_sqrt(builder, x, vt, chunk, nth, policy):
    """Square root of an L2 radicand: the divider's ``vsqrtpd`` (IEEE, one uop, but ~16
    cycles per 512-bit vector) or ``_vsqrt_ir`` (Newton, ~11 uops on the two 512-bit FMA
    ports). ``alt`` gives every other vector to each unit; measured best: ``ieee`` when the
    layout has arccos terms (their Newton square root already loads the FMA ports), else
    ``alt`` (``auto`` picks so)."""
    use_ieee = (policy == "ieee" or (policy == "alt" and (chunk + nth) % 2 == 0)
                or not HAS_RSQRT14)
    if use_ieee:
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(vt, [vt]),
                                            f"llvm.sqrt.v{vt.count}f64")
        return builder.call(fn, [x])
    return _vsqrt_ir(builder, x, vt)


def _u64(builder, v):
    return builder.zext(v, ir.IntType(64)) if v.type.width < 64 else v


def make_cost_vec(terms: tuple[tuple[int, int, int, float], ...], vw: int = _VW,
                  policy: str = "auto", rotation: str = "dot"):
    """An intrinsic ``cost_vec(X, Y, B, xi, yo, off)``: ``_emit_cost`` for one column."""

    @intrinsic
    def cost_vec(typingctx, X, Y, B, xi, yo, off):
        def codegen(context, builder, signature, args):
            dX, dY, dB = (context.make_array(signature.args[k])(context, builder,
                                                                value=args[k]).data
                          for k in range(3))
            _emit_cost(builder, terms, dX, dY, dB, *(_u64(builder, a) for a in args[3:6]),
                       vw=vw, policy=policy, rotation=rotation)
            return context.get_dummy_value()

        return types.none(X, Y, B, xi, yo, off), codegen

    return cost_vec


def make_row_ir(terms: tuple[tuple[int, int, int, float], ...], vw: int = _VW,
                policy: str = "auto", rotation: str = "dot", track: bool | None = None):
    """An intrinsic ``row_ir(X, Y, B, xi, m, dim, pd, pl, cd, cl, cc, cn)``: one row of the
    recursion (costs in field ``cc``) fused with the cost row of the next row (into ``cn``,
    ``_emit_cost``), written as an IR loop over the columns whose left neighbour ``D(i, j−1)``,
    ``L(i, j−1)`` stays in vector registers (a numba lane loop reloads it from the store of
    the previous column: a store-forwarding round trip on the loop-carried chain).

    ``track`` (default: ``rotation == "dot"``; the dot kernels' X frames carry the
    thresholds) makes it return whether some cell of the next row has a near-zero rotation
    (``_any_small``); else it returns False."""
    track = rotation == "dot" if track is None else track

    @intrinsic
    def row_ir(typingctx, X, Y, B, E, xi, eo, j0, j1, dim, pd, pl, cd, cl, cc, cn):
        def codegen(context, builder, signature, args):
            dX, dY, dB, dE = (context.make_array(signature.args[k])(context, builder,
                                                                    value=args[k]).data
                              for k in range(4))
            xi_v, eo_v, j0_v, j1_v, dim_v, pd_v, pl_v, cd_v, cl_v, cc_v, cn_v = (
                _u64(builder, a) for a in args[4:15])
            i64 = ir.IntType(64)
            vt = ir.VectorType(ir.DoubleType(), vw)

            def splat(v):
                return ir.Constant(vt, [ir.Constant(ir.DoubleType(), float(v))] * vw)

            def ptr(base, k):
                return _lane_ptr(builder, dB, base, k, vt)

            ur = ir.Constant(i64, _NF * LANES)
            w = ir.Constant(i64, LANES)
            rec0 = builder.mul(j0_v, ur)  # record j0 holds column j0 - 1
            nk = LANES // vw
            left = []
            for k in range(nk):  # column j0 - 1 of this row, from the tile edge E
                pD = _lane_ptr(builder, dE, eo_v, k * vw, vt)
                pL = _lane_ptr(builder, dE, eo_v, LANES + k * vw, vt)
                vD, vL = builder.load(pD, align=8), builder.load(pL, align=8)
                builder.store(vD, ptr(builder.add(rec0, cd_v), k * vw), align=8)
                builder.store(vL, ptr(builder.add(rec0, cl_v), k * vw), align=8)
                sD = cgutils.alloca_once(builder, vt)
                sL = cgutils.alloca_once(builder, vt)
                builder.store(vD, sD)
                builder.store(vL, sL)
                left.append((sD, sL, pD, pL))
            xcache = _row_x_values(builder, terms, dX, xi_v, vt)
            n_quat = sum(1 for t in terms if t[0] == T_QUAT)
            mins = {}  # the dot form's smallest m per quaternion term over this row's cells
            for q in range(n_quat if track else 0):  # (one register for all vectors)
                acc = cgutils.alloca_once(builder, vt)
                builder.store(splat(math.inf), acc)
                for k in range(0, LANES, vw):
                    mins[k, q] = acc
            with cgutils.for_range(builder, builder.sub(j1_v, j0_v)) as loop:
                jc = builder.add(loop.index, j0_v)
                a = builder.mul(jc, ur)
                b = builder.add(a, ur)
                yo = builder.mul(builder.mul(jc, dim_v), w)
                # next row's cost of column j-1 first: independent work for the core to
                # overlap with this column's compare/select/add chain
                _emit_cost(builder, terms, dX, dY, dB, xi_v, yo, builder.add(a, cn_v), xcache,
                           vw=vw, policy=policy, rotation=rotation, mins=mins)
                _emit_step(builder, dB, left, a, b, (pd_v, pl_v, cd_v, cl_v, cc_v), vt)
            for sD, sL, pD, pL in left:  # column j1 - 1: the next tile's edge
                builder.store(builder.load(sD), pD, align=8)
                builder.store(builder.load(sL), pL, align=8)
            return _any_small(builder, mins, dX, xi_v, norm_slot0(terms) + n_quat, vt)

        return types.boolean(X, Y, B, E, xi, eo, j0, j1, dim, pd, pl, cd, cl, cc, cn), codegen

    return row_ir


def _emit_step(builder, dB, left, a, b, fields, vt) -> None:
    """One column of the recursion, all lanes: ``D(i, j) = c(i, j) + min(diag, up, left)``
    (ties: diagonal, then up, then left) with the left neighbour ``left[k]`` in registers
    (allocas that mem2reg promotes). The L field counts the path's diagonal steps K, not
    its length: +1 on the diagonal only, one masked add, where adding 1 to every cell
    cost an add and a blend more (``lanes._store_finished``: length = rows + cols − K)."""
    pd, pl, cd, cl, cc = fields
    vw = vt.count
    one = ir.Constant(vt, [ir.Constant(ir.DoubleType(), 1.0)] * vw)

    def ld(base, o):
        return builder.load(_lane_ptr(builder, dB, base, o, vt), align=8)

    for k, (sD, sL, _pD, _pL) in enumerate(left):
        o = k * vw
        lf, klf = builder.load(sD), builder.load(sL)
        dg, up = ld(builder.add(a, pd), o), ld(builder.add(b, pd), o)
        kdg, kup = ld(builder.add(a, pl), o), ld(builder.add(b, pl), o)
        tdu = builder.fcmp_ordered("<=", dg, up)
        t = builder.select(tdu, dg, up)
        kt = builder.select(tdu, builder.fadd(kdg, one), kup)
        ttl = builder.fcmp_ordered("<=", t, lf)
        dn = builder.fadd(ld(builder.add(a, cc), o), builder.select(ttl, t, lf))
        kn = builder.select(ttl, kt, klf)
        builder.store(dn, _lane_ptr(builder, dB, builder.add(b, cd), o, vt), align=8)
        builder.store(kn, _lane_ptr(builder, dB, builder.add(b, cl), o, vt), align=8)
        builder.store(dn, sD)
        builder.store(kn, sL)


def _row_x_values(builder, terms, dX, xi_v, vt) -> dict:
    """The x frame values the column loop keeps in registers (loaded once per row): the
    quaternion dims where the cost has a rotation term, else every dim. The position and
    gripper x values of an EEF layout are memory operands from X (L1) instead: keeping
    all 8 dims (16 vectors) plus the norms in registers spilled the quaternion's x values
    and cost ~10 % of the full cost's speed (docs/dedupe.md, "Speed")."""
    quat = [d for kind, st, wd, _wt in terms if kind == T_QUAT for d in range(st, st + wd)]
    dims = quat or [d for _kind, st, wd, _wt in terms for d in range(st, st + wd)]
    vw = vt.count
    return {(d, k): builder.load(_lane_ptr(builder, dX, xi_v, d * LANES + k, vt), align=8)
            for d in dims for k in range(0, LANES, vw)}


def _any_small(builder, mins, dX, xi_v, tslot0, vt):
    """``True`` where the row's smallest ``m`` (over the cells of all its vectors) is at or
    below the largest of those lanes' fallback thresholds (X slot ``tslot0 + q``,
    ``lanes._norms``): the row's costs then need the checked form (``templates``: the
    tile's cost row again with ``cost_vec``). Conservative: a false alarm only costs time."""
    flag = ir.Constant(ir.IntType(1), 0)
    for q in sorted({q for _k, q in mins}):
        th = None
        for k in sorted(k for k, qq in mins if qq == q):
            v = builder.load(_lane_ptr(builder, dX, xi_v, (tslot0 + q) * LANES + k, vt),
                             align=8)
            th = v if th is None else builder.select(builder.fcmp_ordered(">", v, th), v, th)
        small = builder.fcmp_ordered("<=", builder.load(mins[0, q]), th)
        mask = builder.bitcast(small, ir.IntType(vt.count))
        flag = builder.or_(flag, builder.icmp_unsigned("!=", mask, ir.Constant(mask.type, 0)))
    return flag

"""Scalar LLVM intrinsics for the numba helpers: the IEEE square root (vectorizable, unlike
numba's libm call) and the fused multiply-add (the fast path's per-frame norms)."""

from __future__ import annotations

from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic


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


@intrinsic
def _fma(typingctx, a, b, c):
    """``a·b + c`` rounded once (``llvm.fma.f64``): the same value, bit for bit, as one lane
    of the vector ``llvm.fma`` the fast kernel's IR uses, so a norm computed here equals the
    kernel's dot product of a quaternion with itself exactly."""
    if not all(isinstance(t, types.Float) and t.bitwidth == 64 for t in (a, b, c)):
        return None

    def codegen(context, builder, signature, args):
        d = ir.DoubleType()
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(d, [d, d, d]),
                                            "llvm.fma.f64")
        return builder.call(fn, list(args))

    return types.float64(a, b, c), codegen

"""The IEEE scalar square root as an LLVM intrinsic (vectorizable, unlike numba's libm call)."""

from __future__ import annotations

from llvmlite import ir
from numba.core import types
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

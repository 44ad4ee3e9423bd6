"""Software prefetch for numba kernels: ``prefetch_read(a, i)`` and ``prefetch_write(a, i)`` ask the
core to bring the cache line of ``a[i]`` (the first element of row i of a 2D array) towards L1
ahead of its use, for a later read or a later write; LLVM's ``llvm.prefetch`` (x86: prefetcht0,
prefetchw). A hint only: no result changes, and a prefetch never faults, whatever the address (the
callers pass valid indices all the same). The intrinsic's name is that of LLVM with opaque
pointers (numba 0.68's llvmlite). numba's on-disk cache does not follow edits of this module into
the kernels that inline it: after editing it, delete ``jamjax/dem/__pycache__/*.nbi`` and
``*.nbc``. Importing this module imports numba.
"""

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic


def _prefetch(write: int):
    @intrinsic
    def prefetch(typingctx, arr, index):
        if not isinstance(arr, types.Array) or not isinstance(index, types.Integer):
            return None
        sig = types.void(arr, index)

        def codegen(context, builder, signature, args):
            aryty, idxty = signature.args
            ary = context.make_array(aryty)(context, builder, args[0])
            idx = context.cast(builder, args[1], idxty, types.intp)
            zero = context.get_constant(types.intp, 0)
            ptr = cgutils.get_item_pointer(context, builder, aryty, ary, [idx] + [zero] * (aryty.ndim - 1))
            i8p = builder.bitcast(ptr, ir.IntType(8).as_pointer())
            i32 = ir.IntType(32)
            fn = cgutils.get_or_insert_function(
                builder.module, ir.FunctionType(ir.VoidType(), [i8p.type, i32, i32, i32]), "llvm.prefetch.p0"
            )
            # (address, 0 read / 1 write, locality 3: keep in all levels, 1: data cache)
            builder.call(fn, [i8p, ir.Constant(i32, write), ir.Constant(i32, 3), ir.Constant(i32, 1)])
            return context.get_dummy_value()

        return sig, codegen

    return prefetch


prefetch_read = _prefetch(0)
prefetch_write = _prefetch(1)

"""Instructions that numba cannot write: an 8 x 8 transpose of 16-bit samples, prefetches.

:func:`transpose_tile8` moves an 8 x 8 tile of a row-major array into a sample-major one. In
compiled code, for 16-bit samples in rows with unit stride, it is eight vector loads, the
three rounds of interleaves of a register transpose (LLVM ``shufflevector``: 16-, 32- and
64-bit unpacks, 24 in all) and eight vector stores, written as LLVM IR by a numba intrinsic
(numba's own loops leave a transpose scalar: a load and a store per sample). Any other dtype
or layout takes an element-wise loop, and a pure-Python run (``NUMBA_DISABLE_JIT=1``, or
``.py_func`` of a caller) takes numpy's transpose: the results are the same.
"""

from __future__ import annotations

from typing import Any

import numpy.typing as npt
from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic, overload

from rfpmt.core.numba_config import kernel

TILE8 = 8
"""Rows and columns of a tile of :func:`transpose_tile8`."""

# shufflevector masks over two <8 x i16> vectors: the interleaves of the low and high halves
# of 16-bit, 32-bit and 64-bit elements (SSE2 punpck{l,h}{wd,dq,qdq})
_ROUNDS = (
    ((0, 8, 1, 9, 2, 10, 3, 11), (4, 12, 5, 13, 6, 14, 7, 15)),
    ((0, 1, 8, 9, 2, 3, 10, 11), (4, 5, 12, 13, 6, 7, 14, 15)),
    ((0, 1, 2, 3, 8, 9, 10, 11), (4, 5, 6, 7, 12, 13, 14, 15)),
)
# the vectors each round interleaves: (a, b) pairs, in the order of the round's output
_PAIRS = (
    ((0, 1), (2, 3), (4, 5), (6, 7)),  # rows 2k, 2k + 1
    ((0, 2), (1, 3), (4, 6), (5, 7)),
    ((0, 4), (1, 5), (2, 6), (3, 7)),
)


def transpose_tile8(src: npt.NDArray[Any], row: int, col: int, dst: npt.NDArray[Any]) -> None:
    """Copy ``src[row:row + 8, col:col + 8]`` transposed to ``dst[col:col + 8, row:row + 8]``.

    The tile must lie inside both arrays (not checked). Compiled, 16-bit samples in rows of
    unit stride take the vector shuffles of the module docstring.
    """
    dst[col : col + TILE8, row : row + TILE8] = src[row : row + TILE8, col : col + TILE8].T


def _is_16_bit(array: Any) -> bool:
    return (
        isinstance(array, types.Array)
        and array.ndim == 2
        and isinstance(array.dtype, types.Integer)
        and getattr(array.dtype, "bitwidth", 0) == 16
    )


@intrinsic
def _shuffle_tile8(typingctx: Any, src: Any, row: Any, col: Any, dst: Any) -> Any:  # noqa: ARG001
    """LLVM IR of :func:`transpose_tile8` for 16-bit rows of unit stride."""
    if not (_is_16_bit(src) and _is_16_bit(dst)):
        return None
    signature = types.void(src, types.intp, types.intp, dst)

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        source = context.make_array(sig.args[0])(context, builder, args[0])
        target = context.make_array(sig.args[3])(context, builder, args[3])
        intp = context.get_value_type(types.intp)
        vector = ir.VectorType(ir.IntType(16), TILE8)
        two = ir.Constant(intp, 2)

        def address(array: Any, i: Any, j: Any) -> Any:
            # &array[i, j] = data + i * strides[0] + 2 j
            stride = cgutils.unpack_tuple(builder, array.strides, 2)[0]  # type: ignore[no-untyped-call]
            offset = builder.add(builder.mul(i, stride), builder.mul(j, two))
            base = builder.ptrtoint(array.data, intp)
            return builder.inttoptr(builder.add(base, offset), vector.as_pointer())

        row, col = args[1], args[2]
        values = [
            builder.load(address(source, builder.add(row, ir.Constant(intp, k)), col), align=2)
            for k in range(TILE8)
        ]
        for (low, high), pairs in zip(_ROUNDS, _PAIRS, strict=True):
            masks = [
                ir.Constant(ir.VectorType(ir.IntType(32), TILE8), list(m)) for m in (low, high)
            ]
            values = [
                builder.shuffle_vector(values[a], values[b], mask)
                for a, b in pairs
                for mask in masks
            ]
        for k in range(TILE8):
            column = builder.add(col, ir.Constant(intp, k))
            builder.store(values[k], address(target, column, row), align=2)
        return context.get_dummy_value()

    return signature, codegen


@kernel(inline="always")
def _transpose_elementwise(
    src: npt.NDArray[Any], row: int, col: int, dst: npt.NDArray[Any]
) -> None:
    for i in range(TILE8):
        for j in range(TILE8):
            dst[col + j, row + i] = src[row + i, col + j]


@overload(transpose_tile8, inline="always")
def _transpose_tile8_compiled(src: Any, row: Any, col: Any, dst: Any) -> Any:  # noqa: ARG001
    def elementwise(src: Any, row: Any, col: Any, dst: Any) -> None:
        _transpose_elementwise(src, row, col, dst)

    if not (_is_16_bit(src) and _is_16_bit(dst)):
        return elementwise

    def shuffled(src: Any, row: Any, col: Any, dst: Any) -> None:
        if src.strides[1] == 2 and dst.strides[1] == 2:
            _shuffle_tile8(src, row, col, dst)  # type: ignore[call-arg]  # an intrinsic
        else:
            _transpose_elementwise(src, row, col, dst)

    return shuffled


PREFETCH_LINE = 64
"""Bytes per prefetch of :func:`prefetch_row` (a cache line)."""


def prefetch_row(array: npt.NDArray[Any], i: int) -> None:
    """Ask for row ``i`` of a 2-D array to be brought into the L2 cache, without waiting.

    Compiled: one ``llvm.prefetch`` (x86 ``prefetcht1``) per cache line of the row, which
    must lie inside the array (not checked); in Python: nothing. For data that a later step
    reads (the next block's raw waveforms) while the core computes on the current one.
    """


@intrinsic
def _prefetch_row(typingctx: Any, array: Any, i: Any) -> Any:  # noqa: ARG001
    """LLVM IR of :func:`prefetch_row`."""
    if not (isinstance(array, types.Array) and array.ndim == 2 and isinstance(i, types.Integer)):
        return None
    signature = types.void(array, types.intp)

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        source = context.make_array(sig.args[0])(context, builder, args[0])
        intp = context.get_value_type(types.intp)
        shape = cgutils.unpack_tuple(builder, source.shape, 2)  # type: ignore[no-untyped-call]
        strides = cgutils.unpack_tuple(builder, source.strides, 2)  # type: ignore[no-untyped-call]
        start = builder.add(builder.ptrtoint(source.data, intp), builder.mul(args[1], strides[0]))
        size = builder.mul(shape[1], strides[1])
        byte = ir.IntType(8).as_pointer()
        i32 = ir.IntType(32)
        prefetch = cgutils.get_or_insert_function(  # type: ignore[no-untyped-call]
            builder.module,
            ir.FunctionType(ir.VoidType(), [byte, i32, i32, i32]),
            "llvm.prefetch.p0",
        )
        read, into_l2, data = ir.Constant(i32, 0), ir.Constant(i32, 2), ir.Constant(i32, 1)
        zero, line = ir.Constant(intp, 0), ir.Constant(intp, PREFETCH_LINE)
        lines = cgutils.for_range_slice(builder, zero, size, line, intp=intp)
        with lines as (offset, _):
            address = builder.inttoptr(builder.add(start, offset), byte)
            builder.call(prefetch, [address, read, into_l2, data])
        return context.get_dummy_value()

    return signature, codegen


# not ``inline="always"``: numba-IR inlining into fused_chain's inlined analysis loop zeroed
# its hits (the trouble of rfpmt.dsp._views.column); as a call, LLVM inlines it all the same
@overload(prefetch_row)
def _prefetch_row_compiled(array: Any, i: Any) -> Any:  # noqa: ARG001
    def compiled(array: Any, i: Any) -> None:
        _prefetch_row(array, i)  # type: ignore[call-arg]  # an intrinsic

    return compiled

"""Explicit SIMD across waveforms: vectors of :data:`LANES` neighbouring lanes of a block.

A sample-major block (``(n_samples, lanes)``, one waveform per column) holds the same sample
of neighbouring waveforms side by side. A :class:`LaneVector` is :data:`LANES` of them (one
row, ``LANES`` columns) in one LLVM vector value, which LLVM keeps in vector registers, so
sums that run down many rows for a few lanes need no load and store per row: numba's loops
over the lanes keep such running sums in memory unless their rows are unrolled
(:func:`rfpmt.dsp.fused.tile_stats`: 0.43 -> 0.34 ns per sample). ``LANES = 16`` float32
values are one 64-byte cache line, and four 128-bit (or two 256-bit) registers: four
independent chains of additions.

(Tried: the recursive shaping written in these vectors, its states in registers, one or two
vectors per row, all sections in one pass or one pass per section over chunks of rows:
0.83-1.1 against 0.88 ns per sample for numba's loops over the lanes. There the
multiply-adds bound it, not the loads and stores.)

The operations: :func:`load` (with conversion from the array's dtype: integers and floats),
:func:`store`, :func:`splat`, the operators ``+``, ``-``, ``*`` (vector with vector, or with
a scalar on either side: the scalar is converted to the vector's dtype), :func:`maximum`,
:func:`absolute` and :func:`convert`. Compiled, ``*`` and ``+`` carry LLVM's ``contract``
flag, so a product and a sum fuse into one FMA where the CPU has one. In pure Python
(``NUMBA_DISABLE_JIT=1``, or ``.py_func`` of a caller) a vector is a 1-D numpy array of
``LANES`` values and the same functions use numpy: results agree to rounding (an FMA rounds
once).

Loads and stores take ``array[i, j:j + LANES]`` of a 2-D array that is C-contiguous, of
integers or floats for a load and of floats for a store (checked when compiling); that the
``LANES`` columns lie inside the array is not checked.
"""

from __future__ import annotations

import operator
from typing import Any

import numpy as np
import numpy.typing as npt
from llvmlite import ir
from numba.core import cgutils, types
from numba.extending import intrinsic, models, overload, register_model

LANES = 16
"""Lanes (waveforms) per vector."""

_CONTRACT = ("contract",)


class LaneVector(types.Type):
    """numba type of a vector of :data:`LANES` floats of ``dtype``."""

    def __init__(self, dtype: types.Float) -> None:
        self.dtype = dtype
        super().__init__(name=f"LaneVector({dtype})")


@register_model(LaneVector)
class _LaneVectorModel(models.PrimitiveModel):
    def __init__(self, dmm: Any, fe_type: LaneVector) -> None:
        element = dmm.lookup(fe_type.dtype).get_value_type()
        super().__init__(dmm, fe_type, ir.VectorType(element, LANES))  # type: ignore[no-untyped-call]


Vector = npt.NDArray[np.floating[Any]]
"""A vector in pure Python: a 1-D array of :data:`LANES` values."""


def load(array: npt.NDArray[Any], i: int, j: int, kind: type[np.floating[Any]]) -> Vector:
    """``array[i, j:j + LANES]`` converted to ``kind`` (``np.float32`` or ``np.float64``)."""
    return np.asarray(array[i, j : j + LANES]).astype(kind)


def store(array: npt.NDArray[np.floating[Any]], i: int, j: int, vector: Vector) -> None:
    """``array[i, j:j + LANES] = vector``, converted to the dtype of ``array``."""
    array[i, j : j + LANES] = vector


def splat(value: float, kind: type[np.floating[Any]]) -> Vector:
    """A vector of ``LANES`` copies of ``value`` in ``kind``."""
    return np.full(LANES, value, dtype=kind)


def maximum(a: Vector, b: Vector) -> Vector:
    """Lane-wise ``a if a > b else b``."""
    return np.where(a > b, a, b)


def absolute(a: Vector) -> Vector:
    """Lane-wise ``|a|``."""
    return np.abs(a)


def convert(a: Vector, kind: type[np.floating[Any]]) -> Vector:
    """``a`` in ``kind``."""
    return a.astype(kind)


def _vector_type(context: Any, vector: LaneVector) -> ir.VectorType:
    return ir.VectorType(context.get_value_type(vector.dtype), LANES)


def _cast(builder: Any, value: Any, source: Any, target: types.Float, target_ir: Any) -> Any:
    """Convert an LLVM value (scalar or vector) of numba type ``source`` to ``target``."""
    if isinstance(source, types.Integer):
        if getattr(source, "signed", True):
            return builder.sitofp(value, target_ir)
        return builder.uitofp(value, target_ir)
    if source.bitwidth < target.bitwidth:
        return builder.fpext(value, target_ir)
    if source.bitwidth > target.bitwidth:
        return builder.fptrunc(value, target_ir)
    return value


def _element_pointer(
    context: Any, builder: Any, array_type: Any, array: Any, i: Any, j: Any
) -> Any:
    ary = context.make_array(array_type)(context, builder, array)
    shape = cgutils.unpack_tuple(builder, ary.shape, 2)  # type: ignore[no-untyped-call]
    strides = cgutils.unpack_tuple(builder, ary.strides, 2)  # type: ignore[no-untyped-call]
    return cgutils.get_item_pointer2(  # type: ignore[no-untyped-call]
        context, builder, ary.data, shape, strides, array_type.layout, [i, j]
    )


def _is_matrix(array: Any, numeric: type | tuple[type, ...]) -> bool:
    return (
        isinstance(array, types.Array)
        and array.ndim == 2
        and array.layout == "C"
        and isinstance(array.dtype, numeric)
    )


@intrinsic
def _load(typingctx: Any, array: Any, i: Any, j: Any, kind: Any) -> Any:  # noqa: ARG001
    if not (
        _is_matrix(array, (types.Integer, types.Float))
        and isinstance(kind, types.NumberClass)
        and isinstance(kind.instance_type, types.Float)
    ):
        return None
    result = LaneVector(kind.instance_type)
    signature = result(array, types.intp, types.intp, kind)

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        pointer = _element_pointer(context, builder, sig.args[0], args[0], args[1], args[2])
        source = ir.VectorType(context.get_data_type(array.dtype), LANES)
        raw = builder.load(
            builder.bitcast(pointer, source.as_pointer()), align=array.dtype.bitwidth // 8
        )
        return _cast(builder, raw, array.dtype, result.dtype, _vector_type(context, result))

    return signature, codegen


@intrinsic
def _store(typingctx: Any, array: Any, i: Any, j: Any, vector: Any) -> Any:  # noqa: ARG001
    if not (_is_matrix(array, types.Float) and isinstance(vector, LaneVector)):
        return None
    signature = types.void(array, types.intp, types.intp, vector)

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        pointer = _element_pointer(context, builder, sig.args[0], args[0], args[1], args[2])
        target = ir.VectorType(context.get_data_type(array.dtype), LANES)
        value = _cast(builder, args[3], vector.dtype, array.dtype, target)
        builder.store(
            value, builder.bitcast(pointer, target.as_pointer()), align=array.dtype.bitwidth // 8
        )
        return context.get_dummy_value()

    return signature, codegen


@intrinsic
def _splat(typingctx: Any, value: Any, kind: Any) -> Any:  # noqa: ARG001
    # kind: a dtype class, or a vector of the dtype (the operators' scalar operands)
    if isinstance(kind, LaneVector):
        result = kind
    elif isinstance(kind, types.NumberClass) and isinstance(kind.instance_type, types.Float):
        result = LaneVector(kind.instance_type)
    else:
        return None
    if not isinstance(value, types.Number):
        return None
    signature = result(value, kind)

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:  # noqa: ARG001
        vector_ir = _vector_type(context, result)
        scalar = _cast(builder, args[0], value, result.dtype, vector_ir.element)
        undefined = ir.Constant(vector_ir, ir.Undefined)
        first = builder.insert_element(undefined, scalar, ir.Constant(ir.IntType(32), 0))
        zeros = ir.Constant(ir.VectorType(ir.IntType(32), LANES), [0] * LANES)
        return builder.shuffle_vector(first, undefined, zeros)

    return signature, codegen


def _binary(name: str) -> Any:
    """An intrinsic of the lane-wise LLVM float instruction ``name`` on two equal vectors."""

    def typer(typingctx: Any, a: Any, b: Any) -> Any:  # noqa: ARG001
        if not (isinstance(a, LaneVector) and a == b):
            return None

        def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:  # noqa: ARG001
            if name == "fmax":  # maxps: the second operand where the first is not greater
                above = builder.fcmp_ordered(">", args[0], args[1])
                return builder.select(above, args[0], args[1])
            flags = _CONTRACT if name in {"fadd", "fsub", "fmul"} else ()
            return getattr(builder, name)(args[0], args[1], flags=flags)

        return a(a, a), codegen

    typer.__name__ = f"_{name}"
    return intrinsic(typer)


_add = _binary("fadd")
_sub = _binary("fsub")
_mul = _binary("fmul")
_max = _binary("fmax")


@intrinsic
def _abs(typingctx: Any, a: Any) -> Any:  # noqa: ARG001
    if not isinstance(a, LaneVector):
        return None

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:  # noqa: ARG001
        vector_ir = args[0].type
        suffix = f"v{LANES}f{a.dtype.bitwidth}"
        function = cgutils.get_or_insert_function(  # type: ignore[no-untyped-call]
            builder.module, ir.FunctionType(vector_ir, [vector_ir]), f"llvm.fabs.{suffix}"
        )
        return builder.call(function, [args[0]])

    return a(a), codegen


@intrinsic
def _convert(typingctx: Any, a: Any, kind: Any) -> Any:  # noqa: ARG001
    if not (isinstance(a, LaneVector) and isinstance(kind, types.NumberClass)):
        return None
    result = LaneVector(kind.instance_type)

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:  # noqa: ARG001
        return _cast(builder, args[0], a.dtype, result.dtype, _vector_type(context, result))

    return result(a, kind), codegen


@overload(load, inline="always")
def _load_compiled(array: Any, i: Any, j: Any, kind: Any) -> Any:  # noqa: ARG001
    def compiled(array: Any, i: Any, j: Any, kind: Any) -> Any:
        return _load(array, i, j, kind)  # type: ignore[call-arg]  # an intrinsic

    return compiled


@overload(store, inline="always")
def _store_compiled(array: Any, i: Any, j: Any, vector: Any) -> Any:  # noqa: ARG001
    def compiled(array: Any, i: Any, j: Any, vector: Any) -> None:
        _store(array, i, j, vector)  # type: ignore[call-arg]  # an intrinsic

    return compiled


@overload(splat, inline="always")
def _splat_compiled(value: Any, kind: Any) -> Any:  # noqa: ARG001
    def compiled(value: Any, kind: Any) -> Any:
        return _splat(value, kind)  # type: ignore[call-arg]  # an intrinsic

    return compiled


@overload(maximum, inline="always")
def _maximum_compiled(a: Any, b: Any) -> Any:  # noqa: ARG001
    def compiled(a: Any, b: Any) -> Any:
        return _max(a, b)

    return compiled


@overload(absolute, inline="always")
def _absolute_compiled(a: Any) -> Any:  # noqa: ARG001
    def compiled(a: Any) -> Any:
        return _abs(a)  # type: ignore[call-arg]  # an intrinsic

    return compiled


@overload(convert, inline="always")
def _convert_compiled(a: Any, kind: Any) -> Any:  # noqa: ARG001
    def compiled(a: Any, kind: Any) -> Any:
        return _convert(a, kind)  # type: ignore[call-arg]  # an intrinsic

    return compiled


def _operator(op: Any, vectors: Any) -> None:
    """Overload ``op`` for two vectors, or a vector and a scalar on either side."""

    @overload(op, inline="always")
    def compiled(a: Any, b: Any) -> Any:
        def both(a: Any, b: Any) -> Any:
            return vectors(a, b)

        def scalar_second(a: Any, b: Any) -> Any:
            return vectors(a, _splat(b, a))  # type: ignore[call-arg]  # an intrinsic

        def scalar_first(a: Any, b: Any) -> Any:
            return vectors(_splat(a, b), b)  # type: ignore[call-arg]  # an intrinsic

        if isinstance(a, LaneVector) and a == b:
            return both
        if isinstance(a, LaneVector) and isinstance(b, types.Number):
            return scalar_second
        if isinstance(b, LaneVector) and isinstance(a, types.Number):
            return scalar_first
        return None


_operator(operator.add, _add)
_operator(operator.sub, _sub)
_operator(operator.mul, _mul)

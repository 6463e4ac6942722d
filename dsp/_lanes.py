"""Explicit SIMD across waveforms: vectors of :data:`LANES` neighbouring lanes of a block.

A sample-major block (``(n_samples, lanes)``, one waveform per column) holds the same sample
of neighbouring waveforms side by side. A :class:`LaneVector` is :data:`LANES` of them (one
row, ``LANES`` columns; or ``width`` of them, see below) in one LLVM vector value, which LLVM
keeps in vector registers, so sums that run down many rows for a few lanes need no load and
store per row (numba's loops over the lanes keep such running sums in memory;
:func:`rfpmt.dsp._fused.tile_stats`). ``LANES = 16`` float32
values are one 64-byte cache line, and two 256-bit registers (AVX2) or one 512-bit register
(AVX-512).

Recursions that keep many vectors in registers at once (:mod:`rfpmt.dsp._first_order`) take
vectors of one register: ``load`` and ``splat`` take an optional ``width`` (a compile-time
constant), 8 float32 lanes with AVX2, so that all the states of a cascade fit in its 16
registers (16 lanes would spill them), 16 with AVX-512.

The operations: :func:`load` (with conversion from the array's dtype: integers and floats),
:func:`store`, :func:`splat`, the operators ``+``, ``-``, ``*`` (vector with vector, or with
a scalar on either side: the scalar is converted to the vector's dtype), :func:`maximum`,
:func:`absolute` and :func:`convert`. Compiled, ``*`` and ``+`` carry LLVM's ``contract``
flag, so a product and a sum fuse into one FMA where the CPU has one. In pure Python
(``NUMBA_DISABLE_JIT=1``, or ``.py_func`` of a caller) a vector is a 1-D numpy array of
``width`` values and the same functions use numpy: results agree to rounding (an FMA rounds
once). Operands of an operator must have the same width.

Loads and stores take ``array[i, j:j + width]`` of a 2-D array that is C-contiguous, of
integers or floats for a load and of floats for a store (checked when compiling); that the
``width`` columns lie inside the array is not checked.
"""

from __future__ import annotations

import operator
from collections.abc import Callable
from typing import Any, cast

import numpy as np
import numpy.typing as npt
from llvmlite import ir
from numba.core import cgutils, types
from numba.core.errors import TypingError
from numba.core.imputils import lower_builtin
from numba.core.typing.templates import AbstractTemplate, infer_global, signature
from numba.extending import models, register_model, type_callable

LANES = 16
"""Lanes (waveforms) per vector."""

_CONTRACT = ("contract",)


class LaneVector(types.Type):
    """numba type of a vector of ``width`` (:data:`LANES` by default) floats of ``dtype``."""

    def __init__(self, dtype: types.Float, width: int = LANES) -> None:
        self.dtype = dtype
        self.width = width
        super().__init__(name=f"LaneVector({dtype}, {width})")


@register_model(LaneVector)
class _LaneVectorModel(models.PrimitiveModel):
    def __init__(self, dmm: Any, fe_type: LaneVector) -> None:
        element = dmm.lookup(fe_type.dtype).get_value_type()
        vector = ir.VectorType(element, fe_type.width)
        super().__init__(dmm, fe_type, vector)  # type: ignore[no-untyped-call]


Vector = npt.NDArray[np.floating[Any]]
"""A vector in pure Python: a 1-D array of ``width`` (:data:`LANES` by default) values."""


def load(
    array: npt.NDArray[Any], i: int, j: int, kind: type[np.floating[Any]], width: int = LANES
) -> Vector:
    """``array[i, j:j + width]`` converted to ``kind`` (``np.float32`` or ``np.float64``);
    compiled, ``width`` must be a compile-time constant (a literal or a global)."""
    return np.asarray(array[i, j : j + width]).astype(kind)


def store(array: npt.NDArray[np.floating[Any]], i: int, j: int, vector: Vector) -> None:
    """``array[i, j:j + len(vector)] = vector``, converted to the dtype of ``array``."""
    array[i, j : j + len(vector)] = vector


def splat(value: float, kind: type[np.floating[Any]], width: int = LANES) -> Vector:
    """A vector of ``width`` copies of ``value`` in ``kind`` (compiled, ``width`` must be a
    compile-time constant)."""
    return np.full(width, value, dtype=kind)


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
    return ir.VectorType(context.get_value_type(vector.dtype), vector.width)


def _width(width: Any) -> int | None:
    """The lanes of a ``width`` argument: :data:`LANES` where it is left out, its value where
    it is a compile-time constant, else None (numba then tries its literal, if it has one).

    Raises
    ------
    numba.core.errors.TypingError
        A constant width below 1 (numba reports it in its compile error).
    """
    if width is None:
        return LANES
    if isinstance(width, types.IntegerLiteral):
        if width.literal_value < 1:
            msg = f"lanes: width={width.literal_value} must be at least 1"
            raise TypingError(msg)
        return int(width.literal_value)
    return None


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


# Compiled, every function and operator is typed by a template and lowered straight to LLVM
# instructions (numba's own builtins are made so): no wrapper function to compile per
# signature, none to inline in numba's IR at every use (overloads inlined "always" made the
# cascades of :mod:`rfpmt.dsp._first_order` take twice as long to compile).


_ANY_ARGUMENTS = types.VarArg(types.Any)  # type: ignore[no-untyped-call]
_Lowering = Callable[[Callable[..., Any]], Callable[..., Any]]


def _lowering(*key: Any) -> _Lowering:
    """``lower_builtin(*key)``, typed."""
    return cast(_Lowering, lower_builtin(*key))  # type: ignore[no-untyped-call]


def _signature(result: Any, *arguments: Any) -> Any:
    """``numba.core.typing.templates.signature``, typed."""
    return signature(result, *arguments)  # type: ignore[no-untyped-call]


def _splat_value(builder: Any, scalar: Any, vector_ir: ir.VectorType) -> Any:
    """A vector of ``vector_ir`` with every element ``scalar`` (of its element type)."""
    undefined = ir.Constant(vector_ir, ir.Undefined)
    first = builder.insert_element(undefined, scalar, ir.Constant(ir.IntType(32), 0))
    zeros = ir.Constant(ir.VectorType(ir.IntType(32), vector_ir.count), [0] * vector_ir.count)
    return builder.shuffle_vector(first, undefined, zeros)


def _float_class(kind: Any) -> bool:
    return isinstance(kind, types.NumberClass) and isinstance(kind.instance_type, types.Float)


@type_callable(load)
def _type_load(context: Any) -> Any:  # noqa: ARG001
    def typer(array: Any, i: Any, j: Any, kind: Any, width: Any = None) -> Any:
        count = _width(width)
        if (
            _is_matrix(array, (types.Integer, types.Float))
            and isinstance(i, types.Integer)
            and isinstance(j, types.Integer)
            and _float_class(kind)
            and count is not None
        ):
            return LaneVector(kind.instance_type, count)
        return None  # a width not known: numba tries again with its literal

    return typer


@_lowering(load, _ANY_ARGUMENTS)
def _lower_load(context: Any, builder: Any, sig: Any, args: Any) -> Any:
    array_type, i_type, j_type = sig.args[:3]
    result = sig.return_type
    i = context.cast(builder, args[1], i_type, types.intp)
    j = context.cast(builder, args[2], j_type, types.intp)
    pointer = _element_pointer(context, builder, array_type, args[0], i, j)
    source = ir.VectorType(context.get_data_type(array_type.dtype), result.width)
    raw = builder.load(
        builder.bitcast(pointer, source.as_pointer()), align=array_type.dtype.bitwidth // 8
    )
    return _cast(builder, raw, array_type.dtype, result.dtype, _vector_type(context, result))


@type_callable(store)
def _type_store(context: Any) -> Any:  # noqa: ARG001
    def typer(array: Any, i: Any, j: Any, vector: Any) -> Any:
        if (
            _is_matrix(array, types.Float)
            and isinstance(i, types.Integer)
            and isinstance(j, types.Integer)
            and isinstance(vector, LaneVector)
        ):
            return types.void
        return None

    return typer


@_lowering(store, types.Array, types.Integer, types.Integer, LaneVector)
def _lower_store(context: Any, builder: Any, sig: Any, args: Any) -> Any:
    array_type, i_type, j_type, vector = sig.args
    i = context.cast(builder, args[1], i_type, types.intp)
    j = context.cast(builder, args[2], j_type, types.intp)
    pointer = _element_pointer(context, builder, array_type, args[0], i, j)
    target = ir.VectorType(context.get_data_type(array_type.dtype), vector.width)
    value = _cast(builder, args[3], vector.dtype, array_type.dtype, target)
    builder.store(
        value, builder.bitcast(pointer, target.as_pointer()), align=array_type.dtype.bitwidth // 8
    )
    return context.get_dummy_value()


@type_callable(splat)
def _type_splat(context: Any) -> Any:  # noqa: ARG001
    def typer(value: Any, kind: Any, width: Any = None) -> Any:
        count = _width(width)
        if isinstance(value, types.Number) and _float_class(kind) and count is not None:
            return LaneVector(kind.instance_type, count)
        return None

    return typer


@_lowering(splat, _ANY_ARGUMENTS)
def _lower_splat(context: Any, builder: Any, sig: Any, args: Any) -> Any:
    result = sig.return_type
    vector_ir = _vector_type(context, result)
    scalar = _cast(builder, args[0], sig.args[0], result.dtype, vector_ir.element)
    return _splat_value(builder, scalar, vector_ir)


@type_callable(maximum)
def _type_maximum(context: Any) -> Any:  # noqa: ARG001
    def typer(a: Any, b: Any) -> Any:
        return a if isinstance(a, LaneVector) and a == b else None

    return typer


@_lowering(maximum, LaneVector, LaneVector)
def _lower_maximum(context: Any, builder: Any, sig: Any, args: Any) -> Any:  # noqa: ARG001
    # maxps: the second operand where the first is not greater
    above = builder.fcmp_ordered(">", args[0], args[1])
    return builder.select(above, args[0], args[1])


@type_callable(absolute)
def _type_absolute(context: Any) -> Any:  # noqa: ARG001
    def typer(a: Any) -> Any:
        return a if isinstance(a, LaneVector) else None

    return typer


@_lowering(absolute, LaneVector)
def _lower_absolute(context: Any, builder: Any, sig: Any, args: Any) -> Any:  # noqa: ARG001
    vector_ir = args[0].type
    a = sig.args[0]
    function = cgutils.get_or_insert_function(  # type: ignore[no-untyped-call]
        builder.module,
        ir.FunctionType(vector_ir, [vector_ir]),
        f"llvm.fabs.v{a.width}f{a.dtype.bitwidth}",
    )
    return builder.call(function, [args[0]])


@type_callable(convert)
def _type_convert(context: Any) -> Any:  # noqa: ARG001
    def typer(a: Any, kind: Any) -> Any:
        if isinstance(a, LaneVector) and _float_class(kind):
            return LaneVector(kind.instance_type, a.width)
        return None

    return typer


@_lowering(convert, LaneVector, types.NumberClass)
def _lower_convert(context: Any, builder: Any, sig: Any, args: Any) -> Any:
    a, result = sig.args[0], sig.return_type
    return _cast(builder, args[0], a.dtype, result.dtype, _vector_type(context, result))


class _Arithmetic(AbstractTemplate):
    """Typing of ``+``, ``-``, ``*`` on two equal vectors, or a vector and a scalar."""

    def generic(self, args: Any, kws: Any) -> Any:
        if kws or len(args) != 2:
            return None
        a, b = args
        if isinstance(a, LaneVector) and (a == b or isinstance(b, types.Number)):
            return _signature(a, a, b)
        if isinstance(b, LaneVector) and isinstance(a, types.Number):
            return _signature(b, a, b)
        return None


def _vector_operand(context: Any, builder: Any, value: Any, given: Any, vector: Any) -> Any:
    """``value`` (of numba type ``given``) as a vector of the type ``vector``."""
    if isinstance(given, LaneVector):
        return value
    vector_ir = _vector_type(context, vector)
    return _splat_value(
        builder, _cast(builder, value, given, vector.dtype, vector_ir.element), vector_ir
    )


def _arithmetic(op: Any, instruction: str) -> None:
    """Type and lower ``op`` as the lane-wise LLVM float ``instruction`` (``contract``)."""
    template = type(f"_Vector{instruction.title()}", (_Arithmetic,), {"key": op})
    infer_global(op)(template)  # type: ignore[no-untyped-call]

    def lower(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        vector = sig.return_type
        a = _vector_operand(context, builder, args[0], sig.args[0], vector)
        b = _vector_operand(context, builder, args[1], sig.args[1], vector)
        return getattr(builder, instruction)(a, b, flags=_CONTRACT)

    for operands in (
        (LaneVector, LaneVector),
        (LaneVector, types.Number),
        (types.Number, LaneVector),
    ):
        _lowering(op, *operands)(lower)


_arithmetic(operator.add, "fadd")
_arithmetic(operator.sub, "fsub")
_arithmetic(operator.mul, "fmul")

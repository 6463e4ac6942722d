"""Rows and columns of 2-D arrays as borrowed views, for the per-waveform loops of the kernels.

In compiled code a slice such as ``a[:, j]`` or ``a[i]`` is a new array that holds a reference
to the parent's memory: numba increments the reference count when the view is made and
decrements it when the view dies, and inside a loop with calls and branches its reference
pruning keeps many of these pairs. Each is an atomic (``lock``-prefixed) instruction, which on
x86 also waits for the store buffer to drain. :func:`column` and :func:`row` make the same
views without a reference (a null memory-info pointer, which numba's reference counting
skips). :func:`whole` does the same for a whole array.

A borrowed view must not outlive its parent: pass it down to callees, never return or store
it. In pure Python (``NUMBA_DISABLE_JIT=1``, or ``.py_func`` of a caller) both are plain
numpy slices.
"""

from __future__ import annotations

from typing import Any

import numpy.typing as npt
from numba.core import cgutils, types
from numba.extending import intrinsic, overload


def column(parent: npt.NDArray[Any], position: int) -> npt.NDArray[Any]:
    """``parent[:, position]`` of a 2-D array, ``0 <= position < parent.shape[1]`` (compiled:
    a borrowed view, see the module docstring; the index is not checked)."""
    view: npt.NDArray[Any] = parent[:, position]
    return view


def row(parent: npt.NDArray[Any], position: int) -> npt.NDArray[Any]:
    """``parent[position]`` of a 2-D array, ``0 <= position < parent.shape[0]`` (compiled: a
    borrowed view, see the module docstring; the index is not checked)."""
    view: npt.NDArray[Any] = parent[position]
    return view


def whole(parent: npt.NDArray[Any]) -> npt.NDArray[Any]:
    """``parent`` itself (compiled: a borrowed view of the whole array, of its type, see the
    module docstring). For the arrays that a block loop passes on to the analysis of every
    waveform, where numba would count a reference to each as it enters the inlined analysis
    and leaves it again. Borrow arguments of the caller (or arrays they hold), not its local
    arrays: numba frees a local array after its last use as an owner, the view's uses not
    counted."""
    return parent


@intrinsic
def _whole_view(typingctx: Any, parent: Any) -> Any:  # noqa: ARG001
    if not isinstance(parent, types.Array):
        return None
    signature = parent(parent)

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        source = context.make_array(sig.args[0])(context, builder, args[0])
        view = context.make_array(sig.return_type)(context, builder)
        context.populate_array(
            view,
            data=source.data,
            shape=source.shape,
            strides=source.strides,
            itemsize=source.itemsize,
            meminfo=None,
        )
        return view._getvalue()

    return signature, codegen


def _borrowed(axis: int) -> Any:
    """An intrinsic returning the 1-D view of a 2-D array at index ``k`` of ``axis``."""
    kept = 1 - axis  # the axis that the view runs along

    def typer(typingctx: Any, a: Any, k: Any) -> Any:  # noqa: ARG001
        if not (isinstance(a, types.Array) and a.ndim == 2 and isinstance(k, types.Integer)):
            return None
        contiguous = axis == 0 and a.layout == "C"  # a row of a C-contiguous array
        signature = types.Array(a.dtype, 1, "C" if contiguous else "A")(a, types.intp)

        def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
            source = context.make_array(sig.args[0])(context, builder, args[0])
            view = context.make_array(sig.return_type)(context, builder)
            shape = cgutils.unpack_tuple(builder, source.shape, 2)  # type: ignore[no-untyped-call]
            strides = cgutils.unpack_tuple(builder, source.strides, 2)  # type: ignore[no-untyped-call]
            intp = context.get_value_type(types.intp)
            start = builder.add(
                builder.ptrtoint(source.data, intp), builder.mul(args[1], strides[axis])
            )
            context.populate_array(
                view,
                data=builder.inttoptr(start, source.data.type),
                shape=[shape[kept]],
                strides=[strides[kept]],
                itemsize=source.itemsize,
                meminfo=None,
            )
            return view._getvalue()

        return signature, codegen

    typer.__name__ = f"_borrowed_axis{axis}"
    return intrinsic(typer)


_row_view = _borrowed(0)
_column_view = _borrowed(1)


# not ``inline="always"``: inlined at numba-IR level into fused_chain's inlined analysis, its
# hits came out zero (numba 0.68.1; test_fused_chain_compiled_python_and_composable catches
# it); as a call, LLVM inlines it all the same
@overload(column)
def _column_compiled(parent: Any, position: Any) -> Any:  # noqa: ARG001
    def view(parent: Any, position: Any) -> Any:
        return _column_view(parent, position)

    return view


@overload(row)
def _row_compiled(parent: Any, position: Any) -> Any:  # noqa: ARG001
    def view(parent: Any, position: Any) -> Any:
        return _row_view(parent, position)

    return view


@overload(whole)
def _whole_compiled(parent: Any) -> Any:  # noqa: ARG001
    def view(parent: Any) -> Any:
        return _whole_view(parent)  # type: ignore[call-arg]  # an intrinsic

    return view

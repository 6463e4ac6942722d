"""Borrowed row and column views: the same elements as numpy's slices, compiled and in Python."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from rfpmt.dsp import _views as views


@numba.njit
def _gather(a: np.ndarray, columns: bool, out: np.ndarray) -> None:
    """Copy every column (or row) of ``a`` through its view into the rows of ``out``, then
    write ``k + 101`` into its second element through the view."""
    for k in range(out.shape[0]):
        view = views.column(a, k) if columns else views.row(a, k)
        for i in range(view.shape[0]):
            out[k, i] = view[i]
        view[1] = k + 101


def _gather_python(a: np.ndarray, columns: bool, out: np.ndarray) -> None:
    for k in range(out.shape[0]):
        view = views.column(a, k) if columns else views.row(a, k)
        out[k, : view.shape[0]] = view
        view[1] = k + 101


@pytest.mark.parametrize("dtype", [np.int16, np.uint64, np.float32, np.float64])
@pytest.mark.parametrize("layout", ["C", "F", "strided"])
@pytest.mark.parametrize("columns", [True, False])
def test_views_equal_numpy_slices(dtype: type, layout: str, columns: bool) -> None:
    rng = np.random.default_rng(20261214)
    base = rng.integers(1, 100, (13, 22)).astype(dtype)
    if layout == "F":
        base = np.asfortranarray(base)
    parent = base[1::2, ::3] if layout == "strided" else base  # (6, 8) or (13, 22)
    reference = parent.copy()
    expected = reference.T if columns else reference
    for function in (_gather, _gather_python):
        a = base.copy(order="K")[1::2, ::3] if layout == "strided" else parent.copy(order="K")
        out = np.zeros(expected.shape, dtype)
        function(a, columns, out)
        np.testing.assert_array_equal(out, expected)
        # the writes went to the parent, one per view, and nowhere else
        written = reference.copy()
        if columns:
            written[1, :] = np.arange(written.shape[1]) + 101
        else:
            written[:, 1] = np.arange(written.shape[0]) + 101
        np.testing.assert_array_equal(a, written)


@numba.njit
def _layouts(c: np.ndarray, f: np.ndarray) -> tuple[bool, bool, bool]:
    """Whether the views have unit stride where numpy's would (element strides)."""
    row_c = views.row(c, 2)
    column_c = views.column(c, 2)
    column_f = views.column(f, 2)
    return (
        row_c.strides[0] == c.itemsize,
        column_c.strides[0] == c.strides[0],
        column_f.strides[0] == f.itemsize,
    )


def test_view_strides() -> None:
    c = np.zeros((4, 5))
    assert _layouts(c, np.asfortranarray(c)) == (True, True, True)


@numba.njit
def _through_whole(a: np.ndarray, out: np.ndarray) -> None:
    """Read every element of ``a`` through its whole-array view, then double them through it."""
    view = views.whole(a)
    for i in range(view.shape[0]):
        for j in range(view.shape[1]):
            out[i, j] = view[i, j]
            view[i, j] *= 2


@pytest.mark.parametrize("layout", ["C", "F", "strided"])
def test_whole_view_is_the_array(layout: str) -> None:
    base = np.arange(60.0).reshape(6, 10)
    for function in (_through_whole, _through_whole.py_func):
        a = {"C": base.copy(), "F": np.asfortranarray(base), "strided": base.copy()[::2, 1::3]}[
            layout
        ]
        expected = a.copy()
        out = np.zeros(a.shape)
        function(a, out)
        np.testing.assert_array_equal(out, expected)
        np.testing.assert_array_equal(a, 2 * expected)  # the writes reached the array


def test_borrowed_slots_write_into_the_slots() -> None:
    from rfpmt.dsp.analysis import allocate, borrowed_slots

    @numba.njit
    def fill(slots: object) -> None:
        view = borrowed_slots(slots)
        view.time[1, 2] = 7.5
        view.flags[0, 1] = 3

    slots, _ = allocate(2, 4)
    fill(slots)
    assert slots.time[1, 2] == 7.5
    assert slots.flags[0, 1] == 3
    assert np.count_nonzero(slots.time) == 1
    assert np.count_nonzero(slots.flags) == 1

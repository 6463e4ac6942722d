"""The lane vectors of :mod:`rfpmt.dsp._lanes`: compiled against pure Python and numpy."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from numba.core.errors import TypingError

from rfpmt.dsp._lanes import LANES, absolute, convert, load, maximum, splat, store

SOURCES = [np.int16, np.uint16, np.int32, np.float32, np.float64]
KINDS = [np.float32, np.float64]


@numba.njit
def _load_store(source: np.ndarray, out: np.ndarray, kind: type) -> None:
    for i in range(source.shape[0]):
        for j in range(0, source.shape[1] - LANES + 1, 3):  # overlapping, unaligned vectors
            store(out, i, j, load(source, i, j, kind))


@numba.njit
def _arithmetic(a: np.ndarray, b: np.ndarray, c: float, out: np.ndarray) -> None:
    kind = out.dtype.type
    x = load(a, 0, 0, kind)
    y = load(b, 0, 0, kind)
    store(out, 0, 0, x + y)
    store(out, 1, 0, x - y)
    store(out, 2, 0, x * y)
    store(out, 3, 0, c * x - y * c)  # scalars on either side
    store(out, 4, 0, maximum(x, y))
    store(out, 5, 0, absolute(x - c))
    store(out, 6, 0, convert(convert(x, np.float64) * 3.0, kind))
    store(out, 7, 0, splat(c, kind) + 2.0)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("source", SOURCES)
def test_load_converts_like_astype_and_store_writes_only_its_lanes(
    source: type, kind: type
) -> None:
    rng = np.random.default_rng(7)
    info = np.iinfo(source) if np.issubdtype(source, np.integer) else None
    if info is not None:  # the whole range of the integers, both signs where there are
        values = rng.integers(info.min, info.max, (3, 40), endpoint=True).astype(source)
    else:
        values = rng.normal(0, 1e3, (3, 40)).astype(source)
    for function in (_load_store, _load_store.py_func):
        out = np.full((3, 40 + 5), np.nan, kind)  # wider than the source: untouched columns
        function(values, out, kind)
        last = (40 - LANES) // 3 * 3 + LANES  # the end of the last vector
        np.testing.assert_array_equal(out[:, :last], values[:, :last].astype(kind))
        assert np.isnan(out[:, last:]).all()


@pytest.mark.parametrize("kind", KINDS)
def test_arithmetic_compiled_equals_numpy(kind: type) -> None:
    rng = np.random.default_rng(8)
    a = rng.normal(0, 10, (1, LANES)).astype(kind)
    b = rng.normal(0, 10, (1, LANES)).astype(kind)
    c = kind(1.7)
    outs = []
    for function in (_arithmetic, _arithmetic.py_func):
        out = np.zeros((8, LANES), kind)
        function(a, b, c, out)
        outs.append(out)
    x, y = a[0].astype(float), b[0].astype(float)
    expected = [
        x + y,
        x - y,
        x * y,
        float(c) * x - y * float(c),
        np.maximum(x, y),
        np.abs(x - float(c)),
        x * 3.0,
        np.full(LANES, float(c) + 2.0),
    ]
    # one rounding of the working precision per operation (a fused multiply-add rounds once)
    rtol = 4 * np.finfo(kind).eps
    for out in outs:
        for row, value in zip(out, expected, strict=True):
            np.testing.assert_allclose(row, value, rtol=rtol, atol=rtol * 100)
    np.testing.assert_array_equal(outs[0][4], outs[1][4])  # maxima are exact


def test_recursion_in_registers_equals_a_loop() -> None:
    # a one-pole filter along the rows of a sample-major block, states in a vector: the use
    # the module is for (:func:`rfpmt.dsp._fused.tile_stats`)
    @numba.njit
    def smooth(block: np.ndarray, out: np.ndarray, pole: float) -> None:
        for w0 in range(0, block.shape[1], LANES):
            state = splat(0.0, np.float64)
            for t in range(block.shape[0]):
                state = state * pole + load(block, t, w0, np.float64)
                store(out, t, w0, state)

    rng = np.random.default_rng(9)
    block = rng.integers(-500, 500, (50, 2 * LANES)).astype(np.int16)
    out = np.zeros(block.shape)
    smooth(block, out, 0.9)
    reference = np.zeros(block.shape)
    state = np.zeros(block.shape[1])
    for t in range(block.shape[0]):
        state = state * 0.9 + block[t]
        reference[t] = state
    np.testing.assert_allclose(out, reference, rtol=1e-13, atol=1e-10)


def test_loads_need_c_contiguous_matrices() -> None:
    @numba.njit
    def first(array: np.ndarray) -> np.ndarray:
        out = np.zeros((1, LANES))
        store(out, 0, 0, load(array, 0, 0, np.float64))
        return out

    strided = np.zeros((2, 2 * LANES))[:, ::2]
    with pytest.raises(TypingError):
        first(strided)
    with pytest.raises(TypingError):
        first(np.zeros(LANES))  # one axis
    with pytest.raises(TypingError):
        first(np.zeros((1, LANES), np.complex128))  # neither integers nor floats
    np.testing.assert_array_equal(first(np.ones((1, LANES))), np.ones((1, LANES)))


NARROW = 8
"""A width other than :data:`LANES` (a global: a compile-time constant for numba)."""


@numba.njit
def _narrow(a: np.ndarray, c: float, out: np.ndarray) -> None:
    kind = out.dtype.type
    x = load(a, 0, 1, kind, NARROW)  # an unaligned start
    store(out, 0, 0, x * c + splat(1.0, kind, NARROW))
    store(out, 1, 2, maximum(absolute(x), splat(c, kind, 8)))  # a literal width
    store(out, 2, 0, convert(x, np.float64) - c)


@pytest.mark.parametrize("kind", KINDS)
def test_narrow_vectors_compiled_equal_numpy(kind: type) -> None:
    rng = np.random.default_rng(10)
    a = rng.normal(0, 10, (1, NARROW + 3)).astype(kind)
    x = a[0, 1 : 1 + NARROW].astype(float)
    c = 1.5
    for function in (_narrow, _narrow.py_func):
        out = np.full((3, NARROW + 4), np.nan, kind)
        function(a, c, out)
        rtol = 4 * np.finfo(kind).eps
        np.testing.assert_allclose(out[0, :NARROW], x * c + 1.0, rtol=rtol, atol=rtol * 10)
        np.testing.assert_array_equal(out[1, 2 : 2 + NARROW], np.maximum(np.abs(x), c))
        np.testing.assert_allclose(out[2, :NARROW], x - c, rtol=rtol, atol=rtol * 10)
        # a narrow vector writes its own lanes only
        assert np.isnan(out[0, NARROW:]).all()
        assert np.isnan(out[1, :2]).all()
        assert np.isnan(out[1, 2 + NARROW :]).all()


def test_widths_must_be_constants_and_agree() -> None:
    @numba.njit
    def mixed(array: np.ndarray) -> None:
        store(array, 0, 0, load(array, 0, 0, np.float64) + load(array, 0, 0, np.float64, 8))

    @numba.njit
    def variable(array: np.ndarray, width: int) -> None:
        store(array, 0, 0, load(array, 0, 0, np.float64, width))

    with pytest.raises(TypingError):
        mixed(np.zeros((1, LANES)))
    with pytest.raises(TypingError):
        variable(np.zeros((1, LANES)), 8)

    @numba.njit
    def empty(array: np.ndarray) -> None:
        store(array, 0, 0, splat(1.0, np.float64, 0))

    with pytest.raises(TypingError, match=r"width=0 must be at least 1"):
        empty(np.zeros((1, LANES)))

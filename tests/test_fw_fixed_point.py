"""Fixed-point helpers: rounding modes, saturation, wrap-around, overflow errors."""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rfpmt.firmware_models.errors import FirmwareValueError, FixedPointOverflowError
from rfpmt.firmware_models.fixed_point import (
    FixedFormat,
    Overflow,
    Rounding,
    _divide_array,
    _fit_array,
    add,
    divide,
    divide_round,
    fit_word,
    multiply,
    quantize,
    requantize,
    rounding_error_bound,
    shift_round,
    to_float,
)


def _exact_round(value: Fraction, rounding: Rounding) -> int:
    """Reference rounding of an exact rational (independent of the integer tricks)."""
    floor = math.floor(value)
    rest = value - floor
    if rounding == Rounding.TRUNCATE:
        return floor
    if rest > Fraction(1, 2):
        return floor + 1
    if rest < Fraction(1, 2):
        return floor
    if rounding == Rounding.HALF_UP:
        return floor + 1
    return floor + (floor % 2)


class TestShiftRound:
    @given(
        value=st.integers(-(1 << 40), 1 << 40),
        shift=st.integers(0, 20),
        rounding=st.sampled_from(list(Rounding)),
    )
    def test_matches_exact_rational_rounding(
        self, value: int, shift: int, rounding: Rounding
    ) -> None:
        assert shift_round(value, shift, int(rounding)) == _exact_round(
            Fraction(value, 1 << shift), rounding
        )

    def test_ties(self) -> None:
        # -1.5, -0.5, 0.5, 1.5, 2.5 with one fractional bit
        values = [-3, -1, 1, 3, 5]
        assert [shift_round(v, 1, Rounding.TRUNCATE) for v in values] == [-2, -1, 0, 1, 2]
        assert [shift_round(v, 1, Rounding.HALF_UP) for v in values] == [-1, 0, 1, 2, 3]
        assert [shift_round(v, 1, Rounding.HALF_EVEN) for v in values] == [-2, 0, 0, 2, 2]

    def test_negative_shift_multiplies(self) -> None:
        assert shift_round(-3, -4, Rounding.TRUNCATE) == -48

    def test_kernel_matches_py_func(self) -> None:
        for value in (-7, -4, 5, 6, 1 << 33):
            for mode in Rounding:
                assert shift_round(value, 2, int(mode)) == shift_round.py_func(value, 2, int(mode))


class TestDivideRound:
    @given(
        numerator=st.integers(-(1 << 40), 1 << 40),
        denominator=st.integers(1, 1 << 20),
        rounding=st.sampled_from(list(Rounding)),
    )
    def test_matches_exact_rational_rounding(
        self, numerator: int, denominator: int, rounding: Rounding
    ) -> None:
        expected = _exact_round(Fraction(numerator, denominator), rounding)
        assert divide_round(numerator, denominator, int(rounding)) == expected
        assert divide(np.array([numerator]), denominator, rounding)[0] == expected

    def test_kernel_matches_py_func(self) -> None:
        for num in (-9, 7, 10, 11):
            assert divide_round(num, 4, 2) == divide_round.py_func(num, 4, 2)

    def test_exceptions(self) -> None:
        with pytest.raises(FirmwareValueError, match="denominator=0"):
            divide(np.array([1]), 0, Rounding.TRUNCATE)


class TestFitWord:
    def test_saturate_signed_and_unsigned(self) -> None:
        assert fit_word(200, 8, True, False) == (127, True)
        assert fit_word(-200, 8, True, False) == (-128, True)
        assert fit_word(-1, 8, False, False) == (0, True)
        assert fit_word(300, 8, False, False) == (255, True)
        assert fit_word(-128, 8, True, False) == (-128, False)

    @given(value=st.integers(-(1 << 50), 1 << 50), bits=st.integers(2, 40))
    def test_wrap_is_modular(self, value: int, bits: int) -> None:
        wrapped, flag = fit_word(value, bits, True, True)
        assert (wrapped - value) % (1 << bits) == 0
        assert -(1 << (bits - 1)) <= wrapped < 1 << (bits - 1)
        assert flag == (wrapped != value)

    def test_kernel_matches_py_func(self) -> None:
        for value in (-300, -5, 99, 300):
            assert fit_word(value, 8, True, True) == fit_word.py_func(value, 8, True, True)


class TestFormat:
    def test_ranges(self) -> None:
        fmt = FixedFormat(12, 11)
        assert (fmt.min_code, fmt.max_code) == (-2048, 2047)
        assert fmt.lsb == 2.0**-11
        assert FixedFormat(8, signed=False).max_code == 255

    def test_exceptions(self) -> None:
        with pytest.raises(
            FirmwareValueError, match=r"bits=70 is out of range: allowed integers 2 to 62"
        ):
            FixedFormat(70)
        with pytest.raises(FirmwareValueError, match="frac=-1"):
            FixedFormat(8, -1)
        with pytest.raises(FirmwareValueError, match="bits=1"):
            FixedFormat(1, signed=True)


class TestQuantize:
    @given(
        value=st.floats(-1.0, 1.0, allow_nan=False),
        rounding=st.sampled_from(list(Rounding)),
    )
    def test_round_trip_within_rounding_bound(self, value: float, rounding: Rounding) -> None:
        fmt = FixedFormat(16, 12, rounding=rounding)
        codes, over = quantize([value], fmt)
        assert not over[0]
        error = (to_float(codes, fmt)[0] - value) / fmt.lsb
        assert abs(error) <= rounding_error_bound(rounding)
        if rounding == Rounding.TRUNCATE:
            assert error <= 0.0

    def test_saturation_and_flag(self) -> None:
        fmt = FixedFormat(8, 4, overflow=Overflow.SATURATE)
        codes, over = quantize([10.0, -10.0, 1.0], fmt)
        assert codes.tolist() == [127, -128, 16]
        assert over.tolist() == [True, True, False]

    def test_wrap(self) -> None:
        fmt = FixedFormat(8, 0, overflow=Overflow.WRAP)
        codes, over = quantize([130.0, -129.0], fmt)
        assert codes.tolist() == [130 - 256, -129 + 256]
        assert over.all()

    def test_raise(self) -> None:
        fmt = FixedFormat(8, 4, overflow=Overflow.RAISE)
        with pytest.raises(FixedPointOverflowError, match=r"adc: 1 value\(s\) overflow an? 8-bit"):
            quantize([0.5, 9.0], fmt, name="adc")

    def test_exceptions(self) -> None:
        with pytest.raises(FirmwareValueError, match="must be finite"):
            quantize([np.nan], FixedFormat(8))
        with pytest.raises(FirmwareValueError, match="integer codes"):
            requantize(np.array([0.5]), 0, FixedFormat(8))

    def test_empty(self) -> None:
        codes, over = quantize(np.zeros(0), FixedFormat(8))
        assert codes.shape == (0,)
        assert over.shape == (0,)


class TestArithmetic:
    def test_multiply_rounds_the_full_product(self) -> None:
        a = FixedFormat(12, 11)
        b = FixedFormat(9, 8, signed=False, rounding=Rounding.HALF_EVEN)
        out = FixedFormat(12, 11, rounding=Rounding.HALF_EVEN)
        x, _ = quantize([0.75, -0.5], a)
        f, _ = quantize([0.3], b)
        assert f.tolist() == [77]  # 76.8 rounded to nearest
        product, over = multiply(x, a, f, b, out)
        expected = [_exact_round(Fraction(int(v) * 77, 256), Rounding.HALF_EVEN) for v in x]
        assert product.tolist() == expected
        assert not over.any()

    def test_multiply_width_check(self) -> None:
        with pytest.raises(FirmwareValueError, match="does not fit an int64"):
            multiply([1], FixedFormat(40), [1], FixedFormat(40), FixedFormat(62))

    def test_add_aligns_binary_points_and_saturates(self) -> None:
        total, over = add([96], FixedFormat(8, 4), [3], FixedFormat(8, 1), FixedFormat(8, 4))
        # 6.0 + 1.5 = 7.5 is 120 with 4 fractional bits; 7.5 + 0.5 = 8.0 exceeds 127 / 16
        assert total.tolist() == [120]
        assert not over[0]
        total, over = add([120], FixedFormat(8, 4), [1], FixedFormat(8, 1), FixedFormat(8, 4))
        assert total.tolist() == [127]
        assert over[0]


def test_array_kernels_match_py_func() -> None:
    values = np.array([-300, -7, -6, 5, 6, 7, 1 << 33], dtype=np.int64)
    for mode in Rounding:
        for wrap in (False, True):
            compiled = _fit_array(values, 2, int(mode), 8, True, wrap)
            python = _fit_array.py_func(values, 2, int(mode), 8, True, wrap)
            assert compiled[0].tolist() == python[0].tolist()
            assert compiled[1].tolist() == python[1].tolist()
        assert (
            _divide_array(values, 3, int(mode)).tolist()
            == _divide_array.py_func(values, 3, int(mode)).tolist()
        )

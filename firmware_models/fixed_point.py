"""Fixed-point arithmetic shared by every firmware model: word widths, rounding, overflow.

A fixed-point word is an integer ``q`` (numpy ``int64``) with a :class:`FixedFormat`: ``bits``
in total (the sign bit included when ``signed``) and ``frac`` fractional bits, so that it stands
for the real value ``q * 2**-frac``. Floats appear only at the edges (:func:`quantize` turns a
physical value into a word, :func:`to_float` turns it back); every operation in between works on
integers, so a model built from these helpers is reproducible bit for bit on any machine and
matches the HDL that implements the same operations.

Rounding (:class:`Rounding`) applies whenever least-significant bits are dropped:

``TRUNCATE``
    drop the bits, which in two's complement is rounding towards minus infinity (``floor``);
    the cheapest in logic, bias -1/2 LSB, error in ``(-1, 0]`` LSB.
``HALF_UP``
    add half an LSB, then truncate: round half towards plus infinity; error in ``(-1/2, 1/2]``.
``HALF_EVEN``
    round half to even (convergent rounding): unbiased on ties; error in ``[-1/2, 1/2]``.

Overflow (:class:`Overflow`) applies when a result does not fit its word:

``SATURATE``
    clip to the most negative or most positive code;
``WRAP``
    keep the low ``bits`` bits (two's complement wrap-around, what an adder does by itself);
``RAISE``
    raise :class:`~rfpmt.firmware_models.errors.FixedPointOverflowError`.

The scalar kernels (:func:`shift_round`, :func:`divide_round`, :func:`fit_word`) are numba
kernels so that the streaming models call the very same code as the array helpers
(:func:`requantize`, :func:`quantize`, :func:`multiply`, :func:`add`, :func:`divide`).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

from rfpmt.core.numba_config import kernel
from rfpmt.core.typing import FloatArray, IntArray
from rfpmt.core.validation import check, integer
from rfpmt.firmware_models.errors import FirmwareValueError, FixedPointOverflowError

__all__ = [
    "MAX_BITS",
    "FixedFormat",
    "Overflow",
    "Rounding",
    "add",
    "divide",
    "divide_round",
    "fit_word",
    "multiply",
    "quantize",
    "requantize",
    "rounding_error_bound",
    "shift_round",
    "to_float",
]

MAX_BITS: Final = 62
"""Widest word a model may declare: products of two words must still fit an int64."""


class Rounding(enum.IntEnum):
    """Rounding mode applied when least-significant bits are dropped."""

    TRUNCATE = 0
    HALF_UP = 1
    HALF_EVEN = 2


class Overflow(enum.IntEnum):
    """Overflow policy when a value does not fit its word."""

    SATURATE = 0
    WRAP = 1
    RAISE = 2


@dataclass(frozen=True)
class FixedFormat:
    """Format of a fixed-point word.

    Attributes
    ----------
    bits : int
        Total word width in bits, sign bit included when ``signed`` (1 to :data:`MAX_BITS`).
    frac : int
        Number of fractional bits (0 to ``MAX_BITS``); the LSB weighs ``2**-frac``.
    signed : bool
        Two's complement when true, unsigned otherwise.
    rounding : Rounding
        Mode used when bits are dropped into this format.
    overflow : Overflow
        Policy when a value does not fit.
    """

    bits: int
    frac: int = 0
    signed: bool = True
    rounding: Rounding = Rounding.TRUNCATE
    overflow: Overflow = Overflow.SATURATE

    def __post_init__(self) -> None:
        check(
            self.bits, "bits", integer(2 if self.signed else 1, MAX_BITS), error=FirmwareValueError
        )
        check(self.frac, "frac", integer(0, MAX_BITS), error=FirmwareValueError)
        object.__setattr__(self, "rounding", Rounding(self.rounding))
        object.__setattr__(self, "overflow", Overflow(self.overflow))

    @property
    def min_code(self) -> int:
        """Most negative integer code (0 when unsigned)."""
        return -(1 << (self.bits - 1)) if self.signed else 0

    @property
    def max_code(self) -> int:
        """Most positive integer code."""
        return (1 << (self.bits - 1)) - 1 if self.signed else (1 << self.bits) - 1

    @property
    def lsb(self) -> float:
        """Weight of one least-significant bit, ``2**-frac``."""
        return float(2.0**-self.frac)


@kernel()
def shift_round(value: int, shift: int, rounding: int) -> int:
    """Divide an integer by ``2**shift`` with a rounding mode (integer arithmetic only).

    Parameters
    ----------
    value : int
        The integer to scale.
    shift : int
        Number of LSBs to drop (``> 0``); ``0`` returns ``value``, a negative shift multiplies
        by ``2**-shift``.
    rounding : int
        A :class:`Rounding` code.

    Returns
    -------
    int
        The rounded quotient.
    """
    if shift <= 0:
        return value << (-shift)
    quotient = value >> shift
    if rounding == 0:
        return quotient
    remainder = value - (quotient << shift)
    half = 1 << (shift - 1)
    if remainder > half or (remainder == half and (rounding == 1 or (quotient & 1) == 1)):
        return quotient + 1
    return quotient


@kernel()
def divide_round(numerator: int, denominator: int, rounding: int) -> int:
    """Integer division ``numerator / denominator`` (``denominator > 0``) with a rounding mode.

    ``TRUNCATE`` is floor division, as a restoring divider gives for a non-negative numerator.
    """
    quotient = numerator // denominator
    if rounding == 0:
        return quotient
    twice = 2 * (numerator - quotient * denominator)
    if twice > denominator or (twice == denominator and (rounding == 1 or (quotient & 1) == 1)):
        return quotient + 1
    return quotient


@kernel()
def fit_word(value: int, bits: int, signed: bool, wrap: bool) -> tuple[int, bool]:
    """Fit an integer into a word of ``bits`` bits, by saturation or by wrap-around.

    Parameters
    ----------
    value : int
        The integer to fit.
    bits : int
        Word width (sign included when ``signed``).
    signed : bool
        Two's complement word when true.
    wrap : bool
        Keep the low bits (wrap-around) when true, clip to the range otherwise.

    Returns
    -------
    tuple of (int, bool)
        The fitted code and whether ``value`` was out of range.
    """
    if signed:
        low = -(1 << (bits - 1))
        high = (1 << (bits - 1)) - 1
    else:
        low = 0
        high = (1 << bits) - 1
    if low <= value <= high:
        return value, False
    if not wrap:
        return (low if value < low else high), True
    masked = value & ((1 << bits) - 1)
    if signed and masked > high:
        masked -= 1 << bits
    return masked, True


@kernel()
def _fit_array(
    values: IntArray, shift: int, rounding: int, bits: int, signed: bool, wrap: bool
) -> tuple[IntArray, npt.NDArray[np.bool_]]:
    out = np.empty(values.size, dtype=np.int64)
    flags = np.zeros(values.size, dtype=np.bool_)
    for i in range(values.size):
        out[i], flags[i] = fit_word(shift_round(values[i], shift, rounding), bits, signed, wrap)
    return out, flags


def _as_codes(values: npt.ArrayLike, name: str) -> IntArray:
    array = np.asarray(values)
    if array.dtype.kind not in "iub":
        msg = f"{name} must be integer codes (int64); got dtype {array.dtype}"
        raise FirmwareValueError(msg)
    return array.astype(np.int64)


def requantize(
    codes: npt.ArrayLike,
    from_frac: int,
    fmt: FixedFormat,
    *,
    name: str = "value",
) -> tuple[IntArray, npt.NDArray[np.bool_]]:
    """Move integer codes with ``from_frac`` fractional bits into the format ``fmt``.

    Dropped LSBs are rounded with ``fmt.rounding``; values outside the word are handled by
    ``fmt.overflow``.

    Parameters
    ----------
    codes : array_like of int
        Input codes.
    from_frac : int
        Fractional bits of the input codes (0 to :data:`MAX_BITS`).
    fmt : FixedFormat
        Target format.
    name : str
        Name used in the overflow message.

    Returns
    -------
    values : ndarray of int64
        Codes in ``fmt``, same shape as the input.
    overflowed : ndarray of bool
        Where the rounded value did not fit (saturated or wrapped).

    Raises
    ------
    FixedPointOverflowError
        If ``fmt.overflow`` is ``RAISE`` and any value does not fit.
    """
    check(from_frac, "from_frac", integer(0, MAX_BITS), error=FirmwareValueError)
    array = _as_codes(codes, name)
    flat, flags = _fit_array(
        np.ascontiguousarray(array.ravel()),
        from_frac - fmt.frac,
        int(fmt.rounding),
        fmt.bits,
        fmt.signed,
        fmt.overflow == Overflow.WRAP,
    )
    if fmt.overflow == Overflow.RAISE and np.any(flags):
        _raise_overflow(array.ravel()[flags][0], from_frac, fmt, name, int(np.count_nonzero(flags)))
    return flat.reshape(array.shape), flags.reshape(array.shape)


def _raise_overflow(first: int, from_frac: int, fmt: FixedFormat, name: str, count: int) -> None:
    kind = "signed" if fmt.signed else "unsigned"
    msg = (
        f"{name}: {count} value(s) overflow a {fmt.bits}-bit {kind} word with {fmt.frac} "
        f"fractional bits (first: code {int(first)} with {from_frac} fractional bits = "
        f"{int(first) * 2.0**-from_frac!r}); valid range [{fmt.min_code * fmt.lsb!r}, "
        f"{fmt.max_code * fmt.lsb!r}]"
    )
    raise FixedPointOverflowError(msg)


def quantize(
    values: npt.ArrayLike, fmt: FixedFormat, *, name: str = "value"
) -> tuple[IntArray, npt.NDArray[np.bool_]]:
    """Convert real values to fixed-point codes (the float-to-word edge of a model).

    Parameters
    ----------
    values : array_like of float
        Real values in the units the format's LSB is counted in.
    fmt : FixedFormat
        Target format; its rounding and overflow policy apply.
    name : str
        Name used in error messages.

    Returns
    -------
    codes : ndarray of int64
        ``round(values * 2**frac)`` fitted to the word.
    overflowed : ndarray of bool
        Where the value did not fit.

    Raises
    ------
    FirmwareValueError
        For non-finite values.
    FixedPointOverflowError
        If ``fmt.overflow`` is ``RAISE`` and any value does not fit.
    """
    array = np.asarray(values, dtype=np.float64)
    if not np.all(np.isfinite(array)):
        first = array[~np.isfinite(array)].flat[0]
        msg = f"{name} must be finite to be quantised; got {first!r}"
        raise FirmwareValueError(msg)
    scaled = np.ldexp(array, fmt.frac)
    if fmt.rounding == Rounding.TRUNCATE:
        rounded = np.floor(scaled)
    elif fmt.rounding == Rounding.HALF_UP:
        rounded = np.floor(scaled + 0.5)
    else:
        rounded = np.rint(scaled)
    limit = 2.0**MAX_BITS
    clipped = np.clip(rounded, -limit, limit).astype(np.int64)
    return requantize(clipped, fmt.frac, fmt, name=name)


def to_float(codes: npt.ArrayLike, fmt: FixedFormat) -> FloatArray:
    """Real value of fixed-point codes, ``codes * 2**-frac`` (the word-to-float edge)."""
    return np.ldexp(_as_codes(codes, "codes").astype(np.float64), -fmt.frac)


def rounding_error_bound(rounding: Rounding) -> float:
    """Largest magnitude of the rounding error of one operation, in LSBs of the result.

    1 for ``TRUNCATE`` (the error lies in ``(-1, 0]``), 1/2 for the two round-to-nearest modes.
    """
    return 1.0 if Rounding(rounding) == Rounding.TRUNCATE else 0.5


def multiply(
    a: npt.ArrayLike,
    fmt_a: FixedFormat,
    b: npt.ArrayLike,
    fmt_b: FixedFormat,
    out: FixedFormat,
    *,
    name: str = "product",
) -> tuple[IntArray, npt.NDArray[np.bool_]]:
    """Multiply two fixed-point words and round the full product into ``out``.

    The full product has ``fmt_a.bits + fmt_b.bits`` bits and ``fmt_a.frac + fmt_b.frac``
    fractional bits (exact in int64 since both widths are at most 31 here); it is then moved to
    ``out`` by :func:`requantize`.

    Raises
    ------
    FirmwareValueError
        If the full product would not fit an int64 (``fmt_a.bits + fmt_b.bits > 63``) or has
        more than :data:`MAX_BITS` fractional bits.
    FixedPointOverflowError
        If ``out.overflow`` is ``RAISE`` and a product does not fit.
    """
    if fmt_a.bits + fmt_b.bits > 63 or fmt_a.frac + fmt_b.frac > MAX_BITS:
        msg = (
            f"multiply: a {fmt_a.bits}-bit by {fmt_b.bits}-bit product does not fit an int64 "
            f"(sum of widths must be <= 63, of fractional bits <= {MAX_BITS})"
        )
        raise FirmwareValueError(msg)
    product = _as_codes(a, "a") * _as_codes(b, "b")
    return requantize(product, fmt_a.frac + fmt_b.frac, out, name=name)


def add(
    a: npt.ArrayLike,
    fmt_a: FixedFormat,
    b: npt.ArrayLike,
    fmt_b: FixedFormat,
    out: FixedFormat,
    *,
    name: str = "sum",
) -> tuple[IntArray, npt.NDArray[np.bool_]]:
    """Add two fixed-point words (binary points aligned exactly) and fit the sum into ``out``.

    Raises
    ------
    FixedPointOverflowError
        If ``out.overflow`` is ``RAISE`` and a sum does not fit.
    """
    frac = max(fmt_a.frac, fmt_b.frac)
    total = (_as_codes(a, "a") << (frac - fmt_a.frac)) + (_as_codes(b, "b") << (frac - fmt_b.frac))
    return requantize(total, frac, out, name=name)


@kernel()
def _divide_array(numerators: IntArray, denominator: int, rounding: int) -> IntArray:
    out = np.empty(numerators.size, dtype=np.int64)
    for i in range(numerators.size):
        out[i] = divide_round(numerators[i], denominator, rounding)
    return out


def divide(codes: npt.ArrayLike, denominator: int, rounding: Rounding) -> IntArray:
    """Divide integer codes by a positive integer constant with a rounding mode.

    Parameters
    ----------
    codes : array_like of int
        Numerators.
    denominator : int
        Positive divisor (a constant of the design, e.g. the number of averaged channels).
    rounding : Rounding
        Rounding of the quotient (``TRUNCATE`` is floor division).

    Returns
    -------
    ndarray of int64
        Quotients, same shape as ``codes``.

    Raises
    ------
    FirmwareValueError
        If ``denominator`` is not a positive integer or the codes are not integers.
    """
    check(denominator, "denominator", integer(1, 1 << MAX_BITS), error=FirmwareValueError)
    array = _as_codes(codes, "codes")
    flat = _divide_array(np.ascontiguousarray(array.ravel()), denominator, int(rounding))
    return flat.reshape(array.shape)

"""Validators of values: type, unit, range and finiteness, checked before any work.

Each factory (:func:`number`, :func:`integer`, :func:`positive`, :func:`quantity`,
:func:`choice`, :func:`text`, :func:`path`) returns a :class:`Validator`. Called on the text of
a command-line option (or a configuration value) it returns the number or string and raises
:class:`OptionError` naming what is allowed; it is an ``argparse`` ``type``, and argparse puts
the option's name in front of the message. Library code checks values that are already
numbers with :func:`check` (value, name, rule and the room's own exception). The validator
also carries its range (``low`` and ``high`` of :class:`Validator`) so that a test can
derive from the parser which values each option must refuse.

>>> integer(low=1)("12")
12
>>> quantity("frequency", low=0.0, low_open=True, unit="MHz")("0 MHz")
Traceback (most recent call last):
...
rfpmt.core.validation.OptionError: '0 MHz' is out of range: allowed > 0 MHz
"""

from __future__ import annotations

import argparse
import math
import operator
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from rfpmt.core.errors import ConfigError
from rfpmt.core.units import parse_quantity

__all__ = [
    "LARGEST_INTEGER",
    "Kind",
    "OptionError",
    "OutputExistsError",
    "Validator",
    "check",
    "checked",
    "choice",
    "integer",
    "number",
    "path",
    "positive",
    "quantity",
    "text",
    "utf8_text",
]

Kind = Literal["integer", "number", "quantity", "text", "path", "choice"]

LARGEST_INTEGER = 2**63 - 1
"""Upper bound of an integer option without a bound of its own (int64)."""


class OptionError(ConfigError, argparse.ArgumentTypeError):
    """An option's value is of the wrong type, unit or range (a usage error)."""


class OutputExistsError(ConfigError):
    """An output exists (and ``--force`` was not given), or it is one of the inputs."""


def utf8_text(text: str) -> str:
    """Return ``text`` if it is valid UTF-8 (argv decoded with surrogate escapes is not).

    Raises
    ------
    OptionError
        If ``text`` holds undecodable bytes (lone surrogates).
    """
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        shown = text.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
        msg = f"{shown!r} is not valid UTF-8 text"
        raise OptionError(msg) from None
    return text


@dataclass(frozen=True)
class Validator:
    """A parser of one option value with its allowed range.

    Attributes
    ----------
    kind : {"integer", "number", "quantity", "text", "path", "choice"}
        What the value is.
    low, high : float or None
        Bounds of a numeric value, in the value's internal (hepunits) units.
    low_open, high_open : bool
        Whether a bound is excluded.
    dimension : str or None
        The dimension of a quantity (``"time"``, ``"frequency"``, ...).
    unit : str
        Unit symbol in which the bounds are shown (a quantity).
    choices : tuple of str
        The allowed words of a ``"choice"``.
    bare_unit : str or None
        A quantity that also takes a bare number reads it in this unit (e.g. ``"MeV/c"``).
    """

    kind: Kind
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    dimension: str | None = None
    unit: str = ""
    choices: tuple[str, ...] = ()
    bare_unit: str | None = None

    def __call__(self, text: str) -> Any:
        """Parse and check ``text``; raise :class:`OptionError` naming the allowed values."""
        text = utf8_text(str(text))
        if self.kind in ("text", "path"):
            if not text.strip():
                msg = f"{text!r}: an empty {self.kind} is not allowed"
                raise OptionError(msg)
            return Path(text) if self.kind == "path" else text
        if self.kind == "choice":
            if text not in self.choices:
                msg = f"{text!r} is not one of {', '.join(self.choices)}"
                raise OptionError(msg)
            return text
        value = self._number(text)
        if not math.isfinite(value):
            msg = f"{text!r} is not a finite number: allowed {self.range_text()}"
            raise OptionError(msg)
        if not self.contains(value):
            msg = f"{text!r} is out of range: allowed {self.range_text()}"
            raise OptionError(msg)
        return int(value) if self.kind == "integer" else value

    def _number(self, text: str) -> float:
        if self.kind == "quantity":
            assert self.dimension is not None
            if self.bare_unit is not None:
                try:
                    return float(text) * parse_quantity(f"1 {self.bare_unit}", self.dimension)
                except ValueError:
                    pass
            try:
                return parse_quantity(text, self.dimension, name="value")
            except ValueError as error:
                if _bare_number(text):  # '1e6' would read as 1 of the unknown unit 'e6'
                    example = f" (e.g. '{text.strip()} {self.unit}')" if self.unit else ""
                    msg = f"{text!r} needs a unit of {self.dimension}{example}"
                    raise OptionError(msg) from None
                raise OptionError(str(error).removeprefix("value=")) from None
        try:
            value = float(text.replace("_", "")) if self.kind == "number" else _integer(text)
        except (ValueError, OverflowError):
            noun = "an integer" if self.kind == "integer" else "a number"
            msg = f"{text!r} is not {noun}: allowed {self.range_text()}"
            raise OptionError(msg) from None
        return value

    def contains(self, value: float) -> bool:
        """Whether ``value`` (internal units) lies in the allowed range."""
        if self.low is not None and (value < self.low or (self.low_open and value == self.low)):
            return False
        return not (
            self.high is not None and (value > self.high or (self.high_open and value == self.high))
        )

    def range_text(self) -> str:
        """The allowed range in words, e.g. ``"> 0 MHz"`` or ``"integers 1 to 32"``."""
        scale = parse_quantity(f"1 {self.unit}", self.dimension) if self.dimension else 1.0
        unit = f" {self.unit}" if self.unit else ""

        def shown(bound: float) -> str:
            if self.kind == "integer":
                return str(int(bound))
            return f"{bound / scale:g}{unit}"

        noun = "integers " if self.kind == "integer" else ""
        high = None if self.high == LARGEST_INTEGER else self.high  # int64: no bound of its own
        if self.low is not None and high is not None:
            if not (self.low_open or self.high_open):
                return f"{noun}{shown(self.low)} to {shown(high)}"
            lower = ">" if self.low_open else ">="
            upper = "<" if self.high_open else "<="
            return f"{noun}{lower} {shown(self.low)} and {upper} {shown(high)}"
        if self.low is not None:
            return f"{noun}{'>' if self.low_open else '>='} {shown(self.low)}"
        if high is not None:
            return f"{noun}{'<' if self.high_open else '<='} {shown(high)}"
        return f"any finite {'integer' if self.kind == 'integer' else 'number'}{unit}"


def _bare_number(text: str) -> bool:
    """Whether ``text`` is a finite number without a unit (``"5"``, ``"1e6"``)."""
    try:
        return math.isfinite(float(text))
    except ValueError:
        return False


def _integer(text: str) -> int:
    """An integer from ``"12"``, ``"1e6"`` or ``"1_000"``; a fraction is not one."""
    cleaned = text.strip().replace("_", "")
    try:
        return int(cleaned)
    except ValueError:
        value = float(cleaned)
    if not math.isfinite(value):
        return int(value)  # OverflowError or ValueError: reported by the caller
    if value != math.floor(value):
        raise ValueError(text)
    return int(value)


def integer(low: int | None = None, high: int | None = LARGEST_INTEGER) -> Validator:
    """An integer option in ``low..high`` (both included); accepts ``"1e6"`` and ``"1_000"``.

    Examples
    --------
    >>> integer(1, 32)("1e1")
    10
    >>> integer(1, 32)("2.5")
    Traceback (most recent call last):
    ...
    rfpmt.core.validation.OptionError: '2.5' is not an integer: allowed integers 1 to 32
    """
    return Validator("integer", low=low, high=high)


def number(
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> Validator:
    """A finite dimensionless number in the given range."""
    return Validator("number", low=low, high=high, low_open=low_open, high_open=high_open)


def positive(high: float | None = None) -> Validator:
    """A finite number > 0 (and <= ``high``)."""
    return number(0.0, high, low_open=True)


def quantity(
    dimension: str,
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    high_open: bool = False,
    unit: str = "",
    bare_unit: str | None = None,
) -> Validator:
    """A number with a unit of ``dimension`` (``"2 ns"``), bounds in hepunits base units.

    ``unit`` is the symbol the bounds are shown in (default: the base unit); with
    ``bare_unit`` a bare number is read in that unit.

    Examples
    --------
    >>> from hepunits import ns
    >>> window = quantity("time", low=0.0, low_open=True, unit="ns")
    >>> window("2.5 ns") / ns
    2.5
    >>> window("5")
    Traceback (most recent call last):
    ...
    rfpmt.core.validation.OptionError: '5' needs a unit of time (e.g. '5 ns')
    >>> quantity("momentum", bare_unit="MeV/c")("120")
    120.0
    """
    return Validator(
        "quantity",
        low=low,
        high=high,
        low_open=low_open,
        high_open=high_open,
        dimension=dimension,
        unit=unit,
        bare_unit=bare_unit,
    )


def text() -> Validator:
    """A non-empty UTF-8 string (an address, a name)."""
    return Validator("text")


def path() -> Validator:
    """A non-empty UTF-8 file or folder name, as a :class:`~pathlib.Path` (existence is
    checked where it is used)."""
    return Validator("path")


def choice(words: Sequence[str]) -> Validator:
    """One of ``words`` (for values that argparse's ``choices`` cannot check, e.g. lists).

    Examples
    --------
    >>> choice(["pair", "triplet"])("pair")
    'pair'
    >>> check("quad", "setup", choice(["pair", "triplet"]))
    Traceback (most recent call last):
    ...
    rfpmt.core.validation.OptionError: setup='quad' is not one of pair, triplet
    """
    return Validator("choice", choices=tuple(words))


def check(
    value: Any, name: str, validator: Validator, *, error: type[Exception] = OptionError
) -> Any:
    """Check a value that did not come as text: a library argument, a default, a setting.

    The library's counterpart of calling ``validator`` on a string: one rule, one wording.

    Parameters
    ----------
    value : float, int or str
        The value, in internal (hepunits) units.
    name : str
        The argument's name, shown in the message.
    validator : Validator
        The rule (:func:`number`, :func:`integer`, :func:`positive`, :func:`quantity`,
        :func:`choice`, ...).
    error : type of Exception
        The exception to raise (a room's own, e.g. a ``ValueError`` subclass); it is called
        with the message.

    Returns
    -------
    float, int or str
        ``value`` unchanged (a quantity or number as given, an integer as ``int``). An
        integer rule takes ``int`` and numpy integers only (not a bool, not ``2.0``).

    Raises
    ------
    OptionError (or ``error``)
        Naming ``name``, the value (in ``validator.unit``, if it has one) and what is allowed.

    Examples
    --------
    >>> check(2.5, "gap", positive())
    2.5
    >>> check(0.0, "gap", positive(), error=ValueError)
    Traceback (most recent call last):
    ...
    ValueError: gap=0.0 is out of range: allowed > 0
    >>> check(2.0, "order", integer(1, 8))
    Traceback (most recent call last):
    ...
    rfpmt.core.validation.OptionError: order=2.0 is not an integer: allowed integers 1 to 8
    >>> from hepunits import ns
    >>> check(-1.0 * ns, "tau", quantity("time", low=0.0, unit="ns"))
    Traceback (most recent call last):
    ...
    rfpmt.core.validation.OptionError: tau=-1 ns is out of range: allowed >= 0 ns
    """
    if validator.kind == "choice":
        if value not in validator.choices:
            msg = f"{name}={value!r} is not one of {', '.join(validator.choices)}"
            raise error(msg)
        return value
    if validator.kind in ("text", "path"):
        if not str(value).strip():
            msg = f"{name}={value!r}: an empty {validator.kind} is not allowed"
            raise error(msg)
        return value
    try:
        if validator.kind == "integer":  # an int or numpy integer, not a bool or a float
            number: float = operator.index(value)
            if isinstance(value, bool):
                raise TypeError(value)
        else:
            number = float(value)
    except (TypeError, ValueError):
        noun = "an integer" if validator.kind == "integer" else "a number"
        msg = f"{name}={_shown(value, validator)} is not {noun}: allowed {validator.range_text()}"
        raise error(msg) from None
    if not math.isfinite(number):
        shown = _shown(value, validator)
        msg = f"{name}={shown} is not a finite number: allowed {validator.range_text()}"
        raise error(msg)
    if not validator.contains(number):
        msg = f"{name}={_shown(value, validator)} is out of range: allowed {validator.range_text()}"
        raise error(msg)
    return int(number) if validator.kind == "integer" else value


def _shown(value: Any, validator: Validator) -> str:
    """``value`` as a message shows it: in the validator's unit, if it has one."""
    if validator.dimension is None or not validator.unit:
        return repr(value)
    try:
        scale = parse_quantity(f"1 {validator.unit}", validator.dimension)
        return f"{float(value) / scale:g} {validator.unit}"
    except (TypeError, ValueError):
        return repr(value)


def checked(parse: Callable[[str], Any], name: str) -> Callable[[str], Any]:
    """Wrap a custom parser so that non-UTF-8 text and a ``ValueError`` are an OptionError."""

    def wrapper(text: str) -> Any:
        try:
            return parse(utf8_text(text))
        except argparse.ArgumentTypeError:
            raise
        except ValueError as error:
            raise OptionError(str(error)) from None

    wrapper.__name__ = name
    return wrapper

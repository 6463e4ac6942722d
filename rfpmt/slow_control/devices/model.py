"""The base of the device models: simulated and wall clocks, :class:`DeviceModel`, shared codes.

Models live in simulated time: absolute times are float64 ns (hepunits) handed in by the caller.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from typing import Final, Protocol

from hepunits import kelvin, ms

from rfpmt.slow_control.errors import DeviceValueError, SetValueLimitError

ObjectKey = tuple[int, int]
EmcyListener = Callable[[int, bytes], None]
StepListener = Callable[[float], None]
Number = int | float

CELSIUS_ZERO: Final[float] = 273.15 * kelvin
EMCY_RESET: Final[int] = 0x0000
EMCY_OVER_CURRENT: Final[int] = 0x2310  # CiA 301: continuous over-current, device output side
EMCY_EXTERNAL: Final[int] = 0x9000  # CiA 301: external error (interlock chain)
EMCY_PLL_UNLOCK: Final[int] = 0xFF10  # device specific: PLL lost lock to the master reference
EMCY_GROUP_HELD: Final[int] = 0xFF20  # device specific: the MCP group held a channel back

ERROR_GENERIC: Final[int] = 0x01
ERROR_CURRENT: Final[int] = 0x02
ERROR_VOLTAGE: Final[int] = 0x04
ERROR_TEMPERATURE: Final[int] = 0x08
ERROR_MANUFACTURER: Final[int] = 0x80


class Clock(Protocol):
    """Source of absolute time in ns."""

    def now(self) -> float:
        """Return the present time in ns."""
        ...


class SimulatedClock:
    """A clock that only moves when told to: deterministic tests of ramps and trips.

    Parameters
    ----------
    start : float
        Initial time in ns.
    """

    def __init__(self, start: float = 0.0) -> None:
        self._time = float(start)
        self._lock = threading.Lock()

    def now(self) -> float:
        """Return the present simulated time in ns."""
        with self._lock:
            return self._time

    def advance(self, duration: float) -> float:
        """Move the clock forward by ``duration`` (ns, >= 0) and return the new time."""
        if not duration >= 0:
            msg = f"duration={duration / ms} ms must be >= 0"
            raise DeviceValueError(msg)
        with self._lock:
            self._time += duration
            return self._time


class WallClock:
    """Monotonic wall-clock time in ns, for crates that run in real time."""

    def now(self) -> float:
        """Return ``time.monotonic()`` in ns."""
        return time.monotonic_ns() * 1.0


class DeviceModel:
    """Common machinery: time keeping, locking, EMCY listeners, error register.

    Subclasses implement ``_step`` (advance the state by at most ``duration`` and return the time
    actually advanced, so they can stop exactly at an event), ``_max_step``, ``read``, ``_write``,
    ``_reset`` and ``error_register``.
    """

    #: object indices whose values this model owns (the rest is plain object-dictionary storage)
    indices: frozenset[int] = frozenset()
    #: indices of the device's limits (ratings): the node accepts them in PRE-OPERATIONAL only
    configuration_indices: frozenset[int] = frozenset()

    def __init__(self, defaults: Mapping[ObjectKey, Number]) -> None:
        self.lock = threading.RLock()
        self.time: float | None = None
        self._defaults = dict(defaults)
        self._emcy_listeners: list[EmcyListener] = []
        self._step_listeners: list[StepListener] = []
        self._last_error_register = 0
        self._reset()

    def add_emcy_listener(self, listener: EmcyListener) -> None:
        """Call ``listener(code, vendor_data)`` on every emergency event."""
        self._emcy_listeners.append(listener)

    def add_step_listener(self, listener: StepListener) -> None:
        """Call ``listener(t)`` at the end of every integration step (model time ``t``, ns)."""
        self._step_listeners.append(listener)

    def _emcy(self, code: int, data: bytes = b"") -> None:
        for listener in self._emcy_listeners:
            listener(code, data)

    def _error_changed(self) -> None:
        register = self.error_register
        if register == 0 and self._last_error_register != 0:
            self._emcy(EMCY_RESET)
        self._last_error_register = register

    @property
    def error_register(self) -> int:
        """CiA 301 error register (object 0x1001) bits."""
        raise NotImplementedError

    def advance_to(self, t: float) -> None:
        """Integrate the dynamics up to absolute time ``t`` (ns); earlier times are ignored."""
        with self.lock:
            if self.time is None:
                self.time = t
                return
            while self.time < t:
                remaining = t - self.time
                taken = self._step(min(remaining, self._max_step()))
                self.time = t if taken >= remaining else self.time + taken
                self._after_step()
                for listener in self._step_listeners:
                    listener(self.time)

    def read_at(self, t: float, index: int, subindex: int) -> Number:
        """Advance to ``t`` and read one object in its EDS units."""
        with self.lock:
            self.advance_to(t)
            return self.read(index, subindex)

    def write_at(self, t: float, index: int, subindex: int, value: Number) -> None:
        """Advance to ``t`` and write one object (value already range-checked against the EDS).

        Raises
        ------
        DeviceStateError
            If the device refuses the value in its present state.
        SetValueLimitError
            If the value is beyond a limit the device holds (:meth:`check`); the refusal is
            noted as for an out-of-range value (:meth:`refuse_input`).
        """
        with self.lock:
            self.advance_to(t)
            try:
                self.check(index, subindex, value)
            except SetValueLimitError:
                self.refuse_input(index, subindex)
                raise
            self._write(index, subindex, value)
            self._error_changed()

    def check(self, index: int, subindex: int, value: Number) -> None:
        """Refuse a value (EDS units) that the device would refuse now; change nothing.

        Raises
        ------
        SetValueLimitError
            If the value is above (or, for a limit itself, below) what the device allows now.
        DeviceStateError
            If the device cannot take the value in its present state (e.g. switching on an HV
            channel whose trip is latched), so that a PDO refused for one of its values
            applies none of them.
        """
        del index, subindex, value

    def reset(self) -> None:
        """Return to the power-on state (NMT reset node)."""
        with self.lock:
            self._reset()
            self._error_changed()

    def refuse_input(self, index: int, subindex: int) -> None:
        """Note that a set value for ``(index, subindex)`` was refused (out of range)."""
        del index, subindex

    def read(self, index: int, subindex: int) -> Number:
        """Value of one object in its EDS units at the present model time."""
        raise NotImplementedError

    def _write(self, index: int, subindex: int, value: Number) -> None:
        raise NotImplementedError

    def _reset(self) -> None:
        raise NotImplementedError

    def _max_step(self) -> float:
        raise NotImplementedError

    def _step(self, duration: float) -> float:
        raise NotImplementedError

    def _after_step(self) -> None:
        """Hook run once the model time has moved to the end of a step."""


def relax(value: float, target: float, duration: float, tau: float) -> float:
    """Exact first-order relaxation of ``value`` towards ``target`` over ``duration``."""
    return target + (value - target) * math.exp(-duration / tau)


def crossing_time(start: float, target: float, level: float, tau: float) -> float:
    """Time at which a first-order relaxation from ``start`` to ``target`` crosses ``level``."""
    return tau * math.log((start - target) / (level - target))

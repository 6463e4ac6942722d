"""The environment monitor model: temperatures, vacuum, door, emergency stop, interlock chain."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Final

from hepunits import kelvin, millibar, s

from rfpmt.slow_control.devices.model import (
    CELSIUS_ZERO,
    EMCY_EXTERNAL,
    ERROR_GENERIC,
    ERROR_MANUFACTURER,
    ERROR_TEMPERATURE,
    DeviceModel,
    Number,
    ObjectKey,
    crossing_time,
    relax,
)
from rfpmt.slow_control.errors import DeviceStateError, DeviceValueError

ENV_SENSORS: Final[tuple[str, ...]] = ("photocathode", "MCP", "RF driver", "rack")
ENV_TEMPERATURE, ENV_PRESSURE = 0x2000, 0x2010
ENV_INPUTS, ENV_CHAIN = 0x2020, 0x2021
ENV_PRESSURE_LIMIT, ENV_TEMPERATURE_LIMIT, ENV_RESET = 0x2022, 0x2023, 0x2024

ENV_VACUUM_OK: Final[int] = 0x01
ENV_TEMPERATURE_OK: Final[int] = 0x02
ENV_DOOR_CLOSED: Final[int] = 0x04
ENV_ESTOP_RELEASED: Final[int] = 0x08
ENV_ALL_OK: Final[int] = 0x0F


class Environment(DeviceModel):
    """Temperatures, vacuum pressure and a latching interlock chain.

    Temperatures and the pressure relax exponentially (time constants ``temperature_time`` and
    ``pressure_time``) towards targets that the simulation sets (:meth:`set_pressure_target`,
    :meth:`set_temperature_target`). The chain inputs are vacuum ok (p < threshold), temperature
    ok (every sensor < threshold), door closed and emergency stop released. The chain opens as
    soon as one input fails (EMCY 0x9000, vendor byte 0 = input bits), at the exact crossing
    time of the relaxation, and stays open until written 1 to the reset object with every input
    ok. Chain changes go to the listeners of :meth:`add_chain_listener` (the hard-wired HV
    interlock in a crate).

    Parameters
    ----------
    defaults : mapping
        Power-on values in EDS units (temperatures 0x2000, pressure 0x2010, thresholds).
    temperature_time, pressure_time : float
        Relaxation time constants (ns).
    """

    indices = frozenset(
        {
            ENV_TEMPERATURE,
            ENV_PRESSURE,
            ENV_INPUTS,
            ENV_CHAIN,
            ENV_PRESSURE_LIMIT,
            ENV_TEMPERATURE_LIMIT,
            ENV_RESET,
        }
    )

    def __init__(
        self,
        defaults: Mapping[ObjectKey, Number],
        temperature_time: float = 60 * s,
        pressure_time: float = 10 * s,
    ) -> None:
        self.temperature_time = temperature_time
        self.pressure_time = pressure_time
        self._chain_listeners: list[Callable[[bool, float], None]] = []
        super().__init__(defaults)

    def _reset(self) -> None:
        self.temperatures = [
            float(self._defaults[(ENV_TEMPERATURE, n)]) * kelvin + CELSIUS_ZERO
            for n in range(1, len(ENV_SENSORS) + 1)
        ]
        self.temperature_targets = list(self.temperatures)
        self.pressure = float(self._defaults[(ENV_PRESSURE, 0)]) * millibar
        self.pressure_target = self.pressure
        self.pressure_limit = float(self._defaults[(ENV_PRESSURE_LIMIT, 0)]) * millibar
        self.temperature_limit = (
            float(self._defaults[(ENV_TEMPERATURE_LIMIT, 0)]) * kelvin + CELSIUS_ZERO
        )
        self.door_closed = True
        self.estop_released = True
        self.chain_closed = self.inputs == ENV_ALL_OK

    def add_chain_listener(self, listener: Callable[[bool, float], None]) -> None:
        """Call ``listener(closed, t)`` whenever the chain opens or closes."""
        self._chain_listeners.append(listener)

    @property
    def inputs(self) -> int:
        """Interlock input bits (1 = ok)."""
        bits = 0
        if self.pressure < self.pressure_limit:
            bits |= ENV_VACUUM_OK
        if all(t < self.temperature_limit for t in self.temperatures):
            bits |= ENV_TEMPERATURE_OK
        if self.door_closed:
            bits |= ENV_DOOR_CLOSED
        if self.estop_released:
            bits |= ENV_ESTOP_RELEASED
        return bits

    @property
    def error_register(self) -> int:
        register = 0
        if not self.chain_closed:
            register |= ERROR_GENERIC | ERROR_MANUFACTURER
        if not self.inputs & ENV_TEMPERATURE_OK:
            register |= ERROR_GENERIC | ERROR_TEMPERATURE
        return register

    def read(self, index: int, subindex: int) -> Number:
        if index == ENV_TEMPERATURE:
            if not 1 <= subindex <= len(ENV_SENSORS):
                msg = f"temperature sensor sub-index {subindex} is not in 1..{len(ENV_SENSORS)}"
                raise DeviceValueError(msg)
            return (self.temperatures[subindex - 1] - CELSIUS_ZERO) / kelvin
        values: dict[int, Callable[[], Number]] = {
            ENV_PRESSURE: lambda: self.pressure / millibar,
            ENV_INPUTS: lambda: self.inputs,
            ENV_CHAIN: lambda: int(self.chain_closed),
            ENV_PRESSURE_LIMIT: lambda: self.pressure_limit / millibar,
            ENV_TEMPERATURE_LIMIT: lambda: (self.temperature_limit - CELSIUS_ZERO) / kelvin,
            ENV_RESET: lambda: 0,
        }
        return values[index]()

    def _write(self, index: int, subindex: int, value: Number) -> None:
        del subindex
        if index == ENV_PRESSURE_LIMIT:
            self.pressure_limit = float(value) * millibar
        elif index == ENV_TEMPERATURE_LIMIT:
            self.temperature_limit = float(value) * kelvin + CELSIUS_ZERO
        elif index == ENV_RESET:
            if value:
                self._close_chain()
            return
        else:
            msg = f"environment object 0x{index:04X} is not writable"
            raise DeviceValueError(msg)
        self._check_chain()

    def _close_chain(self) -> None:
        inputs = self.inputs
        if inputs != ENV_ALL_OK:
            msg = f"interlock chain cannot be reset: inputs 0b{inputs:04b} are not all ok"
            raise DeviceStateError(msg)
        if not self.chain_closed:
            self.chain_closed = True
            self._notify_chain()

    def _check_chain(self) -> None:
        inputs = self.inputs
        if self.chain_closed and inputs != ENV_ALL_OK:
            self.chain_closed = False
            self._emcy(EMCY_EXTERNAL, bytes([inputs]))
            self._notify_chain()
        self._error_changed()

    def _notify_chain(self) -> None:
        t = self.time if self.time is not None else 0.0
        for listener in self._chain_listeners:
            listener(self.chain_closed, t)

    def _levels(self) -> list[tuple[float, float, float, float]]:
        """(value, target, threshold, tau) of every relaxing quantity with a threshold."""
        levels = [(self.pressure, self.pressure_target, self.pressure_limit, self.pressure_time)]
        levels += [
            (t, target, self.temperature_limit, self.temperature_time)
            for t, target in zip(self.temperatures, self.temperature_targets, strict=True)
        ]
        return levels

    def _max_step(self) -> float:
        moving = any(value != target for value, target, _, _ in self._levels())
        return math.inf if not moving else 10 * s

    def _step(self, duration: float) -> float:
        # stop exactly where a relaxation crosses its interlock threshold
        for value, target, level, tau in self._levels():
            after = relax(value, target, duration, tau)
            if (value < level) != (after < level) and value != target:
                # 1 ns past the crossing, so that the next step starts on the far side
                duration = min(duration, crossing_time(value, target, level, tau) + 1.0)
        self.pressure = relax(self.pressure, self.pressure_target, duration, self.pressure_time)
        if abs(self.pressure - self.pressure_target) <= 1e-9 * self.pressure_target:
            self.pressure = self.pressure_target
        for n, target in enumerate(self.temperature_targets):
            value = relax(self.temperatures[n], target, duration, self.temperature_time)
            self.temperatures[n] = target if abs(value - target) < 1e-9 * kelvin else value
        return duration

    def _after_step(self) -> None:
        self._check_chain()

    def set_pressure_target(self, pressure: float, t: float) -> None:
        """Let the pressure relax towards ``pressure`` (hepunits) from time ``t`` (ns) on."""
        if not pressure > 0:
            msg = f"pressure={pressure / millibar} mbar must be > 0"
            raise DeviceValueError(msg)
        with self.lock:
            self.advance_to(t)
            self.pressure_target = pressure

    def set_temperature_target(self, sensor: str | int, temperature: float, t: float) -> None:
        """Let one sensor's temperature (hepunits, K) relax towards ``temperature`` from ``t``."""
        number = sensor if isinstance(sensor, int) else None
        if isinstance(sensor, str) and sensor in ENV_SENSORS:
            number = ENV_SENSORS.index(sensor) + 1
        if number is None or not 1 <= number <= len(ENV_SENSORS):
            msg = f"sensor={sensor!r} is not a temperature sensor; use 1-4 or one of {ENV_SENSORS}"
            raise DeviceValueError(msg)
        with self.lock:
            self.advance_to(t)
            self.temperature_targets[number - 1] = temperature

    def set_door(self, closed: bool, t: float) -> None:
        """Open or close the enclosure door at time ``t`` (ns)."""
        with self.lock:
            self.advance_to(t)
            self.door_closed = closed
            self._check_chain()

    def set_emergency_stop(self, pressed: bool, t: float) -> None:
        """Press or release the emergency stop at time ``t`` (ns)."""
        with self.lock:
            self.advance_to(t)
            self.estop_released = not pressed
            self._check_chain()

"""The RF deflector driver model: master / divider, amplitude, phase offset, PLL lock."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

from hepunits import degree, hertz, ms, volt

from rfpmt.slow_control.devices.model import (
    EMCY_PLL_UNLOCK,
    ERROR_GENERIC,
    ERROR_MANUFACTURER,
    DeviceModel,
    Number,
    ObjectKey,
    relax,
)
from rfpmt.slow_control.errors import DeviceStateError, DeviceValueError, SetValueLimitError

RF_MASTER, RF_DIVIDER, RF_FREQUENCY = 0x2000, 0x2001, 0x2002
RF_AMPLITUDE_SET, RF_AMPLITUDE, RF_PHASE = 0x2010, 0x2011, 0x2012
RF_COMMAND, RF_LOCK, RF_REFERENCE, RF_LOCK_LOSSES = 0x2020, 0x2021, 0x2022, 0x2023
RF_AMPLITUDE_LIMIT = 0x2030


class RfDriver(DeviceModel):
    """RF deflector driver: output = master / divider, amplitude, phase offset, PLL lock.

    * the output frequency is the 2449 MHz master (object 0x2000) divided by the divider;
    * changing the divider is refused while the output is on; it relocks the PLL, which takes
      ``lock_time`` during which the output is muted (no EMCY: the relock was commanded);
    * losing the master reference unlocks the PLL, mutes the output, counts a lock loss and sends
      EMCY 0xFF10; when the reference returns the PLL relocks after ``lock_time`` and an EMCY
      error reset follows;
    * the measured amplitude follows the set amplitude with the time constant ``settle_time``
      while the output is on and locked;
    * the amplitude limit (object 0x2030, the deflector's rating; the node accepts it in
      PRE-OPERATIONAL only) refuses a larger set amplitude (:class:`SetValueLimitError`);
      lowering it clamps the set amplitude to it.

    Parameters
    ----------
    defaults : mapping
        Power-on values ``{(index, subindex): value}`` in EDS units (must include 0x2000).
    lock_time : float
        PLL lock time (ns).
    settle_time : float
        Amplitude-loop time constant (ns).
    """

    indices = frozenset(
        {
            RF_DIVIDER,
            RF_FREQUENCY,
            RF_AMPLITUDE_SET,
            RF_AMPLITUDE,
            RF_PHASE,
            RF_COMMAND,
            RF_LOCK,
            RF_REFERENCE,
            RF_LOCK_LOSSES,
            RF_AMPLITUDE_LIMIT,
        }
    )
    configuration_indices = frozenset({RF_AMPLITUDE_LIMIT})

    def __init__(
        self,
        defaults: Mapping[ObjectKey, Number],
        lock_time: float = 20 * ms,
        settle_time: float = 2 * ms,
    ) -> None:
        self.lock_time = lock_time
        self.settle_time = settle_time
        super().__init__(defaults)

    def _reset(self) -> None:
        self.master_hz = float(self._defaults[(RF_MASTER, 0)])
        self.on = False
        self.reference = True
        self.locked = True
        self.unexpected_unlock = False
        self.relock_remaining = 0.0
        self.lock_losses = 0
        self.amplitude = 0.0
        self.amplitude_limit = float(self._defaults[(RF_AMPLITUDE_LIMIT, 0)]) * volt
        for (index, subindex), value in self._defaults.items():
            if index in {RF_DIVIDER, RF_AMPLITUDE_SET, RF_PHASE, RF_COMMAND}:
                self._write(index, subindex, value)

    @property
    def frequency(self) -> float:
        """Output frequency (hepunits)."""
        return self.master_hz / self.divider * hertz

    @property
    def error_register(self) -> int:
        return ERROR_GENERIC | ERROR_MANUFACTURER if self.unexpected_unlock else 0

    def read(self, index: int, subindex: int) -> Number:
        del subindex
        values: dict[int, Callable[[], Number]] = {
            RF_DIVIDER: lambda: self.divider,
            RF_FREQUENCY: lambda: self.master_hz / self.divider,
            RF_AMPLITUDE_SET: lambda: self.amplitude_set / volt,
            RF_AMPLITUDE: lambda: self.amplitude / volt,
            RF_PHASE: lambda: self.phase / degree,
            RF_COMMAND: lambda: int(self.on),
            RF_LOCK: lambda: int(self.locked),
            RF_REFERENCE: lambda: int(self.reference),
            RF_LOCK_LOSSES: lambda: self.lock_losses,
            RF_AMPLITUDE_LIMIT: lambda: self.amplitude_limit / volt,
        }
        return values[index]()

    def _write(self, index: int, subindex: int, value: Number) -> None:
        del subindex
        if index == RF_DIVIDER:
            if self.on:
                msg = "RF driver: switch the output off before changing the divider"
                raise DeviceStateError(msg)
            self.divider = int(value)
            self.locked = False
            self.relock_remaining = self.lock_time if self.reference else 0.0
        elif index == RF_AMPLITUDE_SET:
            self.amplitude_set = float(value) * volt
        elif index == RF_AMPLITUDE_LIMIT:
            self.amplitude_limit = float(value) * volt
            self.amplitude_set = min(self.amplitude_set, self.amplitude_limit)
        elif index == RF_PHASE:
            self.phase = float(value) * degree
        elif index == RF_COMMAND:
            if value and not self.reference:
                msg = "RF driver: cannot switch the output on without the master reference"
                raise DeviceStateError(msg)
            self.on = bool(value)
        else:
            msg = f"RF object 0x{index:04X} is not writable"
            raise DeviceValueError(msg)

    def check(self, index: int, subindex: int, value: Number) -> None:
        del subindex
        with self.lock:
            if index == RF_AMPLITUDE_SET and float(value) * volt > self.amplitude_limit:
                msg = (
                    f"RF driver: amplitude {float(value):g} V is above the limit "
                    f"{self.amplitude_limit / volt:g} V peak to peak"
                )
                raise SetValueLimitError(msg, too_high=True)

    def _target_amplitude(self) -> float:
        return self.amplitude_set if self.on and self.locked else 0.0

    def _max_step(self) -> float:
        return self.relock_remaining if self.relock_remaining > 0.0 else math.inf

    def _step(self, duration: float) -> float:
        if self.relock_remaining > 0.0:
            self.relock_remaining = max(0.0, self.relock_remaining - duration)
            if self.relock_remaining == 0.0:
                self.locked = True
                self.unexpected_unlock = False
                self._error_changed()
        target = self._target_amplitude()
        self.amplitude = relax(self.amplitude, target, duration, self.settle_time)
        if abs(self.amplitude - target) < 1e-9 * volt:
            self.amplitude = target
        return duration

    def set_reference(self, present: bool, t: float) -> None:
        """Connect (True) or lose (False) the 2449 MHz master reference at time ``t`` (ns)."""
        with self.lock:
            self.advance_to(t)
            if present == self.reference:
                return
            self.reference = present
            if not present:
                self.relock_remaining = 0.0
                if self.locked:
                    self.locked = False
                    self.unexpected_unlock = True
                    self.lock_losses += 1
                    self._emcy(EMCY_PLL_UNLOCK, bytes([self.divider]))
                self._error_changed()
            else:
                self.relock_remaining = self.lock_time
                if self.relock_remaining == 0.0:
                    self.locked = True

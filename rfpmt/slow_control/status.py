"""What the host reads back: status records of the HV channels, the RF lock and the interlock."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Final

import rfpmt.slow_control.devices as dev
from rfpmt.slow_control.limits import ChannelPath

__all__ = ["INTERLOCK_INPUTS", "HvChannelStatus", "InterlockStatus", "LockStatus", "hv_flags"]

INTERLOCK_INPUTS: Final[dict[str, int]] = {
    "vacuum": dev.ENV_VACUUM_OK,
    "temperature": dev.ENV_TEMPERATURE_OK,
    "door": dev.ENV_DOOR_CLOSED,
    "emergency_stop": dev.ENV_ESTOP_RELEASED,
}
"""Bit of each interlock-chain input in the environment monitor's input word."""


@dataclass(frozen=True)
class HvChannelStatus:
    """Snapshot of one HV channel (hepunits; ``flags``/``events`` are status-bit names)."""

    channel: str
    voltage_set: float
    voltage: float
    current: float
    ramp_rate: float
    trip_current: float
    trip_time: float
    flags: frozenset[str]
    events: frozenset[str]

    @property
    def on(self) -> bool:
        """Output enabled."""
        return "on" in self.flags

    def planned(
        self,
        *,
        voltage_set: float | None = None,
        ramp_rate: float | None = None,
        on: bool | None = None,
    ) -> HvChannelStatus:
        """This status as a command changing the given set values would leave it."""
        flags = self.flags if on is None else (self.flags | {"on"} if on else self.flags - {"on"})
        return dataclasses.replace(
            self,
            voltage_set=self.voltage_set if voltage_set is None else voltage_set,
            ramp_rate=self.ramp_rate if ramp_rate is None else ramp_rate,
            flags=flags,
        )

    def path(self) -> ChannelPath:
        """Where the voltage goes from now on, as the device drives it.

        An enabled channel ramps from its measured voltage to its set voltage at its ramp rate,
        a disabled one ramps down to 0 at the same rate; a tripped or interlocked channel
        discharges towards 0 faster than any ramp (taken as instantaneous).

        Examples
        --------
        >>> from hepunits import s, volt
        >>> status = HvChannelStatus(
        ...     "MCP-in", voltage_set=800 * volt, voltage=200 * volt, current=0.0,
        ...     ramp_rate=50 * volt / s, trip_current=0.0, trip_time=0.0,
        ...     flags=frozenset({"on", "ramping"}), events=frozenset(),
        ... )
        >>> status.path().arrival / s
        12.0
        >>> status.planned(on=False).path().target / volt
        0.0
        """
        if self.flags & {"trip", "interlock"}:
            return ChannelPath(self.voltage, 0.0, math.inf)
        return ChannelPath(self.voltage, self.voltage_set if self.on else 0.0, self.ramp_rate)


@dataclass(frozen=True)
class LockStatus:
    """PLL state of the RF driver."""

    locked: bool
    reference: bool
    losses: int


@dataclass(frozen=True)
class InterlockStatus:
    """Interlock chain of the environment monitor; ``failed`` names the inputs not ok."""

    closed: bool
    failed: frozenset[str]


def hv_flags(value: int) -> frozenset[str]:
    """Names of the HV status bits set in ``value`` (keys of ``HV_STATUS_BITS``).

    Examples
    --------
    >>> sorted(hv_flags(0x03))
    ['on', 'ramping']
    """
    return frozenset(name for name, bit in dev.HV_STATUS_BITS.items() if value & bit)

"""Client of the HV supply: set values checked against the safety limits, ramps, status.

Every set value is checked on the host before it is sent; for the MCP pair the differential is
checked along the whole path the two voltages take (:mod:`rfpmt.slow_control.limits`), planned
from the measured voltages, the set points, the on states and both ramp rates.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from hepunits import microampere, ms, s, volt

import rfpmt.slow_control.devices as dev
from rfpmt.slow_control.clients import GuardedClient
from rfpmt.slow_control.devices import HV_CHANNELS
from rfpmt.slow_control.errors import (
    DeviceRefusedError,
    NodeTimeoutError,
    SafetyLimitError,
    SlowControlError,
    SlowControlValueError,
)
from rfpmt.slow_control.limits import GAP_TOLERANCE, MCP_CHANNELS, ChannelPath, gap_range
from rfpmt.slow_control.status import HvChannelStatus, hv_flags

__all__ = ["HvSupplyClient"]

logger = logging.getLogger(__name__)


class HvSupplyClient(GuardedClient):
    """HV supply (node 10): channels ``photocathode``, ``MCP-in``, ``MCP-out``, ``anode gap``."""

    label = "HV supply"
    kind = "hv"

    @staticmethod
    def channel_number(channel: str) -> int:
        """Sub-index (1-4) of a channel name.

        Raises
        ------
        SlowControlValueError
            For a name that is not one of ``HV_CHANNELS``.

        Examples
        --------
        >>> HvSupplyClient.channel_number("MCP-out")
        3
        """
        if channel not in HV_CHANNELS:
            msg = f"channel={channel!r} is not an HV channel; use one of {HV_CHANNELS}"
            raise SlowControlValueError(msg)
        return HV_CHANNELS.index(channel) + 1

    def set_voltage(self, channel: str, volts: float) -> None:
        """Set a channel's voltage; checked against the safety limits before anything is sent.

        Parameters
        ----------
        channel : str
            "photocathode", "MCP-in", "MCP-out" or "anode gap".
        volts : float
            The voltage magnitude in hepunits, like every quantity in the toolkit: write
            ``2.5 * kilovolt`` or ``800 * volt`` (a bare ``800`` would mean 800 MV and is refused
            by the safety limit).

        Raises
        ------
        SafetyLimitError
            Above the channel's maximum, negative, or (for an MCP channel that is on) a path
            on which the MCP differential leaves its range.
        """
        number = self.channel_number(channel)
        self._check_rating(channel, volts)
        with self.lock:
            self._check_mcp(channel, f"voltage {volts / volt:g} V", voltage_set=volts)
            self.write(dev.HV_VOLTAGE_SET, number, volts / volt, f"{channel} voltage")

    def _check_rating(self, channel: str, volts: float) -> None:
        highest = self.limits.max_voltage[channel]
        if not 0.0 <= volts <= highest:
            msg = (
                f"{channel} voltage {volts / volt:g} V refused: the safety limit allows "
                f"0 to {highest / volt:g} V"
            )
            raise SafetyLimitError(msg)

    def mcp_paths(
        self, changes: Mapping[str, Mapping[str, Any]] | None = None
    ) -> dict[str, ChannelPath]:
        """The paths of MCP-in and MCP-out from now on, as measured and set in the device.

        Parameters
        ----------
        changes : mapping, optional
            Per channel, the keyword arguments of :meth:`HvChannelStatus.planned`
            (``voltage_set``, ``ramp_rate``, ``on``) of a command being planned.

        Returns
        -------
        dict of str to ChannelPath
            ``{"MCP-in": ..., "MCP-out": ...}``.
        """
        changes = {} if changes is None else changes
        with self.lock:
            statuses = self.statuses(MCP_CHANNELS)
        return {
            name: status.planned(**changes.get(name, {})).path()
            for name, status in statuses.items()
        }

    def _refuse_mcp_path(self, paths: Mapping[str, ChannelPath], action: str) -> str | None:
        """Why ``paths`` are refused (None if they are not).

        A path is refused if the MCP differential leaves its allowed range on the way or at
        the end, beyond :data:`GAP_TOLERANCE`; a differential already outside the range (put
        there by something else) may stay where it is or return, but not go further out.
        """
        mcp_in, mcp_out = paths["MCP-in"], paths["MCP-out"]
        now = mcp_out.start - mcp_in.start
        low, high = self.limits.mcp_differential
        lowest, highest = gap_range(mcp_in, mcp_out)
        if min(low, now) - GAP_TOLERANCE <= lowest and highest <= max(high, now) + GAP_TOLERANCE:
            return None
        worst = lowest if lowest < min(low, now) - GAP_TOLERANCE else highest
        return (
            f"{action} refused: MCP-out - MCP-in would reach {worst / volt:.1f} V on the way "
            f"(now {now / volt:.1f} V; MCP-in {mcp_in.start / volt:.1f} -> "
            f"{mcp_in.target / volt:.1f} V at {mcp_in.rate / (volt / s):g} V/s, MCP-out "
            f"{mcp_out.start / volt:.1f} -> {mcp_out.target / volt:.1f} V at "
            f"{mcp_out.rate / (volt / s):g} V/s); the safety limit allows {low / volt:g} to "
            f"{high / volt:g} V"
        )

    def _check_mcp(self, channel: str, action: str, **change: Any) -> None:
        """Refuse a command on ``channel`` whose path takes the MCP differential out of range.

        ``change`` holds the keyword arguments of :meth:`HvChannelStatus.planned` for the set
        values the command changes.
        """
        if channel not in MCP_CHANNELS:
            return
        refusal = self._refuse_mcp_path(self.mcp_paths({channel: change}), f"{channel} {action}")
        if refusal is not None:
            raise SafetyLimitError(refusal)

    def set_ramp_rate(self, channel: str, rate: float) -> None:
        """Set a channel's ramp rate (hepunits, volt / s); an MCP channel's path is checked.

        Raises
        ------
        SafetyLimitError
            For a rate not in (0, ``max_ramp_rate``], or (an MCP channel) a path on which the
            MCP differential leaves its range.
        """
        number = self.channel_number(channel)
        self._check_rate(channel, rate)
        with self.lock:
            self._check_mcp(channel, f"ramp rate {rate / (volt / s):g} V/s", ramp_rate=rate)
            self.write(dev.HV_RAMP_RATE, number, rate / (volt / s), f"{channel} ramp rate")

    def _check_rate(self, channel: str, rate: float) -> None:
        if not 0.0 < rate <= self.limits.max_ramp_rate:
            msg = (
                f"{channel} ramp rate {rate / (volt / s):g} V/s refused: the safety limit allows "
                f"up to {self.limits.max_ramp_rate / (volt / s):g} V/s"
            )
            raise SafetyLimitError(msg)

    def set_trip(self, channel: str, current: float, duration: float) -> None:
        """Set the current trip limit (hepunits) and trip time (ns) of a channel.

        Raises
        ------
        DeviceRefusedError
            If the device refuses the value (beyond its current rating or the EDS range).
        """
        number = self.channel_number(channel)
        with self.lock:
            self.write(
                dev.HV_TRIP_CURRENT, number, current / microampere, f"{channel} trip current"
            )
            self.write(dev.HV_TRIP_TIME, number, round(duration / ms), f"{channel} trip time")

    def switch(self, channel: str, on: bool) -> None:
        """Switch a channel on (ramp to its set voltage) or off (ramp down).

        Raises
        ------
        SafetyLimitError
            If the MCP differential would leave its allowed range on the way (ramp MCP-out
            up first and down last, or both together with :meth:`ramp_mcp`).
        """
        number = self.channel_number(channel)
        with self.lock:
            self._check_mcp(channel, "switching " + ("on" if on else "off"), on=on)
            self.write(dev.HV_COMMAND, number, int(on), f"{channel} on/off")

    def _lowest_rate(self) -> float:
        """The lowest ramp rate the device accepts (``LowLimit`` of 0x2013 in the EDS)."""
        var = self.node.object_dictionary.get_variable(dev.HV_RAMP_RATE, 1)
        if var is None or var.min is None:
            msg = "the HV supply's EDS gives no lowest ramp rate (0x2013 LowLimit)"
            raise SlowControlError(msg)
        return float(var.min) * volt / s

    def _safe_rate(self, channel: str, voltage: float, rate: float) -> float:
        """The highest ramp rate up to ``rate`` at which an MCP channel's ramp stays in range.

        The rates at which the path stays in range form an interval (at every instant the
        differential is monotonic in the rate), so bisection between the lowest rate the
        device accepts and ``rate`` finds its top.

        Raises
        ------
        SafetyLimitError
            If not even the lowest rate keeps the differential in range.
        """
        lowest = self._lowest_rate()

        def refusal(r: float) -> str | None:
            change = {"voltage_set": voltage, "ramp_rate": r, "on": True}
            paths = self.mcp_paths({channel: change})
            return self._refuse_mcp_path(paths, f"{channel} ramp to {voltage / volt:g} V")

        asked = refusal(rate)
        if asked is None:
            return rate
        if refusal(lowest) is not None:
            raise SafetyLimitError(asked)
        safe, unsafe = lowest, rate
        while unsafe - safe > 1e-3 * safe:
            middle = 0.5 * (safe + unsafe)
            safe, unsafe = (middle, unsafe) if refusal(middle) is None else (safe, middle)
        return safe

    def ramp(
        self,
        channel: str,
        voltage: float,
        rate: float | None = None,
        *,
        wait: bool = False,
        timeout: float = 600 * s,
        tolerance: float = 1 * volt,
        poll: float = 100 * ms,
        progress: Callable[[float], None] | None = None,
    ) -> HvChannelStatus:
        """Ramp a channel to ``voltage``: set rate and voltage, switch on, optionally wait.

        An MCP channel whose ramp at ``rate`` would take the MCP differential out of its range
        on the way (the other channel moves too slowly, or not at all) ramps at the highest
        rate that keeps it inside (logged as a warning), or is refused if there is none.

        Parameters
        ----------
        channel : str
            HV channel name.
        voltage : float
            Target (hepunits).
        rate : float, optional
            Ramp rate (hepunits, volt / s); the present one if omitted.
        wait : bool
            Poll until the measured voltage is within ``tolerance`` of the target.
        timeout, poll : float
            Longest wait and poll period (ns, wall clock).
        tolerance : float
            Voltage tolerance of "arrived" (hepunits).
        progress : callable, optional
            Called with the measured voltage after each poll.

        Returns
        -------
        HvChannelStatus
            The channel after the ramp (or right after the commands when not waiting).

        Raises
        ------
        SafetyLimitError
            If the voltage or rate is above its limit, or no rate keeps the MCP differential
            in range.
        NodeTimeoutError
            If the target is not reached within ``timeout``.
        DeviceRefusedError
            If the channel trips or the interlock opens during the ramp.
        """
        self._check_rating(channel, voltage)
        with self.lock:
            asked = self.status(channel).ramp_rate if rate is None else rate
            self._check_rate(channel, asked)
            chosen = self._safe_rate(channel, voltage, asked) if channel in MCP_CHANNELS else asked
            if chosen < asked:
                logger.warning(
                    "%s ramps at %.3g V/s instead of %.3g V/s: faster, MCP-out - MCP-in would "
                    "leave %g to %g V",
                    channel,
                    chosen / (volt / s),
                    asked / (volt / s),
                    *(limit / volt for limit in self.limits.mcp_differential),
                )
            if rate is not None or chosen < asked:
                self.set_ramp_rate(channel, chosen)
            self.set_voltage(channel, voltage)
            self.switch(channel, True)

        def report(statuses: Mapping[str, HvChannelStatus]) -> None:
            if progress is not None:
                progress(statuses[channel].voltage)

        return self._follow({channel: voltage}, wait, timeout, tolerance, poll, report)[channel]

    def ramp_mcp(
        self,
        mcp_in: float,
        mcp_out: float,
        rate: float,
        *,
        wait: bool = False,
        timeout: float = 600 * s,
        tolerance: float = 1 * volt,
        poll: float = 100 * ms,
        progress: Callable[[Mapping[str, HvChannelStatus]], None] | None = None,
    ) -> dict[str, HvChannelStatus]:
        """Ramp the MCP group in lockstep: both channels arrive together.

        The channel with the longer way ramps at ``rate``, the other at the rate that makes it
        arrive at the same time (at least the lowest rate the device accepts), so that
        V(MCP-out) - V(MCP-in) moves straight from where it is to where it goes. The plan is
        checked as a whole; the channel that widens the differential is started first.

        Parameters
        ----------
        mcp_in, mcp_out : float
            Targets (hepunits).
        rate : float
            Ramp rate of the channel with the longer way (hepunits, volt / s).
        wait, timeout, tolerance, poll
            As for :meth:`ramp`.
        progress : callable, optional
            Called with ``{"MCP-in": status, "MCP-out": status}`` after each poll.

        Returns
        -------
        dict of str to HvChannelStatus
            Both channels after the ramp (or right after the commands when not waiting).

        Raises
        ------
        SafetyLimitError
            If a target or the rate is above its limit, or the differential would leave its
            range on the way.
        NodeTimeoutError, DeviceRefusedError
            As for :meth:`ramp`.
        """
        targets = {"MCP-in": mcp_in, "MCP-out": mcp_out}
        for name, target in targets.items():
            self._check_rating(name, target)
            self._check_rate(name, rate)
        lowest = self._lowest_rate()
        with self.lock:
            statuses = self.statuses(MCP_CHANNELS)
            ways = {name: abs(targets[name] - statuses[name].voltage) for name in MCP_CHANNELS}
            longest = max(ways.values())
            rates = {
                name: rate if longest == 0 else max(lowest, rate * way / longest)
                for name, way in ways.items()
            }
            paths = {
                name: statuses[name]
                .planned(voltage_set=targets[name], ramp_rate=rates[name], on=True)
                .path()
                for name in MCP_CHANNELS
            }
            action = f"MCP ramp to {mcp_in / volt:g} V / {mcp_out / volt:g} V"
            refusal = self._refuse_mcp_path(paths, action)
            if refusal is not None:
                raise SafetyLimitError(refusal)
            up = mcp_out >= statuses["MCP-out"].voltage
            order = ("MCP-out", "MCP-in") if up else ("MCP-in", "MCP-out")
            for name in order:
                number = self.channel_number(name)
                self.write(dev.HV_RAMP_RATE, number, rates[name] / (volt / s), f"{name} ramp rate")
                self.write(dev.HV_VOLTAGE_SET, number, targets[name] / volt, f"{name} voltage")
                self.write(dev.HV_COMMAND, number, 1, f"{name} on/off")
        return self._follow(targets, wait, timeout, tolerance, poll, progress)

    def _follow(
        self,
        targets: Mapping[str, float],
        wait: bool,
        timeout: float,
        tolerance: float,
        poll: float,
        progress: Callable[[Mapping[str, HvChannelStatus]], None] | None,
    ) -> dict[str, HvChannelStatus]:
        """Poll channels until each is within ``tolerance`` of its target (if ``wait``)."""
        deadline = time.monotonic() + timeout / s
        statuses = self.statuses(list(targets))

        def away() -> list[str]:
            return [n for n, t in targets.items() if abs(statuses[n].voltage - t) > tolerance]

        while wait and away():
            for name in away():
                status = statuses[name]
                if status.flags & {"trip", "interlock"}:
                    msg = (
                        f"{name} ramp to {targets[name] / volt:g} V stopped at "
                        f"{status.voltage / volt:.1f} V: {sorted(status.flags)}"
                    )
                    raise DeviceRefusedError(msg)
            if time.monotonic() > deadline:
                name = away()[0]
                msg = (
                    f"{name} did not reach {targets[name] / volt:g} V within {timeout / s:g} s "
                    f"(at {statuses[name].voltage / volt:g} V)"
                )
                raise NodeTimeoutError(msg)
            time.sleep(poll / s)
            statuses = self.statuses(list(targets))
            if progress is not None:
                progress(statuses)
        return statuses

    def clear_events(self, channel: str, names: frozenset[str] | None = None) -> None:
        """Clear latched event bits (all by default); clearing ``trip`` re-arms the channel."""
        chosen = dev.HV_STATUS_BITS if names is None else {n: dev.HV_STATUS_BITS[n] for n in names}
        mask = sum(chosen.values())
        self.write(dev.HV_EVENTS, self.channel_number(channel), mask, f"{channel} events")

    def status(self, channel: str) -> HvChannelStatus:
        """Read one channel's set values, measurements and status bits."""
        return self.statuses([channel])[channel]

    def statuses(self, channels: Sequence[str]) -> dict[str, HvChannelStatus]:
        """Read the status of several channels, their measured voltages back to back.

        The voltages are read first, one after the other, and then the rest of each status:
        a difference of two channels' voltages (the MCP differential) is then that of one
        moment to within one SDO exchange, not to within the exchanges of a whole status.

        Parameters
        ----------
        channels : sequence of str
            Channel names (:data:`HV_CHANNELS`).

        Returns
        -------
        dict of str to HvChannelStatus
            Per channel, in the order given.
        """
        numbers = {channel: self.channel_number(channel) for channel in channels}
        with self.lock:
            voltages = {
                channel: float(self.read(dev.HV_VOLTAGE, n)) * volt
                for channel, n in numbers.items()
            }
            return {
                channel: self._status(channel, n, voltages[channel])
                for channel, n in numbers.items()
            }

    def _status(self, channel: str, n: int, voltage: float) -> HvChannelStatus:
        """The status of ``channel`` (sub-index ``n``) whose voltage (hepunits) was read."""
        return HvChannelStatus(
            channel=channel,
            voltage_set=float(self.read(dev.HV_VOLTAGE_SET, n)) * volt,
            voltage=voltage,
            current=float(self.read(dev.HV_CURRENT, n)) * microampere,
            ramp_rate=float(self.read(dev.HV_RAMP_RATE, n)) * volt / s,
            trip_current=float(self.read(dev.HV_TRIP_CURRENT, n)) * microampere,
            trip_time=float(self.read(dev.HV_TRIP_TIME, n)) * ms,
            flags=hv_flags(int(self.read(dev.HV_STATUS, n))),
            events=hv_flags(int(self.read(dev.HV_EVENTS, n))),
        )

    def interlock_closed(self) -> bool:
        """State of the interlock input."""
        return bool(self.read(dev.HV_INTERLOCK_INPUT))

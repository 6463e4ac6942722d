"""Host side of the slow control: a CANopen master for the HV supply, RF driver and environment.

:class:`SlowControl` connects to the three nodes of a crate (real hardware on SocketCAN, or the
simulation of :mod:`rfpmt.firmware_models.can_nodes`) using their EDS files, and offers typed
methods per device: :class:`HvSupplyClient` (``set_voltage``, ``ramp``, ``status``, ...),
:class:`RfDriverClient` (``set_divider``, ``lock_status``, ...), :class:`EnvironmentClient`
(``temperatures``, ``pressure``, ``interlock``, ...). Arguments and results are in hepunits
(``2 * kilovolt``, ``50 * volt / s``).

Safety: every set value is checked against :class:`SafetyLimits` *before* anything is sent
(:class:`~rfpmt.readout.errors.SafetyLimitError`); what the device refuses comes back as
:class:`~rfpmt.readout.errors.DeviceRefusedError` with the SDO abort code and its meaning; a
node that does not answer within the timeout, or whose heartbeat stops for longer than the
heartbeat timeout, gives :class:`~rfpmt.readout.errors.NodeTimeoutError`. Transfers to one node
are serialised by a lock, so threads can share a client.

Recording: :class:`SlowControlRecorder` streams snapshots to an HDF5 table (written atomically),
:class:`TrafficLog` writes every raw CAN frame to ASC or BLF through python-can, which standard
CAN tools read.
"""

from __future__ import annotations

import abc
import contextlib
import copy
import gzip
import math
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, Final, Self, cast

import can
import canopen
import h5py
import numpy as np
from canopen.objectdictionary import ODVariable
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError
from hepunits import degree, hertz, kelvin, kilovolt, microampere, millibar, ms, s, volt

from rfpmt import h5io
from rfpmt.firmware_models import can_devices as dev
from rfpmt.firmware_models.can_bus import DEFAULT_CHANNEL, DEFAULT_HOST, DEFAULT_PORT, open_bus
from rfpmt.firmware_models.can_nodes import (
    DEVICE_NODE_IDS,
    NOTIFIER_CYCLE,
    load_object_dictionary,
)
from rfpmt.readout.errors import (
    DeviceRefusedError,
    NodeTimeoutError,
    SafetyLimitError,
    SlowControlError,
    SlowControlValueError,
)

HV_CHANNELS: Final[tuple[str, ...]] = dev.HV_CHANNELS
ENV_SENSORS: Final[tuple[str, ...]] = dev.ENV_SENSORS
_INTERLOCK_INPUTS: Final[dict[str, int]] = {
    "vacuum": dev.ENV_VACUUM_OK,
    "temperature": dev.ENV_TEMPERATURE_OK,
    "door": dev.ENV_DOOR_CLOSED,
    "emergency_stop": dev.ENV_ESTOP_RELEASED,
}


@dataclass(frozen=True)
class SafetyLimits:
    """Limits the host enforces before it sends a set value.

    Parameters
    ----------
    max_voltage : mapping of str to float
        Highest set voltage per HV channel (hepunits).
    max_ramp_rate : float
        Highest HV ramp rate (hepunits, volt / s).
    mcp_differential : tuple of float
        Allowed range of V(MCP-out) - V(MCP-in) between the set voltages (hepunits): the
        chevron must never be reverse biased nor over-volted.
    max_rf_amplitude : float
        Highest RF amplitude, peak to peak (hepunits).
    """

    max_voltage: Mapping[str, float] = field(
        default_factory=lambda: {
            "photocathode": 3 * kilovolt,
            "MCP-in": 1.5 * kilovolt,
            "MCP-out": 3.5 * kilovolt,
            "anode gap": 0.5 * kilovolt,
        }
    )
    max_ramp_rate: float = 100 * volt / s
    mcp_differential: tuple[float, float] = (0.0, 2.4 * kilovolt)
    max_rf_amplitude: float = 30 * volt

    def __post_init__(self) -> None:
        unknown = set(self.max_voltage) ^ set(HV_CHANNELS)
        if unknown:
            msg = f"max_voltage must name exactly the channels {HV_CHANNELS}; differs in {unknown}"
            raise SlowControlError(msg)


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


def _bits(value: int) -> frozenset[str]:
    return frozenset(name for name, bit in dev.HV_STATUS_BITS.items() if value & bit)


class _NodeClient:
    """One remote node: serialised SDO transfers, typed errors, heartbeat bookkeeping."""

    label = "node"

    def __init__(self, network: canopen.Network, device: str, node_id: int, timeout: float):
        self.device = device
        self.node = network.add_node(node_id, load_object_dictionary(device, node_id))
        self.node.sdo.RESPONSE_TIMEOUT = timeout / s
        self.lock = threading.RLock()
        self.last_heartbeat: float | None = None
        self.lost = False
        self.node.nmt.add_heartbeat_callback(self._on_heartbeat)

    def _on_heartbeat(self, state: int) -> None:
        del state
        self.last_heartbeat = time.monotonic()
        self.lost = False

    def _check_alive(self, what: str) -> None:
        if self.lost:
            msg = f"{self.label} (node {self.node.id}): heartbeat lost; cannot {what}"
            raise NodeTimeoutError(msg)

    def read(self, index: int, subindex: int = 0) -> Any:
        """Read one object by SDO."""
        what = f"read 0x{index:04X}:{subindex}"
        with self.lock:
            self._check_alive(what)
            try:
                return self._variable(index, subindex).raw
            except SdoAbortedError as error:
                raise self._refused(what, error) from error
            except (SdoCommunicationError, can.CanError, OSError) as error:
                msg = f"{self.label} (node {self.node.id}) did not answer: {what} ({error})"
                raise NodeTimeoutError(msg) from error

    def write(self, index: int, subindex: int, value: Any, what: str) -> None:
        """Write one object by SDO; ``what`` describes it for error messages."""
        with self.lock:
            self._check_alive(f"set {what}")
            try:
                self._variable(index, subindex).raw = value
            except SdoAbortedError as error:
                msg = f"set {what} = {value}"
                raise self._refused(msg, error) from error
            except (SdoCommunicationError, can.CanError, OSError) as error:
                msg = f"{self.label} (node {self.node.id}) did not answer: set {what} ({error})"
                raise NodeTimeoutError(msg) from error

    def _variable(self, index: int, subindex: int) -> Any:
        entry = self.node.sdo[index]
        return (
            entry if isinstance(self.node.object_dictionary[index], ODVariable) else entry[subindex]
        )

    def _refused(self, what: str, error: SdoAbortedError) -> DeviceRefusedError:
        reason = SdoAbortedError.CODES.get(error.code, "unknown abort code")
        msg = f"{self.label} (node {self.node.id}) refused to {what}: 0x{error.code:08X} {reason}"
        refused = DeviceRefusedError(msg)
        refused.code = error.code  # type: ignore[attr-defined]
        return refused

    def nmt(self, state: str) -> None:
        """Send an NMT command (``"OPERATIONAL"``, ``"PRE-OPERATIONAL"``, ``"STOPPED"``, ...)."""
        self.node.nmt.state = state


class HvSupplyClient(_NodeClient):
    """HV supply (node 10): channels ``photocathode``, ``MCP-in``, ``MCP-out``, ``anode gap``."""

    label = "HV supply"

    def __init__(
        self, network: canopen.Network, node_id: int, timeout: float, limits: SafetyLimits
    ):
        super().__init__(network, "hv", node_id, timeout)
        self.limits = limits

    @staticmethod
    def channel_number(channel: str) -> int:
        """Sub-index (1-4) of a channel name."""
        if channel not in HV_CHANNELS:
            msg = f"channel={channel!r} is not an HV channel; use one of {HV_CHANNELS}"
            raise SlowControlError(msg)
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
            Above the channel's maximum, negative, or an MCP differential outside its range.
        """
        number = self.channel_number(channel)
        highest = self.limits.max_voltage[channel]
        if not 0.0 <= volts <= highest:
            msg = (
                f"{channel} voltage {volts / volt:g} V refused: the safety limit allows "
                f"0 to {highest / volt:g} V"
            )
            raise SafetyLimitError(msg)
        with self.lock:
            on = bool(self.read(dev.HV_COMMAND, number))
            self._check_mcp(channel, volts if on else 0.0, f"voltage {volts / volt:g} V")
            self.write(dev.HV_VOLTAGE_SET, number, volts / volt, f"{channel} voltage")

    def _check_mcp(self, channel: str, target: float, action: str) -> None:
        """Refuse an action that would take V(MCP-out) - V(MCP-in) out of its allowed range.

        ``target`` is the voltage ``channel`` heads for after the action (0 when off); the
        other MCP channel heads for its set voltage if on, else 0.
        """
        if channel not in ("MCP-in", "MCP-out"):
            return
        other = "MCP-out" if channel == "MCP-in" else "MCP-in"
        n = self.channel_number(other)
        other_on = bool(self.read(dev.HV_COMMAND, n))
        other_target = float(self.read(dev.HV_VOLTAGE_SET, n)) * volt if other_on else 0.0
        difference = other_target - target if channel == "MCP-in" else target - other_target
        low, high = self.limits.mcp_differential
        if not low <= difference <= high:
            msg = (
                f"{channel} {action} refused: MCP-out - MCP-in would head for "
                f"{difference / volt:g} V ({other} heads for {other_target / volt:g} V); the "
                f"safety limit allows {low / volt:g} to {high / volt:g} V"
            )
            raise SafetyLimitError(msg)

    def set_ramp_rate(self, channel: str, rate: float) -> None:
        """Set a channel's ramp rate (hepunits, volt / s)."""
        number = self.channel_number(channel)
        if not 0.0 < rate <= self.limits.max_ramp_rate:
            msg = (
                f"{channel} ramp rate {rate / (volt / s):g} V/s refused: the safety limit allows "
                f"up to {self.limits.max_ramp_rate / (volt / s):g} V/s"
            )
            raise SafetyLimitError(msg)
        self.write(dev.HV_RAMP_RATE, number, rate / (volt / s), f"{channel} ramp rate")

    def set_trip(self, channel: str, current: float, duration: float) -> None:
        """Set the current trip limit (hepunits) and trip time (ns) of a channel."""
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
            If the MCP differential would leave its allowed range (ramp MCP-out up first and
            down last).
        """
        number = self.channel_number(channel)
        with self.lock:
            target = float(self.read(dev.HV_VOLTAGE_SET, number)) * volt if on else 0.0
            self._check_mcp(channel, target, "switching " + ("on" if on else "off"))
            self.write(dev.HV_COMMAND, number, int(on), f"{channel} on/off")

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
        NodeTimeoutError
            If the target is not reached within ``timeout``.
        DeviceRefusedError
            If the channel trips or the interlock opens during the ramp.
        """
        with self.lock:
            if rate is not None:
                self.set_ramp_rate(channel, rate)
            self._check_mcp(channel, voltage, f"ramp to {voltage / volt:g} V")
            self.set_voltage(channel, voltage)
            self.switch(channel, True)
        deadline = time.monotonic() + timeout / s
        status = self.status(channel)
        while wait and abs(status.voltage - voltage) > tolerance:
            if status.flags & {"trip", "interlock"}:
                msg = (
                    f"{channel} ramp to {voltage / volt:g} V stopped at "
                    f"{status.voltage / volt:.1f} V: {sorted(status.flags)}"
                )
                raise DeviceRefusedError(msg)
            if time.monotonic() > deadline:
                msg = (
                    f"{channel} did not reach {voltage / volt:g} V within {timeout / s:g} s "
                    f"(at {status.voltage / volt:g} V)"
                )
                raise NodeTimeoutError(msg)
            time.sleep(poll / s)
            status = self.status(channel)
            if progress is not None:
                progress(status.voltage)
        return status

    def clear_events(self, channel: str, names: frozenset[str] | None = None) -> None:
        """Clear latched event bits (all by default); clearing ``trip`` re-arms the channel."""
        chosen = dev.HV_STATUS_BITS if names is None else {n: dev.HV_STATUS_BITS[n] for n in names}
        mask = sum(chosen.values())
        self.write(dev.HV_EVENTS, self.channel_number(channel), mask, f"{channel} events")

    def status(self, channel: str) -> HvChannelStatus:
        """Read one channel's set values, measurements and status bits."""
        n = self.channel_number(channel)
        with self.lock:
            return HvChannelStatus(
                channel=channel,
                voltage_set=float(self.read(dev.HV_VOLTAGE_SET, n)) * volt,
                voltage=float(self.read(dev.HV_VOLTAGE, n)) * volt,
                current=float(self.read(dev.HV_CURRENT, n)) * microampere,
                ramp_rate=float(self.read(dev.HV_RAMP_RATE, n)) * volt / s,
                trip_current=float(self.read(dev.HV_TRIP_CURRENT, n)) * microampere,
                trip_time=float(self.read(dev.HV_TRIP_TIME, n)) * ms,
                flags=_bits(int(self.read(dev.HV_STATUS, n))),
                events=_bits(int(self.read(dev.HV_EVENTS, n))),
            )

    def interlock_closed(self) -> bool:
        """State of the interlock input."""
        return bool(self.read(dev.HV_INTERLOCK_INPUT))


class RfDriverClient(_NodeClient):
    """RF driver (node 11): output = 2449 MHz master / divider."""

    label = "RF driver"

    def __init__(
        self, network: canopen.Network, node_id: int, timeout: float, limits: SafetyLimits
    ):
        super().__init__(network, "rf", node_id, timeout)
        self.limits = limits

    def set_divider(self, divider: int) -> None:
        """Set the divider of the master frequency (the output must be off)."""
        self.write(dev.RF_DIVIDER, 0, int(divider), "divider")

    def frequency(self) -> float:
        """Output frequency (hepunits)."""
        return float(self.read(dev.RF_FREQUENCY)) * hertz

    def set_amplitude(self, amplitude: float) -> None:
        """Set the peak-to-peak amplitude (hepunits)."""
        if not 0.0 <= amplitude <= self.limits.max_rf_amplitude:
            msg = (
                f"RF amplitude {amplitude / volt:g} V refused: the safety limit allows 0 to "
                f"{self.limits.max_rf_amplitude / volt:g} V"
            )
            raise SafetyLimitError(msg)
        self.write(dev.RF_AMPLITUDE_SET, 0, amplitude / volt, "amplitude")

    def set_phase(self, phase: float) -> None:
        """Set the phase offset (hepunits angle, e.g. ``10 * degree``)."""
        self.write(dev.RF_PHASE, 0, phase / degree, "phase offset")

    def switch(self, on: bool) -> None:
        """Switch the RF output on or off."""
        self.write(dev.RF_COMMAND, 0, int(on), "RF output on/off")

    def lock_status(self) -> LockStatus:
        """PLL lock, reference presence and the count of lock losses."""
        with self.lock:
            return LockStatus(
                locked=bool(self.read(dev.RF_LOCK)),
                reference=bool(self.read(dev.RF_REFERENCE)),
                losses=int(self.read(dev.RF_LOCK_LOSSES)),
            )

    def status(self) -> dict[str, Any]:
        """Divider, frequency, amplitudes (hepunits), phase, output and lock state."""
        with self.lock:
            return {
                "divider": int(self.read(dev.RF_DIVIDER)),
                "frequency": self.frequency(),
                "amplitude_set": float(self.read(dev.RF_AMPLITUDE_SET)) * volt,
                "amplitude": float(self.read(dev.RF_AMPLITUDE)) * volt,
                "phase": float(self.read(dev.RF_PHASE)) * degree,
                "on": bool(self.read(dev.RF_COMMAND)),
                "lock": self.lock_status(),
            }


class EnvironmentClient(_NodeClient):
    """Environment monitor (node 12): temperatures, vacuum, interlock chain."""

    label = "environment monitor"

    def temperatures(self) -> dict[str, float]:
        """Temperature per sensor (hepunits, kelvin)."""
        with self.lock:
            return {
                name: float(self.read(dev.ENV_TEMPERATURE, n)) * kelvin + dev.CELSIUS_ZERO
                for n, name in enumerate(ENV_SENSORS, start=1)
            }

    def pressure(self) -> float:
        """Vacuum pressure (hepunits)."""
        return float(self.read(dev.ENV_PRESSURE)) * millibar

    def interlock(self) -> InterlockStatus:
        """Chain state and the inputs that are not ok."""
        with self.lock:
            inputs = int(self.read(dev.ENV_INPUTS))
            closed = bool(self.read(dev.ENV_CHAIN))
        return InterlockStatus(
            closed, frozenset(n for n, bit in _INTERLOCK_INPUTS.items() if not inputs & bit)
        )

    def reset_interlock(self) -> None:
        """Close a latched chain (refused by the device while an input is not ok)."""
        self.write(dev.ENV_RESET, 0, 1, "interlock reset")

    def set_pressure_threshold(self, pressure: float) -> None:
        """Pressure above which the chain opens (hepunits)."""
        self.write(dev.ENV_PRESSURE_LIMIT, 0, pressure / millibar, "pressure threshold")

    def set_temperature_threshold(self, temperature: float) -> None:
        """Temperature (hepunits, kelvin) above which the chain opens."""
        celsius = (temperature - dev.CELSIUS_ZERO) / kelvin
        self.write(dev.ENV_TEMPERATURE_LIMIT, 0, celsius, "temperature threshold")


class SlowControl:
    """CANopen master for a slow-control crate on an open python-can bus.

    Parameters
    ----------
    bus : can.BusABC
        The bus (closed by :meth:`close`).
    limits : SafetyLimits
        Host-side limits on set values.
    timeout : float
        SDO response timeout (ns).
    heartbeat_timeout : float
        A node whose heartbeat is missing for this long (ns) is reported lost.
    node_ids : mapping, optional
        Node ID per device (default 10, 11, 12).
    """

    def __init__(
        self,
        bus: can.BusABC,
        *,
        limits: SafetyLimits | None = None,
        timeout: float = 500 * ms,
        heartbeat_timeout: float = 500 * ms,
        node_ids: Mapping[str, int] = DEVICE_NODE_IDS,
    ) -> None:
        self.limits = SafetyLimits() if limits is None else limits
        self.heartbeat_timeout = heartbeat_timeout
        self.network = canopen.Network(bus)
        self.network.NOTIFIER_CYCLE = NOTIFIER_CYCLE
        self.network.connect()
        self.hv = HvSupplyClient(self.network, node_ids["hv"], timeout, self.limits)
        self.rf = RfDriverClient(self.network, node_ids["rf"], timeout, self.limits)
        self.env = EnvironmentClient(self.network, "env", node_ids["env"], timeout)
        self._loss_callbacks: list[Callable[[str], None]] = []
        self._started = time.monotonic()
        self._stop = threading.Event()
        self._watchdog = threading.Thread(
            target=self._watch, name="heartbeat-watchdog", daemon=True
        )
        self._watchdog.start()

    @classmethod
    def connect(
        cls,
        interface: str = "virtual",
        channel: str = DEFAULT_CHANNEL,
        *,
        host: str = DEFAULT_HOST,
        port: int = DEFAULT_PORT,
        **options: Any,
    ) -> SlowControl:
        """Open a bus (see :func:`~rfpmt.firmware_models.can_bus.open_bus`) and a client on it."""
        return cls(open_bus(interface, channel, host=host, port=port), **options)

    @property
    def clients(self) -> dict[str, _NodeClient]:
        """The three node clients by device name."""
        return {"hv": self.hv, "rf": self.rf, "env": self.env}

    def on_node_lost(self, callback: Callable[[str], None]) -> None:
        """Call ``callback(device)`` when a node's heartbeat goes missing."""
        self._loss_callbacks.append(callback)

    def lost_nodes(self) -> set[str]:
        """Devices whose heartbeat is missing."""
        return {name for name, client in self.clients.items() if client.lost}

    def _watch(self) -> None:
        period = self.heartbeat_timeout / s / 10
        while not self._stop.wait(period):
            now = time.monotonic()
            for name, client in self.clients.items():
                last = self._started if client.last_heartbeat is None else client.last_heartbeat
                if not client.lost and now - last > self.heartbeat_timeout / s:
                    client.lost = True
                    for callback in self._loss_callbacks:
                        callback(name)

    def wait_for_nodes(self, timeout: float = 2 * s) -> None:
        """Wait until every node has sent a heartbeat.

        Raises
        ------
        NodeTimeoutError
            Naming the nodes that stayed silent.
        """
        deadline = time.monotonic() + timeout / s
        while True:
            silent = [n for n, c in self.clients.items() if c.last_heartbeat is None or c.lost]
            if not silent:
                return
            if time.monotonic() > deadline:
                msg = f"no heartbeat within {timeout / s:g} s from {silent}"
                raise NodeTimeoutError(msg)
            time.sleep(0.005)

    def start(self) -> None:
        """NMT start of every node (set values are accepted only in OPERATIONAL)."""
        for client in self.clients.values():
            client.nmt("OPERATIONAL")

    def sync(self) -> None:
        """Send one SYNC (the nodes answer with their TPDOs)."""
        self.network.sync.transmit()

    def snapshot(self) -> dict[str, Any]:
        """Every measured quantity of the crate, hepunits, for recording and display."""
        hv = {channel: self.hv.status(channel) for channel in HV_CHANNELS}
        rf = self.rf.status()
        return {
            "hv": hv,
            "rf": rf,
            "temperatures": self.env.temperatures(),
            "pressure": self.env.pressure(),
            "interlock": self.env.interlock(),
        }

    def close(self) -> None:
        """Stop the watchdog and disconnect from the bus."""
        self._stop.set()
        self._watchdog.join(timeout=2.0)
        self.network.disconnect()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()


def _text_log_formats() -> list[str]:
    """Suffixes of the python-can log formats written as text (those that gzip)."""
    text = can.io.generic.TextIOMessageWriter
    return sorted(key for key, kind in can.io.MESSAGE_WRITERS.items() if issubclass(kind, text))


class _AtomicRecording(abc.ABC):
    """A recording that appears under its final name only if it ends well.

    As a context manager: :meth:`close` (complete and move into place) when the block ends
    normally, :meth:`abort` (discard, no file left) when it raises.
    """

    @abc.abstractmethod
    def close(self) -> None:
        """Complete the recording and move it into place."""

    @abc.abstractmethod
    def abort(self) -> None:
        """Discard the recording."""

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        if kind is None:
            self.close()
        else:
            self.abort()


class TrafficLog(_AtomicRecording, can.Listener):
    """Every frame on a client's bus to a python-can log file (``.asc``, ``.blf``, ...).

    The log is written under a temporary name beside ``path`` and renamed to ``path`` only by
    a :meth:`close` that succeeds (through :func:`rfpmt.h5io.atomic_output`): a run that fails
    (an exception in the ``with`` block, :meth:`abort`, or a frame that could not be written)
    leaves no file under ``path`` and removes the temporary, so no partial log ever remains.
    Use it as a context manager.

    Frames are delivered by the notifier thread of the client's bus. A write error there
    (disk full, ...) is kept, not raised in that thread (which would stop the client's
    reception): the following frames are dropped and :meth:`close` raises it. Writer use is
    serialised by a lock: closing waits for a frame being written, then detaches the log from
    the notifier and stops the writer, so no frame ever goes to a closed writer.

    Parameters
    ----------
    client : SlowControl
        The client whose bus is recorded (from now until :meth:`close`).
    path : path-like
        Output file; the suffix selects the format (``.asc``, ``.blf``, or another of the
        python-can log formats in :data:`can.io.MESSAGE_WRITERS`); a text format may be
        gzip-compressed with a further ``.gz`` (``traffic.asc.gz``).

    Raises
    ------
    SlowControlError
        If the client is not connected or the suffix names no log format.
    """

    def __init__(self, client: SlowControl, path: str | Path) -> None:
        self.path = Path(path)
        suffixes = [suffix.lower() for suffix in self.path.suffixes]
        compressed = len(suffixes) >= 2 and suffixes[-1] == ".gz"  # the format comes before
        log_format = suffixes[-2] if compressed else "".join(suffixes[-1:])
        if log_format not in can.io.MESSAGE_WRITERS:
            msg = (
                f"path={str(self.path)!r} names no CAN log format; end it in one of "
                f"{', '.join(sorted(can.io.MESSAGE_WRITERS))} (optionally followed by .gz)"
            )
            raise SlowControlValueError(msg)
        writer = can.io.MESSAGE_WRITERS[log_format]
        if compressed and not issubclass(writer, can.io.generic.TextIOMessageWriter):
            msg = (
                f"path={str(self.path)!r}: {log_format} logs cannot be gzip-compressed; "
                f"compress a text format ({', '.join(_text_log_formats())})"
            )
            raise SlowControlValueError(msg)
        notifier = client.network.notifier
        if notifier is None:
            msg = "the client is not connected to a bus"
            raise SlowControlError(msg)
        self._notifier = notifier
        self._lock = threading.Lock()  # writer use: notifier thread against close
        self._closed = False
        self._error: Exception | None = None
        self._writer: can.io.generic.MessageWriter
        with contextlib.ExitStack() as stack:
            temporary = stack.enter_context(h5io.atomic_output(self.path))
            if compressed:  # python-can picks compression by the name; the temporary has none
                text = cast("type[can.io.generic.TextIOMessageWriter]", writer)  # checked above
                with contextlib.ExitStack() as opened:  # closed here if the writer fails
                    stream = opened.enter_context(gzip.open(temporary, "wt", encoding="utf-8"))
                    self._writer = text(file=stream)
                    opened.pop_all()  # the writer owns the stream: it closes it on stop()
            else:
                self._writer = writer(temporary)
            self._output = stack.pop_all()
        self._notifier.add_listener(self)

    def on_message_received(self, message: can.Message) -> None:
        """Write one frame (python-can :class:`can.Listener` protocol, notifier thread)."""
        number = can.util.channel2int(message.channel)
        if number is None or not 0 <= number < 255:
            # log formats number their channels 1..255; a bus name like "sc-af31" (or ending in
            # a long number) has no channel number: log it on the default channel
            message = copy.copy(message)
            message.channel = None
        with self._lock:
            if self._closed or self._error is not None:
                return
            try:
                self._writer.on_message_received(message)
            except Exception as error:  # noqa: BLE001  (raised by close, not in this thread)
                self._error = error

    def _finish_writing(self) -> bool:
        """Wait for a frame in flight, detach from the notifier, stop the writer.

        Returns False if the log was already closed or aborted.
        """
        with self._lock:
            if self._closed:
                return False
            self._notifier.remove_listener(self)
            self._closed = True
            try:
                self._writer.stop()  # the last flush (and a gzip trailer) may fail
            except OSError as error:
                file = getattr(self._writer, "file", None)
                if file is not None:  # the log is discarded: at least release the file
                    with contextlib.suppress(OSError):
                        file.close()
                msg = f"traffic log {self.path}: the log could not be completed ({error})"
                raise SlowControlError(msg) from error
        return True

    def close(self) -> None:
        """Stop recording and move the complete log into place under :attr:`path`.

        Raises
        ------
        SlowControlError
            If a frame could not be written (the log is then discarded).
        """
        try:
            if not self._finish_writing():
                return
            if self._error is not None:
                msg = f"traffic log {self.path}: a frame could not be written ({self._error})"
                raise SlowControlError(msg) from self._error
        except BaseException as error:
            self._output.__exit__(type(error), error, error.__traceback__)
            raise
        self._output.close()

    def abort(self) -> None:
        """Stop recording and discard the log (neither it nor its temporary is left)."""
        try:
            self._finish_writing()
        finally:
            self._output.__exit__(SlowControlError, SlowControlError("traffic log aborted"), None)


_COLUMNS: Final[dict[str, str]] = {
    "time": "ns",
    "hv_voltage_set": "V",
    "hv_voltage": "V",
    "hv_current": "uA",
    "hv_status": "",
    "rf_frequency": "Hz",
    "rf_amplitude": "V",
    "rf_locked": "",
    "temperature": "K",
    "pressure": "mbar",
    "interlock_closed": "",
}


def snapshot_row(snapshot: Mapping[str, Any], t: int) -> dict[str, np.ndarray]:
    """One table row (arrays of length 1) from :meth:`SlowControl.snapshot` taken at ``t``.

    ``t`` is an absolute time stamp, int64 ns since the Unix epoch (float64 would round it to
    256 ns).
    """
    hv = [snapshot["hv"][channel] for channel in HV_CHANNELS]
    rf = snapshot["rf"]
    row = {
        "time": [t],
        "hv_voltage_set": [[c.voltage_set / volt for c in hv]],
        "hv_voltage": [[c.voltage / volt for c in hv]],
        "hv_current": [[c.current / microampere for c in hv]],
        "hv_status": [[sum(dev.HV_STATUS_BITS[f] for f in c.flags) for c in hv]],
        "rf_frequency": [rf["frequency"] / hertz],
        "rf_amplitude": [rf["amplitude"] / volt],
        "rf_locked": [rf["lock"].locked],
        "temperature": [[snapshot["temperatures"][n] / kelvin for n in ENV_SENSORS]],
        "pressure": [snapshot["pressure"] / millibar],
        "interlock_closed": [snapshot["interlock"].closed],
    }
    dtypes = {
        "time": np.int64,
        "hv_status": np.uint16,
        "rf_locked": np.bool_,
        "interlock_closed": np.bool_,
    }
    return {key: np.asarray(value, dtype=dtypes.get(key, np.float64)) for key, value in row.items()}


class SlowControlRecorder(_AtomicRecording):
    """Stream slow-control snapshots to an HDF5 table ``slow_control`` (LH5 style, atomic).

    The file appears under ``path`` only when :meth:`close` succeeds; an exception in between
    leaves no partial file (use it as a context manager).

    Parameters
    ----------
    path : path-like
        Output HDF5 file.
    config : mapping, optional
        Recorded in the provenance attributes.
    flush_rows : int
        Rows buffered before they are appended to the file.
    """

    def __init__(
        self, path: str | Path, config: Mapping[str, Any] | None = None, flush_rows: int = 64
    ) -> None:
        self._stack = contextlib.ExitStack()
        temporary = self._stack.enter_context(h5io.atomic_output(path))
        self._file = self._stack.enter_context(h5py.File(temporary, "w"))
        h5io.write_provenance(self._file, config, None)
        self._appender: h5io.TableAppender | None = None
        self._rows: list[dict[str, np.ndarray]] = []
        self.flush_rows = flush_rows
        self.rows = 0

    def record(self, snapshot: Mapping[str, Any], t: int | None = None) -> None:
        """Add one snapshot taken at ``t`` (int64 ns since the Unix epoch; now by default)."""
        t = time.time_ns() if t is None else t
        self._rows.append(snapshot_row(snapshot, t))
        self.rows += 1
        if len(self._rows) >= self.flush_rows:
            self._flush()

    def _flush(self) -> None:
        if not self._rows:
            return
        block = {key: np.concatenate([row[key] for row in self._rows]) for key in _COLUMNS}
        self._rows = []
        if self._appender is None:
            self._appender = h5io.TableAppender(self._file, "slow_control", block, _COLUMNS)
        else:
            self._appender.append(block)

    def close(self) -> None:
        """Write the remaining rows and move the file into place."""
        self._flush()
        if self._appender is None:
            self.abort()
            msg = "no snapshot was recorded; refusing to write an empty slow-control file"
            raise SlowControlError(msg)
        self._stack.close()

    def abort(self) -> None:
        """Discard the recording (no file is left behind)."""
        self._stack.__exit__(SlowControlError, SlowControlError("recording aborted"), None)


def iter_samples(client: SlowControl, period: float, duration: float) -> Iterator[dict[str, Any]]:
    """Yield :meth:`SlowControl.snapshot` every ``period`` (ns) for ``duration`` (ns, wall clock).

    ``duration = math.inf`` runs until the caller stops iterating.
    """
    start = time.monotonic()
    count = 0
    while True:
        yield client.snapshot()
        count += 1
        next_time = start + count * period / s
        if math.isfinite(duration) and next_time - start > duration / s:
            return
        time.sleep(max(0.0, next_time - time.monotonic()))

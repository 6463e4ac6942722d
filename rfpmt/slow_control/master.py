"""Host side of the slow control: a CANopen master for the HV supply, RF driver and environment.

:class:`SlowControl` connects to the three nodes of a crate (real hardware on SocketCAN, or the
simulation of :mod:`rfpmt.slow_control.nodes`) using their EDS files, and offers typed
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

Trajectories: the MCP differential V(MCP-out) - V(MCP-in) is checked along the whole path the
two voltages take after a command (:class:`ChannelPath`, :func:`gap_range`), planned from the
measured voltages, the set points, the on states and both ramp rates, not only at its end.
:meth:`HvSupplyClient.ramp_mcp` ramps the two MCP channels in lockstep.

Sharing the bus: each client talks to the nodes on an SDO channel of its own (``sdo_channel``,
CiA 301 server SDO objects 0x1200 ff., see ``docs/slow-control-bus.md``), and accepts only the
answer to its own request: an SDO response whose index, sub-index or toggle bit does not match
the request is a :class:`~rfpmt.readout.errors.SlowControlProtocolError`, never a result.

Recording: :class:`SlowControlRecorder` streams snapshots to an HDF5 table (written atomically),
:class:`TrafficLog` writes every raw CAN frame, received and sent, to ASC, BLF or candump
``.log`` through python-can's writers, which standard CAN tools read.
"""

from __future__ import annotations

import abc
import contextlib
import copy
import dataclasses
import gzip
import logging
import math
import queue
import socket
import struct
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Any, Final, Self, cast

import can
import canopen
import h5py
import numpy as np
from canopen.objectdictionary import ODVariable
from canopen.sdo import constants as sdo
from canopen.sdo.client import SdoClient
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError
from hepunits import degree, hertz, kelvin, kilovolt, microampere, millibar, ms, s, volt

from rfpmt.io import hdf5
from rfpmt.readout.errors import (
    DeviceRefusedError,
    NodeTimeoutError,
    SafetyLimitError,
    SlowControlError,
    SlowControlProtocolError,
    SlowControlValueError,
)
from rfpmt.slow_control import devices as dev
from rfpmt.slow_control.bus import DEFAULT_CHANNEL, DEFAULT_HOST, DEFAULT_PORT, open_bus
from rfpmt.slow_control.nodes import (
    DEVICE_NODE_IDS,
    NOTIFIER_CYCLE,
    SDO_CHANNELS,
    load_object_dictionary,
    sdo_channel_cob_ids,
)

logger = logging.getLogger(__name__)

HV_CHANNELS: Final[tuple[str, ...]] = dev.HV_CHANNELS
MCP_CHANNELS: Final[tuple[str, str]] = ("MCP-in", "MCP-out")
#: slack of the trajectory checks for the REAL32 rounding of set points and rates (hepunits)
GAP_TOLERANCE: Final[float] = 0.1 * volt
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
    mcp_differential: tuple[float, float] = (0.0, 2 * kilovolt)
    max_rf_amplitude: float = 30 * volt

    def __post_init__(self) -> None:
        unknown = set(self.max_voltage) ^ set(HV_CHANNELS)
        if unknown:
            msg = f"max_voltage must name exactly the channels {HV_CHANNELS}; differs in {unknown}"
            raise SlowControlValueError(msg)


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
        """
        if self.flags & {"trip", "interlock"}:
            return ChannelPath(self.voltage, 0.0, math.inf)
        return ChannelPath(self.voltage, self.voltage_set if self.on else 0.0, self.ramp_rate)


@dataclass(frozen=True)
class ChannelPath:
    """A straight ramp of one HV channel: from ``start`` to ``target`` at ``rate``.

    Parameters
    ----------
    start, target : float
        Voltages (hepunits).
    rate : float
        Ramp rate (hepunits, volt / s; > 0, ``math.inf`` for a jump).
    """

    start: float
    target: float
    rate: float

    def __post_init__(self) -> None:
        if not self.rate > 0:
            msg = f"rate={self.rate / (volt / s):g} V/s must be > 0"
            raise SlowControlValueError(msg)

    @property
    def arrival(self) -> float:
        """Time (ns) at which the channel reaches its target (0 for a jump)."""
        return abs(self.target - self.start) / self.rate

    def at(self, t: float) -> float:
        """Voltage (hepunits) at time ``t`` (ns, >= 0) after the start."""
        if t >= self.arrival:
            return self.target
        return self.start + math.copysign(self.rate * t, self.target - self.start)


def gap_range(mcp_in: ChannelPath, mcp_out: ChannelPath) -> tuple[float, float]:
    """Lowest and highest V(MCP-out) - V(MCP-in) along two paths that start together.

    Exact: the difference of two straight ramps is piecewise linear with corners only where a
    channel arrives, so its extremes are among the start, the arrivals and the end.

    Returns
    -------
    tuple of float
        ``(lowest, highest)`` (hepunits).
    """
    gaps = [mcp_out.start - mcp_in.start]
    gaps += [mcp_out.at(t) - mcp_in.at(t) for t in (mcp_in.arrival, mcp_out.arrival)]
    return min(gaps), max(gaps)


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


_RESPONSE_NAMES: Final[dict[int, str]] = {
    sdo.RESPONSE_ABORTED: "abort",
    sdo.RESPONSE_UPLOAD: "upload response",
    sdo.RESPONSE_DOWNLOAD: "download response",
}


def _describe(frame: bytes) -> str:
    """An SDO response in words, for error messages."""
    command = frame[0] & 0xE0
    if command in (sdo.RESPONSE_SEGMENT_UPLOAD, sdo.RESPONSE_SEGMENT_DOWNLOAD):
        return f"segment response 0x{frame[0]:02X} (toggle {(frame[0] & sdo.TOGGLE_BIT) >> 4})"
    _, index, subindex = sdo.SDO_STRUCT.unpack_from(frame)
    kind = _RESPONSE_NAMES.get(command, f"response 0x{frame[0]:02X}")
    return f"{kind} for 0x{index:04X}:{subindex}"


class _StrictSdoClient(SdoClient):
    """canopen's SDO client, accepting only the answer to its own request.

    canopen (2.4) takes any frame on the response COB-ID as the answer to the request in
    flight; it checks the multiplexer of an upload response only, not that of a download
    response nor of an abort, and not the toggle bit of a download segment. This client checks
    every response against the request it answers (CiA 301 §7.2.4.3): an abort or an initiate
    response must carry the multiplexer (index, sub-index) of the transfer, an upload response
    must answer an upload and a download response a download, a segment response must carry the
    toggle bit of the segment request. Anything else raises
    :class:`~rfpmt.readout.errors.SlowControlProtocolError` (without sending an abort, which
    would end the other client's transfer): a response that is not ours is never a result.

    Parameters
    ----------
    rx_cobid, tx_cobid : int
        CAN identifiers to the server and from it.
    od : canopen.ObjectDictionary
        The node's object dictionary.
    label : str
        The node and channel in words, for error messages.
    """

    def __init__(self, rx_cobid: int, tx_cobid: int, od: canopen.ObjectDictionary, label: str):
        super().__init__(rx_cobid, tx_cobid, od)  # type: ignore[no-untyped-call]
        self.label = label
        self._request = bytes(8)
        self._multiplexer = (0, 0)

    def request_response(self, sdo_request: bytes | bytearray) -> bytes:
        """Send a request and return its answer (see the class docstring for the checks)."""
        self._request = bytes(sdo_request)
        if self._request[0] & 0xE0 in (sdo.REQUEST_UPLOAD, sdo.REQUEST_DOWNLOAD):
            _, index, subindex = sdo.SDO_STRUCT.unpack_from(self._request)
            self._multiplexer = (index, subindex)
        return cast("bytes", super().request_response(sdo_request))  # type: ignore[no-untyped-call]

    def read_response(self) -> bytes:
        """Wait for the response, check that it answers the request; raise on an abort."""
        try:
            response: bytes = self.responses.get(block=True, timeout=self.RESPONSE_TIMEOUT)
        except queue.Empty:
            msg = "No SDO response received"
            raise SdoCommunicationError(msg) from None
        if not self._answers(response):
            index, subindex = self._multiplexer
            msg = (
                f"{self.label}: the {_describe(response)} does not answer our request "
                f"0x{self._request[0]:02X} for 0x{index:04X}:{subindex}: another client is using "
                f"the same SDO channel (give each client its own, --sdo-channel); the result of "
                f"the request is unknown"
            )
            raise SlowControlProtocolError(msg)
        if response[0] == sdo.RESPONSE_ABORTED:
            (code,) = struct.unpack_from("<L", response, 4)
            raise SdoAbortedError(code)
        return response

    def _answers(self, response: bytes) -> bool:
        request = self._request[0]
        kind = response[0] & 0xE0
        multiplexer = sdo.SDO_STRUCT.unpack_from(response)[1:]
        if response[0] == sdo.RESPONSE_ABORTED:
            return multiplexer == self._multiplexer
        toggle = request & sdo.TOGGLE_BIT
        expected = {
            sdo.REQUEST_UPLOAD: (sdo.RESPONSE_UPLOAD, None),
            sdo.REQUEST_DOWNLOAD: (sdo.RESPONSE_DOWNLOAD, None),
            sdo.REQUEST_SEGMENT_UPLOAD: (sdo.RESPONSE_SEGMENT_UPLOAD, toggle),
            sdo.REQUEST_SEGMENT_DOWNLOAD: (sdo.RESPONSE_SEGMENT_DOWNLOAD, toggle),
        }.get(request & 0xE0)
        if expected is None:  # block transfers: this client never starts one
            return False
        answer, segment_toggle = expected
        if kind != answer:
            return False
        if segment_toggle is None:
            return multiplexer == self._multiplexer
        return response[0] & sdo.TOGGLE_BIT == segment_toggle

    def abort(self, abort_code: int = sdo.ABORT_GENERAL_ERROR) -> None:
        """Abort the transfer in flight, naming its multiplexer as CiA 301 requires."""
        request = bytearray(8)
        sdo.SDO_STRUCT.pack_into(request, 0, sdo.REQUEST_ABORTED, *self._multiplexer)
        struct.pack_into("<L", request, 4, abort_code)
        self.send_request(request)  # type: ignore[no-untyped-call]
        logger.info("%s: transfer aborted with code 0x%08X", self.label, abort_code)


class _RemoteNode(canopen.RemoteNode):
    """A remote node whose only SDO client is a strict one on the given server channel."""

    def __init__(
        self, node_id: int, od: canopen.ObjectDictionary, sdo_channel: int, label: str
    ) -> None:
        self._label = f"{label} (node {node_id}, SDO channel {sdo_channel})"
        super().__init__(node_id, od)
        # canopen made the default channel's client; a client left subscribed but never read
        # would queue every response on that channel for ever
        self.sdo_channels = []
        self.sdo = self.add_sdo(*sdo_channel_cob_ids(node_id, sdo_channel))

    def add_sdo(self, rx_cobid: int, tx_cobid: int) -> _StrictSdoClient:
        """Add a (strict) SDO client channel."""
        client = _StrictSdoClient(rx_cobid, tx_cobid, self.object_dictionary, self._label)
        self.sdo_channels.append(client)
        if self.has_network():
            self.network.subscribe(client.tx_cobid, client.on_response)
        return client


class _Network(canopen.Network):
    """canopen's network that also hands every frame it sends to :attr:`sent_listeners`.

    The frame goes to the listeners (``can.Listener``, e.g. a log writer) as it is handed to
    the bus, marked ``is_rx=False``, so that a log holds both directions in their order.
    """

    def __init__(self, bus: can.BusABC) -> None:
        super().__init__(bus)
        self.sent_listeners: list[can.Listener] = []

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        """Send one frame (canopen's hook for custom back-ends) and tell the listeners."""
        if not self.bus:
            msg = "Not connected to CAN bus"
            raise RuntimeError(msg)
        message = can.Message(
            timestamp=time.time(),
            arbitration_id=can_id,
            is_extended_id=can_id > 0x7FF,
            is_remote_frame=remote,
            is_rx=False,
            data=data,
        )
        for listener in list(self.sent_listeners):
            listener.on_message_received(message)
        with self.send_lock:
            self.bus.send(message)
        self.check()


class _NodeClient:
    """One remote node: serialised SDO transfers, typed errors, heartbeat bookkeeping."""

    label = "node"

    def __init__(
        self,
        network: canopen.Network,
        device: str,
        node_id: int,
        timeout: float,
        sdo_channel: int = 0,
    ):
        self.device = device
        od = load_object_dictionary(device, node_id)
        self.node = network.add_node(_RemoteNode(node_id, od, sdo_channel, self.label))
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
            except SlowControlProtocolError:
                raise  # an OSError too, but not a silent node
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
            except SlowControlProtocolError:
                raise  # an OSError too, but not a silent node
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


class _GuardedClient(_NodeClient):
    """A node client whose set values the host checks against :class:`SafetyLimits`."""

    kind = ""  # the device type, "hv" or "rf"

    def __init__(
        self,
        network: canopen.Network,
        node_id: int,
        timeout: float,
        limits: SafetyLimits,
        sdo_channel: int = 0,
    ):
        super().__init__(network, self.kind, node_id, timeout, sdo_channel)
        self.limits = limits


class HvSupplyClient(_GuardedClient):
    """HV supply (node 10): channels ``photocathode``, ``MCP-in``, ``MCP-out``, ``anode gap``."""

    label = "HV supply"
    kind = "hv"

    @staticmethod
    def channel_number(channel: str) -> int:
        """Sub-index (1-4) of a channel name."""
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
        """Set a channel's ramp rate (hepunits, volt / s); an MCP channel's path is checked."""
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
            flags=_bits(int(self.read(dev.HV_STATUS, n))),
            events=_bits(int(self.read(dev.HV_EVENTS, n))),
        )

    def interlock_closed(self) -> bool:
        """State of the interlock input."""
        return bool(self.read(dev.HV_INTERLOCK_INPUT))


class RfDriverClient(_GuardedClient):
    """RF driver (node 11): output = 2449 MHz master / divider."""

    label = "RF driver"
    kind = "rf"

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
    sdo_channel : int
        SDO server channel of every node that this client uses: 0 is the default channel
        (0x600/0x580 + node ID), 1 to :data:`~rfpmt.slow_control.nodes.SDO_CHANNELS`
        the additional server SDOs 0x1201 ff. Clients that run at the same time on one bus
        must each have a channel of their own (see ``docs/slow-control-bus.md``).

    Raises
    ------
    SlowControlValueError
        For an ``sdo_channel`` outside its range (the bus is then shut down).
    """

    def __init__(
        self,
        bus: can.BusABC,
        *,
        limits: SafetyLimits | None = None,
        timeout: float = 500 * ms,
        heartbeat_timeout: float = 500 * ms,
        node_ids: Mapping[str, int] = DEVICE_NODE_IDS,
        sdo_channel: int = 0,
    ) -> None:
        if sdo_channel not in range(SDO_CHANNELS + 1):
            bus.shutdown()
            msg = f"sdo_channel={sdo_channel!r} is not an SDO channel; use 0 to {SDO_CHANNELS}"
            raise SlowControlValueError(msg)
        self.limits = SafetyLimits() if limits is None else limits
        self.heartbeat_timeout = heartbeat_timeout
        self.sdo_channel = sdo_channel
        self.network = _Network(bus)
        self.network.NOTIFIER_CYCLE = NOTIFIER_CYCLE
        self.network.connect()
        ids = node_ids
        self.hv = HvSupplyClient(self.network, ids["hv"], timeout, self.limits, sdo_channel)
        self.rf = RfDriverClient(self.network, ids["rf"], timeout, self.limits, sdo_channel)
        self.env = EnvironmentClient(self.network, "env", ids["env"], timeout, sdo_channel)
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
        timeout: float = 500 * ms,
        **options: Any,
    ) -> SlowControl:
        """Open a bus (see :func:`~rfpmt.slow_control.bus.open_bus`) and a client on it.

        With ``socketcand``, the broker's handshake must complete within ``timeout`` (ns, the
        SDO timeout too), and every later send on the connection is bounded by it as well.

        Raises
        ------
        NodeTimeoutError
            If the peer at ``host:port`` accepts the connection but does not greet within
            ``timeout``.
        SlowControlProtocolError
            If it answers with something other than the socketcand handshake.
        """
        if interface != "socketcand":
            return cls(
                open_bus(interface, channel, host=host, port=port), timeout=timeout, **options
            )
        quiet_socketcand_parser()
        _check_greeting(host, port, timeout)
        with _SOCKET_DEFAULT_LOCK:
            # python-can's socketcand bus makes its socket inside its constructor, without a
            # timeout: give the sockets made meanwhile one
            previous = socket.getdefaulttimeout()
            socket.setdefaulttimeout(timeout / s)
            try:
                bus = open_bus(interface, channel, host=host, port=port)
            except TimeoutError as error:
                msg = (
                    f"the socketcand peer at {host}:{port} did not complete the handshake "
                    f"within {timeout / ms:g} ms"
                )
                raise NodeTimeoutError(msg) from error
            except can.CanError as error:
                msg = f"the socketcand peer at {host}:{port} is not a socketcand broker: {error}"
                raise SlowControlProtocolError(msg) from error
            finally:
                socket.setdefaulttimeout(previous)
        return cls(bus, timeout=timeout, **options)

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
        hv = self.hv.statuses(HV_CHANNELS)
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


_SOCKET_DEFAULT_LOCK = threading.Lock()


def _check_greeting(host: str, port: int, timeout: float) -> None:
    """Make sure the peer at ``host:port`` greets like a socketcand server within ``timeout``.

    On a connection of its own, closed again (python-can's bus leaks its socket when its
    handshake fails). A refused connection is left to :func:`open_bus` to report.

    Raises
    ------
    NodeTimeoutError
        If the peer accepts but says nothing within ``timeout`` (ns).
    SlowControlProtocolError
        If it says something other than ``< hi >``.
    """
    where = f"the socketcand peer at {host}:{port}"
    try:
        with socket.create_connection((host, port), timeout=timeout / s) as probe:
            greeting = probe.recv(256)
    except TimeoutError as error:
        msg = f"{where} did not greet within {timeout / ms:g} ms"
        raise NodeTimeoutError(msg) from error
    except OSError:
        return
    if greeting != b"< hi >":
        msg = f"{where} is not a socketcand broker: it greeted {greeting[:40]!r}, not '< hi >'"
        raise SlowControlProtocolError(msg)


class _DemoteToDebug(logging.Filter):
    """Turns python-can's "Got incomplete message" warnings into debug records.

    A frame split between two TCP reads is normal on a busy connection; python-can's
    socketcand bus logs each one as a warning while it waits for the rest.
    """

    def filter(self, record: logging.LogRecord) -> bool:
        if not record.getMessage().startswith("Got incomplete message"):
            return True
        record.levelno, record.levelname = logging.DEBUG, "DEBUG"
        return _SOCKETCAND_LOGGER.isEnabledFor(logging.DEBUG)  # as if logged at debug


_SOCKETCAND_LOGGER: Final = logging.getLogger("can.interfaces.socketcand.socketcand")


def quiet_socketcand_parser() -> None:
    """Log python-can's socketcand "incomplete message" warnings at debug level (idempotent)."""
    if not any(isinstance(f, _DemoteToDebug) for f in _SOCKETCAND_LOGGER.filters):
        _SOCKETCAND_LOGGER.addFilter(_DemoteToDebug())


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
    """Every frame a client receives and sends, to a python-can log file (``.asc``, ``.blf``, ...).

    Received frames come from the client's notifier, sent ones from its network as they are
    handed to the bus (``is_rx=False``: ``Tx`` in ASC, the transmit direction in BLF, ``T``
    in a candump ``.log``), through python-can's own writers, so the usual CAN tools open the
    log.

    The log is written under a temporary name beside ``path`` and renamed to ``path`` only by
    a :meth:`close` that succeeds (through :func:`rfpmt.io.hdf5.atomic_output`): a run that fails
    (an exception in the ``with`` block, :meth:`abort`, or a frame that could not be written)
    leaves no file under ``path`` and removes the temporary, so no partial log ever remains.
    Use it as a context manager.

    Received frames are delivered by the notifier thread of the client's bus, sent ones by
    the thread that sends them. A write error there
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
        self._sent_listeners = client.network.sent_listeners
        self._lock = threading.Lock()  # writer use: notifier and sending threads against close
        self._closed = False
        self._error: Exception | None = None
        self._writer: can.io.generic.MessageWriter
        with contextlib.ExitStack() as stack:
            temporary = stack.enter_context(hdf5.atomic_output(self.path))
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
        self._sent_listeners.append(self)

    def on_message_received(self, message: can.Message) -> None:
        """Write one frame (python-can :class:`can.Listener` protocol)."""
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
            self._sent_listeners.remove(self)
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
        temporary = self._stack.enter_context(hdf5.atomic_output(path))
        self._file = self._stack.enter_context(h5py.File(temporary, "w"))
        hdf5.write_provenance(self._file, config, None)
        self._appender: hdf5.TableAppender | None = None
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
            self._appender = hdf5.TableAppender(self._file, "slow_control", block, _COLUMNS)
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

"""The CANopen master of a slow-control crate: HV supply, RF driver and environment in one client.

:class:`SlowControl` connects to the three nodes of a crate (real hardware on SocketCAN, or the
simulation of :mod:`rfpmt.slow_control.nodes`) using their EDS files, and offers typed
methods per device: :class:`~rfpmt.slow_control.hv_client.HvSupplyClient` (``set_voltage``,
``ramp``, ``status``, ...), :class:`~rfpmt.slow_control.clients.RfDriverClient`
(``set_divider``, ``lock_status``, ...), :class:`~rfpmt.slow_control.clients.EnvironmentClient`
(``temperatures``, ``pressure``, ``interlock``, ...). Arguments and results are in hepunits
(``2 * kilovolt``, ``50 * volt / s``).

Safety: every set value is checked against
:class:`~rfpmt.slow_control.limits.SafetyLimits` *before* anything is sent
(:class:`~rfpmt.slow_control.errors.SafetyLimitError`); what the device refuses comes back as
:class:`~rfpmt.slow_control.errors.DeviceRefusedError` with the SDO abort code and its meaning;
a node that does not answer within the timeout, or whose heartbeat stops for longer than the
heartbeat timeout, gives :class:`~rfpmt.slow_control.errors.NodeTimeoutError`. Transfers to
one node are serialised by a lock, so threads can share a client.

Sharing the bus: each client talks to the nodes on an SDO channel of its own (``sdo_channel``,
CiA 301 server SDO objects 0x1200 ff., see ``docs/slow-control-bus.md``), and accepts only the
answer to its own request: an SDO response whose index, sub-index or toggle bit does not match
the request is a :class:`~rfpmt.slow_control.errors.SlowControlProtocolError`, never a result.
"""

from __future__ import annotations

import socket
import threading
import time
from collections.abc import Callable, Mapping
from types import TracebackType
from typing import Any, Self

import can
from hepunits import ms, s

from rfpmt.slow_control._sdo import TappedNetwork
from rfpmt.slow_control.bus import (
    DEFAULT_CHANNEL,
    DEFAULT_HOST,
    DEFAULT_PORT,
    NOTIFIER_CYCLE,
    open_bus,
    quiet_socketcand_parser,
)
from rfpmt.slow_control.clients import EnvironmentClient, NodeClient, RfDriverClient
from rfpmt.slow_control.devices import HV_CHANNELS
from rfpmt.slow_control.errors import (
    NodeTimeoutError,
    SlowControlProtocolError,
    SlowControlValueError,
)
from rfpmt.slow_control.hv_client import HvSupplyClient
from rfpmt.slow_control.limits import SafetyLimits
from rfpmt.slow_control.object_dictionary import DEVICE_NODE_IDS, SDO_CHANNELS

__all__ = ["SlowControl"]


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
        (0x600/0x580 + node ID), 1 to :data:`~rfpmt.slow_control.object_dictionary.SDO_CHANNELS`
        the additional server SDOs 0x1201 ff. Clients that run at the same time on one bus
        must each have a channel of their own (see ``docs/slow-control-bus.md``).

    Raises
    ------
    SlowControlValueError
        For an ``sdo_channel`` outside its range (the bus is then shut down).

    Examples
    --------
    Ramp the photocathode of a simulated crate (its clock moves when the crate advances):

    >>> from hepunits import ms, s, volt
    >>> from rfpmt.slow_control import SimulatedClock, open_bus, simulated_crate
    >>> with simulated_crate("sc-doc", clock=SimulatedClock(), heartbeat_time=20 * ms) as crate:
    ...     with SlowControl(open_bus("virtual", "sc-doc")) as client:
    ...         client.wait_for_nodes()
    ...         client.start()
    ...         client.hv.set_ramp_rate("photocathode", 100 * volt / s)
    ...         client.hv.set_voltage("photocathode", 200 * volt)
    ...         client.hv.switch("photocathode", True)
    ...         crate.advance(1 * s)
    ...         status = client.hv.status("photocathode")
    >>> status.voltage / volt, sorted(status.flags)
    (100.0, ['on', 'ramping'])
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
        self.network = TappedNetwork(bus)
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
    def clients(self) -> dict[str, NodeClient]:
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

"""The EPICS bridge: a Channel Access server (caproto) in front of a slow-control master.

Every PV of :func:`~rfpmt.slow_control.epics_pvs.pv_table` is a caproto channel. A poll loop
reads each node through the master (:class:`~rfpmt.slow_control.master.SlowControl`) and posts
the values with the timestamps of the CAN frames that carried them and their alarm severity;
the PVs of a node whose heartbeat is lost, or that does not answer, go to severity INVALID
(``...:Conn`` = Lost), and so do those of a node whose reading fails otherwise (another
client on the bridge's SDO channel); the bridge keeps serving. A put on an output PV calls
the master's client method (the same as ``rfpmt sc set``): what that method refuses (a
safety limit, the device, a lost node) answers the client with a put failure, leaves the PV
as it was, is logged and is shown in ``...:LastError``. Every other PV is read-only.

Needs the optional extra ``rfpmt[epics]`` (caproto).
"""

from __future__ import annotations

import asyncio
import functools
import logging
import time
from collections.abc import Callable, Mapping
from typing import Any

from caproto import (
    AccessRights,
    AlarmStatus,
    ChannelChar,
    ChannelData,
    ChannelDouble,
    ChannelEnum,
    ChannelInteger,
    ChannelType,
    Forbidden,
    native_type,
)
from caproto.asyncio.server import Context
from hepunits import s

import rfpmt.slow_control.devices as dev
from rfpmt.slow_control.devices import HV_CHANNELS
from rfpmt.slow_control.epics_pvs import SEVERITIES, Alarm, Pv, alarm_of
from rfpmt.slow_control.errors import (
    NodeTimeoutError,
    SlowControlError,
    SlowControlValueError,
)
from rfpmt.slow_control.master import SlowControl

__all__ = [
    "MESSAGE_LENGTH",
    "ChannelAccessServerError",
    "EpicsBridge",
    "device_thresholds",
    "read_device",
]

#: characters of ``LastError`` (a char waveform, ``caget -S``)
MESSAGE_LENGTH = 1024
#: CiA 301 heartbeat state of a node that (re)booted and waits for NMT start
PRE_OPERATIONAL = 127

logger = logging.getLogger(__name__)


class ChannelAccessServerError(SlowControlError, ConnectionError):
    """The Channel Access server stopped or could not start (an address it cannot bind)."""


def device_thresholds(master: SlowControl) -> dict[str, float]:
    """The environment's present interlock thresholds (degC, mbar): the ``HIHI`` alarms."""
    return {
        "temperature": float(master.env.read(dev.ENV_TEMPERATURE_LIMIT)),
        "pressure": float(master.env.read(dev.ENV_PRESSURE_LIMIT)),
    }


def read_device(master: SlowControl, device: str) -> dict[str, Any]:
    """One reading of a node through the master (blocking): what the PVs' ``get`` take.

    HV: ``{"channels": {name: HvChannelStatus}}``; RF: its ``status()``; environment: the
    temperatures, pressure, interlock and interlock ``thresholds`` (degC, mbar). Each with
    ``"nmt"``, the NMT state code of the node's last heartbeat.
    """
    reading: dict[str, Any]
    if device == "hv":
        reading = {"channels": master.hv.statuses(HV_CHANNELS)}
    elif device == "rf":
        reading = master.rf.status()
    else:
        reading = {
            "temperatures": master.env.temperatures(),
            "pressure": master.env.pressure(),
            "interlock": master.env.interlock(),
            "thresholds": device_thresholds(master),
        }
    reading["nmt"] = master.clients[device].heartbeat_state
    return reading


def _state_index(pv: Pv, text: str) -> int:
    """The state a string put names: a state string, or its index as a decimal string."""
    names = [name for name, _ in pv.states]
    if text in names:
        return names.index(text)
    if text.strip().isdecimal() and int(text) < len(names):
        return int(text)
    msg = (
        f"{pv.name}: {text!r} is not a state; use one of {', '.join(names)} "
        f"or its index 0 to {len(names) - 1}"
    )
    raise SlowControlValueError(msg)


class _Put:
    """The put hook of an output channel: the master's method runs in a worker thread."""

    def __init__(self, bridge: EpicsBridge, pv: Pv) -> None:
        self.bridge, self.pv = bridge, pv

    async def __call__(self, value: Any) -> Any:
        put = self.pv.put
        assert put is not None  # only output PVs get a hook
        raw = value[0] if isinstance(value, list | tuple) else value
        raw = raw.item() if hasattr(raw, "item") else raw  # a numpy scalar from the wire
        loop = asyncio.get_running_loop()
        try:
            if self.pv.states and isinstance(raw, str):
                raw = _state_index(self.pv, raw)
            await loop.run_in_executor(None, put, self.bridge.master, raw)
        except (SlowControlError, ValueError) as error:
            await self.bridge.refused(self.pv, raw, error)
            raise
        return value


class _StateChannel(ChannelEnum):  # type: ignore[misc]  # caproto is untyped
    """An output enum channel that also takes a state's index as a string (``caput PV 1``,
    as an EPICS bo/mbbo record does); another string is refused naming the states."""

    hook: _Put

    async def write_from_dbr(self, data: Any, data_type: Any, metadata: Any, **kwargs: Any) -> Any:
        if native_type(data_type) == ChannelType.STRING:
            items = [data] if isinstance(data, bytes | str) else list(data)
            texts = [v.decode(self.string_encoding) if isinstance(v, bytes) else v for v in items]
            pv = self.hook.pv
            try:
                data = [pv.states[_state_index(pv, text)][0] for text in texts]
            except SlowControlValueError as error:
                await self.hook.bridge.refused(pv, texts[0], error)
                raise
        return await super().write_from_dbr(data, data_type, metadata, **kwargs)


def _alarm_fields(alarm: Alarm) -> dict[str, float]:
    """caproto's metadata fields of the limits that are set."""
    fields = {
        "upper_alarm_limit": alarm.hihi,
        "upper_warning_limit": alarm.high,
        "lower_warning_limit": alarm.low,
        "lower_alarm_limit": alarm.lolo,
    }
    return {key: limit for key, limit in fields.items() if limit is not None}


def _read_only(hostname: str, username: str) -> AccessRights:
    """``check_access`` of a PV without a put hook: every client may read, none write."""
    del hostname, username
    return AccessRights.READ


def _make_channel(pv: Pv, hook: _Put | None) -> ChannelData:
    """A caproto channel with the PV's units, limits and states; read-only without ``hook``.

    caproto grants read and write by default; a PV without a put hook answers every client
    with read access only (CA clients then refuse to put) and refuses a put that comes
    anyway (caproto's ``auth_write`` asks the same ``check_access``).
    """
    metadata: dict[str, Any] = {}
    if pv.record in ("ai", "ao"):
        metadata.update(_alarm_fields(pv.alarm))
        if pv.display is not None:
            metadata["lower_disp_limit"], metadata["upper_disp_limit"] = pv.display
        if pv.drive is not None:
            metadata["lower_ctrl_limit"], metadata["upper_ctrl_limit"] = pv.drive
        kind: type[ChannelData] = ChannelDouble
        metadata.update(value=0.0, units=pv.egu, precision=pv.prec)
    elif pv.states:
        kind = ChannelEnum if hook is None else _StateChannel
        metadata.update(value=pv.states[0][0], enum_strings=[name for name, _ in pv.states])
    elif pv.record == "waveform":
        kind = ChannelChar
        metadata.update(value="", max_length=MESSAGE_LENGTH)
    else:
        kind = ChannelInteger
        metadata.update(value=0)
        if pv.drive is not None:
            metadata["lower_ctrl_limit"], metadata["upper_ctrl_limit"] = (int(x) for x in pv.drive)
    channel = kind(**metadata)
    if hook is None:
        channel.check_access = _read_only
    else:
        channel.verify_value = hook
        if isinstance(channel, _StateChannel):
            channel.hook = hook
    return channel


class _RefusedBeacons(logging.Filter):
    """Turn caproto's traceback per refused beacon into one warning.

    A beacon to an address where no CA repeater listens (127.0.0.1:5065 on a host without
    caRepeater or caproto-repeater) comes back refused at every beacon period; the PVs are
    still found by search, so the bridge says it once and keeps beaconing.
    """

    def __init__(self) -> None:
        super().__init__()
        self.told: set[str] = set()

    def filter(self, record: logging.LogRecord) -> bool:
        error = record.exc_info[1] if record.exc_info else None
        refused = error is not None and isinstance(error.__cause__, ConnectionRefusedError)
        if not (refused and str(record.msg).startswith("Failed to send beacon")):
            return True
        target = record.args[0] if isinstance(record.args, tuple) and record.args else None
        address = ":".join(str(part) for part in target) if isinstance(target, tuple) else "?"
        if address not in self.told:
            self.told.add(address)
            logger.warning(
                "no Channel Access repeater at %s: beacons are not delivered (clients still "
                "find the PVs by search; most CA clients start a repeater)",
                address,
            )
        return False


class _RefusedPuts(logging.Filter):
    """Drop caproto's traceback for a put the bridge refused (and has logged as a warning).

    caproto logs every exception of a put hook as an error with its traceback ("Invalid write
    request") before it answers ECA_PUTFAIL; a refusal by the master is no server error, and
    :meth:`EpicsBridge.refused` has said why. A put to a read-only PV (caproto's
    ``Forbidden``) is told as a one-line warning. Any other exception keeps caproto's record.
    """

    def filter(self, record: logging.LogRecord) -> bool:
        error = record.exc_info[1] if record.exc_info else None
        if not str(record.msg).startswith("Invalid write request"):
            return True
        if isinstance(error, Forbidden):
            logger.warning("a put to a read-only PV refused: %s", error)
            return False
        return not isinstance(error, SlowControlError | ValueError)


def _close_sockets(context: Context) -> None:
    """Close the sockets a failed ``Context.run`` leaves open (it closes them only once it
    has started; the one whose bind failed is the failure's own, closed with it)."""
    sockets = [
        *context.tcp_sockets.values(),
        *context.udp_socks.values(),
        *(sock for _, sock in context.beacon_socks.values()),
    ]
    for sock in sockets:
        sock.close()


class EpicsBridge:
    """Channel Access server for a connected master.

    Parameters
    ----------
    master : SlowControl
        The connected, started master (its clients and limits decide every write).
    pvs : list of Pv
        The table (:func:`~rfpmt.slow_control.epics_pvs.pv_table` of ``master.limits``).
    prefix : str
        Prepended to every name (e.g. ``"RFPMT:"``).
    period : float
        Time between two polls (ns, > 0).
    restart : bool
        Send NMT start to a node whose heartbeat says PRE-OPERATIONAL (a node rebooted, or
        lost and power cycled); False: leave every node's NMT state alone.
    """

    def __init__(
        self,
        master: SlowControl,
        pvs: list[Pv],
        prefix: str,
        period: float,
        *,
        restart: bool = True,
    ) -> None:
        self.master, self.prefix, self.period = master, prefix, period
        self.restart = restart
        self.pvs = pvs
        self.channels: dict[str, ChannelData] = {
            pv.name: _make_channel(pv, _Put(self, pv) if pv.writable else None) for pv in pvs
        }
        self.cycles = 0
        self.last_error = ""
        #: device -> the error of its last reading, while its readings fail
        self.unread: dict[str, SlowControlError] = {}
        #: devices sent NMT start in this stretch of PRE-OPERATIONAL
        self.starting: set[str] = set()
        #: alarm limits posted to each PV whose limits the device holds
        self.alarms: dict[str, Alarm] = {pv.name: pv.alarm for pv in pvs}

    @property
    def lost(self) -> set[str]:
        """Devices whose last reading failed for want of an answer (or of a heartbeat)."""
        return {d for d, error in self.unread.items() if isinstance(error, NodeTimeoutError)}

    @property
    def pvdb(self) -> Mapping[str, ChannelData]:
        """Full PV name -> channel, for caproto's server context."""
        return {self.prefix + name: channel for name, channel in self.channels.items()}

    async def refused(self, pv: Pv, value: Any, error: BaseException) -> None:
        """Log a refused put and show it in ``LastError`` (the put then fails)."""
        await self._tell(f"{pv.name} = {value} refused: {error}")

    async def _tell(self, reason: str) -> None:
        """Log ``reason`` as a warning and show it in ``LastError``."""
        logger.warning("%s", reason)
        await self.channels["LastError"].write(reason[: MESSAGE_LENGTH - 1], verify_value=False)
        self.last_error = reason

    async def _post(self, pv: Pv, value: Any, timestamp: float, reading: Any = None) -> None:
        status, severity = alarm_of(pv, value, reading)
        channel = self.channels[pv.name]
        alarm = pv.alarm_at(reading)
        if alarm != self.alarms[pv.name]:  # the device's threshold changed
            await channel.write_metadata(**_alarm_fields(alarm))
            self.alarms[pv.name] = alarm
        if pv.states:
            value = pv.states[int(value)][0]
        await channel.write(
            value,
            verify_value=False,
            timestamp=timestamp,
            severity=SEVERITIES[severity],
            status=AlarmStatus[status],
        )

    async def _invalidate(self, device: str, timestamp: float, *, lost: bool) -> None:
        """Every PV of ``device`` INVALID (COMM) at its value; ``...:Conn`` Lost if ``lost``."""
        for pv in self.pvs:
            if pv.device == device:
                channel = self.channels[pv.name]
                value = "Lost" if lost and pv.name.endswith(":Conn") else channel.value
                await channel.write(
                    value,
                    verify_value=False,
                    timestamp=timestamp,
                    severity=SEVERITIES["INVALID"],
                    status=AlarmStatus.COMM,
                )

    async def poll_once(self) -> None:
        """Read every node once and post its PVs (INVALID for a node whose reading fails).

        A reading that fails (:class:`~rfpmt.slow_control.errors.SlowControlError`: a lost
        node, a silent one, a response that answers another client on the same SDO channel)
        makes the node's PVs INVALID and is logged and shown in ``LastError`` once, at the
        start of a stretch of such failures; the other nodes are read as usual. With
        ``restart``, a node whose heartbeat says PRE-OPERATIONAL is sent NMT start.

        A PV's timestamp is that of the CAN frame that answered the SDO upload of its EDS
        object in this reading (``upload_times`` of the node's SDO client);
        a PV whose object the reading does not upload (``...:Conn``) takes the node's newest
        answer. The PVs of a lost node take the time the loss was noticed, ``Heartbeat`` the
        end of the cycle.
        """
        loop = asyncio.get_running_loop()
        for device in ("hv", "rf", "env"):
            upload_times = self.master.clients[device].node.sdo.upload_times
            upload_times.clear()  # what this reading answers, nothing older
            try:
                reading = await loop.run_in_executor(
                    None, functools.partial(read_device, self.master, device)
                )
            except SlowControlError as error:
                previous = self.unread.get(device)
                self.unread[device] = error
                if type(previous) is not type(error):
                    await self._tell(f"{device}: reading failed: {error}")
                lost = isinstance(error, NodeTimeoutError)
                await self._invalidate(device, time.time(), lost=lost)
                continue
            if self.unread.pop(device, None) is not None:
                logger.warning("%s: node answers again", device)
            await self._start_if_rebooted(device, reading["nmt"])
            stamps = dict(upload_times)
            newest = max(stamps.values(), default=time.time())
            for pv in self.pvs:
                if pv.device == device:
                    stamp = newest if pv.origin is None else stamps.get(pv.origin, newest)
                    await self._post(pv, pv.get(reading), stamp, reading)
        self.cycles += 1
        await self._post(self.pvs[0], self.cycles, time.time())

    async def _start_if_rebooted(self, device: str, state: int | None) -> None:
        """With ``restart``: NMT start to a node in PRE-OPERATIONAL, told once a stretch."""
        if not (self.restart and state == PRE_OPERATIONAL):
            self.starting.discard(device)
            return
        if device not in self.starting:
            logger.warning("%s: node is PRE-OPERATIONAL (rebooted?); NMT start", device)
            self.starting.add(device)
        loop = asyncio.get_running_loop()
        await loop.run_in_executor(None, self.master.clients[device].nmt, "OPERATIONAL")

    async def _poll(self, listening: asyncio.Event, ready: Callable[[], None] | None) -> None:
        """Once the server listens: poll, ``ready()``, then poll every ``period``."""
        await listening.wait()
        await self.poll_once()
        if ready is not None:
            ready()
        while True:
            await asyncio.sleep(self.period / s)
            await self.poll_once()

    async def serve(
        self, interfaces: list[str] | None = None, ready: Callable[[], None] | None = None
    ) -> None:
        """Serve and poll until cancelled; ``ready()`` is called once the server's sockets
        are bound and the first poll is posted.

        ``interfaces`` default to ``EPICS_CAS_INTF_ADDR_LIST`` (caproto: all interfaces
        when it is unset); the port is ``EPICS_CAS_SERVER_PORT`` (default 5064).

        Raises
        ------
        ChannelAccessServerError
            If the server cannot bind its sockets (an address this host does not have, a UDP
            port another program holds) or stops; it names the addresses and the port.
        """
        context = Context(self.pvdb, interfaces)
        beacons, puts = _RefusedBeacons(), _RefusedPuts()
        logging.getLogger("caproto.ctx").addFilter(beacons)
        logging.getLogger("caproto.circ").addFilter(puts)
        listening = asyncio.Event()

        async def on_startup(async_lib: object) -> None:  # caproto: after every bind
            del async_lib
            listening.set()

        server = asyncio.create_task(context.run(log_pv_names=False, startup_hook=on_startup))
        poller = asyncio.create_task(self._poll(listening, ready))
        try:
            await asyncio.wait({server, poller}, return_when=asyncio.FIRST_COMPLETED)
            if server.done():
                error = server.exception()
                cause = error.__cause__ if error is not None else None
                where = f"{', '.join(context.interfaces)} port {context.ca_server_port}"
                reason = f"{error}" + (f" ({cause})" if cause is not None else "")
                msg = f"the Channel Access server cannot serve on {where}: {reason or 'stopped'}"
                _close_sockets(context)
                raise ChannelAccessServerError(msg) from error
            await poller  # its exception
        finally:
            for task in (poller, server):
                task.cancel()
            await asyncio.gather(poller, server, return_exceptions=True)
            logging.getLogger("caproto.ctx").removeFilter(beacons)
            logging.getLogger("caproto.circ").removeFilter(puts)

"""The EPICS bridge: a Channel Access server (caproto) in front of a slow-control master.

Every PV of :func:`~rfpmt.slow_control.epics_pvs.pv_table` is a caproto channel. A poll loop
reads each node through the master (:class:`~rfpmt.slow_control.master.SlowControl`) and posts
the values with the timestamps of the CAN frames that carried them and their alarm severity;
the PVs of a node whose reading fails (a lost heartbeat, a node that does not answer or that
an NMT command STOPPED, another client on the bridge's SDO channel) go to severity INVALID,
but for ``...:Conn`` and ``...:NMT``, which follow the node's heartbeat (INVALID, and Lost,
only when that is lost); the bridge keeps serving. A put on an output PV calls the master's
client method (the same as ``rfpmt sc set``): what that method refuses (a safety limit, the
device, a lost node), and a value caproto cannot convert to the PV's type, answers the client
with a put failure, leaves the PV as it was, is logged and is shown in ``...:LastError``.
Every other PV is read-only.

Needs the optional extra ``rfpmt[epics]`` (caproto).
"""

from __future__ import annotations

import asyncio
import functools
import logging
import socket
import time
from collections.abc import Callable, Mapping, Sequence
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
#: CiA 301 heartbeat states: the boot-up message, STOPPED, and PRE-OPERATIONAL (a node that
#: booted waits there for NMT start)
BOOT_UP, STOPPED, PRE_OPERATIONAL = 0, 4, 127
#: why a node is due to be started when the bridge starts
_AT_START = "at the bridge's start"
#: attribute set on an exception whose refusal the bridge has logged and shown
_TOLD = "told_by_bridge"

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


def _scalar(value: Any) -> Any:
    """The first element of a value from the wire as a Python scalar (bytes as text)."""
    if hasattr(value, "tolist"):  # a numpy array or scalar, caproto's DbrStringArray
        value = value.tolist()
    if isinstance(value, Sequence) and not isinstance(value, str | bytes):
        value = value[0] if len(value) else ""
    return value.decode("latin-1") if isinstance(value, bytes) else value


class _Put:
    """The put hook of an output channel: the master's method runs in a worker thread."""

    def __init__(self, bridge: EpicsBridge, pv: Pv) -> None:
        self.bridge, self.pv = bridge, pv

    async def __call__(self, value: Any) -> Any:
        put = self.pv.put
        assert put is not None  # only output PVs get a hook
        raw = _scalar(value)
        loop = asyncio.get_running_loop()
        try:
            if self.pv.states and isinstance(raw, str):
                raw = _state_index(self.pv, raw)
            await loop.run_in_executor(None, put, self.bridge.master, raw)
        except (SlowControlError, ValueError) as error:
            await self.bridge.refused(self.pv, raw, error)
            raise
        return value


class _Output(ChannelData):  # type: ignore[misc]  # caproto is untyped
    """An output channel: a put whose value caproto refuses before the put hook (a string
    that is no number, an enum index beyond the states: ``CaprotoConversionError``) is
    reported as the hook's refusals are (logged once, ``LastError``) and fails."""

    hook: _Put

    async def write_from_dbr(self, data: Any, data_type: Any, metadata: Any, **kwargs: Any) -> Any:
        try:
            return await super().write_from_dbr(data, data_type, metadata, **kwargs)
        except ValueError as error:
            if not getattr(error, _TOLD, False):  # the hook's refusals are told already
                await self.hook.bridge.refused(self.hook.pv, _scalar(data), error)
            raise


class _OutputDouble(_Output, ChannelDouble):  # type: ignore[misc]  # caproto is untyped
    """An ``ao`` record's channel."""


class _OutputInteger(_Output, ChannelInteger):  # type: ignore[misc]  # caproto is untyped
    """A ``longout`` record's channel."""


class _StateChannel(_Output, ChannelEnum):  # type: ignore[misc]  # caproto is untyped
    """An output enum channel that also takes a state's index as a string (``caput PV 1``,
    as an EPICS bo/mbbo record does); another string is refused naming the states."""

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
        kind: type[ChannelData] = ChannelDouble if hook is None else _OutputDouble
        metadata.update(value=0.0, units=pv.egu, precision=pv.prec)
    elif pv.states:
        kind = ChannelEnum if hook is None else _StateChannel
        metadata.update(value=pv.states[0][0], enum_strings=[name for name, _ in pv.states])
    elif pv.record == "waveform":
        kind = ChannelChar
        metadata.update(value="", max_length=MESSAGE_LENGTH)
    else:
        kind = ChannelInteger if hook is None else _OutputInteger
        metadata.update(value=0)
        if pv.drive is not None:
            metadata["lower_ctrl_limit"], metadata["upper_ctrl_limit"] = (int(x) for x in pv.drive)
    channel = kind(**metadata)
    if hook is None:
        channel.check_access = _read_only
    else:
        channel.verify_value = hook
        if isinstance(channel, _Output):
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

    caproto logs every exception of a put as an error with its traceback ("Invalid write
    request") before it answers ECA_PUTFAIL; a refusal (by the master, or of a value caproto
    cannot convert) is no server error, and :meth:`EpicsBridge.refused` has said why: only
    the records of the exceptions it told are dropped. A put to a read-only PV (caproto's
    ``Forbidden``) is told as a one-line warning. Any other exception keeps caproto's record.
    """

    def filter(self, record: logging.LogRecord) -> bool:
        error = record.exc_info[1] if record.exc_info else None
        if not str(record.msg).startswith("Invalid write request"):
            return True
        if isinstance(error, Forbidden):
            logger.warning("a put to a read-only PV refused: %s", error)
            return False
        return not getattr(error, _TOLD, False)


def _close_sockets(context: Context, error: BaseException | None) -> None:
    """Close the sockets a failed ``Context.run`` leaves open: the context's (it closes them
    only once it has started) and the one whose bind failed, which caproto holds only in a
    local variable of the frame that raised ``error`` (found through its traceback; without
    this it stays open until the garbage collector frees that traceback)."""
    sockets = [
        *context.tcp_sockets.values(),
        *context.udp_socks.values(),
        *(sock for _, sock in context.beacon_socks.values()),
    ]
    traceback = None if error is None else error.__traceback__
    while traceback is not None:
        frame_locals = traceback.tb_frame.f_locals.values()
        sockets += [value for value in frame_locals if isinstance(value, socket.socket)]
        traceback = traceback.tb_next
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
        Send NMT start to a node whose heartbeat says PRE-OPERATIONAL at the bridge's start,
        after its boot-up message (it rebooted) or after its heartbeat was lost; a node an
        NMT command put into PRE-OPERATIONAL or STOPPED later is left so. False: leave every
        node's NMT state alone.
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
        #: device -> why its readings fail ("STOPPED" or the error's class), while they do
        self.unread: dict[str, str] = {}
        #: devices whose heartbeat was lost at their last reading (``...:Conn`` Lost)
        self.lost: set[str] = set()
        #: device -> when it is to be started once its heartbeat says PRE-OPERATIONAL
        self.to_start: dict[str, str] = {}
        #: devices sent NMT start in this stretch of PRE-OPERATIONAL
        self.starting: set[str] = set()
        #: boot-up messages of each node counted so far
        self.boot_ups = {device: client.boot_ups for device, client in master.clients.items()}
        if restart:
            self.to_start = dict.fromkeys(master.clients, _AT_START)
            master.on_node_lost(self._on_node_lost)
        #: alarm limits posted to each PV whose limits the device holds
        self.alarms: dict[str, Alarm] = {pv.name: pv.alarm for pv in pvs}

    def _on_node_lost(self, device: str) -> None:
        """The master's watchdog (its thread): the node is to be started when it is back."""
        self.to_start[device] = "after its heartbeat was lost"

    @property
    def pvdb(self) -> Mapping[str, ChannelData]:
        """Full PV name -> channel, for caproto's server context."""
        return {self.prefix + name: channel for name, channel in self.channels.items()}

    async def refused(self, pv: Pv, value: Any, error: BaseException) -> None:
        """Log a refused put and show it in ``LastError`` (the put then fails with ``error``,
        marked as told: caproto's record of it is dropped)."""
        setattr(error, _TOLD, True)
        reason = str(error) or str(error.__cause__)  # caproto's conversion error: its cause
        await self._tell(f"{pv.name} = {value} refused: {reason}")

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

    async def _unread(self, device: str, key: str, reason: str) -> None:
        """A node not read: ``reason`` told once a stretch of failures with the same ``key``
        (logged, ``LastError``); its PVs INVALID (COMM) at their values, but for those of the
        heartbeat (``...:Conn``, ``...:NMT``): posted from it, INVALID and Lost only while
        the heartbeat is lost."""
        client = self.master.clients[device]
        lost = client.lost
        if self.unread.get(device) != key:
            await self._tell(reason)
        self.unread[device] = key
        if lost:
            self.lost.add(device)
        else:
            self.lost.discard(device)
        timestamp = time.time()
        for pv in self.pvs:
            if pv.device != device:
                continue
            if pv.heartbeat and not lost:
                await self._post(pv, pv.get({"nmt": client.heartbeat_state}), timestamp)
                continue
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
        start of a stretch of such failures; ``...:Conn`` and ``...:NMT`` follow the node's
        heartbeat (Lost only when it is lost). A node whose heartbeat says STOPPED answers no
        SDO: it is not read, and ``LastError`` says it is STOPPED. The other nodes are read
        as usual. With ``restart``, a node is sent NMT start first if it is due (see the
        class).

        A PV's timestamp is that of the CAN frame that answered the SDO upload of its EDS
        object in this reading (``upload_times`` of the node's SDO client); a PV whose object
        the reading does not upload (``...:Conn``, ``...:NMT``) takes the node's newest
        answer. The PVs of a node not read take the time of that poll, ``Heartbeat`` the end
        of the cycle.
        """
        loop = asyncio.get_running_loop()
        for device in ("hv", "rf", "env"):
            client = self.master.clients[device]
            await self._start_if_due(device)
            if await self._stopped(device):
                continue
            upload_times = client.node.sdo.upload_times
            upload_times.clear()  # what this reading answers, nothing older
            try:
                reading = await loop.run_in_executor(
                    None, functools.partial(read_device, self.master, device)
                )
            except SlowControlError as error:
                if not await self._stopped(device):  # its STOPPED heartbeat came during the reading
                    reason = f"{device}: reading failed: {error}"
                    await self._unread(device, type(error).__name__, reason)
                continue
            self.lost.discard(device)
            if self.unread.pop(device, None) is not None:
                logger.warning("%s: node answers again", device)
            stamps = dict(upload_times)
            newest = max(stamps.values(), default=time.time())
            for pv in self.pvs:
                if pv.device == device:
                    stamp = newest if pv.origin is None else stamps.get(pv.origin, newest)
                    await self._post(pv, pv.get(reading), stamp, reading)
        self.cycles += 1
        await self._post(self.pvs[0], self.cycles, time.time())

    async def _stopped(self, device: str) -> bool:
        """True if the node's heartbeat says STOPPED: it answers no SDO, so it is not read
        (its PVs INVALID, ``...:NMT`` STOPPED, ``LastError`` says so)."""
        client = self.master.clients[device]
        if client.lost or client.heartbeat_state != STOPPED:
            return False
        reason = (
            f"{device}: node is STOPPED (an NMT command): it answers no SDO, its values are "
            "not read until it is started"
        )
        await self._unread(device, "STOPPED", reason)
        return True

    async def _start_if_due(self, device: str) -> None:
        """With ``restart``: NMT start to a node due to be started (at the bridge's start,
        after a boot-up message, after a loss) once its heartbeat says PRE-OPERATIONAL, sent
        again at each poll until it says another state (told once: a warning, an information
        at the bridge's start). A node due but STOPPED (only an NMT command stops a node) is
        told and left STOPPED."""
        client = self.master.clients[device]
        if client.boot_ups != self.boot_ups[device]:
            self.boot_ups[device] = client.boot_ups
            self.to_start[device] = "after its boot-up message (it rebooted)"
        why = self.to_start.get(device)
        state = client.heartbeat_state
        if not self.restart or why is None or client.lost or state in (None, BOOT_UP):
            return  # not due, or not yet: a boot-up is followed by PRE-OPERATIONAL
        if state == PRE_OPERATIONAL:
            if device not in self.starting:  # at start as rfpmt sc set does: no warning
                level = logging.INFO if why == _AT_START else logging.WARNING
                logger.log(level, "%s: node is PRE-OPERATIONAL %s; NMT start", device, why)
                self.starting.add(device)
            loop = asyncio.get_running_loop()
            await loop.run_in_executor(None, client.nmt, "OPERATIONAL")
            return
        if state == STOPPED:
            logger.warning(
                "%s: node is STOPPED %s: not started (an NMT command stopped it; start it "
                "with NMT to read and set it)",
                device,
                why,
            )
        self.to_start.pop(device, None)
        self.starting.discard(device)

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
                _close_sockets(context, error)
                raise ChannelAccessServerError(msg) from error
            await poller  # its exception
        finally:
            for task in (poller, server):
                task.cancel()
            await asyncio.gather(poller, server, return_exceptions=True)
            logging.getLogger("caproto.ctx").removeFilter(beacons)
            logging.getLogger("caproto.circ").removeFilter(puts)

"""The EPICS bridge: a Channel Access server (caproto) in front of a slow-control master.

Every PV of :func:`~rfpmt.slow_control.epics_pvs.pv_table` is a caproto channel. A poll loop
reads each node through the master (:class:`~rfpmt.slow_control.master.SlowControl`) and posts
the values with the timestamps of the CAN frames that carried them and their alarm severity;
the PVs of a node whose heartbeat is lost, or that does not answer, go to severity INVALID
(``...:Conn`` = Lost). A put on an output PV calls the master's client method (the same as
``rfpmt sc set``): what that method refuses (a safety limit, the device, a lost node) answers
the client with a put failure, leaves the PV as it was, is logged and is shown in
``...:LastError``.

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
    AlarmStatus,
    ChannelChar,
    ChannelData,
    ChannelDouble,
    ChannelEnum,
    ChannelInteger,
)
from caproto.asyncio.server import Context
from hepunits import s

import rfpmt.slow_control.devices as dev
from rfpmt.slow_control.devices import HV_CHANNELS
from rfpmt.slow_control.epics_pvs import SEVERITIES, Pv, alarm_of
from rfpmt.slow_control.errors import NodeTimeoutError, SlowControlError
from rfpmt.slow_control.master import SlowControl

__all__ = ["MESSAGE_LENGTH", "EpicsBridge", "device_thresholds", "read_device"]

#: characters of ``LastError`` (a char waveform, ``caget -S``)
MESSAGE_LENGTH = 1024

logger = logging.getLogger(__name__)


def device_thresholds(master: SlowControl) -> dict[str, float]:
    """The environment's present interlock thresholds (degC, mbar): the ``HIHI`` alarms."""
    return {
        "temperature": float(master.env.read(dev.ENV_TEMPERATURE_LIMIT)),
        "pressure": float(master.env.read(dev.ENV_PRESSURE_LIMIT)),
    }


def read_device(master: SlowControl, device: str) -> Any:
    """One reading of a node through the master (blocking): what the PVs' ``get`` take."""
    if device == "hv":
        return master.hv.statuses(HV_CHANNELS)
    if device == "rf":
        return master.rf.status()
    return {
        "temperatures": master.env.temperatures(),
        "pressure": master.env.pressure(),
        "interlock": master.env.interlock(),
    }


class _Put:
    """The put hook of an output channel: the master's method runs in a worker thread."""

    def __init__(self, bridge: EpicsBridge, pv: Pv) -> None:
        self.bridge, self.pv = bridge, pv

    async def __call__(self, value: Any) -> Any:
        put = self.pv.put
        assert put is not None  # only output PVs get a hook
        raw = value[0] if isinstance(value, list | tuple) else value
        raw = raw.item() if hasattr(raw, "item") else raw  # a numpy scalar from the wire
        if self.pv.states and isinstance(raw, str):
            raw = [name for name, _ in self.pv.states].index(raw)
        loop = asyncio.get_running_loop()
        try:
            await loop.run_in_executor(None, put, self.bridge.master, raw)
        except (SlowControlError, ValueError) as error:
            await self.bridge.refused(self.pv, raw, error)
            raise
        return value


def _make_channel(pv: Pv, hook: _Put | None) -> ChannelData:
    """A caproto channel with the PV's units, limits and states."""
    metadata: dict[str, Any] = {}
    if pv.record in ("ai", "ao"):
        alarm = pv.alarm
        for key, limit in (
            ("upper_alarm_limit", alarm.hihi),
            ("upper_warning_limit", alarm.high),
            ("lower_warning_limit", alarm.low),
            ("lower_alarm_limit", alarm.lolo),
        ):
            if limit is not None:
                metadata[key] = limit
        if pv.display is not None:
            metadata["lower_disp_limit"], metadata["upper_disp_limit"] = pv.display
        if pv.drive is not None:
            metadata["lower_ctrl_limit"], metadata["upper_ctrl_limit"] = pv.drive
        kind: type[ChannelData] = ChannelDouble
        metadata.update(value=0.0, units=pv.egu, precision=pv.prec)
    elif pv.states:
        kind = ChannelEnum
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
    if hook is not None:
        channel.verify_value = hook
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
    :meth:`EpicsBridge.refused` has said why. Any other exception keeps caproto's record.
    """

    def filter(self, record: logging.LogRecord) -> bool:
        error = record.exc_info[1] if record.exc_info else None
        refused = isinstance(error, SlowControlError | ValueError)
        return not (refused and str(record.msg).startswith("Invalid write request"))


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
        Poll period (ns, > 0).
    restart : bool
        Send NMT start to a node that answers again after it was lost.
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
        self.lost: set[str] = set()

    @property
    def pvdb(self) -> Mapping[str, ChannelData]:
        """Full PV name -> channel, for caproto's server context."""
        return {self.prefix + name: channel for name, channel in self.channels.items()}

    async def refused(self, pv: Pv, value: Any, error: BaseException) -> None:
        """Log a refused put and show it in ``LastError`` (the put then fails)."""
        reason = f"{pv.name} = {value} refused: {error}"
        logger.warning("%s", reason)
        await self.channels["LastError"].write(reason[: MESSAGE_LENGTH - 1], verify_value=False)
        self.last_error = reason

    async def _post(self, pv: Pv, value: Any, timestamp: float) -> None:
        status, severity = alarm_of(pv, value)
        channel = self.channels[pv.name]
        if pv.states:
            value = pv.states[int(value)][0]
        await channel.write(
            value,
            verify_value=False,
            timestamp=timestamp,
            severity=SEVERITIES[severity],
            status=AlarmStatus[status],
        )

    async def _invalidate(self, device: str, timestamp: float) -> None:
        for pv in self.pvs:
            if pv.device == device:
                channel = self.channels[pv.name]
                value = "Lost" if pv.name.endswith(":Conn") else channel.value
                await channel.write(
                    value,
                    verify_value=False,
                    timestamp=timestamp,
                    severity=SEVERITIES["INVALID"],
                    status=AlarmStatus.COMM,
                )

    async def poll_once(self) -> None:
        """Read every node once and post its PVs (INVALID for a node that is lost).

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
            except NodeTimeoutError as error:
                if device not in self.lost:
                    logger.warning("%s: %s", device, error)
                    self.lost.add(device)
                await self._invalidate(device, time.time())
                continue
            if device in self.lost:
                logger.warning("%s: node answers again; NMT start", device)
                self.lost.discard(device)
                await loop.run_in_executor(None, self.master.clients[device].nmt, "OPERATIONAL")
            stamps = dict(upload_times)
            newest = max(stamps.values(), default=time.time())
            for pv in self.pvs:
                if pv.device == device:
                    stamp = newest if pv.origin is None else stamps.get(pv.origin, newest)
                    await self._post(pv, pv.get(reading), stamp)
        self.cycles += 1
        await self._post(self.pvs[0], self.cycles, time.time())

    async def serve(
        self, interfaces: list[str] | None = None, ready: Callable[[], None] | None = None
    ) -> None:
        """Serve and poll until cancelled; ``ready()`` is called after the first poll.

        ``interfaces`` default to ``EPICS_CAS_INTF_ADDR_LIST`` (caproto: all interfaces
        when it is unset); the port is ``EPICS_CAS_SERVER_PORT`` (default 5064).
        """
        context = Context(self.pvdb, interfaces)
        beacons, puts = _RefusedBeacons(), _RefusedPuts()
        logging.getLogger("caproto.ctx").addFilter(beacons)
        logging.getLogger("caproto.circ").addFilter(puts)
        server = asyncio.create_task(context.run(log_pv_names=False))
        try:
            await self.poll_once()
            if ready is not None:
                ready()
            while True:
                await asyncio.sleep(self.period / s)
                await self.poll_once()
        finally:
            server.cancel()
            await asyncio.gather(server, return_exceptions=True)
            logging.getLogger("caproto.ctx").removeFilter(beacons)
            logging.getLogger("caproto.circ").removeFilter(puts)

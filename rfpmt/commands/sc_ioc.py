"""``rfpmt sc ioc``: serve the slow control as EPICS Channel Access PVs (caproto)."""

from __future__ import annotations

import argparse
import asyncio
import ipaddress
import logging
import os
import re
import signal
from typing import Any

from hepunits import ms

from rfpmt.commands._common import add_json_flag, print_json, print_table
from rfpmt.commands._sc_options import add_master_arguments, connect
from rfpmt.core.validation import OptionError, quantity

COMMAND = ("sc", "ioc")
HELP = "serve HV, RF and environment as EPICS Channel Access PVs (needs rfpmt[epics])"

logger = logging.getLogger(__name__)

#: SDO channel of the bridge unless told otherwise: one of its own, so that ``rfpmt sc
#: set/ramp`` (channel 0) and the monitor's crate reader (16) never share it
SDO_CHANNEL = 15
#: shortest time between two polls: one poll is 50 SDO exchanges (100 frames, some 0.1 s of a
#: 125 kbit/s bus), so at 100 ms, EPICS' fastest standard scan period (SCAN ".1 second"), the
#: bridge takes at most half of such a bus and leaves the rest to the other clients
MIN_PERIOD = 100 * ms
#: longest PV name EPICS allows (PVNAME_STRINGSZ 61, with the terminating NUL)
MAX_NAME = 60
#: characters of an EPICS record name
_NAME_CHARACTERS = re.compile(r"[A-Za-z0-9_\-:.;\[\]<>]*")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add --prefix, --list, --period, --bind, --json and the bus options."""
    parser.add_argument("--prefix", default="RFPMT:", help="PV name prefix (default RFPMT:)")
    parser.add_argument(
        "--list",
        action="store_true",
        help="print every PV with its record type, units, limits and EDS origin, and exit "
        "(no crate needed; alarm thresholds are the EDS power-on values)",
    )
    parser.add_argument(
        "--period",
        type=quantity("time", MIN_PERIOD, unit="ms"),
        default="1 s",
        help="time between two polls of the crate (at least 100 ms, EPICS' fastest scan "
        "period; default 1 s)",
    )
    parser.add_argument(
        "--bind",
        action="append",
        metavar="ADDRESS",
        help="interface address to serve on (repeatable); default EPICS_CAS_INTF_ADDR_LIST "
        "if set, else 127.0.0.1 (loopback); another address exposes the crate's set values "
        "to that network",
    )
    add_json_flag(parser)
    add_master_arguments(parser)
    parser.set_defaults(sdo_channel=SDO_CHANNEL)
    for action in parser._actions:  # the shared options' help of the bridge
        if action.dest == "no_start":
            action.help = (
                "send no NMT start: neither at start-up (the bridge otherwise starts the "
                "PRE-OPERATIONAL nodes, never a STOPPED one) nor to a node that rebooted or "
                "whose heartbeat was lost (their set values are then refused)"
            )
        if action.dest == "sdo_channel":
            action.help = (
                "SDO server channel of the nodes to use (0 = the default channel, 1-16 the "
                f"additional ones); default {SDO_CHANNEL}, the bridge's own: rfpmt sc set/ramp "
                "use 0, the monitor's crate reader 16"
            )


def _interfaces(args: argparse.Namespace) -> list[str]:
    """The addresses to bind: --bind, else EPICS_CAS_INTF_ADDR_LIST, else loopback.

    Served on loopback only, the server's beacons go to 127.0.0.1 too (caproto's default is
    the broadcast address 255.255.255.255), unless EPICS_CAS_BEACON_ADDR_LIST says otherwise.
    """
    addresses = args.bind or os.environ.get("EPICS_CAS_INTF_ADDR_LIST", "127.0.0.1").split()
    outside = []
    for address in addresses:
        try:
            parsed = ipaddress.ip_address(address)
        except ValueError as error:
            msg = f"--bind {address!r} is not an IP address"
            raise OptionError(msg) from error
        if not parsed.is_loopback:
            outside.append(address)
            logger.warning(
                "serving on %s: every client on that network can put set values "
                "(the safety limits still apply)",
                address,
            )
    if not outside and "EPICS_CAS_BEACON_ADDR_LIST" not in os.environ:
        os.environ["EPICS_CAS_BEACON_ADDR_LIST"] = "127.0.0.1"
        os.environ["EPICS_CAS_AUTO_BEACON_ADDR_LIST"] = "NO"
    return addresses


def _check_prefix(prefix: str, pvs: list[Any]) -> None:
    """Refuse a prefix that makes an invalid EPICS name (a character, or too long)."""
    if not _NAME_CHARACTERS.fullmatch(prefix):
        msg = f"--prefix {prefix!r}: an EPICS name takes letters, digits and _-:.;[]<> only"
        raise OptionError(msg)
    longest = max(pvs, key=lambda pv: len(pv.name)).name
    if len(prefix + longest) > MAX_NAME:
        msg = (
            f"--prefix {prefix!r} is too long: {prefix + longest} has "
            f"{len(prefix + longest)} characters, EPICS allows {MAX_NAME} (a prefix of at "
            f"most {MAX_NAME - len(longest)})"
        )
        raise OptionError(msg)


def _origin(pv: Any) -> str | None:
    """Where a PV is read from: ``hv 0x2010:1`` (EDS object), ``hv heartbeat 0x70A`` (the
    node's heartbeat message, COB-ID 0x700 + node ID), None (the bridge's own)."""
    from rfpmt.slow_control.object_dictionary import DEVICE_NODE_IDS  # lazy: start-up time

    if pv.heartbeat:
        return f"{pv.device} heartbeat 0x{0x700 + DEVICE_NODE_IDS[pv.device]:03X}"
    if pv.origin is None:
        return None
    return f"{pv.device} 0x{pv.origin[0]:04X}:{pv.origin[1]}"


def _listing(pvs: list[Any], prefix: str) -> list[dict[str, Any]]:
    return [
        {
            "name": prefix + pv.name,
            "record": pv.record,
            "egu": pv.egu,
            "drive": pv.drive,
            "display": pv.display,
            "hihi": pv.alarm.hihi,
            "high": pv.alarm.high,
            "low": pv.alarm.low,
            "lolo": pv.alarm.lolo,
            "states": [name for name, _ in pv.states],
            "eds": _origin(pv),
            "description": pv.description,
        }
        for pv in pvs
    ]


def _alarms(row: dict[str, Any]) -> str:
    """The alarm limits of a listing row, e.g. ``LOLO -0.1 HIHI 2000.1`` (``-``: none)."""
    limits = [(field, row[field.lower()]) for field in ("LOLO", "LOW", "HIGH", "HIHI")]
    return " ".join(f"{field} {value:g}" for field, value in limits if value is not None) or "-"


def run(args: argparse.Namespace) -> int:
    """List the PVs, or connect and serve them until Ctrl-C."""
    from rfpmt.slow_control.epics_pvs import eds_thresholds, pv_table  # lazy: start-up time
    from rfpmt.slow_control.limits import SafetyLimits

    table = pv_table(SafetyLimits(), eds_thresholds())
    _check_prefix(args.prefix, table)
    if args.list:
        rows = _listing(table, args.prefix)
        if args.json:
            print_json(rows)
        else:
            print_table(
                ("PV", "record", "EGU", "DRVL..DRVH", "alarms", "EDS", "description"),
                [
                    (
                        r["name"],
                        r["record"],
                        r["egu"] or "-",
                        "-" if r["drive"] is None else "{:g}..{:g}".format(*r["drive"]),
                        _alarms(r),
                        r["eds"] or "-",
                        r["description"],
                    )
                    for r in rows
                ],
            )
        return 0
    try:  # caproto is an optional extra
        from rfpmt.slow_control.epics_server import (  # lazy: start-up time
            EpicsBridge,
            device_thresholds,
        )
    except ImportError as error:
        msg = f"rfpmt sc ioc needs caproto: pip install 'rfpmt[epics]' ({error})"
        raise OptionError(msg) from error
    interfaces = _interfaces(args)
    from rfpmt.slow_control.errors import SlowControlError  # lazy: start-up time

    with connect(args, start=False) as master:  # the bridge starts the nodes it should
        try:
            thresholds = device_thresholds(master)
        except SlowControlError as error:  # e.g. a STOPPED environment monitor: no SDO
            logger.warning("interlock thresholds not read (%s): the EDS's until they are", error)
            thresholds = eds_thresholds()
        pvs = pv_table(master.limits, thresholds)
        bridge = EpicsBridge(master, pvs, args.prefix, args.period, restart=not args.no_start)

        def ready() -> None:
            print(f"serving {len(pvs)} PVs {args.prefix}* on {', '.join(interfaces)}", flush=True)

        try:
            asyncio.run(_serve_until_signal(bridge, interfaces, ready))
        except asyncio.CancelledError:  # Ctrl-C or SIGTERM: the documented way to stop
            return 130
    return 0


async def _serve_until_signal(bridge: Any, interfaces: list[str], ready: Any) -> None:
    """Serve until SIGINT or SIGTERM cancels the serving task."""
    loop = asyncio.get_running_loop()
    task = asyncio.current_task()
    assert task is not None  # inside asyncio.run
    for number in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(number, task.cancel)
    await bridge.serve(interfaces, ready)

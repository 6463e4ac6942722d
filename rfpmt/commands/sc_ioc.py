"""``rfpmt sc ioc``: serve the slow control as EPICS Channel Access PVs (caproto)."""

from __future__ import annotations

import argparse
import asyncio
import ipaddress
import logging
import os
import signal
from typing import Any

from rfpmt.commands._common import add_json_flag, print_json, print_table
from rfpmt.commands._sc_options import POSITIVE_TIME, add_master_arguments, connect
from rfpmt.core.validation import OptionError

COMMAND = ("sc", "ioc")
HELP = "serve HV, RF and environment as EPICS Channel Access PVs (needs rfpmt[epics])"

logger = logging.getLogger(__name__)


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
        "--period", type=POSITIVE_TIME, default="1 s", help="poll period (> 0; default 1 s)"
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
            "eds": None
            if pv.origin is None
            else f"{pv.device} 0x{pv.origin[0]:04X}:{pv.origin[1]}",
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

    if args.list:
        rows = _listing(pv_table(SafetyLimits(), eds_thresholds()), args.prefix)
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
    with connect(args) as master:
        pvs = pv_table(master.limits, device_thresholds(master))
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

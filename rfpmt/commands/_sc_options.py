"""Options shared by the ``rfpmt sc`` commands: which bus, how to reach the crate."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from rfpmt.commands._common import quantity

if TYPE_CHECKING:
    from rfpmt.readout.slow_control import SlowControl

INTERFACES = ("virtual", "socketcand", "socketcan")


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--interface``, ``--channel``, ``--host``, ``--port``."""
    bus = parser.add_argument_group("CAN bus")
    bus.add_argument(
        "--interface",
        choices=INTERFACES,
        default="socketcand",
        help="python-can back-end: socketcand = the loopback broker of 'rfpmt sc simulate' "
        "(default), virtual = in-process bus, socketcan = real hardware",
    )
    bus.add_argument("--channel", default="can0", help="bus name or SocketCAN interface")
    bus.add_argument("--host", default="127.0.0.1", help="socketcand broker (loopback only)")
    bus.add_argument("--port", type=int, default=29536, help="socketcand broker TCP port")


def add_master_arguments(parser: argparse.ArgumentParser) -> None:
    """Bus options plus the SDO and heartbeat timeouts of a master."""
    add_bus_arguments(parser)
    parser.add_argument(
        "--timeout", type=quantity("time"), default="500 ms", help="SDO response timeout"
    )
    parser.add_argument(
        "--no-start",
        action="store_true",
        help="do not send NMT start (the nodes then refuse set values)",
    )


def connect(args: argparse.Namespace) -> SlowControl:
    """Connect a master to the crate, wait for its heartbeats and start the nodes."""
    from hepunits import ms

    from rfpmt.readout.slow_control import SlowControl

    client = SlowControl.connect(
        args.interface,
        args.channel,
        host=args.host,
        port=args.port,
        timeout=args.timeout,
        heartbeat_timeout=max(args.timeout, 500 * ms),
    )
    try:
        client.wait_for_nodes()
        if not args.no_start:
            client.start()
    except BaseException:
        client.close()
        raise
    return client

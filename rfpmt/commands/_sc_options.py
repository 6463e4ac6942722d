"""Options shared by the ``rfpmt sc`` commands: which bus, how to reach the crate."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from hepunits import ms

from rfpmt.commands._common import quantity
from rfpmt.core.validation import integer

if TYPE_CHECKING:
    from rfpmt.slow_control.master import SlowControl

INTERFACES = ("virtual", "socketcand", "socketcan")
#: a time option that must be > 0 (an SDO timeout, a poll period)
POSITIVE_TIME = quantity("time", 0.0, low_open=True, unit="s")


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
    bus.add_argument(
        "--port", type=integer(0, 65535), default=29536, help="socketcand broker TCP port"
    )


def add_master_arguments(parser: argparse.ArgumentParser) -> None:
    """Bus options plus the SDO channel, the timeout and ``--no-start`` of a master."""
    add_bus_arguments(parser)
    parser.add_argument(
        "--timeout",
        type=POSITIVE_TIME,
        default="500 ms",
        help="bound of every exchange with the crate: the broker's handshake and each SDO "
        "response; the nodes' first heartbeats are awaited for this but at least 500 ms "
        "(> 0; default 500 ms)",
    )
    parser.add_argument(
        "--sdo-channel",
        type=integer(0, None),
        default=0,
        help="SDO server channel of the nodes to use: 0 = the default channel, 1-16 = the "
        "additional channels 0x1201 ff.; programs on one bus at the same time need one "
        "each (default 0)",
    )
    parser.add_argument(
        "--no-start",
        action="store_true",
        help="do not send NMT start (the nodes then refuse set values)",
    )


def connect(args: argparse.Namespace, *, start: bool = True) -> SlowControl:
    """Connect a master to the crate, wait for its heartbeats and start the nodes.

    ``start=False`` (``rfpmt sc ioc``) sends no NMT command whatever ``--no-start`` says: the
    caller decides which nodes to start.
    """
    from rfpmt.slow_control.master import SlowControl  # lazy: start-up time

    heartbeat_timeout = max(args.timeout, 500 * ms)
    client = SlowControl.connect(
        args.interface,
        args.channel,
        host=args.host,
        port=args.port,
        timeout=args.timeout,
        heartbeat_timeout=heartbeat_timeout,
        sdo_channel=args.sdo_channel,
    )
    try:
        client.wait_for_nodes(timeout=heartbeat_timeout)
        if start and not args.no_start:
            client.start()
    except BaseException:
        client.close()
        raise
    return client

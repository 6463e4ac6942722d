"""``rfpmt monitor``: serve a live page of a run as its files appear."""

from __future__ import annotations

import argparse
import contextlib
import functools
import importlib.util
import ipaddress
import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from hepunits import ms, s

from rfpmt.commands._common import quantity
from rfpmt.commands._sc_options import INTERFACES, POSITIVE_TIME, connect
from rfpmt.core.validation import integer

if TYPE_CHECKING:
    from rfpmt.monitor.crate import CrateReader

COMMAND = ("monitor",)
HELP = "serve a live page of a run (hit map, phases, Delta T, rates) as its files appear"

_INTERVAL = quantity("time", 50 * ms, 1000 * s, unit="s")

EXTRA = ("boost_histogram", "bokeh")
"""The modules of the optional extra ``monitor``."""

CRATE_SDO_CHANNEL = 16
"""The monitor's SDO channel by default: the last additional one, so that it shares the bus
with ``rfpmt sc set``/``ramp`` (channel 0 by default) and the EPICS bridge (15) without their
requests and answers crossing."""


def _host(text: str) -> str:
    """``localhost`` or an IP address literal (whether it may be used is :func:`check`'s)."""
    if text != "localhost":
        try:
            ipaddress.ip_address(text)
        except ValueError:
            msg = f"{text!r} is not 'localhost' or an IP address (e.g. 127.0.0.1)"
            raise argparse.ArgumentTypeError(msg) from None
    return text


def _bus_channel(text: str) -> str:
    """A CAN channel name: non-empty, printable, no spaces (``can0``, a virtual bus name)."""
    if not text or not text.isprintable() or any(c.isspace() for c in text):
        msg = f"{text!r} is not a channel name (non-empty, printable, no spaces; e.g. can0)"
        raise argparse.ArgumentTypeError(msg)
    return text


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the sources, --host, --port, --allow-remote, --interval, the --crate options and
    --json."""
    parser.add_argument(
        "sources",
        nargs="+",
        type=Path,
        metavar="RUN_DIR_OR_FILES",
        help=(
            "run folders (watched for positions_*.h5, hits_*.h5 and *.hits.h5; one that does "
            "not exist yet is waited for, and read in the .NAME.*.part of a run writing it) "
            "or such files"
        ),
    )
    parser.add_argument(
        "--host",
        type=_host,
        default="127.0.0.1",
        help="address to listen on (default 127.0.0.1, loopback; another needs --allow-remote)",
    )
    parser.add_argument(
        "--port",
        type=integer(0, 65535),
        default=8080,
        help="TCP port (default 8080; 0 takes a free one, named by the address printed)",
    )
    parser.add_argument(
        "--allow-remote",
        action="store_true",
        help="accept a non-loopback --host: the page is then open to that network (read-only)",
    )
    parser.add_argument(
        "--interval",
        type=_INTERVAL,
        default="1 s",
        help="time between two looks at the sources (50 ms to 1000 s; default 1 s)",
    )
    crate = parser.add_argument_group(
        "slow-control crate (optional, read only: no NMT start, no set value)"
    )
    crate.add_argument(
        "--crate", action="store_true", help="show the HV, RF and interlock readbacks"
    )
    crate.add_argument(
        "--crate-interface",
        choices=INTERFACES,
        default="socketcand",
        help="python-can back-end (default socketcand, the broker of 'rfpmt sc simulate')",
    )
    crate.add_argument(
        "--crate-channel",
        type=_bus_channel,
        default="can0",
        help="bus name or SocketCAN interface",
    )
    crate.add_argument(
        "--crate-host", type=_host, default="127.0.0.1", help="socketcand broker (loopback only)"
    )
    crate.add_argument(
        "--crate-port", type=integer(0, 65535), default=29536, help="socketcand broker TCP port"
    )
    crate.add_argument(
        "--crate-sdo-channel",
        type=integer(0, None),
        default=CRATE_SDO_CHANNEL,
        help="SDO server channel of the nodes to read on: 0 = the default channel, 1-16 = the "
        "additional channels 0x1201 ff.; programs on one bus at the same time need one each "
        f"(default {CRATE_SDO_CHANNEL}, the last: rfpmt sc uses 0, the EPICS bridge 15)",
    )
    crate.add_argument(
        "--crate-timeout",
        type=POSITIVE_TIME,
        default="500 ms",
        help="bound of every exchange with the crate (> 0; default 500 ms)",
    )
    parser.add_argument(
        "--json", action="store_true", help='print the page\'s address as JSON ({"url": ...})'
    )


def check(args: argparse.Namespace) -> None:
    """The extra is installed, the sources exist (or are folders to come, in an existing
    folder) and the address is allowed (before the server starts)."""
    from rfpmt.io.root_files import MissingDependencyError  # lazy: start-up time

    missing = [name for name in EXTRA if importlib.util.find_spec(name) is None]
    if missing:
        msg = (
            f"rfpmt monitor needs {', '.join(missing)}, of the optional extra 'monitor': "
            "pip install 'rfpmt[monitor]'"
        )
        raise MissingDependencyError(msg)
    from rfpmt.monitor.address import check_address  # lazy: start-up time
    from rfpmt.monitor.model import folder_sources  # lazy: start-up time

    folder_sources(args.sources)
    check_address(args.host, args.port, allow_remote=args.allow_remote)
    if args.crate:  # the reader connects later, in its thread: refuse a bad channel now
        from rfpmt.monitor.errors import MonitorError  # lazy: start-up time
        from rfpmt.slow_control.object_dictionary import SDO_CHANNELS  # lazy: start-up time

        if args.crate_sdo_channel > SDO_CHANNELS:
            msg = (
                f"--crate-sdo-channel={args.crate_sdo_channel} is not an SDO channel; "
                f"use 0 to {SDO_CHANNELS}"
            )
            raise MonitorError(msg)


def run(args: argparse.Namespace) -> int:
    """Say on stderr which folders to come are waited for, then serve until Ctrl-C or
    SIGTERM."""
    from rfpmt.monitor.model import RunModel, following_text  # lazy: start-up time
    from rfpmt.monitor.server import serve  # lazy: start-up time

    def started(url: str) -> None:
        print(json.dumps({"url": url}) if args.json else f"run monitor at {url}", flush=True)

    model = RunModel(args.sources)
    for source in model.following:
        if not source.is_dir():  # a typo in a folder's name must not look like a quiet run
            print(following_text(source, model.folder_of(source)), file=sys.stderr, flush=True)
    with contextlib.ExitStack() as stack:
        crate = stack.enter_context(_crate(args)) if args.crate else None
        serve(
            model,
            args.host,
            args.port,
            args.interval,
            allow_remote=args.allow_remote,
            crate=crate,
            started=started,
        )
    return 0


def crate_master(args: argparse.Namespace) -> argparse.Namespace:
    """The ``--crate-*`` options as those of a master of ``rfpmt sc`` (for
    ``rfpmt.commands._sc_options.connect``), with ``--no-start``: the monitor only
    reads."""
    return argparse.Namespace(
        interface=args.crate_interface,
        channel=args.crate_channel,
        host=args.crate_host,
        port=args.crate_port,
        timeout=args.crate_timeout,
        sdo_channel=args.crate_sdo_channel,
        no_start=True,
    )


@contextlib.contextmanager
def _crate(args: argparse.Namespace) -> Iterator[CrateReader]:
    """A reader of the crate, read every ``--interval``; it connects (without NMT start) in
    its thread, and again every ``--interval`` while the crate cannot be reached."""
    from rfpmt.monitor.crate import CrateReader  # lazy: start-up time

    reader = CrateReader(functools.partial(connect, crate_master(args)), args.interval)
    reader.start()
    try:
        yield reader
    finally:
        reader.stop()

"""``rfpmt sc simulate``: run the simulated HV, RF and environment nodes on a bus."""

from __future__ import annotations

import argparse
import contextlib
import math
import threading

from hepunits import ms, s

from rfpmt.commands._common import quantity
from rfpmt.commands._sc_options import add_bus_arguments

COMMAND = ("sc", "simulate")
HELP = "run the simulated slow-control crate (nodes 10 HV, 11 RF, 12 environment) on a bus"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add --duration, --heartbeat, --no-broker and the bus options."""
    parser.add_argument(
        "--duration",
        type=quantity("time", 0.0, unit="s"),
        default=None,
        help="stop after this (>= 0; default: never)",
    )
    parser.add_argument(
        "--heartbeat",
        type=quantity("time", 1 * ms, 65535 * ms, unit="ms"),
        default="100 ms",
        help="heartbeat period (1 to 65535 ms, object 0x1017; default 100 ms)",
    )
    parser.add_argument(
        "--no-broker",
        action="store_true",
        help="with --interface socketcand: join a running broker instead of starting one "
        "(port 0 picks a free port for a new broker)",
    )
    add_bus_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Start the broker (socketcand) and the crate; run until the duration or Ctrl-C."""
    from rfpmt.slow_control.broker import SocketcandBroker  # lazy: start-up time
    from rfpmt.slow_control.bus import quiet_socketcand_parser  # lazy: start-up time
    from rfpmt.slow_control.nodes import simulated_crate  # lazy: start-up time

    quiet_socketcand_parser()

    with contextlib.ExitStack() as stack:
        port = args.port
        if args.interface == "socketcand" and not args.no_broker:
            broker = stack.enter_context(SocketcandBroker(args.host, args.port))
            port = broker.port
            print(f"socketcand broker listening on {args.host}:{port}", flush=True)
        stack.enter_context(
            simulated_crate(
                args.channel,
                args.interface,
                heartbeat_time=args.heartbeat,
                host=args.host,
                port=port,
            )
        )
        print(
            f"crate running on {args.interface} channel {args.channel}: HV node 10, RF node 11, "
            f"environment node 12 (PRE-OPERATIONAL until started)",
            flush=True,
        )
        duration = math.inf if args.duration is None else args.duration / s
        threading.Event().wait(None if math.isinf(duration) else duration)
    return 0

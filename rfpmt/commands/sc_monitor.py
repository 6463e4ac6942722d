"""``rfpmt sc monitor``: poll a crate, print, and record to HDF5 and a CAN log."""

from __future__ import annotations

import argparse
import contextlib
import json
import math
from pathlib import Path

from hepunits import microampere, volt

from rfpmt.commands._common import quantity
from rfpmt.commands._sc_options import POSITIVE_TIME, add_master_arguments, connect
from rfpmt.commands.sc_status import status_payload

COMMAND = ("sc", "monitor")
HELP = "poll the crate periodically; record the time series (HDF5) and raw traffic (ASC/BLF)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add --period, --duration, --output, --traffic, --json and the bus options."""
    parser.add_argument(
        "--period", type=POSITIVE_TIME, default="1 s", help="poll period (> 0; default 1 s)"
    )
    parser.add_argument(
        "--duration",
        type=quantity("time", 0.0, unit="s"),
        default=None,
        help="stop after this (>= 0; default: never)",
    )
    parser.add_argument("--output", type=Path, help="HDF5 file for the slow-control time series")
    parser.add_argument(
        "--traffic",
        type=Path,
        help="raw CAN log (.asc, .blf, any python-can format; .asc.gz compressed)",
    )
    parser.add_argument("--json", action="store_true", help="one JSON object per sample")
    add_master_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Poll until the duration is over (or Ctrl-C), recording as asked."""
    from rfpmt.slow_control.recording import (  # lazy: start-up time
        SlowControlRecorder,
        TrafficLog,
        iter_samples,
    )

    duration = math.inf if args.duration is None else args.duration
    with contextlib.ExitStack() as stack:
        client = stack.enter_context(connect(args))
        recorder = None
        if args.output is not None:
            config = {"command": "sc monitor", "period_ns": args.period}
            recorder = stack.enter_context(SlowControlRecorder(args.output, config))
        if args.traffic is not None:
            stack.enter_context(TrafficLog(client, args.traffic))
        lost: list[str] = []
        client.on_node_lost(lost.append)
        interrupted = False
        try:
            for snapshot in iter_samples(client, args.period, duration):
                if recorder is not None:
                    recorder.record(snapshot)
                if args.json:
                    print(json.dumps(status_payload(snapshot)), flush=True)
                else:
                    hv = "  ".join(
                        f"{name} {ch.voltage / volt:7.1f} V {ch.current / microampere:7.3f} uA"
                        for name, ch in snapshot["hv"].items()
                    )
                    lock = "locked" if snapshot["rf"]["lock"].locked else "UNLOCKED"
                    chain = "closed" if snapshot["interlock"].closed else "OPEN"
                    print(f"{hv}  RF {lock}  interlock {chain}", flush=True)
                for device in lost:
                    print(f"warning: heartbeat of {device} lost", flush=True)
                lost.clear()
        except KeyboardInterrupt:  # the documented way to stop: keep what was recorded
            interrupted = True
    return 130 if interrupted else 0

"""``rfpmt sc ramp``: ramp one HV channel and wait until it arrives."""

from __future__ import annotations

import argparse

from rfpmt.commands._common import quantity
from rfpmt.commands._sc_options import add_master_arguments, connect
from rfpmt.commands.sc_set import parse_rate

COMMAND = ("sc", "ramp")
HELP = "ramp an HV channel to a voltage at a rate and wait (progress bar)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add CHANNEL, VOLTAGE, --rate, --wait-timeout and the bus options."""
    parser.add_argument("hv_channel", help="photocathode, MCP-in, MCP-out or 'anode gap'")
    parser.add_argument("voltage", type=quantity("voltage"), help="target, e.g. '2000 V'")
    parser.add_argument("--rate", type=parse_rate, help="ramp rate, e.g. '50 V/s'")
    parser.add_argument(
        "--wait-timeout", type=quantity("time"), default="600 s", help="longest wait"
    )
    parser.add_argument("--no-wait", action="store_true", help="send the commands and return")
    add_master_arguments(parser)


def run(args: argparse.Namespace) -> int:
    """Send rate, voltage and on; follow the measured voltage.

    The progress bar stays on screen when the channel arrives. When the ramp fails it is
    closed and cleared before the error propagates, so the one-line error (which says where
    the voltage stopped) is all that remains, printed once.
    """
    from hepunits import volt
    from tqdm import tqdm

    with connect(args) as client:
        start = client.hv.status(args.hv_channel).voltage
        total = abs(args.voltage - start) / volt
        bar = tqdm(total=round(total), unit="V", disable=args.no_wait)

        def progress(voltage: float) -> None:
            bar.n = round(min(total, abs(voltage - start) / volt))
            bar.refresh()

        try:
            status = client.hv.ramp(
                args.hv_channel,
                args.voltage,
                args.rate,
                wait=not args.no_wait,
                timeout=args.wait_timeout,
                progress=progress,
            )
        except BaseException:
            bar.leave = False  # clear the bar rather than draw it again above the error
            raise
        finally:
            bar.close()
    print(
        f"{args.hv_channel}: {status.voltage / volt:.1f} V (set {status.voltage_set / volt:.1f} V), "
        f"status {','.join(sorted(status.flags)) or '-'}"
    )
    return 0

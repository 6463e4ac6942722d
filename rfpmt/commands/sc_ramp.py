"""``rfpmt sc ramp``: ramp one HV channel, or the MCP group in lockstep, and wait."""

from __future__ import annotations

import argparse
from collections.abc import Mapping
from typing import TYPE_CHECKING

from hepunits import s, volt

from rfpmt.commands._common import progress_hidden, quantity
from rfpmt.commands._sc_options import POSITIVE_TIME, add_master_arguments, connect
from rfpmt.commands.sc_set import parse_rate
from rfpmt.core.errors import ConfigError

if TYPE_CHECKING:
    from rfpmt.slow_control.status import HvChannelStatus

COMMAND = ("sc", "ramp")
HELP = "ramp an HV channel (or MCP-in and MCP-out together: MCP) at a rate and wait"
GROUP = "MCP"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add CHANNEL, VOLTAGE..., --rate, --wait-timeout, --no-wait and the bus options."""
    parser.add_argument(
        "hv_channel",
        help="photocathode, MCP-in, MCP-out, 'anode gap', or MCP: MCP-in and MCP-out in "
        "lockstep (both arrive together, MCP-out - MCP-in moves straight to its end value)",
    )
    parser.add_argument(
        "voltage",
        nargs="+",
        type=quantity("voltage", 0.0, unit="V"),
        help="target, e.g. '2000 V'; for MCP two: MCP-in's and MCP-out's, e.g. '800 V' '2000 V'",
    )
    parser.add_argument(
        "--rate",
        type=parse_rate,
        help="ramp rate, e.g. '50 V/s' (for MCP: of the channel with the longer way; required)",
    )
    parser.add_argument(
        "--wait-timeout", type=POSITIVE_TIME, default="600 s", help="longest wait (> 0)"
    )
    parser.add_argument("--no-wait", action="store_true", help="send the commands and return")
    add_master_arguments(parser)


def _targets(args: argparse.Namespace) -> dict[str, float]:
    """The target of each channel the command ramps (hepunits)."""
    if args.hv_channel != GROUP:
        if len(args.voltage) != 1:
            msg = f"{args.hv_channel} takes one voltage; got {len(args.voltage)}"
            raise ConfigError(msg)
        return {args.hv_channel: args.voltage[0]}
    if len(args.voltage) != 2:
        msg = f"MCP takes two voltages (MCP-in, MCP-out); got {len(args.voltage)}"
        raise ConfigError(msg)
    if args.rate is None:
        msg = "ramping the MCP group needs --rate (the rate of the channel with the longer way)"
        raise ConfigError(msg)
    return dict(zip(("MCP-in", "MCP-out"), args.voltage, strict=True))


def run(args: argparse.Namespace) -> int:
    """Send rates, voltages and on; follow the measured voltages.

    The progress bar (of the channel with the longest way) stays on screen when the ramp
    arrives. When the ramp fails it is closed and cleared before the error propagates, so the
    one-line error (which says where the voltage stopped) is all that remains, printed once.
    """
    from tqdm import tqdm  # lazy: start-up time

    targets = _targets(args)
    wait, timeout = not args.no_wait, args.wait_timeout
    with connect(args) as client:
        starts = {name: client.hv.status(name).voltage for name in targets}
        longest = max(targets, key=lambda name: abs(targets[name] - starts[name]))
        total = abs(targets[longest] - starts[longest]) / volt
        bar = tqdm(total=round(total), unit="V", disable=args.no_wait or progress_hidden(args))

        def show(voltage: float) -> None:
            bar.n = round(min(total, abs(voltage - starts[longest]) / volt))
            bar.refresh()

        def show_group(statuses: Mapping[str, HvChannelStatus]) -> None:
            show(statuses[longest].voltage)

        try:
            if args.hv_channel == GROUP:
                statuses = client.hv.ramp_mcp(
                    targets["MCP-in"],
                    targets["MCP-out"],
                    args.rate,
                    wait=wait,
                    timeout=timeout,
                    progress=show_group,
                )
            else:
                status = client.hv.ramp(
                    longest, targets[longest], args.rate, wait=wait, timeout=timeout, progress=show
                )
                statuses = {longest: status}
        except BaseException:
            bar.leave = False  # clear the bar rather than draw it again above the error
            raise
        finally:
            bar.close()
    for name, status in statuses.items():
        print(
            f"{name}: {status.voltage / volt:.1f} V (set {status.voltage_set / volt:.1f} V, "
            f"{status.ramp_rate / (volt / s):.3g} V/s), "
            f"status {','.join(sorted(status.flags)) or '-'}"
        )
    return 0

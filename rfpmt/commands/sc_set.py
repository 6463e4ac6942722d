"""``rfpmt sc set``: change one set value of a slow-control device."""

from __future__ import annotations

import argparse
import re

from hepunits import degree, s

from rfpmt.commands._common import quantity
from rfpmt.commands._sc_options import add_master_arguments, connect
from rfpmt.core.errors import ConfigError
from rfpmt.core.units import parse_quantity
from rfpmt.core.validation import OptionError

COMMAND = ("sc", "set")
HELP = "set one value, e.g. 'hv.MCP-out.voltage 2000 V', 'rf.divider 4', 'hv.MCP-in.on 1'"

HV_QUANTITIES = ("voltage", "ramp-rate", "trip-current", "trip-time", "on", "clear-events")
RF_QUANTITIES = ("divider", "amplitude", "phase", "on")
ENV_QUANTITIES = ("pressure-threshold", "temperature-threshold", "reset-interlock")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add SETTING, VALUE and the bus options."""
    parser.add_argument(
        "setting",
        help="hv.CHANNEL.{"
        + ",".join(HV_QUANTITIES)
        + "} | rf.{"
        + ",".join(RF_QUANTITIES)
        + "} | env.{"
        + ",".join(ENV_QUANTITIES)
        + "}; CHANNEL: photocathode, MCP-in, "
        "MCP-out, 'anode gap'",
    )
    parser.add_argument(
        "value",
        help="with unit: '2000 V', '50 V/s', '5 uA', '100 ms', '10 deg', '1e-5 mbar', "
        "'318 K'; on/off; an integer divider",
    )
    add_master_arguments(parser)


def parse_flag(text: str) -> bool:
    """``on/off``, ``1/0``, ``true/false`` -> bool."""
    words = {"on": True, "1": True, "true": True, "off": False, "0": False, "false": False}
    if text.lower() not in words:
        msg = f"value={text!r} is not on/off, 1/0 or true/false"
        raise ConfigError(msg)
    return words[text.lower()]


_RATE_VOLTAGE = quantity("voltage")


def parse_rate(text: str) -> float:
    """``'50 V/s'`` -> hepunits volt / s (> 0).

    Raises
    ------
    OptionError
        Not a voltage per second, or not > 0 (also an argparse type error).
    """
    if not text.strip().endswith("/s"):
        msg = f"ramp rate {text!r} must be a voltage per second, e.g. '50 V/s'"
        raise OptionError(msg)
    rate = float(_RATE_VOLTAGE(text.strip()[:-2])) / s
    if not rate > 0:
        msg = f"ramp rate {text!r} is out of range: allowed > 0 V/s"
        raise OptionError(msg)
    return rate


def parse_angle(text: str) -> float:
    """``'10 deg'`` or ``'10'`` (degrees) -> hepunits angle."""
    match = re.fullmatch(r"\s*([-+]?[0-9.eE+-]+)\s*(deg)?\s*", text)
    if match is None:
        msg = f"phase {text!r} must be a number of degrees, e.g. '10 deg'"
        raise ConfigError(msg)
    try:
        return float(match.group(1)) * degree
    except ValueError as error:
        msg = f"phase {text!r} must be a number of degrees, e.g. '10 deg'"
        raise ConfigError(msg) from error


def parse_divider(text: str) -> int:
    """An integer divider of the master frequency."""
    try:
        return int(text)
    except ValueError as error:
        msg = f"divider {text!r} must be an integer"
        raise ConfigError(msg) from error


def run(args: argparse.Namespace) -> int:
    """Validate the setting, connect and send it."""
    parts = args.setting.split(".")
    device = parts[0]
    with connect(args) as client:
        if device == "hv" and len(parts) == 3 and parts[2] in HV_QUANTITIES:
            channel, name = parts[1], parts[2]
            client.hv.channel_number(channel)
            if name == "voltage":
                client.hv.set_voltage(channel, parse_quantity(args.value, "voltage", name=name))
            elif name == "ramp-rate":
                client.hv.set_ramp_rate(channel, parse_rate(args.value))
            elif name in ("trip-current", "trip-time"):
                status = client.hv.status(channel)
                current, duration = status.trip_current, status.trip_time
                if name == "trip-current":
                    current = parse_quantity(args.value, "current", name=name)
                else:
                    duration = parse_quantity(args.value, "time", name=name)
                client.hv.set_trip(channel, current, duration)
            elif name == "on":
                client.hv.switch(channel, parse_flag(args.value))
            else:
                client.hv.clear_events(channel)
        elif device == "rf" and len(parts) == 2 and parts[1] in RF_QUANTITIES:
            name = parts[1]
            if name == "divider":
                client.rf.set_divider(parse_divider(args.value))
            elif name == "amplitude":
                client.rf.set_amplitude(parse_quantity(args.value, "voltage", name=name))
            elif name == "phase":
                client.rf.set_phase(parse_angle(args.value))
            else:
                client.rf.switch(parse_flag(args.value))
        elif device == "env" and len(parts) == 2 and parts[1] in ENV_QUANTITIES:
            name = parts[1]
            if name == "pressure-threshold":
                client.env.set_pressure_threshold(parse_quantity(args.value, "pressure", name=name))
            elif name == "temperature-threshold":
                temperature = parse_quantity(args.value, "temperature", name=name)
                client.env.set_temperature_threshold(temperature)
            else:
                client.env.reset_interlock()
        else:
            msg = f"setting={args.setting!r} is not known; see 'rfpmt sc set --help'"
            raise ConfigError(msg)
    print(f"{args.setting} = {args.value}")
    return 0

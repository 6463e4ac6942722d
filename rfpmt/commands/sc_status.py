"""``rfpmt sc status``: read every device of a slow-control crate."""

from __future__ import annotations

import argparse
from typing import Any

from hepunits import degree, hertz, kelvin, microampere, millibar, ms, s, volt

from rfpmt.commands._common import add_json_flag, print_json, print_table
from rfpmt.commands._sc_options import add_master_arguments, connect

COMMAND = ("sc", "status")
HELP = "read HV channels, RF driver and environment of a slow-control crate"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the bus options and ``--json``."""
    add_master_arguments(parser)
    add_json_flag(parser)


def status_payload(snapshot: dict[str, Any]) -> dict[str, Any]:
    """A :meth:`SlowControl.snapshot <rfpmt.slow_control.SlowControl.snapshot>` in engineering
    units, for JSON and tables."""
    rf = snapshot["rf"]
    return {
        "hv": {
            name: {
                "voltage_set_V": ch.voltage_set / volt,
                "voltage_V": ch.voltage / volt,
                "current_uA": ch.current / microampere,
                "ramp_rate_V_per_s": ch.ramp_rate / (volt / s),
                "trip_current_uA": ch.trip_current / microampere,
                "trip_time_ms": ch.trip_time / ms,
                "flags": sorted(ch.flags),
                "events": sorted(ch.events),
            }
            for name, ch in snapshot["hv"].items()
        },
        "rf": {
            "divider": rf["divider"],
            "frequency_Hz": rf["frequency"] / hertz,
            "amplitude_set_V": rf["amplitude_set"] / volt,
            "amplitude_V": rf["amplitude"] / volt,
            "phase_deg": rf["phase"] / degree,
            "on": rf["on"],
            "locked": rf["lock"].locked,
            "reference": rf["lock"].reference,
            "lock_losses": rf["lock"].losses,
        },
        "env": {
            "temperature_K": {n: t / kelvin for n, t in snapshot["temperatures"].items()},
            "pressure_mbar": snapshot["pressure"] / millibar,
            "interlock_closed": snapshot["interlock"].closed,
            "interlock_failed": sorted(snapshot["interlock"].failed),
        },
    }


def run(args: argparse.Namespace) -> int:
    """Connect, read a snapshot and print it."""
    with connect(args) as client:
        payload = status_payload(client.snapshot())
    if args.json:
        print_json(payload)
        return 0
    rows = [
        [
            name,
            f"{ch['voltage_set_V']:.1f}",
            f"{ch['voltage_V']:.1f}",
            f"{ch['current_uA']:.3f}",
            ",".join(ch["flags"]) or "-",
            ",".join(ch["events"]) or "-",
        ]
        for name, ch in payload["hv"].items()
    ]
    print_table(["HV channel", "set [V]", "V [V]", "I [uA]", "status", "events"], rows)
    rf = payload["rf"]
    print(
        f"\nRF: {rf['frequency_Hz'] / 1e6:.6f} MHz (2449 MHz / {rf['divider']}), "
        f"{rf['amplitude_V']:.2f} V pp (set {rf['amplitude_set_V']:.2f}), "
        f"phase {rf['phase_deg']:.2f} deg, output {'on' if rf['on'] else 'off'}, "
        f"PLL {'locked' if rf['locked'] else 'UNLOCKED'}, {rf['lock_losses']} lock losses"
    )
    env = payload["env"]
    temperatures = ", ".join(f"{n} {t - 273.15:.1f} degC" for n, t in env["temperature_K"].items())
    chain = "closed" if env["interlock_closed"] else "OPEN"
    failed = f" (failed: {', '.join(env['interlock_failed'])})" if env["interlock_failed"] else ""
    print(
        f"environment: {temperatures}; vacuum {env['pressure_mbar']:.2e} mbar; interlock {chain}{failed}"
    )
    return 0

"""``rfpmt sim waveforms``: simulate digitized anode waveforms of a Poisson hit train."""

from __future__ import annotations

import argparse

from rfpmt.commands._common import add_json_flag, print_json, print_table, quantity

COMMAND = ("sim", "waveforms")
HELP = "simulate digitized waveforms (resistive anode or delay line) into an HDF5 run file"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``rfpmt sim waveforms``."""
    parser.add_argument(
        "--anode",
        choices=("resistive", "delay-line"),
        default="resistive",
        help="anode type (default: %(default)s)",
    )
    parser.add_argument(
        "--closed",
        action="store_true",
        help="closed resistive ring (two-fold ambiguous) instead of a ring cut once",
    )
    parser.add_argument(
        "--rate",
        type=quantity("frequency"),
        default="1 MHz",
        help="photoelectron rate (default: %(default)s)",
    )
    parser.add_argument(
        "--source",
        choices=("continuous", "bunched"),
        default="continuous",
        help="Poisson hits at any time, or on the beam's bunch lattice (one spot: gain sag)",
    )
    parser.add_argument(
        "--events", type=int, default=1000, help="records to simulate (default: %(default)s)"
    )
    parser.add_argument(
        "--samples", type=int, default=1024, help="samples per record (default: %(default)s)"
    )
    parser.add_argument(
        "--sampling-rate",
        type=quantity("frequency"),
        default="5 GS/s",
        help="digitizer rate (default: %(default)s)",
    )
    parser.add_argument(
        "--bits", type=int, default=12, help="ADC resolution in bits (default: %(default)s)"
    )
    parser.add_argument(
        "--shaping",
        type=quantity("time"),
        default="1 ns",
        help="shaper time constant tau (default: %(default)s)",
    )
    parser.add_argument(
        "--order", type=int, default=2, help="shaper order n of CR-RC^n (default: %(default)s)"
    )
    parser.add_argument(
        "--gain", type=float, default=5e6, help="mean MCP gain (default: %(default)s)"
    )
    parser.add_argument(
        "--rf",
        type=quantity("frequency"),
        default="612.25 MHz",
        help="RF (sweep) frequency (default: %(default)s)",
    )
    parser.add_argument("--seed", type=int, default=1, help="random seed (default: %(default)s)")
    parser.add_argument("-o", "--output", required=True, help="output HDF5 file")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_json_flag(parser)


def run(args: argparse.Namespace) -> int:
    """Simulate the run and print a summary."""
    from tqdm import tqdm

    from rfpmt.errors import ConfigError
    from rfpmt.readout.delay_line import DelayLineRing
    from rfpmt.readout.frontend import Digitizer, Shaper
    from rfpmt.readout.mcp import MCPChevron
    from rfpmt.readout.resistive_anode import ResistiveRing
    from rfpmt.readout.waveform_sim import WaveformSimConfig, simulate_run

    if args.events < 1:
        msg = f"--events={args.events} must be >= 1"
        raise ConfigError(msg)
    if args.closed and args.anode != "resistive":
        msg = "--closed applies to --anode resistive only"
        raise ConfigError(msg)
    try:
        anode = ResistiveRing(closed=args.closed) if args.anode == "resistive" else DelayLineRing()
        config = WaveformSimConfig(
            anode=anode,
            mcp=MCPChevron(mean_gain=args.gain),
            shaper=Shaper(tau=args.shaping, order=args.order),
            digitizer=Digitizer(sampling_rate=args.sampling_rate, bits=args.bits),
            rate=args.rate,
            source=args.source,
            rf_frequency=args.rf,
            n_samples=args.samples,
        )
    except ValueError as error:
        raise ConfigError(str(error)) from error
    with tqdm(
        total=args.events, unit="ev", disable=args.no_progress or args.json, desc="waveforms"
    ) as bar:
        summary = simulate_run(args.output, config, args.events, args.seed, progress=bar.update)
    payload = {
        "output": str(summary.path),
        "anode": args.anode + (" (closed)" if args.closed else ""),
        "events": summary.events,
        "rows": summary.rows,
        "hits": summary.hits,
        "piled_up_events": summary.piled_up_events,
        "saturated_rows": summary.saturated_rows,
    }
    if args.json:
        print_json(payload)
    else:
        print_table(["quantity", "value"], [[key, value] for key, value in payload.items()])
    return 0

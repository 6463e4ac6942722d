"""``rfpmt rates``: efficiency, corrupted hits and resolution of a readout from 1 kHz to 100 MHz."""

from __future__ import annotations

import argparse
import re
from pathlib import Path
from typing import TYPE_CHECKING

from rfpmt.commands._common import add_json_flag, print_json, print_table
from rfpmt.units import parse_quantity

if TYPE_CHECKING:
    from rfpmt.readout.rate_study import RateStudy

COMMAND = ("rates",)
HELP = "readout rate limits: efficiency, merged/misplaced hits and resolution vs input rate"

READOUT_CHOICES = ("resistive", "quantar", "delay-line", "pixel")
_BARE_NUMBER = re.compile(r"\s*[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?\s*")


def _rate(text: str) -> float:
    """A rate: a bare number in Hz ("1e6") or a number with a unit ("1 MHz"), in 1/ns."""
    from hepunits import hertz

    if _BARE_NUMBER.fullmatch(text):
        value = float(text) * hertz
    else:
        try:
            value = parse_quantity(text, "frequency", name="--rates")
        except ValueError as error:
            raise argparse.ArgumentTypeError(str(error)) from None
    if not value > 0:
        msg = f"--rates: {text!r} must be a rate > 0"
        raise argparse.ArgumentTypeError(msg)
    return value


def _rate_range(text: str) -> tuple[float, float]:
    """``LOW:HIGH`` (Hz, or with units) with 0 < LOW <= HIGH."""
    parts = text.split(":")
    if len(parts) != 2:
        msg = f"--rates={text!r} must read LOW:HIGH, e.g. 1e3:1e8 (Hz) or '1 kHz:100 MHz'"
        raise argparse.ArgumentTypeError(msg)
    low, high = _rate(parts[0]), _rate(parts[1])
    if low > high:
        msg = f"--rates={text!r}: LOW must not exceed HIGH"
        raise argparse.ArgumentTypeError(msg)
    return low, high


def _points(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if not 1 <= value <= 200:
        msg = f"--points={text!r} must be an integer from 1 to 200"
        raise argparse.ArgumentTypeError(msg)
    return value


def plot_study(study: RateStudy, path: Path) -> Path:
    """Write a PNG of efficiency, corrupted fraction and resolution vs rate (atomic write).

    Simulated points with error bars, analytic curves as lines.
    """
    import matplotlib as mpl

    mpl.use("Agg")
    from hepunits import hertz, mm, ps
    from matplotlib import pyplot as plt

    from rfpmt.figures import save_png

    hz = study.rates / hertz
    figure, axes = plt.subplots(3, 1, figsize=(7.0, 9.0), sharex=True)
    top, middle, bottom = axes
    top.errorbar(hz, study.efficiency, study.efficiency_error, fmt="o", label="simulated")
    top.plot(hz, study.output_fraction, "s", mfc="none", label="outputs / input (simulated)")
    for key, values in study.analytic.items():
        if key not in {"merged_outputs", "gain_fraction"}:
            top.plot(hz, values, "-", label=f"analytic: {key}")
    top.plot(hz, study.gain_fraction, "x", color="0.4", label="MCP gain / nominal (simulated)")
    top.plot(hz, study.analytic["gain_fraction"], ":", color="0.4", label="MCP gain (steady state)")
    top.set_ylabel("efficiency")
    top.set_ylim(-0.02, 1.05)
    top.legend(fontsize=7)
    top.set_title(f"{study.readout} readout, {study.source} source")
    middle.errorbar(hz, study.corrupted_fraction, study.corrupted_error, fmt="o", label="corrupted")
    middle.plot(hz, study.merged_fraction, "s", mfc="none", label="merged")
    if "merged_outputs" in study.analytic:
        middle.plot(hz, study.analytic["merged_outputs"], "-", label="analytic: merged")
    middle.set_ylabel("fraction of outputs")
    middle.set_ylim(-0.02, 1.05)
    middle.legend(fontsize=7)
    bottom.plot(hz, study.time_resolution / ps, "o-", label="time [ps]")
    bottom.set_ylabel("time resolution [ps]")
    twin = bottom.twinx()
    twin.plot(hz, study.position_resolution / mm, "s--", color="C1", label="position [mm]")
    twin.set_ylabel("position resolution [mm]")
    bottom.set_yscale("log")
    twin.set_yscale("log")
    bottom.set_xscale("log")
    bottom.set_xlabel("input rate [Hz]")
    bottom.legend(loc="upper left", fontsize=7)
    twin.legend(loc="upper right", fontsize=7)
    figure.subplots_adjust(left=0.12, right=0.88, top=0.95, bottom=0.07, hspace=0.08)
    save_png(figure, path)
    return path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``rfpmt rates``."""
    parser.add_argument(
        "--readout",
        choices=READOUT_CHOICES,
        default="resistive",
        help="RFPMT resistive anode, a quantar-type µs encoder, delay line or pixel ASIC "
        "(default resistive)",
    )
    parser.add_argument(
        "--rates",
        type=_rate_range,
        default="1e3:1e8",
        metavar="LOW:HIGH",
        help="input rate range, Hz or with units (default 1e3:1e8)",
    )
    parser.add_argument("--points", type=_points, default=11, help="rates, log-spaced (default 11)")
    parser.add_argument(
        "--hits", type=int, default=20_000, help="hits simulated per rate (default 20000)"
    )
    parser.add_argument(
        "--source",
        choices=("uniform", "spot"),
        default="uniform",
        help="hits uniform on the circle, or a synchronized source on one spot (MCP sag)",
    )
    parser.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    board = parser.add_argument_group("readout board (event builder at a 250 MHz clock)")
    board.add_argument(
        "--event-builder",
        action="store_true",
        help="pass the outputs through the board's FIFO and link",
    )
    board.add_argument("--words-per-hit", type=int, default=4, help="64-bit words (default 4)")
    board.add_argument("--fifo-depth", type=int, default=4096, help="words (default 4096)")
    board.add_argument(
        "--link-bits-per-tick",
        type=int,
        default=40,
        help="link bandwidth in bits per 4 ns tick (default 40: 10 Gbit/s)",
    )
    board.add_argument(
        "--backpressure", action="store_true", help="refuse hits while the FIFO is busy"
    )
    parser.add_argument(
        "--out", type=Path, default=Path("."), help="folder of the PNG plot (default .)"
    )
    add_json_flag(parser)


def run(args: argparse.Namespace) -> int:
    """Run the rate study and print it as a table or JSON, with a PNG plot."""
    import numpy as np
    from hepunits import hertz
    from tqdm import tqdm

    from rfpmt.firmware_models.event_builder import EventBuilderConfig
    from rfpmt.readout.rate_study import (
        rate_study,
        study_headers,
        study_payload,
        study_rows,
    )

    low, high = args.rates
    rates = np.geomspace(low, high, args.points)
    builder = None
    if args.event_builder:
        builder = EventBuilderConfig(
            words_per_hit=args.words_per_hit,
            fifo_depth=args.fifo_depth,
            link_bits_per_tick=args.link_bits_per_tick,
            backpressure=args.backpressure,
        )
    with tqdm(total=args.points, unit="rate", disable=args.json, leave=False) as bar:
        study = rate_study(
            args.readout,
            rates,
            n_hits=args.hits,
            seed=args.seed,
            source=args.source,
            event_builder=builder,
            progress=bar.update,
        )
    plot = plot_study(study, args.out / f"rates-{args.readout}.png")
    if args.json:
        payload = study_payload(study)
        payload["plot"] = str(plot)
        print_json(payload)
        return 0
    print(
        f"{args.readout} readout, {args.source} source, {args.hits} hits per rate; "
        + ", ".join(f"{k} = {v:.4g}" for k, v in study.parameters.items())
    )
    print_table(study_headers(study), study_rows(study))
    print()
    print("counts per mechanism (input hits lost; 'ambiguous': several time-sum solutions):")
    names = list(study.losses)
    print_table(
        ["rate [Hz]", *names],
        [
            (f"{rate / hertz:.3g}", *(int(study.losses[name][i]) for name in names))
            for i, rate in enumerate(study.rates)
        ],
    )
    print(f"usable (efficiency >= 0.9) up to {study.usable_rate() / hertz:.3g} Hz")
    print(f"plot: {plot}")
    return 0

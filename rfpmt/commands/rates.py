"""``rfpmt rates``: efficiency, corrupted hits and resolution of a readout from 1 kHz to 100 MHz."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from hepunits import GHz, hertz, mm, ps

from rfpmt.commands._common import (
    SEED,
    add_force_flag,
    add_json_flag,
    print_json,
    print_table,
    progress_hidden,
)
from rfpmt.core.validation import integer, path, quantity, utf8_text

if TYPE_CHECKING:
    from rfpmt.studies.rates import RateStudy

COMMAND = ("rates",)
HELP = "readout rate limits: efficiency, merged/misplaced hits and resolution vs input rate"

READOUT_CHOICES = ("resistive", "quantar", "delay-line", "pixel")
"""The built-in readouts, :data:`rfpmt.studies.rates.READOUTS` (not imported: start-up time)."""


_RATE = quantity("frequency", 0.0, 100 * GHz, low_open=True, unit="Hz", bare_unit="Hz")
"""A rate: a bare number in Hz ("1e6") or a number with a unit ("1 MHz"), in 1/ns."""


def _rate_range(text: str) -> tuple[float, float]:
    """``LOW:HIGH`` (Hz, or with units) with 0 < LOW <= HIGH."""
    parts = utf8_text(text).split(":")
    if len(parts) != 2:
        msg = f"--rates={text!r} must read LOW:HIGH, e.g. 1e3:1e8 (Hz) or '1 kHz:100 MHz'"
        raise argparse.ArgumentTypeError(msg)
    low, high = float(_RATE(parts[0].strip())), float(_RATE(parts[1].strip()))
    if low > high:
        msg = f"--rates={text!r}: LOW must not exceed HIGH"
        raise argparse.ArgumentTypeError(msg)
    return low, high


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
    parser.add_argument(
        "--points", type=integer(1, 200), default=11, help="rates, log-spaced (default 11)"
    )
    parser.add_argument(
        "--hits",
        type=integer(100, 10_000_000),
        default=20_000,
        help="hits simulated per rate (default 20000)",
    )
    parser.add_argument(
        "--source",
        choices=("uniform", "spot"),
        default="uniform",
        help="hits uniform on the circle, or a synchronized source on one spot (MCP sag)",
    )
    parser.add_argument("--seed", type=SEED, default=0, help="random seed, >= 0 (default 0)")
    board = parser.add_argument_group("readout board (event builder at a 250 MHz clock)")
    board.add_argument(
        "--event-builder",
        action="store_true",
        help="pass the outputs through the board's FIFO and link",
    )
    board.add_argument(
        "--words-per-hit", type=integer(1, 1024), default=4, help="64-bit words (default 4)"
    )
    board.add_argument(
        "--fifo-depth", type=integer(1, 1 << 24), default=4096, help="words (default 4096)"
    )
    board.add_argument(
        "--link-bits-per-tick",
        type=integer(1, 1 << 16),
        default=40,
        help="link bandwidth in bits per 4 ns tick (default 40: 10 Gbit/s)",
    )
    board.add_argument(
        "--backpressure", action="store_true", help="refuse hits while the FIFO is busy"
    )
    parser.add_argument(
        "--out", type=path(), default=".", help="folder of the PNG plot (default .)"
    )
    add_force_flag(parser)
    add_json_flag(parser)


def _png(args: argparse.Namespace) -> Path:
    """The PNG plot of the study."""
    return Path(args.out) / f"rates-{args.readout}.png"


def check(args: argparse.Namespace) -> None:
    """Refuse a PNG plot that exists (unless ``--force``) before the study runs."""
    # lazy: start-up time
    from rfpmt.io import hdf5

    hdf5.check_output(_png(args), force=args.force, option="--out")


def run(args: argparse.Namespace) -> int:
    """Run the rate study and print it as a table or JSON, with a PNG plot."""
    # lazy: start-up time
    import numpy as np
    from tqdm import tqdm

    from rfpmt.firmware_models.event_builder import EventBuilderConfig
    from rfpmt.io.figure_files import save_png
    from rfpmt.studies.figures import rates_figure
    from rfpmt.studies.rates import rate_study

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
    with tqdm(total=args.points, unit="rate", disable=progress_hidden(args), leave=False) as bar:
        study = rate_study(
            args.readout,
            rates,
            n_hits=args.hits,
            seed=args.seed,
            source=args.source,
            event_builder=builder,
            progress=bar.update,
        )
    plot = save_png(rates_figure(study), _png(args))
    if args.json:
        payload = study.to_dict()
        payload["plot"] = str(plot)
        print_json(payload)
        return 0
    print(
        f"{args.readout} readout, {args.source} source, {args.hits} hits per rate; "
        + ", ".join(f"{k} = {v:.4g}" for k, v in study.parameters.items())
    )
    print_table(_headers(study), _rows(study))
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


def _rows(study: RateStudy) -> list[tuple[str, ...]]:
    """Table rows: rate, efficiency, corrupted, merged, time and position resolution, analytic."""
    first_curve = next(iter(study.analytic))
    return [
        (
            f"{rate / hertz:.3g}",
            f"{study.efficiency[i]:.4f}",
            f"{study.corrupted_fraction[i]:.4f}",
            f"{study.merged_fraction[i]:.4f}",
            f"{study.time_resolution[i] / ps:.1f}",
            f"{study.position_resolution[i] / mm:.3f}",
            f"{study.gain_fraction[i]:.3f}",
            f"{study.analytic[first_curve][i]:.4f}",
        )
        for i, rate in enumerate(study.rates)
    ]


def _headers(study: RateStudy) -> Sequence[str]:
    """Column names of :func:`_rows`."""
    return (
        "rate [Hz]",
        "efficiency",
        "corrupted",
        "merged",
        "sigma_t [ps]",
        "sigma_x [mm]",
        "gain",
        f"analytic {next(iter(study.analytic))}",
    )

"""``rfpmt fw cfd``: timing resolution and bias of the fixed-point CFD per word width."""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hepunits import ps

from rfpmt.commands._common import (
    add_force_flag,
    add_json_flag,
    add_seed_argument,
    print_json,
    print_table,
)
from rfpmt.core.validation import integer, number, path, quantity

if TYPE_CHECKING:
    from rfpmt.firmware_models.trigger import TriggerConfig

COMMAND = ("fw", "cfd")
HELP = "fixed-point CFD: timing resolution and bias versus the float chain per word width"

_ROUNDING = {"truncate": 0, "half-up": 1, "half-even": 2}
_TIME = quantity("time", 0.0, 1e6, low_open=True, unit="ns")
_FRACTION = number(0.0, 1.0, low_open=True, high_open=True)
_BITS = integer(1, 32)
_SAMPLES = integer(1, 4096)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``rfpmt fw cfd``."""
    parser.add_argument(
        "--bits",
        type=integer(4, 24),
        nargs="+",
        default=[8, 10, 12, 14],
        metavar="N",
        help="input word widths to compare (default 8 10 12 14)",
    )
    parser.add_argument(
        "--mode",
        choices=("fraction", "cfd", "le"),
        default="fraction",
        help="amplitude-fraction CFD (float chain: dsp.timing.cfd_time), delay-and-subtract "
        "CFD or leading edge (float chain: the same algorithm in float64); default fraction",
    )
    parser.add_argument(
        "--pulses", type=integer(2, 10_000_000), default=2000, help="synthetic pulses (2000)"
    )
    add_seed_argument(parser)
    parser.add_argument(
        "--sample-period", type=_TIME, default=1.0, help="ADC period (default '1 ns')"
    )
    parser.add_argument(
        "--rise-time",
        type=_TIME,
        default=0.2,
        help="10-90 %% rise of the MCP current pulse (default '200 ps')",
    )
    parser.add_argument(
        "--shaping",
        type=_TIME,
        default=1.5,
        help="CR-RC^2 shaper time constant: the ns rise of the anode signal (default '1.5 ns')",
    )
    parser.add_argument(
        "--amplitude",
        type=number(0.0, 1.0, low_open=True, high_open=True),
        nargs=2,
        default=[0.1, 0.8],
        metavar=("MIN", "MAX"),
        help="uniform amplitude range, fractions of full scale (default 0.1 0.8)",
    )
    parser.add_argument(
        "--noise",
        type=number(0.0, 1.0),
        default=0.002,
        help="RMS noise, fraction of full scale (0.002)",
    )
    parser.add_argument(
        "--threshold", type=_FRACTION, default=0.05, help="arming threshold, full scale (0.05)"
    )
    parser.add_argument(
        "--hysteresis",
        type=number(0.0, 1.0, high_open=True),
        default=0.02,
        help="re-arm hysteresis, full scale (0.02)",
    )
    parser.add_argument("--fraction", type=_FRACTION, default=0.3, help="CFD fraction (0.3)")
    parser.add_argument(
        "--fraction-bits", type=_BITS, default=8, help="bits of the attenuation multiplier (8)"
    )
    parser.add_argument(
        "--delay", type=_SAMPLES, default=3, help="CFD delay / look-back, samples (3)"
    )
    parser.add_argument("--fine-bits", type=_BITS, default=10, help="bits of the fine time (10)")
    parser.add_argument("--window", type=_SAMPLES, default=16, help="window, samples (16)")
    parser.add_argument(
        "--rounding",
        choices=tuple(_ROUNDING),
        default="half-up",
        help="rounding of the datapath (default half-up)",
    )
    parser.add_argument(
        "--max-extra-resolution",
        type=_TIME,
        default=None,
        help="print the narrowest width adding at most this RMS to the float chain, e.g. '1 ps'",
    )
    parser.add_argument("--out", type=path(), default=None, help="folder for fw_cfd.png")
    add_force_flag(parser)
    parser.add_argument("--plot", type=path(), default=None, help="PNG file to write")
    add_json_flag(parser)


def _trigger_config(args: argparse.Namespace) -> TriggerConfig:
    # lazy: start-up time
    from rfpmt.firmware_models.fixed_point import Rounding
    from rfpmt.firmware_models.trigger import TriggerConfig

    return TriggerConfig(
        threshold=1,
        mode=args.mode,
        delay=args.delay,
        fraction=args.fraction,
        fraction_bits=args.fraction_bits,
        fine_bits=args.fine_bits,
        window=args.window,
        rounding=Rounding(_ROUNDING[args.rounding]),
    )


def check(args: argparse.Namespace) -> None:
    """Refuse an empty amplitude range and a trigger the firmware model refuses, up front."""
    # lazy: start-up time
    from rfpmt.core.errors import ConfigError

    low, high = args.amplitude
    if low > high:
        msg = f"--amplitude {low} {high} must satisfy 0 < MIN <= MAX < 1"
        raise ConfigError(msg)
    _trigger_config(args)
    plot = _plot_path(args)
    if plot is not None:
        # lazy: start-up time
        from rfpmt.io import hdf5

        hdf5.check_output(plot, force=args.force, option="--plot" if args.plot else "--out")


def _plot_path(args: argparse.Namespace) -> Path | None:
    """The PNG to write: ``--plot``, else ``fw_cfd.png`` in ``--out``, else none."""
    if args.plot is not None:
        return Path(args.plot)
    return None if args.out is None else Path(args.out) / "fw_cfd.png"


def run(args: argparse.Namespace) -> int:
    """Run ``rfpmt fw cfd``."""
    # lazy: start-up time
    import numpy as np

    from rfpmt.firmware_models.cfd_word_width import narrowest_width, width_study
    from rfpmt.firmware_models.synthetic_pulses import pulse_train
    from rfpmt.io.figure_files import save_png
    from rfpmt.studies.figures import cfd_width_figure

    low, high = args.amplitude
    rng = np.random.default_rng(args.seed)
    train = pulse_train(
        args.pulses,
        sample_period=args.sample_period,
        rise_time=args.rise_time,
        shaping=args.shaping,
        amplitude=rng.uniform(low, high, args.pulses),
        noise=args.noise,
        spacing=max(48, 3 * args.window),
        seed=args.seed,
    )
    config = _trigger_config(args)
    results = width_study(
        train, config, args.bits, threshold=args.threshold, hysteresis=args.hysteresis
    )
    best = None
    if args.max_extra_resolution is not None:
        best = narrowest_width(results, args.max_extra_resolution)
    plot_path = _plot_path(args)
    if plot_path is not None:
        save_png(cfd_width_figure(results, args.max_extra_resolution), plot_path)
    rows: list[dict[str, Any]] = [
        {
            "bits": r.bits,
            "pulses": r.n_pulses,
            "resolution_ps": r.resolution / ps,
            "float_resolution_ps": r.float_resolution / ps,
            "extra_resolution_ps": r.extra_resolution / ps,
            "bias_ps": r.bias / ps,
            "max_difference_ps": r.max_difference / ps,
        }
        for r in results
    ]
    if args.json:
        payload: dict[str, Any] = {"mode": args.mode, "widths": rows}
        if args.max_extra_resolution is not None:
            payload["max_extra_resolution_ps"] = args.max_extra_resolution / ps
            payload["recommended_bits"] = None if best is None else best.bits
        if plot_path is not None:
            payload["plot"] = str(plot_path)
        print_json(payload)
        return 0
    print(
        f"{args.mode} trigger, {args.pulses} pulses, fine time {args.fine_bits} bits, "
        f"attenuation {args.fraction_bits} bits, rounding {args.rounding}"
    )
    print_table(
        ["bits", "pulses", "sigma (ps)", "float (ps)", "extra (ps)", "bias (ps)", "max |d| (ps)"],
        [
            [
                row["bits"],
                row["pulses"],
                f"{row['resolution_ps']:.2f}",
                f"{row['float_resolution_ps']:.2f}",
                f"{row['extra_resolution_ps']:.3f}",
                f"{row['bias_ps']:+.3f}",
                f"{row['max_difference_ps']:.2f}",
            ]
            for row in rows
        ],
    )
    if args.max_extra_resolution is not None:
        limit = args.max_extra_resolution / ps
        if best is None:
            print(f"no width adds less than {limit:g} ps; try wider words or more fine bits")
        else:
            total = math.hypot(best.float_resolution, best.extra_resolution) / ps
            print(
                f"recommended: {best.bits} bits (adds {best.extra_resolution / ps:.3f} ps RMS "
                f"<= {limit:g} ps; {total:.2f} ps in quadrature with the float chain)"
            )
    if plot_path is not None:
        print(f"plot: {plot_path}")
    return 0

"""``rfpmt fw cfd``: timing resolution and bias of the fixed-point CFD per word width."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rfpmt.commands._common import add_json_flag, print_json, print_table, quantity

if TYPE_CHECKING:
    from rfpmt.firmware_models.cfd_word_width import WidthResult

COMMAND = ("fw", "cfd")
HELP = "fixed-point CFD: timing resolution and bias versus the float chain per word width"

_ROUNDING = {"truncate": 0, "half-up": 1, "half-even": 2}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``rfpmt fw cfd``."""
    parser.add_argument(
        "--bits",
        type=int,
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
    parser.add_argument("--pulses", type=int, default=2000, help="synthetic pulses (default 2000)")
    parser.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    parser.add_argument(
        "--sample-period", type=quantity("time"), default=1.0, help="ADC period (default '1 ns')"
    )
    parser.add_argument(
        "--rise-time",
        type=quantity("time"),
        default=0.2,
        help="10-90 %% rise of the MCP current pulse (default '200 ps')",
    )
    parser.add_argument(
        "--shaping",
        type=quantity("time"),
        default=1.5,
        help="CR-RC^2 shaper time constant: the ns rise of the anode signal (default '1.5 ns')",
    )
    parser.add_argument(
        "--amplitude",
        type=float,
        nargs=2,
        default=[0.1, 0.8],
        metavar=("MIN", "MAX"),
        help="uniform amplitude range, fractions of full scale (default 0.1 0.8)",
    )
    parser.add_argument(
        "--noise", type=float, default=0.002, help="RMS noise, fraction of full scale (0.002)"
    )
    parser.add_argument(
        "--threshold", type=float, default=0.05, help="arming threshold, full scale (0.05)"
    )
    parser.add_argument(
        "--hysteresis", type=float, default=0.02, help="re-arm hysteresis, full scale (0.02)"
    )
    parser.add_argument("--fraction", type=float, default=0.3, help="CFD fraction (0.3)")
    parser.add_argument(
        "--fraction-bits", type=int, default=8, help="bits of the attenuation multiplier (8)"
    )
    parser.add_argument("--delay", type=int, default=3, help="CFD delay / look-back, samples (3)")
    parser.add_argument("--fine-bits", type=int, default=10, help="bits of the fine time (10)")
    parser.add_argument("--window", type=int, default=16, help="window, samples (16)")
    parser.add_argument(
        "--rounding",
        choices=tuple(_ROUNDING),
        default="half-up",
        help="rounding of the datapath (default half-up)",
    )
    parser.add_argument(
        "--max-extra-resolution",
        type=quantity("time"),
        default=None,
        help="print the narrowest width adding at most this RMS to the float chain, e.g. '1 ps'",
    )
    parser.add_argument("--out", type=Path, default=None, help="folder for fw_cfd.png")
    parser.add_argument("--plot", type=Path, default=None, help="PNG file to write")
    add_json_flag(parser)


def _plot(results: list[WidthResult], max_extra: float | None, path: Path) -> None:
    import matplotlib as mpl

    mpl.use("Agg")
    import matplotlib.pyplot as plt
    from hepunits import ps

    from rfpmt.figures import save_png

    bits = [r.bits for r in results]
    figure, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    left.plot(bits, [r.resolution / ps for r in results], "o-", label="fixed point")
    left.plot(bits, [r.float_resolution / ps for r in results], "s--", label="float chain")
    left.set(xlabel="input word width (bits)", ylabel="timing resolution (ps)")
    left.legend()
    right.semilogy(bits, [r.extra_resolution / ps for r in results], "o-", label="extra RMS")
    right.semilogy(bits, [max(abs(r.bias) / ps, 1e-3) for r in results], "s--", label="|bias|")
    if max_extra is not None:
        right.axhline(max_extra / ps, color="grey", linestyle=":", label="allowed extra")
    right.set(xlabel="input word width (bits)", ylabel="fixed minus float (ps)")
    right.legend()
    save_png(figure, path)


def run(args: argparse.Namespace) -> int:
    """Run ``rfpmt fw cfd``."""
    import numpy as np
    from hepunits import ps

    from rfpmt.firmware_models.cfd_word_width import narrowest_width, width_study
    from rfpmt.firmware_models.fixed_point import Rounding
    from rfpmt.firmware_models.synthetic_pulses import pulse_train
    from rfpmt.firmware_models.trigger import TriggerConfig

    low, high = args.amplitude
    if not 0.0 < low <= high < 1.0:
        msg = f"rfpmt fw cfd: error: --amplitude {low} {high} must satisfy 0 < MIN <= MAX < 1"
        print(msg, file=sys.stderr)
        return 2
    if args.pulses < 2:
        print(f"rfpmt fw cfd: error: --pulses {args.pulses} must be >= 2", file=sys.stderr)
        return 2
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
    config = TriggerConfig(
        threshold=1,
        mode=args.mode,
        delay=args.delay,
        fraction=args.fraction,
        fraction_bits=args.fraction_bits,
        fine_bits=args.fine_bits,
        window=args.window,
        rounding=Rounding(_ROUNDING[args.rounding]),
    )
    results = width_study(
        train, config, args.bits, threshold=args.threshold, hysteresis=args.hysteresis
    )
    best = None
    if args.max_extra_resolution is not None:
        best = narrowest_width(results, args.max_extra_resolution)
    plot_path = args.plot
    if plot_path is None and args.out is not None:
        plot_path = args.out / "fw_cfd.png"
    if plot_path is not None:
        _plot(results, args.max_extra_resolution, plot_path)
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

"""``rfpmt process``: digitised waveforms (HDF5) to a hit table."""

from __future__ import annotations

import argparse
from pathlib import Path

from rfpmt.commands._common import add_json_flag, print_json, print_table

COMMAND = ("process",)
HELP = "find pulses in an HDF5 waveform run and write a hit table (time, charge, flags)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``rfpmt process``."""
    parser.add_argument("input", type=Path, help="HDF5 waveform file (table /waveforms)")
    parser.add_argument("-o", "--output", type=Path, required=True, help="hit file to write")
    parser.add_argument(
        "--config", type=Path, default=None, help="chain configuration (TOML); default: built-in"
    )
    parser.add_argument(
        "--threads", type=int, default=None, help="worker threads (default: one per core)"
    )
    parser.add_argument(
        "--chunk", type=int, default=16384, help="waveforms read per chunk (default 16384)"
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    add_json_flag(parser)


def run(args: argparse.Namespace) -> int:
    """Process the file, print a summary; return 0."""
    import h5py
    from tqdm import tqdm

    from rfpmt.dsp import process_file
    from rfpmt.dsp.errors import WaveformFileError

    try:
        with h5py.File(args.input, "r") as source:
            total = int(source["waveforms/values"].shape[0])
    except (OSError, KeyError) as error:
        msg = f"input file {str(args.input)!r} is not a readable waveform file: {error}"
        raise WaveformFileError(msg) from error
    with tqdm(total=total, unit="wf", disable=args.no_progress or args.json, desc="process") as bar:
        summary = process_file(
            args.input,
            args.output,
            args.config,
            chunk_rows=args.chunk,
            threads=args.threads,
            progress=bar.update,
        )
    if args.json:
        print_json({"output": str(args.output), **summary})
        return 0
    print(
        f"{summary['n_waveforms']} waveforms x {summary['n_samples']} samples -> "
        f"{summary['n_hits']} hits in {args.output}"
    )
    print(
        f"{summary['seconds']:.2f} s, {summary['n_waveforms'] / summary['seconds']:.3g} wf/s, "
        f"{summary['samples_per_second'] / 1e6:.1f} M samples/s"
    )
    rows = [
        [name, summary["flags"][name], summary["waveform_flags"][name]] for name in summary["flags"]
    ]
    print_table(["flag", "hits", "waveforms"], rows)
    return 0

"""``rfpmt process``: digitised waveforms (HDF5) to hit tables, one file or many.

One input: ``-o`` names the hit file, and a progress bar follows the waveforms. Several inputs:
``-o`` names a folder that receives ``<input stem>.hits.h5`` for each, processed serially, on
a local Dask cluster (``--workers N``) or on an existing ``dask.distributed`` cluster
(``--scheduler ADDRESS``); a file that fails is reported and the others still complete (exit
status 1 then).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from rfpmt.commands._common import add_json_flag, print_json, print_table

COMMAND = ("process",)
HELP = "find pulses in HDF5 waveform runs and write hit tables (time, charge, flags)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``rfpmt process``."""
    parser.add_argument(
        "inputs", type=Path, nargs="+", help="HDF5 waveform file(s) (table /waveforms)"
    )
    parser.add_argument(
        "-o",
        "--output",
        type=Path,
        required=True,
        help="hit file to write (one input) or output folder (several inputs)",
    )
    parser.add_argument(
        "--config", type=Path, default=None, help="chain configuration (TOML); default: built-in"
    )
    parser.add_argument(
        "--threads", type=int, default=None, help="threads per file (default: one per core)"
    )
    parser.add_argument(
        "--chunk", type=int, default=16384, help="waveforms read per chunk (default 16384)"
    )
    parser.add_argument(
        "--workers", type=int, default=None, help="several inputs: a local Dask cluster of N"
    )
    parser.add_argument(
        "--scheduler", default=None, help="several inputs: address of a dask.distributed cluster"
    )
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    add_json_flag(parser)


def run(args: argparse.Namespace) -> int:
    """Process the file(s) and print a summary; 0 if every file was processed, else 1."""
    if len(args.inputs) == 1 and args.workers is None and args.scheduler is None:
        return _single(args)
    return _batch(args)


def _single(args: argparse.Namespace) -> int:
    import h5py
    from tqdm import tqdm

    from rfpmt.dsp import process_file
    from rfpmt.dsp.errors import WaveformFileError

    source_path = args.inputs[0]
    try:
        with h5py.File(source_path, "r") as source:
            total = int(source["waveforms/values"].shape[0])
    except (OSError, KeyError) as error:
        msg = f"input file {str(source_path)!r} is not a readable waveform file: {error}"
        raise WaveformFileError(msg) from error
    with tqdm(total=total, unit="wf", disable=args.no_progress or args.json, desc="process") as bar:
        summary = process_file(
            source_path,
            args.output,
            args.config,
            chunk_rows=args.chunk,
            threads=args.threads,
            progress=bar.update,
        )
    if args.json:
        print_json({"output": str(args.output), **summary})
        return 0
    _print_summary(summary, args.output)
    return 0


def _print_summary(summary: dict[str, Any], output: Path) -> None:
    print(
        f"{summary['n_waveforms']} waveforms x {summary['n_samples']} samples -> "
        f"{summary['n_hits']} hits in {output}"
    )
    print(
        f"{summary['seconds']:.2f} s, {summary['n_waveforms'] / summary['seconds']:.3g} wf/s, "
        f"{summary['samples_per_second'] / 1e6:.1f} M samples/s"
    )
    rows = [
        [name, summary["flags"][name], summary["waveform_flags"][name]] for name in summary["flags"]
    ]
    print_table(["flag", "hits", "waveforms"], rows)


def _batch(args: argparse.Namespace) -> int:
    import functools

    from tqdm import tqdm

    from rfpmt.dsp import process_file
    from rfpmt.errors import ConfigError
    from rfpmt.scaleout import map_files

    folder: Path = args.output
    outputs = [folder / f"{path.stem}.hits.h5" for path in args.inputs]
    by_output: dict[Path, list[str]] = {}
    for path, output in zip(args.inputs, outputs, strict=True):
        by_output.setdefault(output, []).append(str(path))
    clashes = [names for names in by_output.values() if len(names) > 1]
    if clashes:
        msg = f"inputs {clashes[0]} would all write {folder}/<stem>.hits.h5: rename or split them"
        raise ConfigError(msg)
    folder.mkdir(parents=True, exist_ok=True)
    task = functools.partial(process_file, chunk_rows=args.chunk, threads=args.threads)
    with tqdm(
        total=len(args.inputs), unit="file", disable=args.no_progress or args.json, desc="process"
    ) as bar:
        results = map_files(
            task,
            args.inputs,
            outputs,
            args.config,
            workers=args.workers,
            scheduler=args.scheduler,
            progress=bar.update,
        )
    failed = [r for r in results if not r.ok]
    if args.json:
        print_json(
            {
                "files": [
                    {
                        "input": str(r.in_path),
                        "output": str(r.out_path) if r.ok else None,
                        "ok": r.ok,
                        "error": r.error,
                        "n_hits": r.result["n_hits"] if r.ok else None,
                        "n_waveforms": r.result["n_waveforms"] if r.ok else None,
                    }
                    for r in results
                ],
                "failed": len(failed),
            }
        )
    else:
        rows = [
            [
                str(r.in_path),
                "ok" if r.ok else "FAILED",
                r.result["n_waveforms"] if r.ok else "",
                r.result["n_hits"] if r.ok else "",
                str(r.out_path) if r.ok else r.error,
            ]
            for r in results
        ]
        print_table(["input", "status", "waveforms", "hits", "output / error"], rows)
        print(f"{len(results) - len(failed)} of {len(results)} files processed into {folder}")
    return 1 if failed else 0

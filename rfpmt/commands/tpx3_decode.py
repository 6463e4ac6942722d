"""``rfpmt tpx3 decode``: decode a raw Timepix3 file into HDF5 tables of hits, TDC, time."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from rfpmt.commands._common import (
    add_json_flag,
    add_output_argument,
    check_inputs,
    print_json,
    print_table,
    progress_hidden,
)
from rfpmt.core.validation import integer, path

MEMORY_PER_BLOCK_BYTE = 1.1
"""Peak memory per byte of ``--block-mib``: the raw block and its decoded records (reused)."""

OUTPUT_PER_INPUT_BYTE = 3.0
"""Output bytes per input byte at most: a 64-bit hit word decodes to a 24-byte record."""

COMMAND = ("tpx3", "decode")
HELP = "decode a raw Timepix3 (.tpx3) file into HDF5 tables (hits, tdc, gtime, control)"

UNITS = {"time": "ns"}
"""Units of the decoded columns; every other column is a raw counter (unit "")."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``rfpmt tpx3 decode``."""
    parser.add_argument(
        "input", type=path(), help="raw file: Serval .tpx3 chunks or a bare word stream"
    )
    add_output_argument(parser, help="output HDF5 file")
    parser.add_argument(
        "--block-mib",
        type=integer(1, 4096),
        default=64,
        help="MiB decoded per block (bounds the memory)",
    )
    parser.add_argument(
        "--bare", action="store_true", help="the input has no chunk headers (bare words)"
    )
    parser.add_argument(
        "--chip", type=integer(0, 255), default=0, help="chip index of a bare stream"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_json_flag(parser)


def decode_to_hdf5(
    in_path: Path, out_path: Path, *, block_bytes: int, framed: bool | None, chip: int, bar: Any
) -> dict[str, int]:
    """Decode ``in_path`` block by block into tables of ``out_path``; return row counts."""
    # lazy: start-up time
    from rfpmt.firmware_models import tpx3
    from rfpmt.io import hdf5

    kinds = ("hits", "tdc", "gtime", "control")
    counts = dict.fromkeys(kinds, 0)
    config = {"input": str(in_path), "block_bytes": block_bytes, "framed": framed, "chip": chip}
    with hdf5.create_output(out_path, inputs=[in_path]) as file:
        hdf5.write_provenance(file, config, seed=None)
        file.attrs["source_file"] = in_path.name
        appenders: dict[str, hdf5.TableAppender] = {}
        # each block is written before the next is decoded, so the output buffers can be reused
        blocks = tpx3.iter_decode(
            in_path, block_bytes=block_bytes, framed=framed, chip=chip, reuse_buffers=True
        )
        for block in blocks:
            for kind in kinds:
                records = getattr(block, kind)
                columns = {name: records[name] for name in records.dtype.names or ()}
                if kind not in appenders:
                    units = {name: UNITS.get(name, "") for name in columns}
                    appenders[kind] = hdf5.TableAppender(file, kind, columns, units)
                else:
                    appenders[kind].append(columns)
                counts[kind] += len(records)
            bar.update(min(block_bytes, bar.total - bar.n))
    return counts


def check(args: argparse.Namespace) -> None:
    """The input exists, the output may be written, the blocks fit the memory and the
    decoded tables the disk."""
    # lazy: start-up time
    from rfpmt.core import resources
    from rfpmt.io import hdf5

    check_inputs([args.input])
    hdf5.check_output(args.output, inputs=[args.input], force=args.force)
    block = min(args.block_mib << 20, Path(args.input).stat().st_size)
    resources.require(
        f"tpx3 decode --block-mib {args.block_mib}",
        memory=MEMORY_PER_BLOCK_BYTE * block,
        disk=OUTPUT_PER_INPUT_BYTE * Path(args.input).stat().st_size,
        folder=Path(args.output).parent,
    )


def run(args: argparse.Namespace) -> int:
    """Decode the file and print the record counts."""
    # lazy: start-up time
    from tqdm import tqdm

    source = Path(args.input)
    with tqdm(
        total=source.stat().st_size,
        unit="B",
        unit_scale=True,
        disable=progress_hidden(args),
        desc="decode",
    ) as bar:
        counts = decode_to_hdf5(
            source,
            Path(args.output),
            block_bytes=args.block_mib << 20,
            framed=False if args.bare else None,
            chip=args.chip,
            bar=bar,
        )
    payload: dict[str, Any] = {"output": str(args.output), **counts}
    if args.json:
        print_json(payload)
    else:
        print_table(["quantity", "value"], [[key, value] for key, value in payload.items()])
    return 0

"""``rfpmt tpx3 decode``: decode a raw Timepix3 file into HDF5 tables of hits, TDC, time."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from rfpmt.commands._common import add_json_flag, print_json, print_table

COMMAND = ("tpx3", "decode")
HELP = "decode a raw Timepix3 (.tpx3) file into HDF5 tables (hits, tdc, gtime, control)"

UNITS = {"time": "ns"}
"""Units of the decoded columns; every other column is a raw counter (unit "")."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``rfpmt tpx3 decode``."""
    parser.add_argument("input", help="raw file: Serval .tpx3 chunks or a bare word stream")
    parser.add_argument("-o", "--output", required=True, help="output HDF5 file")
    parser.add_argument(
        "--block-mib", type=int, default=64, help="MiB decoded per block (bounds the memory)"
    )
    parser.add_argument(
        "--bare", action="store_true", help="the input has no chunk headers (bare words)"
    )
    parser.add_argument("--chip", type=int, default=0, help="chip index of a bare stream")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_json_flag(parser)


def decode_to_hdf5(
    in_path: Path, out_path: Path, *, block_bytes: int, framed: bool | None, chip: int, bar: Any
) -> dict[str, int]:
    """Decode ``in_path`` block by block into tables of ``out_path``; return row counts."""
    import h5py

    from rfpmt import h5io
    from rfpmt.firmware_models import tpx3

    kinds = ("hits", "tdc", "gtime", "control")
    counts = dict.fromkeys(kinds, 0)
    config = {"input": str(in_path), "block_bytes": block_bytes, "framed": framed, "chip": chip}
    with h5io.atomic_output(out_path) as temporary, h5py.File(temporary, "w") as file:
        h5io.write_provenance(file, config, seed=None)
        file.attrs["source_file"] = in_path.name
        appenders: dict[str, h5io.TableAppender] = {}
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
                    appenders[kind] = h5io.TableAppender(file, kind, columns, units)
                else:
                    appenders[kind].append(columns)
                counts[kind] += len(records)
            bar.update(min(block_bytes, bar.total - bar.n))
    return counts


def run(args: argparse.Namespace) -> int:
    """Decode the file and print the record counts."""
    from tqdm import tqdm

    from rfpmt.errors import ConfigError, DataFileError

    source = Path(args.input)
    if not source.is_file():
        msg = f"input file {str(source)!r} does not exist"
        raise DataFileError(msg)
    if not 1 <= args.block_mib <= 4096:
        msg = f"--block-mib={args.block_mib} must be in 1..4096"
        raise ConfigError(msg)
    with tqdm(
        total=source.stat().st_size,
        unit="B",
        unit_scale=True,
        disable=args.no_progress or args.json,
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
    payload: dict[str, Any] = {"output": args.output, **counts}
    if args.json:
        print_json(payload)
    else:
        print_table(["quantity", "value"], [[key, value] for key, value in payload.items()])
    return 0

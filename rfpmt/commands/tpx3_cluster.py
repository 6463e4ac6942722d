"""``rfpmt tpx3 cluster``: cluster decoded Timepix3 hits into photoelectron centroids."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from hepunits import ms

from rfpmt.commands._common import (
    add_json_flag,
    add_output_argument,
    check_inputs,
    print_json,
    print_table,
    progress_hidden,
)
from rfpmt.core.validation import integer, path, quantity

COMMAND = ("tpx3", "cluster")
HELP = "cluster Timepix3 hits (from 'tpx3 decode' HDF5 or a .tpx3 file) into centroids"

STAGES = ("read", "sort", "label", "time walk", "centroids", "write")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``rfpmt tpx3 cluster``."""
    parser.add_argument(
        "input", type=path(), help="hits HDF5 file from 'rfpmt tpx3 decode', or a .tpx3 file"
    )
    add_output_argument(parser, help="output HDF5 file")
    parser.add_argument(
        "--window",
        type=quantity("time", 0.0, 1000 * ms, low_open=True, unit="ns"),
        default="250 ns",
        help="largest time difference of neighbouring hits",
    )
    parser.add_argument(
        "--radius", type=integer(1, 255), default=1, help="neighbour distance, pixels"
    )
    parser.add_argument(
        "--no-walk-correction", action="store_true", help="skip the time-walk calibration"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_json_flag(parser)


def _read_hits(path: Path) -> Any:
    """Hits of a .tpx3 file or of the ``hits`` table of an HDF5 file, as a structured array."""
    # lazy: start-up time
    import numpy as np

    from rfpmt.firmware_models import tpx3
    from rfpmt.io import hdf5

    if path.suffix.lower() == ".tpx3":
        return tpx3.decode_file(path)
    with hdf5.open_input(path) as file:
        columns = hdf5.read_table(file, "hits")
    hits = np.zeros(len(next(iter(columns.values()), [])), dtype=tpx3.HIT_DTYPE)
    for name in tpx3.HIT_DTYPE.names or ():
        if name in columns:
            hits[name] = columns[name]
    return hits


def check(args: argparse.Namespace) -> None:
    """The input exists and the output may be written, before any work."""
    # lazy: start-up time
    from rfpmt.io import hdf5

    check_inputs([args.input])
    hdf5.check_output(args.output, inputs=[args.input], force=args.force)


def run(args: argparse.Namespace) -> int:
    """Cluster the hits and print a summary."""
    # lazy: start-up time
    import numpy as np
    from tqdm import tqdm

    from rfpmt.io import hdf5
    from rfpmt.readout import pixel_clustering as pc
    from rfpmt.readout.errors import ReadoutValueError

    source = Path(args.input)
    notes: list[str] = []
    with tqdm(total=len(STAGES), disable=progress_hidden(args), desc="cluster") as bar:
        hits = _read_hits(source)
        bar.update()
        hits = pc.sort_by_time(hits)
        bar.update()
        labels = pc.label_clusters(hits, window=args.window, radius=args.radius)
        bar.update()
        calibration = None
        if not args.no_walk_correction:
            try:
                calibration = pc.calibrate_time_walk(hits, labels)
            except ReadoutValueError as error:
                notes.append(f"no time-walk correction: {error}")
        bar.update()
        clusters = pc.clusters_from_hits(hits, labels, calibration=calibration)
        bar.update()
        config = {
            "input": str(source),
            "window_ns": args.window,
            "radius": args.radius,
            "walk_correction": calibration is not None,
        }
        units = {"x": "mm", "y": "mm", "time": "ns"}
        with hdf5.create_output(args.output, inputs=[source]) as file:
            hdf5.write_provenance(file, config, seed=None)
            columns = {name: clusters[name] for name in clusters.dtype.names or ()}
            hdf5.create_table(file, "clusters", columns, {k: units.get(k, "") for k in columns})
            if calibration is not None:
                walk = {"tot": np.arange(len(calibration.by_tot)), "delay": calibration.by_tot}
                hdf5.create_table(file, "time_walk", walk, {"tot": "", "delay": "ns"})
        bar.update()
    sizes = clusters["n_hits"]
    payload: dict[str, Any] = {
        "output": str(args.output),
        "hits": len(hits),
        "clusters": len(clusters),
        "mean_cluster_size": float(sizes.mean()) if len(sizes) else 0.0,
        "walk_correction": calibration is not None,
    }
    if args.json:
        print_json({**payload, "notes": notes})
    else:
        print_table(["quantity", "value"], [[key, value] for key, value in payload.items()])
        for note in notes:
            print(f"note: {note}")
    return 0

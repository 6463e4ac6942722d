"""``rfpmt run CONFIG.toml``: a simulated calibration run through the full detector chain.

The configuration (:mod:`rfpmt.run_config`) selects species, momenta, statistics and detector;
every stage's HDF5 file, ``summary.json`` and the PNG figures go to ``--out`` (default a new
``rfpmt-run-YYYYmmdd-HHMMSS`` folder here). The DSP of the waveform files runs serially, on a
local Dask cluster (``--workers N``) or on an existing one (``--scheduler ADDRESS``); the
pixel readout (``run.readout = "pixel"``) has no waveforms and runs serially.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
from pathlib import Path
from typing import Any

from rfpmt.commands._common import add_json_flag, print_json, print_table

COMMAND = ("run",)
HELP = "simulate a calibration run through the full chain (triplet -> L, pair -> p) from TOML"


def add_chain_arguments(parser: argparse.ArgumentParser) -> None:
    """Options shared by ``rfpmt run`` and ``rfpmt demo``: output, scale-out, progress."""
    parser.add_argument(
        "--out",
        type=Path,
        default=None,
        help="output folder (default: a new rfpmt-run-YYYYmmdd-HHMMSS here)",
    )
    parser.add_argument(
        "--workers", type=int, default=None, help="run the DSP on a local Dask cluster of N"
    )
    parser.add_argument(
        "--scheduler", default=None, help="address of an existing dask.distributed scheduler"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``rfpmt run``."""
    parser.add_argument("config", type=Path, help="run configuration (TOML)")
    add_chain_arguments(parser)
    add_json_flag(parser)


def default_out() -> Path:
    """A new ``rfpmt-run-YYYYmmdd-HHMMSS`` folder name in the working directory."""
    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path.cwd() / f"rfpmt-run-{stamp}"


def chain_rows(summary: dict[str, Any]) -> list[list[str]]:
    """Table rows of the full-chain results."""
    t, p = summary["chain_triplet"], summary["chain_pair"]
    syst_t = ", ".join(f"{k} {v:.2f}" for k, v in t["systematics"].items())
    syst_p = ", ".join(f"{k} {v:.4f}" for k, v in p["systematics"].items())
    return [
        [
            f"triplet {'/'.join(t['species'])}",
            "L",
            (
                f"{t['length_mm']:.1f} +- {t['length_stat_mm']:.1f} (stat) "
                f"+- {t['length_syst_mm']:.1f} (syst) mm"
            ),
            f"{t['length_true_mm']:.1f} mm",
            f"{t['pull']:+.2f}",
        ],
        ["", "syst", syst_t, "", ""],
        [
            f"pair {'/'.join(p['species'])}",
            "p",
            (
                f"{p['p_MeV']:.4f} +- {p['p_stat_MeV']:.4f} (stat+L) "
                f"+- {p['p_syst_MeV']:.4f} (syst) MeV/c"
            ),
            f"{p['p_true_MeV']:.4f} MeV/c",
            f"{p['pull']:+.2f}",
        ],
        ["", "syst", syst_p, "", ""],
    ]


def write_summary(out: Path, summary: dict[str, Any]) -> Path:
    """Write ``summary.json`` atomically."""
    from rfpmt.commands._common import _jsonable
    from rfpmt.h5io import atomic_output

    path = out / "summary.json"
    with atomic_output(path) as temporary:
        temporary.write_text(json.dumps(_jsonable(summary), indent=2) + "\n")
    return path


def run(args: argparse.Namespace) -> int:
    """Run the chain, print the results (or JSON) and write summary.json."""
    from rfpmt.pipeline import run_pipeline
    from rfpmt.run_config import load

    config = load(args.config)
    out = args.out if args.out is not None else default_out()
    summary = run_pipeline(
        config, out, workers=args.workers, scheduler=args.scheduler, progress=not args.no_progress
    )
    path = write_summary(out, summary)
    if args.json:
        print_json({**summary, "summary_path": str(path)})
        return 0
    print_table(["stage", "quantity", "reconstructed", "true", "pull"], chain_rows(summary))
    print(f"files, figures and summary written to {out}")
    return 0

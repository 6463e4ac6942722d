"""``rfpmt run CONFIG.toml``: a simulated calibration run through the full detector chain.

The configuration (:mod:`rfpmt.chain.config`) selects species, momenta, statistics and detector;
every stage's HDF5 file, ``summary.json`` and the PNG figures go to ``--out`` (default a new
``rfpmt-run-YYYYmmdd-HHMMSS`` folder here). The folder is written under a temporary name and
appears only when the run has finished: a run that fails leaves no folder that looks done. An
existing folder is refused unless ``--force`` is given and it is a finished run (it has a
``summary.json``) or empty. The DSP of the waveform files runs serially, on a
local Dask cluster (``--workers N``) or on an existing one (``--scheduler ADDRESS``); the
pixel readout (``run.readout = "pixel"``) has no waveforms and runs serially.

Several configurations (``rfpmt run a.toml b.toml ...``) run one after the other, each into
``--out/<config stem>``; a configuration that fails (invalid, or its run raises) is reported
and the others still complete (exit status 1 then).
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import shlex
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rfpmt.commands._common import (
    add_force_flag,
    add_json_flag,
    check_inputs,
    jsonable,
    print_json,
    print_table,
    progress_hidden,
)
from rfpmt.core.validation import integer, path, text

if TYPE_CHECKING:
    from rfpmt.chain.config import RunConfig

COMMAND = ("run",)
HELP = "simulate a calibration run through the full chain (triplet -> L, pair -> p) from TOML"


def add_chain_arguments(parser: argparse.ArgumentParser) -> None:
    """Options shared by ``rfpmt run`` and ``rfpmt demo``: output, scale-out, progress."""
    parser.add_argument(
        "--out",
        type=path(),
        default=None,
        help="output folder (default: a new rfpmt-run-YYYYmmdd-HHMMSS here)",
    )
    add_force_flag(parser)
    parser.add_argument(
        "--workers",
        type=integer(1, 1024),
        default=None,
        help="run the DSP on a local Dask cluster of N",
    )
    parser.add_argument(
        "--scheduler",
        type=text(),
        default=None,
        help="address of an existing dask.distributed scheduler",
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``rfpmt run``."""
    parser.add_argument(
        "configs", type=path(), nargs="+", help="run configuration(s) (TOML)", metavar="CONFIG"
    )
    add_chain_arguments(parser)
    add_json_flag(parser)


def default_out() -> Path:
    """A new ``rfpmt-run-YYYYmmdd-HHMMSS`` folder name in the working directory.

    While that name is taken (a folder, or the temporary folder of a run still being
    written), ``-2``, ``-3``, ... is appended: a run started in the same second as the one
    before it never replaces it.
    """
    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    base = Path.cwd() / f"rfpmt-run-{stamp}"
    out, number = base, 1
    while out.exists() or any(out.parent.glob(f".{out.name}.*.part")):
        number += 1
        out = base.with_name(f"{base.name}-{number}")
    return out


def check_out(out: Path, inputs: list[Path], *, force: bool) -> None:
    """Refuse an output folder that exists (unless ``force`` and it is a finished run or
    empty) or that holds one of the inputs."""
    from rfpmt.core.validation import OutputExistsError  # lazy: start-up time
    from rfpmt.io import hdf5  # lazy: start-up time

    hdf5.check_output(out, inputs=inputs, force=force, folder=True, option="--out")
    if out.is_dir() and any(out.iterdir()) and not (out / "summary.json").is_file():
        msg = (
            f"--out {str(out)!r} is a folder that is not a finished rfpmt run (no "
            "summary.json): refused even with --force; choose another folder"
        )
        raise OutputExistsError(msg)


def check(args: argparse.Namespace) -> None:
    """Refuse output folders that exist and configurations of the same name (and read and
    validate a single configuration) before any run starts."""
    from rfpmt.chain.config import load  # lazy: start-up time
    from rfpmt.core.errors import ConfigError  # lazy: start-up time

    configs = [Path(name) for name in args.configs]
    if len(configs) == 1:  # several: one that fails is reported and the others still run
        check_inputs(configs, "run configuration")
        load(configs[0])
        if args.out is not None:
            check_out(Path(args.out), configs, force=args.force)
        return
    stems = [config.stem for config in configs]
    if len(set(stems)) != len(stems):
        msg = f"configurations {[str(p) for p in configs]} must have distinct file names"
        raise ConfigError(msg)
    if args.out is not None:
        for config in configs:
            check_out(Path(args.out) / config.stem, configs, force=args.force)


def _systematic_rows(result: dict[str, Any], unit: str, digits: int) -> list[list[str]]:
    """One row per systematic of a stage result, its kind named: closure (checked by a
    simulation's spread), cross-check (what a run without truth quotes) or external input."""
    closure = set(result.get("closure_systematics", []))
    checks = set(result.get("cross_check_systematics", []))
    rows = []
    for key, value in result["systematics"].items():
        kind = "closure" if key in closure else "cross-check" if key in checks else "external"
        name = key.removesuffix(f"_{unit}")
        rows.append(["", "syst", f"{name} ({kind}) {value:.{digits}f} {unit}", "", ""])
    return rows


def chain_rows(summary: dict[str, Any]) -> list[list[str]]:
    """Table rows of the full-chain results, each systematic on a row of its own."""
    t, p = summary["chain_triplet"], summary["chain_pair"]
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
        *_systematic_rows(t, "mm", 2),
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
        *_systematic_rows(p, "MeV", 4),
    ]


CLOSURE_HEADER = [
    "species",
    "records kept",
    "selection bias/ps",
    "anode bias/ps",
    "reconstructed bias/ps",
]
"""Columns of :func:`closure_rows`."""
MCP_HEADER = [
    "species",
    "gain factor",
    "local current/(nA/mm2)",
    "plate limit/(nA/mm2)",
    "saturating",
]
"""Columns of :func:`mcp_rows`."""


def closure_rows(summary: dict[str, Any]) -> list[list[str]]:
    """Table rows of the closure test: per species the bias of the records kept, of the anode
    stage and of the whole reconstruction against the true photoelectron times, then the
    shifts of L and p."""
    closure = summary["closure"]
    rows = [
        [
            key,
            f"{entry['records']} of {entry['particles']}",
            f"{entry['selection_bias_ps']:+.3f} +- {entry['selection_bias_error_ps']:.3f}",
            f"{entry['anode_bias_ps']:+.3f} +- {entry['anode_bias_error_ps']:.3f}",
            f"{entry['reconstructed_bias_ps']:+.3f} +- {entry['reconstructed_bias_error_ps']:.3f}",
        ]
        for key, entry in closure["species"].items()
    ]
    t, p = closure["triplet"], closure["pair"]
    rows.append(
        [
            "shift of L/mm",
            "",
            f"{t['selection_shift_mm']:+.2f} +- {t['selection_shift_error_mm']:.2f}",
            f"{t['anode_shift_mm']:+.2f} +- {t['anode_shift_error_mm']:.2f}",
            f"{t['reconstructed_shift_mm']:+.2f} +- {t['reconstructed_shift_error_mm']:.2f}",
        ]
    )
    rows.append(
        [
            "shift of p/(MeV/c)",
            "",
            f"{p['selection_shift_MeV']:+.4f} +- {p['selection_shift_error_MeV']:.4f}",
            f"{p['anode_shift_MeV']:+.4f} +- {p['anode_shift_error_MeV']:.4f}",
            f"{p['reconstructed_shift_MeV']:+.4f} +- {p['reconstructed_shift_error_MeV']:.4f}",
        ]
    )
    return rows


def mcp_rows(summary: dict[str, Any]) -> list[list[str]]:
    """Table rows of the MCP operating point per species (the summary's ``mcp`` section of
    the waveform readouts; none without it)."""

    def number(value: float | None) -> str:
        return "-" if value is None else f"{value:.3g}"

    return [
        [
            key,
            f"{entry['gain_factor']:.3f}",
            number(entry.get("peak_current_density_nA_per_mm2")),
            number(entry.get("plate_limit_nA_per_mm2")),
            "yes" if entry.get("saturating") else "no",
        ]
        for key, entry in summary.get("mcp", {}).items()
    ]


def print_chain(summary: dict[str, Any]) -> None:
    """The full-chain tables: results, MCP operating point (where the run has it) and the
    closure test."""
    print_table(["stage", "quantity", "reconstructed", "true", "pull"], chain_rows(summary))
    print(
        "pull: against stat and the closure systematics, what the spread of simulated runs "
        "checks (docs: physics/closure-and-systematics); syst: every source, the "
        "cross-checks and external inputs included"
    )
    mcp = mcp_rows(summary)
    if mcp:
        print("MCP operating point (gain left of nominal, peak local output current):")
        print_table(MCP_HEADER, mcp)
    print(
        "Closure: the reconstruction's own bias against the true photoelectron times "
        "(selection: the records kept against every particle with light; anode: their "
        "charge-weighted place; reconstructed: the whole chain)"
    )
    print_table(CLOSURE_HEADER, closure_rows(summary))


def write_summary(out: Path, summary: dict[str, Any]) -> Path:
    """Write ``summary.json`` atomically."""
    from rfpmt.io.hdf5 import atomic_output  # lazy: start-up time

    path = out / "summary.json"
    with atomic_output(path) as temporary:
        temporary.write_text(json.dumps(jsonable(summary), indent=2) + "\n")
    return path


def run(args: argparse.Namespace) -> int:
    """Run the chain for each configuration, print the results (or JSON), write summaries."""
    if len(args.configs) == 1:
        return _single(args, args.configs[0])
    return _many(args)


def run_chain(
    args: argparse.Namespace, config: RunConfig, out: Path, before: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The full chain into a temporary folder that becomes ``out`` with its ``summary.json``
    (``before`` first, then the chain's keys) only when everything is written."""
    from rfpmt.chain.pipeline import run_pipeline  # lazy: start-up time
    from rfpmt.io.hdf5 import atomic_folder  # lazy: start-up time

    with atomic_folder(out) as folder:
        chain = run_pipeline(
            config,
            folder,
            workers=args.workers,
            scheduler=args.scheduler,
            progress=not progress_hidden(args),
        )
        summary = {**(before or {}), **chain}
        write_summary(folder, summary)
    return {**summary, "summary_path": str(out / "summary.json")}


def monitor_command(out: Path) -> str:
    """The command that follows, live in the browser, a run writing ``out``
    (``rfpmt monitor OUT``; see :doc:`/monitor`)."""
    return f"rfpmt monitor {shlex.quote(str(out))}"


def _run_one(args: argparse.Namespace, config_path: Path, out: Path) -> dict[str, Any]:
    """Run one configuration into ``out``, first saying (not with ``--json``) how to follow
    it: the run writes a temporary folder that becomes ``out`` at its end."""
    from rfpmt.chain.config import load  # lazy: start-up time

    config = load(config_path)
    if not args.json:
        print(f"writing {out}; follow it live: {monitor_command(out)}", flush=True)
    return run_chain(args, config, out)


def _single(args: argparse.Namespace, config_path: Path) -> int:
    out = Path(args.out) if args.out is not None else default_out()
    summary = _run_one(args, config_path, out)
    if args.json:
        print_json(summary)
        return 0
    print_chain(summary)
    print(f"files, figures and summary written to {out}")
    return 0


def _many(args: argparse.Namespace) -> int:
    from rfpmt.core.errors import RfpmtError  # lazy: start-up time

    parent = Path(args.out) if args.out is not None else default_out()
    results: list[dict[str, Any]] = []
    for name in args.configs:
        path = Path(name)
        try:
            summary = _run_one(args, path, parent / path.stem)
        except RfpmtError as error:
            results.append({"config": str(path), "ok": False, "error": str(error)})
            continue
        results.append({"config": str(path), "ok": True, "summary": summary})
    failed = sum(not r["ok"] for r in results)
    if args.json:
        print_json({"runs": results, "failed": failed})
    else:
        for result in results:
            print(f"== {result['config']}")
            if result["ok"]:
                print_chain(result["summary"])
            else:
                print(f"FAILED: {result['error']}")
        print(f"{len(results) - failed} of {len(results)} runs written under {parent}")
    return 1 if failed else 0

"""``rfpmt demo``: the paper's SpekC calibration plan on built-in defaults.

Stage 0, the detector: e and pi at 133 MeV/c through 2 mm PbF2 and a 10 ps RFPMT, 20
photoelectrons per particle (the paper's Cherenkov study): Cherenkov angle, radiator delay and
the FWHM of the 20-photoelectron mean time. Stage 1, a triplet e+/p/d at 800 MeV/c, measures the flight path L; stage 2, a pair e/pi at
133 MeV/c, gives the absolute momentum with that L, its uncertainty propagated into p. The
table is printed and ``summary.json`` (the keys of
:meth:`rfpmt.studies.calibration.SpekcCalibration.to_dict`) is written to ``--out``.

Then the same plan through the full detector chain (:func:`rfpmt.chain.pipeline.run_pipeline`:
radiator, phototube, deflector, MCP, resistive anode, front end, digitizer, DSP, charge
division, phase, cycles, triplet and pair) at ``--particles`` per species; its results are the
``chain_*`` keys of ``summary.json``, its HDF5 files and PNG figures are written beside it.
The chain's tables show the MCP operating point per species (``mcp``: the gain left of
nominal, the local output current against the plate's limit) and the closure test
(``closure``, :mod:`rfpmt.chain.closure`: the reconstruction's own bias per species against
the true photoelectron times, and the shifts of L and p it causes).
``--readout`` selects the delay-line or pixel readout instead of the resistive anode (with
their own defaults, :mod:`rfpmt.chain.config`).
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Any

from rfpmt.commands._common import add_json_flag, print_json, print_table
from rfpmt.commands._mc import EVENTS, add_setting_arguments, check_setting
from rfpmt.commands.run import (
    add_chain_arguments,
    check_out,
    default_out,
    monitor_command,
    print_chain,
    run_chain,
)

COMMAND = ("demo",)
HELP = (
    "the main job: SpekC calibration (detector study, parametrised Monte Carlo and the full "
    "detector chain: triplet -> L, pair -> p) on built-in defaults, with a run folder"
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``rfpmt demo``."""
    from rfpmt.chain.config import READOUTS, RunConfig  # lazy: start-up time

    defaults = RunConfig()
    add_chain_arguments(parser)
    parser.add_argument(
        "--readout",
        choices=READOUTS,
        default=defaults.readout,
        help=f"full chain: anode readout (default: {defaults.readout})",
    )
    parser.add_argument(
        "--particles",
        type=EVENTS,
        default=defaults.particles,
        help=f"full chain: particles per species (default: {defaults.particles})",
    )
    parser.add_argument(
        "--flat-field",
        type=EVENTS,
        default=defaults.flat_field,
        help="full chain: records of the charge-division calibration run "
        f"(default: {defaults.flat_field})",
    )
    add_setting_arguments(parser)
    add_json_flag(parser)


def check(args: argparse.Namespace) -> None:
    """Refuse an output folder that exists and a study that exceeds the memory."""
    from rfpmt.studies.calibration import PAIR_SPECIES, TRIPLET_SPECIES  # lazy: start-up time

    for species in (TRIPLET_SPECIES, PAIR_SPECIES):  # the stages run one after the other
        check_setting(args, species)
    if args.out is not None:
        check_out(Path(args.out), [], force=args.force)


def run(args: argparse.Namespace) -> int:
    """Run both stages, print the table (or JSON) and write summary.json."""
    from hepunits import cm, ps  # lazy: start-up time

    from rfpmt.chain.config import from_mapping  # lazy: start-up time
    from rfpmt.studies.calibration import spekc_calibration  # lazy: start-up time

    detector = _detector_stage(args.seed)
    result = spekc_calibration(
        length=args.length,
        sigma_length=args.sigma_length,
        sigma_p=args.sigma_p,
        sigma_t=args.sigma_t,
        period=1.0 / args.rf,
        events=args.events,
        seed=args.seed,
        radiator_correction=args.radiator_correction,
    )
    out = Path(args.out) if args.out is not None else default_out()
    chain_config = from_mapping(
        {
            "run": {
                "seed": args.seed,
                "particles": args.particles,
                "flat_field": args.flat_field,
                "readout": args.readout,
            }
        }
    )
    chain_config = dataclasses.replace(
        chain_config,
        radiator_correction=args.radiator_correction,
        setup=dataclasses.replace(
            chain_config.setup,
            length=args.length,
            sigma_length=args.sigma_length,
            sigma_p=args.sigma_p,
            rf_frequency=args.rf,
        ),
    )
    summary = run_chain(args, chain_config, out, {"detector": detector, **result.to_dict()})
    if args.json:
        print_json(summary)
        return 0
    print(
        "Detector: 2 mm PbF2 (Sellmeier), sapphire window, bialkali QE, 10 ps RFPMT, "
        "20 photoelectrons, 133 MeV/c"
    )
    print_table(
        ["species", "theta_c/deg", "photons", "radiator delay/ps", "FWHM 20-PE mean/ps"],
        [
            [
                name,
                f"{entry['theta_c_deg']:.2f}",
                f"{entry['photon_yield'] * entry['escape_fraction']:.1f}",
                f"{entry['delay_ps']:.3f}",
                f"{entry['mean_fwhm_ps']:.2f}",
            ]
            for name, entry in detector.items()
        ],
    )
    print()
    t, pair = result.triplet, result.pair
    te, pe = t.estimate, pair.estimate
    print(
        f"SpekC calibration Monte Carlo: L = {args.length / cm:g} cm, "
        f"{args.events} events per species, sigma_t {args.sigma_t / ps:g} ps"
    )
    rows = [
        [
            f"1 triplet {'/'.join(te.species)} @ {t.p_true:g} MeV/c",
            "L",
            f"{te.length:.2f} +- {te.length_error:.2f} mm",
            f"{t.length_true:.2f} mm",
            f"{t.pulls['length']:+.2f}",
        ],
        [
            "",
            "p",
            f"{te.p:.3f} +- {te.p_error:.3f} MeV/c",
            f"{t.p_true:.3f} MeV/c",
            f"{t.pulls['p']:+.2f}",
        ],
        [
            f"2 pair {'/'.join(pe.species)} @ {pair.p_true:g} MeV/c",
            "Delta T",
            f"{pe.dt / ps:.2f} +- {pe.dt_error / ps:.2f} ps",
            f"{pair.dt_true / ps:.2f} ps",
            "",
        ],
        [
            "  with L from stage 1",
            "p",
            f"{pe.p:.5f} +- {pe.p_error:.5f} MeV/c",
            f"{pair.p_true:.5f} MeV/c",
            f"{pair.pull:+.2f}",
        ],
    ]
    print_table(["stage", "quantity", "reconstructed", "true", "pull"], rows)
    print(
        f"p uncertainty: {pe.p_error_stat:.5f} (timing) and {pe.p_error_length:.5f} (path) "
        f"MeV/c, dp/p = {pe.p_error / pe.p:.2e}"
    )
    print()
    reconstruction = {
        "resistive": "resistive anode, DSP, charge division",
        "delay-line": "delay line, DSP, time difference",
        "pixel": "Timepix3 quad, clusters, ellipse phase",
    }[args.readout]
    print(
        f"Full detector chain: {args.particles} particles per species, {reconstruction} "
        "(stat and listed systematics)"
    )
    print_chain(summary)
    print(f"summary, HDF5 files and figures written to {out}")
    print(f"follow a run in the browser: {monitor_command(out)} (page at http://127.0.0.1:8080/)")
    return 0


def _detector_stage(seed: int) -> dict[str, dict[str, Any]]:
    """The paper's Cherenkov detector study for e and pi at 133 MeV/c (stage 0), in the
    pair's dispersive PbF2 with the bialkali QE (peak 25 %) that the calibration corrects for."""
    from hepunits import MeV  # lazy: start-up time

    from rfpmt.readout.phototube import BIALKALI_QE, Phototube  # lazy: start-up time
    from rfpmt.studies.calibration import PAIR_RADIATOR  # lazy: start-up time
    from rfpmt.studies.cherenkov import study_species  # lazy: start-up time

    tube = Phototube(qe=BIALKALI_QE.with_peak(0.25))
    return {
        name: study_species(
            name, 133.0 * MeV, PAIR_RADIATOR, tube, n_pe=20, n_events=20_000, rng=seed
        ).to_dict()
        for name in ("e", "pi")
    }

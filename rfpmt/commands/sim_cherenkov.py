"""``rfpmt sim cherenkov``: time response of a Cherenkov radiator read out by the RFPMT.

Defaults reproduce the paper's detector study: 133 MeV/c pions and electrons normally incident
on 2 mm PbF2 (n = 1.82, sigma_n = 0.008), 10 ps photon-detector resolution, mean of 20
photoelectrons.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from rfpmt.commands._common import add_json_flag, print_json, print_table, quantity
from rfpmt.units import parse_quantity

if TYPE_CHECKING:
    from rfpmt.readout.cherenkov_study import SpeciesStudy
    from rfpmt.readout.radiator import Material, Radiator

COMMAND = ("sim", "cherenkov")
HELP = "Cherenkov radiator + RFPMT timing: theta_c, photon window, spreads, FWHM of the PE mean"


def _species(text: str) -> str | float:
    """A species name or a custom mass with its unit ("938.3 MeV")."""
    if text[:1].isdigit() or text[:1] == ".":
        try:
            return parse_quantity(text, "energy", name="--species")
        except ValueError as error:
            raise argparse.ArgumentTypeError(str(error)) from None
    return text


def _sellmeier(text: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Parse "B1:L1,B2:L2,..." with resonance wavelengths L in micrometres."""
    try:
        pairs = [item.split(":") for item in text.split(",")]
        b = tuple(float(pair[0]) for pair in pairs)
        lam = tuple(float(pair[1]) for pair in pairs)
    except (ValueError, IndexError):
        msg = f"--sellmeier={text!r} must read 'B1:L1,B2:L2,...' (L in um)"
        raise argparse.ArgumentTypeError(msg) from None
    return b, lam


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the options of ``rfpmt sim cherenkov``."""
    parser.add_argument(
        "--species",
        nargs="+",
        type=_species,
        default=["pi", "e"],
        metavar="NAME",
        help="species names (e, mu, pi, K, p, d) or masses such as '938.3 MeV' (default pi e)",
    )
    parser.add_argument(
        "--p", type=quantity("momentum"), default="133 MeV/c", help="momentum (133 MeV/c)"
    )
    parser.add_argument(
        "--material",
        default="PbF2",
        help="PbF2 (n 1.82, sigma_n 0.008), TiO2/rutile (2.6), fused_silica (Sellmeier)",
    )
    parser.add_argument(
        "--index", type=float, default=None, help="user material: constant refractive index"
    )
    parser.add_argument(
        "--sigma-n", type=float, default=0.0, help="user material: per-photon index spread"
    )
    parser.add_argument(
        "--sellmeier",
        type=_sellmeier,
        default=None,
        metavar="B:L,...",
        help="user material: Sellmeier terms, resonance wavelengths in um",
    )
    parser.add_argument(
        "--thickness", type=quantity("length"), default="2 mm", help="radiator (2 mm)"
    )
    parser.add_argument(
        "--incidence", type=float, default=0.0, help="track angle to the normal, degrees (0)"
    )
    parser.add_argument(
        "--window-index",
        type=float,
        default=None,
        help="smallest index between radiator and photocathode (default sapphire 1.77; "
        "ordinary glass 1.5 traps the beta~1 light of PbF2)",
    )
    parser.add_argument(
        "--velocity", choices=("group", "phase"), default="group", help="photon speed"
    )
    parser.add_argument(
        "--n-pe",
        type=int,
        default=20,
        help="photoelectrons averaged per event (20); 0 = Poisson from the yield",
    )
    parser.add_argument(
        "--sigma-t",
        type=quantity("time"),
        default="10 ps",
        help="photon-detector (tube) resolution, Gaussian sigma (10 ps)",
    )
    parser.add_argument("--qe", type=float, default=0.25, help="flat quantum efficiency (0.25)")
    parser.add_argument("--n-events", type=int, default=50_000, help="events (50000)")
    parser.add_argument("--seed", type=int, default=1, help="random seed (1)")
    parser.add_argument(
        "--out", type=Path, default=None, help="folder for PNG histograms (one per species)"
    )
    add_json_flag(parser)


def _material(args: argparse.Namespace) -> Material:
    from hepunits import micrometer

    from rfpmt.readout.radiator import Material, get_material

    if args.sellmeier is not None:
        b, lam = args.sellmeier
        return Material(
            "user (Sellmeier)",
            sellmeier_b=b,
            sellmeier_wavelengths=tuple(v * micrometer for v in lam),
        )
    if args.index is not None:
        return Material("user", index=args.index, sigma_n=args.sigma_n)
    return get_material(args.material)


def _plot(study: SpeciesStudy, path: Path) -> None:
    import matplotlib as mpl

    mpl.use("Agg")
    import matplotlib.pyplot as plt
    from hepunits import ps

    from rfpmt.figures import save_png

    label = study.species if isinstance(study.species, str) else f"m={study.species:g} MeV"
    figure, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    panels = (
        (study.photon_times, "(a) single Cherenkov photons"),
        (study.pe_times, "(b) single photoelectrons"),
        (study.mean_times, f"(c) mean of {study.mean_pe:.3g} photoelectrons"),
    )
    for axis, (values, title) in zip(axes, panels, strict=True):
        axis.hist(values / ps, bins=120, histtype="stepfilled", alpha=0.7)
        axis.set_xlabel("time after the particle enters the radiator (ps)")
        axis.set_title(title, fontsize=10)
    axes[0].set_ylabel("entries")
    figure.suptitle(
        f"{label}, p = {study.p:.4g} MeV/c: FWHM of the mean {study.mean_fwhm / ps:.2f} ps"
    )
    save_png(figure, path)


def run(args: argparse.Namespace) -> int:
    """Run the study for each species and print (or write) the results."""
    from hepunits import ps

    from rfpmt.readout.cherenkov_study import study_species
    from rfpmt.readout.errors import BelowThresholdError, TrappedLightError
    from rfpmt.readout.phototube import Phototube, QuantumEfficiency
    from rfpmt.readout.radiator import SAPPHIRE_INDEX, Radiator

    radiator = Radiator(
        material=_material(args),
        thickness=args.thickness,
        incidence=math.radians(args.incidence),
        window_index=SAPPHIRE_INDEX if args.window_index is None else args.window_index,
        velocity=args.velocity,
    )
    tube = Phototube(qe=QuantumEfficiency(values=(args.qe,)), tts=args.sigma_t)
    results: list[dict[str, Any]] = []
    for species in args.species:
        entry: dict[str, Any] = {"species": species, "p_MeV": args.p}
        try:
            study = study_species(
                species,
                args.p,
                radiator,
                tube,
                n_pe=args.n_pe if args.n_pe > 0 else None,
                n_events=args.n_events,
                rng=args.seed,
            )
        except (BelowThresholdError, TrappedLightError) as error:
            entry["light"] = False
            entry["reason"] = str(error)
            results.append(entry)
            continue
        entry.update(light=True, **study.to_dict())
        if args.out is not None:
            name = species if isinstance(species, str) else f"m{species:g}MeV"
            path = args.out / f"cherenkov_{name}.png"
            _plot(study, path)
            entry["png"] = str(path)
        results.append(entry)
    if args.json:
        print_json({"radiator": _describe(radiator), "species": results})
        return 0
    print(
        f"{radiator.material.name}, {radiator.thickness:g} mm, incidence {args.incidence:g} deg, "
        f"window index {radiator.window_index:g}, {args.velocity} velocity, "
        f"tube sigma {args.sigma_t / ps:g} ps"
    )
    rows = []
    for entry in results:
        if not entry["light"]:
            rows.append([entry["species"], "no light", *[""] * 8])
            continue
        rows.append(
            [
                entry["species"],
                f"{entry['theta_c_deg']:.2f}",
                f"{entry['threshold_p_MeV']:.4g}",
                f"{entry['window_ps'][0]:.2f}-{entry['window_ps'][1]:.2f}",
                f"{entry['photon_yield']:.1f}",
                f"{entry['escape_fraction']:.3f}",
                f"{entry['photon_rms_ps']:.2f}",
                f"{entry['pe_rms_ps']:.2f}",
                f"{entry['mean_fwhm_ps']:.2f}",
                f"{entry['delay_ps']:.3f}",
            ]
        )
    print_table(
        [
            "species",
            "theta_c/deg",
            "p_thr/MeV",
            "window/ps",
            "photons",
            "escape",
            "photon rms/ps",
            "PE rms/ps",
            "FWHM mean/ps",
            "delay/ps",
        ],
        rows,
    )
    for entry in results:
        if not entry["light"]:
            print(f"{entry['species']}: {entry['reason']}")
    return 0


def _describe(radiator: Radiator) -> dict[str, Any]:
    from hepunits import nanometer

    return {
        "material": radiator.material.name,
        "thickness_mm": radiator.thickness,
        "incidence_rad": radiator.incidence,
        "window_index": radiator.window_index,
        "velocity": radiator.velocity,
        "band_nm": [radiator.band[0] / nanometer, radiator.band[1] / nanometer],
    }

"""Figures of the detector studies: readout rate limits, Cherenkov timing, CFD word widths.

Like :mod:`rfpmt.chain.figures` (:func:`~rfpmt.io.figure_files.save_png` writes them), each builder
returns a :class:`matplotlib.figure.Figure` made without pyplot and leaves the backend alone.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from hepunits import hertz, mm, ps
from matplotlib.ticker import MaxNLocator

from rfpmt.io.figure_files import LEGEND, new_figure

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from rfpmt.firmware_models.cfd_word_width import WidthResult
    from rfpmt.studies.cherenkov import SpeciesStudy
    from rfpmt.studies.rates import RateStudy

_OUTSIDE = {"loc": "center left", "bbox_to_anchor": (1.02, 0.5)}
"""Legend to the right of its axes: the curves cross the whole panel, so it would cover them."""


def rates_figure(study: RateStudy) -> Figure:
    """Efficiency, corrupted fraction and resolution of a readout against the input rate (Hz).

    Simulated points (with binomial error bars where the study has them) and analytic curves
    as lines; the time (ps) and position (mm) resolutions share the bottom panel, one legend.
    """
    hz = study.rates / hertz
    figure = new_figure(9.0, 9.0)
    top, middle, bottom = figure.subplots(3, 1, sharex=True)
    top.errorbar(hz, study.efficiency, study.efficiency_error, fmt="o", label="simulated")
    top.plot(hz, study.output_fraction, "s", mfc="none", label="outputs / input (simulated)")
    for key, values in study.analytic.items():
        if key not in {"merged_outputs", "gain_fraction"}:
            top.plot(hz, values, "-", label=f"analytic: {key}")
    top.plot(hz, study.gain_fraction, "x", color="0.4", label="MCP gain / nominal (simulated)")
    top.plot(hz, study.analytic["gain_fraction"], ":", color="0.4", label="MCP gain (steady state)")
    top.set(ylabel="efficiency", ylim=(-0.02, 1.05))
    top.set_title(f"{study.readout} readout, {study.source} source")
    top.legend(**_OUTSIDE, **LEGEND)
    middle.errorbar(hz, study.corrupted_fraction, study.corrupted_error, fmt="o", label="corrupted")
    middle.plot(hz, study.merged_fraction, "s", mfc="none", label="merged")
    if "merged_outputs" in study.analytic:
        middle.plot(hz, study.analytic["merged_outputs"], "-", label="analytic: merged")
    middle.set(ylabel="fraction of outputs", ylim=(-0.02, 1.05))
    middle.legend(**_OUTSIDE, **LEGEND)
    bottom.plot(hz, study.time_resolution / ps, "o-", label="time (left axis)")
    twin = bottom.twinx()
    twin.plot(hz, study.position_resolution / mm, "s--", color="C1", label="position (right axis)")
    bottom.set(xscale="log", yscale="log", xlabel="input rate (Hz)", ylabel="time resolution (ps)")
    twin.set(yscale="log", ylabel="position resolution (mm)")
    handles, labels = bottom.get_legend_handles_labels()
    twin_handles, twin_labels = twin.get_legend_handles_labels()
    twin.legend(handles + twin_handles, labels + twin_labels, loc="upper left", **LEGEND)
    return figure


def cherenkov_figure(study: SpeciesStudy) -> Figure:
    """Single photons, single photoelectrons and the per-event mean time (ps) of one species."""
    label = study.species if isinstance(study.species, str) else f"m = {study.species:g} MeV"
    figure = new_figure(13.0, 4.0)
    panels = (
        (study.photon_times, "(a) single Cherenkov photons", "photons per bin"),
        (study.pe_times, "(b) single photoelectrons", "photoelectrons per bin"),
        (study.mean_times, f"(c) mean of {study.mean_pe:.3g} photoelectrons", "events per bin"),
    )
    for axes, (values, title, ylabel) in zip(figure.subplots(1, 3), panels, strict=True):
        axes.hist(values / ps, bins=120, histtype="stepfilled", alpha=0.7)
        axes.set(xlabel="time after the particle enters the radiator (ps)", ylabel=ylabel)
        axes.set_title(title, fontsize=10)
    figure.suptitle(
        f"{label}, p = {study.p:.4g} MeV/c: FWHM of the mean {study.mean_fwhm / ps:.2f} ps"
    )
    return figure


def cfd_width_figure(results: Sequence[WidthResult], max_extra: float | None = None) -> Figure:
    """Timing resolution of the fixed-point CFD and its difference from the float chain (ps).

    Parameters
    ----------
    results : sequence of WidthResult
        One entry per input word width (:func:`rfpmt.firmware_models.cfd_word_width.width_study`).
    max_extra : float, optional
        Allowed extra RMS, ns: drawn as a horizontal line when given.
    """
    bits = np.array([r.bits for r in results])
    figure = new_figure(10.0, 4.0)
    left, right = figure.subplots(1, 2)
    left.plot(bits, [r.resolution / ps for r in results], "o-", label="fixed point")
    left.plot(bits, [r.float_resolution / ps for r in results], "s--", label="float chain")
    left.set(xlabel="input word width (bits)", ylabel="timing resolution (ps)")
    left.legend(**LEGEND)
    right.semilogy(bits, [r.extra_resolution / ps for r in results], "o-", label="extra RMS")
    right.semilogy(bits, [max(abs(r.bias) / ps, 1e-3) for r in results], "s--", label="|bias|")
    if max_extra is not None:
        right.axhline(max_extra / ps, color="grey", linestyle=":", label="allowed extra")
    right.set(xlabel="input word width (bits)", ylabel="fixed minus float (ps)")
    right.legend(**LEGEND)
    for axes in (left, right):
        axes.xaxis.set_major_locator(MaxNLocator(integer=True))
    return figure

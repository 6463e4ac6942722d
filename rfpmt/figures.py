"""PNG figures of a simulated calibration run (matplotlib, Agg backend).

``hitmap.png``
    Reconstructed positions of every particle on the scanning circle, coloured by species.
``phases.png``
    Histograms of the reconstructed RF phase per species.
``tof.png``
    Measured flight times per species (cycle number plus unwrapped phase) against the truth.
``dt_p.png``
    Event-by-event Delta T of the pair and the momentum it gives with the triplet's path.
``residuals.png``
    Phase residuals against the simulated truth (ps) per species, and the pulls of the stages.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from hepunits import ps

from rfpmt.calib.cycles import unwrap
from rfpmt.calib.particles import mass as particle_mass
from rfpmt.calib.tof import solve_pair
from rfpmt.h5io import atomic_output

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from rfpmt.pipeline import SpeciesRun, StageResult
    from rfpmt.run_config import RunConfig


def save_png(figure: Figure, path: Path, dpi: int = 110) -> Path:
    """Lay out a figure, write it as PNG atomically (temporary name, then rename), close it."""
    import matplotlib.pyplot as plt  # noqa: PLC0415 - heavy or optional, imported when used

    try:
        figure.tight_layout()
        with atomic_output(path) as temporary:
            figure.savefig(temporary, format="png", dpi=dpi)
    finally:
        plt.close(figure)
    return path


def _save(figure: Figure, path: Path) -> Path:
    return save_png(figure, path, dpi=90)


def _times(run: SpeciesRun, result: StageResult, period: float) -> np.ndarray:
    mean = result.estimate.mean_times[run.species]
    return np.asarray((mean.cycle + unwrap(run.phase, mean.phase)) * period)


def write_figures(
    out: Path,
    runs: Mapping[str, SpeciesRun],
    triplet: StageResult,
    pair: StageResult,
    config: RunConfig,
) -> list[Path]:
    """Write the five figures of a run into ``out``; returns their paths."""
    import matplotlib as mpl  # noqa: PLC0415 - heavy or optional, imported when used

    mpl.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415 - heavy or optional, imported when used

    from rfpmt.pipeline import circular_residual  # noqa: PLC0415 - heavy or optional, imported when used

    period = 1.0 / config.setup.rf_frequency
    results = {"triplet": triplet, "pair": pair}
    paths = []

    figure, axes = plt.subplots(figsize=(5, 5))
    angle = np.linspace(0, 2 * math.pi, 361)
    axes.plot(10 * np.cos(angle), 10 * np.sin(angle), color="0.8", lw=1)
    for key, run in runs.items():
        theta = (
            2
            * math.pi
            * (run.phase + (config.triplet if run.stage == "triplet" else config.pair).sweep_phase)
        )
        axes.scatter(10 * np.cos(theta), 10 * np.sin(theta), s=2, label=key)
    axes.set(xlabel="x (mm)", ylabel="y (mm)", title="hits on the scanning circle", aspect="equal")
    axes.legend(fontsize=7, markerscale=4)
    paths.append(_save(figure, out / "hitmap.png"))

    figure, axes = plt.subplots(figsize=(6, 4))
    for key, run in runs.items():
        axes.hist(run.phase, bins=200, range=(0, 1), histtype="step", label=key)
    axes.set(xlabel="RF phase (turns)", ylabel="particles", title="phase per species")
    axes.legend(fontsize=7)
    paths.append(_save(figure, out / "phases.png"))

    figure, axes = plt.subplots(1, len(runs), figsize=(3 * len(runs), 3))
    for ax, (key, run) in zip(np.atleast_1d(axes), runs.items(), strict=True):
        times = _times(run, results[run.stage], period)
        ax.hist(times, bins=60, histtype="step", label="measured")
        ax.axvline(float(np.mean(run.phase_true * 0 + times.mean())), color="k", lw=0.5)
        ax.set(xlabel="t (ns)", title=key)
    paths.append(_save(figure, out / "tof.png"))

    light, heavy = (runs[f"pair/{s}"] for s in config.pair.species)
    t_light = _times(light, pair, period) - pair.estimate.time_offsets[light.species]
    t_heavy = _times(heavy, pair, period) - pair.estimate.time_offsets[heavy.species]
    n = min(t_light.size, t_heavy.size)
    dts = t_heavy[:n] - t_light[:n]
    dts = dts[dts > 0]
    figure, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    axes[0].hist(dts / ps, bins=80, histtype="step")
    axes[0].axvline(pair.estimate.dt / ps, color="r", label="mean")  # type: ignore[union-attr]
    axes[0].set(
        xlabel="Delta T (ps)", ylabel="pairs", title="Delta T " + "-".join(config.pair.species)
    )
    p = np.asarray(
        solve_pair(dts, triplet.value, particle_mass(light.species), particle_mass(heavy.species)).p
    )
    axes[1].hist(p, bins=80, histtype="step")
    axes[1].axvline(pair.truth, color="k", label="truth")
    axes[1].axvline(pair.value, color="r", label="estimate")
    axes[1].set(xlabel="p (MeV/c)", title="momentum per event pair")
    axes[1].legend(fontsize=7)
    paths.append(_save(figure, out / "dt_p.png"))

    figure, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    for key, run in runs.items():
        residual = circular_residual(run.phase, run.phase_true) * period / ps
        axes[0].hist(residual, bins=80, range=(-150, 150), histtype="step", label=key)
    axes[0].set(xlabel="phase residual (ps)", ylabel="particles", title="against truth")
    axes[0].legend(fontsize=7)
    names = ["L (triplet)", "p (pair)"]
    pulls = [triplet.pull, pair.pull]
    axes[1].bar(names, pulls)
    axes[1].axhline(0, color="k", lw=0.5)
    axes[1].set(ylabel="pull (stat + syst)", ylim=(-4, 4), title="estimate - truth")
    paths.append(_save(figure, out / "residuals.png"))
    return paths

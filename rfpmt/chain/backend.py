"""The protocol of the chain's anode back ends (waveform readouts, pixel readout).

A back end turns the photoelectrons of one species (:mod:`rfpmt.chain.photons`) into a file
of its readout (:meth:`AnodeBackend.simulate`), and the files of a whole run into
reconstructed phases (:meth:`AnodeBackend.reconstruct`), which :mod:`rfpmt.chain.estimate`
takes. :func:`rfpmt.chain.pipeline.run_pipeline` picks the back end of ``run.readout``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy.typing as npt

from rfpmt.chain.config import StageName
from rfpmt.chain.records import SpeciesRun
from rfpmt.core.typing import FloatArray

__all__ = ["AnodeBackend", "Reconstruction", "SimulatedSpecies"]


@dataclass(frozen=True)
class SimulatedSpecies:
    """The simulated readout file of one species (:meth:`AnodeBackend.simulate`).

    Attributes
    ----------
    stage : {"triplet", "pair"}
        The stage.
    species : str
        The species.
    path : pathlib.Path
        The file: waveforms, or the raw ``.tpx3`` stream of the pixel readout.
    particles : dict of ndarray, shape (n,)
        The particles with light: ``t_emit``, ``p``, ``length``, ``tof``, ``n_pe``,
        ``mean_pe_time`` (:class:`~rfpmt.chain.photons.PhotonStages`), and what the back end
        adds (the pixel readout's cloud ``t_cloud`` and ``charge``).
    numbers : dict
        Numbers of the simulation for the summary (the pixel chips' ``losses``).
    """

    stage: StageName
    species: str
    path: Path
    particles: dict[str, npt.NDArray[Any]]
    numbers: dict[str, Any] = field(default_factory=dict)

    @property
    def key(self) -> str:
        """``"<stage>/<species>"``, the key of the species in the summary."""
        return f"{self.stage}/{self.species}"


@dataclass(frozen=True)
class Reconstruction:
    """The reconstructed run (:meth:`AnodeBackend.reconstruct`).

    Attributes
    ----------
    runs : dict of str to SpeciesRun
        The species runs by ``"<stage>/<species>"``, in run order.
    alternative : dict of str to dict of str to ndarray
        By stage and species, the phases of the alternative reconstruction (the
        ``rf_removal`` or ``centroid`` systematic).
    summary : dict
        Sections the back end adds to ``summary.json`` (``flat_field``, ``pixel``).
    """

    runs: dict[str, SpeciesRun]
    alternative: dict[StageName, dict[str, FloatArray]]
    summary: dict[str, Any]


class AnodeBackend(Protocol):
    """An anode readout of the chain."""

    @property
    def flat_field(self) -> bool:
        """Whether :meth:`reconstruct` needs a uniform-illumination run (the ``flat`` file)."""

    def simulate(
        self, out: Path, stage: StageName, species: str, seed: int, *, bunched: bool = True
    ) -> SimulatedSpecies:
        """Simulate one species (particles to readout file) into the folder ``out``.

        Parameters
        ----------
        out : pathlib.Path
            The run folder.
        stage : {"triplet", "pair"}
            The stage.
        species : str
            The species.
        seed : int
            Seed of the species' random stream.
        bunched : bool
            The calibration run (True) or the uniform illumination (False).

        Returns
        -------
        SimulatedSpecies
        """

    def reconstruct(
        self,
        out: Path,
        flat: SimulatedSpecies | None,
        simulated: Sequence[SimulatedSpecies],
        *,
        progress: bool = True,
    ) -> Reconstruction:
        """Reconstruct the phases of every species from their files, writing into ``out``.

        Parameters
        ----------
        out : pathlib.Path
            The run folder.
        flat : SimulatedSpecies or None
            The uniform-illumination run (given exactly when :attr:`flat_field`).
        simulated : sequence of SimulatedSpecies
            The calibration runs, in run order.
        progress : bool
            Show progress bars.

        Returns
        -------
        Reconstruction

        Raises
        ------
        rfpmt.core.errors.DataFileError
            If a file of the run cannot be reconstructed.
        """

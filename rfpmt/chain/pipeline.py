r"""The toolkit's main job end to end: a simulated SpekC calibration through the whole detector.

Stages (one function each, every stage's output written to the run folder as HDF5 with
provenance):

1. :func:`simulate_particles`: particles of one species leave the target on MAMI bunches
   (13.07 ns = 8 RF periods, so the RF phase of a particle is that of its flight time) with a
   Gaussian momentum and path spread; flight times from :func:`rfpmt.calib.tof.flight_time`.
2. :func:`photoelectrons`: Cherenkov photons in the stage's radiator (Poisson number with the
   Frank-Tamm mean, :func:`~rfpmt.readout.radiator.simulate_photons`), photocathode QE and
   transit-time spread (:func:`~rfpmt.readout.phototube.detect`). Each photoelectron is a hit.
3. :func:`deflect_photoelectrons`: the 612.25 MHz circular sweep puts each photoelectron on
   the circle (:func:`~rfpmt.readout.deflector.deflect`, with the spot size).
4. :func:`simulate_waveforms`: MCP (gain, sag, transit), resistive ring (distributed RC),
   front end (shaper, noise, RF pickup) and digitizer, streamed to a waveform file. The
   photoelectrons of one particle arrive within a few ps at nearly one spot, so they add to one
   anode pulse whose charge-division position is the charge-weighted mean of their positions.
5. DSP (:func:`rfpmt.dsp.process_file` with :data:`DSP_CHAIN`, spread over files by
   :mod:`rfpmt.chain.scaleout`).
6. :func:`record_phases`: charge division (:func:`~rfpmt.readout.resistive_anode.reconstruct`,
   linear or with a :class:`~rfpmt.readout.resistive_anode.FractionCalibration` from a uniform
   illumination run, :func:`flat_field_calibration`) and the phase on the circle; or, with the
   delay-line readout, :func:`delay_line_phases`: the time difference of the two ends
   (:func:`~rfpmt.readout.delay_line.reconstruct_angle`) with the time-sum check.
7. :func:`estimate_triplet_stage`, :func:`estimate_pair_stage`: cycles and the triplet (path
   ``L``) then the pair (momentum with that ``L``), with statistical and systematic errors.

With ``run.readout = "pixel"`` stages 4-6 are a Timepix3 quad instead of an anode and its
waveforms: one charge cloud per particle, raw ``.tpx3`` stream, clusters, and the phase of the
cluster centroid on the ellipse fitted to a uniform-illumination run
(:mod:`rfpmt.chain.pixel`, with its ``ellipse_fit`` and ``centroid`` systematics).

Systematic uncertainties and how each is estimated:

``radiator_model``
    The radiator delays subtracted come from a model; their uncertainty is taken as the
    configured fraction (default 10 %) of each species' delay; the estimate is repeated with
    the delays scaled by ``1 + fraction`` and the shift is the systematic.
``phase_drift``
    A constant phase reference (sweep phase) cancels in every time difference; what does not
    cancel is a drift of the reference between the runs of the species. Each species' time in
    turn is shifted by the configured drift (default 0.5 ps); the shifts add in quadrature.
``charge_division`` (resistive ring)
    With the default linear charge division (``run.charge_division = "linear"``), what the
    linear split misses is the ballistic deficit of the DSP's finite integration window: the
    far contact's slow diffusion tail is cut, more so for small pulses whose disarm crossing
    comes early. :func:`rfpmt.readout.charge_window.window_fraction_bias` models it per record from
    the record's charge, the measured noise and the DSP's thresholds and window; the mean
    bias of each species is applied as a time offset to all species at once and the shift
    of the result is the systematic (the model is not used as a correction). With
    ``"flat-field"``, the calibration is measured with finite statistics: the phases are
    reconstructed with calibrations built from each half of the run and half the
    difference of the two results is the systematic.
``line_velocity`` (delay line)
    The position scales with the signal speed ``v``; a relative error
    ``systematics.line_velocity`` moves a species at line position ``u`` by that fraction of
    ``u - 1/2`` turns. All species are shifted at once and the shift of the result is the
    systematic.
``rf_removal``
    The RF pickup is removed with the notch (:data:`DSP_CHAIN`). A one-pass least-squares fit
    masking only excursions above 5 noise RMS let a small pulse (one or two photoelectrons,
    the deuterons' far contact) enter the fit and lose part of its charge with the pickup
    (-4.7 ps, 8 sigma, on the demo's deuterons); the DSP's fit now re-masks on tile sums of its
    residual (-1.6 +- 0.5 ps there), the notch gives -0.2 +- 0.5 ps. The notch
    in turn rings beyond the integration window and moves large pulses by a few 0.1 ps.
    The DSP is repeated with the fit masking from 3 noise RMS (:data:`DSP_ALTERNATIVE`, whose
    deuteron bias is about -0.8 ps) and the shift of the result is the systematic.

Units are hepunits: MeV, mm, ns.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from hepunits import GHz, MeV, mm, ns, ps

from rfpmt.calib.circle import SweepEllipse
from rfpmt.calib.cycles import circular_mean
from rfpmt.calib.estimators import PairEstimate, TripletEstimate, estimate_pair, estimate_triplet
from rfpmt.calib.particles import mass as particle_mass
from rfpmt.calib.tof import flight_time
from rfpmt.chain.config import RunConfig, Stage, check_record
from rfpmt.io.hdf5 import create_output, create_table, open_input, read_table, write_provenance
from rfpmt.io.waveform_files import DigitizerCalibration, write_waveform_run
from rfpmt.readout.charge_window import sampled_noise, window_fraction_bias
from rfpmt.readout.deflector import Deflector, deflect
from rfpmt.readout.delay_line import DelayLineRing, reconstruct_angle, time_sum, time_sum_ok
from rfpmt.readout.frontend import MILLIVOLT, Digitizer, Shaper
from rfpmt.readout.mcp import MCPChevron
from rfpmt.readout.phototube import Phototube, QuantumEfficiency, detect
from rfpmt.readout.radiator import Radiator, photon_yield, radiator_delay, simulate_photons
from rfpmt.readout.resistive_anode import FractionCalibration, ResistiveRing, reconstruct
from rfpmt.readout.waveform_sim import (
    TRUTH_UNITS,
    WaveformSimConfig,
    WaveformSimulator,
    _Hits,
)
from rfpmt.studies.calibration import PAIR_RADIATOR, TRIPLET_RADIATOR

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
TWO_PI = 2.0 * math.pi
RECORD_GAP = 200.0 * ns
"""Smallest time between two particles beyond the record length (no overlapping records)."""
EXHAUSTED = 1e9 * ns
"""Clock advance after the last given photoelectron (1 s, far beyond any record)."""
DSP_CHAIN: dict[str, Any] = {"rf": {"method": "notch"}}
"""The DSP chain of the run, over :file:`rfpmt/dsp/default_chain.toml`: the RF pickup is
removed with the notch, which leaves small pulses whole (see the module notes)."""
DSP_ALTERNATIVE: dict[str, Any] = {"rf": {"method": "fit", "threshold": 3.0}}
"""The alternative RF removal for the ``rf_removal`` systematic: the fit, masking pulses from
3 noise RMS."""
TIME_SUM_TOLERANCE = 1.0 * ns
"""Accepted deviation of a delay-line record's time sum from the run's median (pulses of
two different hits or a missed pulse are tens of ns off)."""

log = logging.getLogger(__name__)


def file_tag(species: str) -> str:
    """File-name form of a species name (``"e+"`` -> ``"eplus"``)."""
    return species.replace("+", "plus").replace("-", "minus")


def stage_radiator(stage: str) -> Radiator:
    """The radiator of a stage: rutile for the triplet, PbF2 for the pair (paper)."""
    return TRIPLET_RADIATOR if stage == "triplet" else PAIR_RADIATOR


# ----------------------------------------------------------------------------- simulation


def simulate_particles(
    species: str,
    stage: Stage,
    config: RunConfig,
    rng: np.random.Generator,
    *,
    bunched: bool = True,
) -> dict[str, npt.NDArray[Any]]:
    """Particles of one species: emission time, momentum, path and flight time.

    Parameters
    ----------
    species : str
        Species name.
    stage : Stage
        The stage (momentum).
    config : RunConfig
        Run configuration (number of particles, spreads, spacing).
    rng : numpy.random.Generator
        Random source.
    bunched : bool
        Emit on the bunch lattice (calibration run) or at uniformly random times (the
        uniform-illumination run for the charge-division calibration).

    Returns
    -------
    dict of ndarray
        ``t_emit`` (ns), ``p`` (MeV), ``length`` (mm), ``tof`` (ns), one row per particle.
    """
    setup = config.setup
    n = config.particles if bunched else config.flat_field
    bunch = setup.bunch_spacing
    minimum = math.ceil((config.detector.record_length + RECORD_GAP) / bunch)
    gaps = minimum + rng.geometric(min(1.0, bunch / setup.particle_spacing), size=n)
    t_emit = np.cumsum(gaps).astype(np.float64) * bunch
    if not bunched:
        t_emit = t_emit + rng.uniform(0.0, bunch, size=n)
    p = stage.momentum + setup.sigma_p * rng.standard_normal(n)
    length = setup.length + setup.sigma_length * rng.standard_normal(n)
    tof = np.asarray(flight_time(particle_mass(species), p, length), dtype=np.float64)
    return {"t_emit": t_emit, "p": p, "length": length, "tof": tof}


def photoelectrons(
    species: str,
    momentum: float,
    particles: Mapping[str, FloatArray],
    radiator: Radiator,
    tube: Phototube,
    rng: np.random.Generator,
) -> dict[str, npt.NDArray[Any]]:
    """Photoelectrons of every particle: Cherenkov photons, QE and transit-time spread.

    Returns
    -------
    dict of ndarray
        ``particle`` (int64 index) and ``time`` (absolute ns at the deflector), sorted by time;
        and ``n_pe`` (int64, per particle).
    """
    n = particles["t_emit"].size
    counts = rng.poisson(photon_yield(species, momentum, radiator), size=n)
    photons = simulate_photons(species, momentum, int(counts.sum()), radiator, rng)
    owner = np.repeat(np.arange(n, dtype=np.int64), counts)
    # trapped/backward photons are not returned: the escaped ones keep their emission order
    if photons.n_escaped != owner.size:
        keep = np.sort(rng.choice(owner.size, size=photons.n_escaped, replace=False))
        owner = owner[keep]
    pes = detect(photons.times, photons.wavelengths, tube, rng)
    particle = owner[pes.photon_index]
    time = particles["t_emit"][particle] + particles["tof"][particle] + pes.times
    order = np.argsort(time, kind="stable")
    return {
        "particle": particle[order],
        "time": time[order],
        "n_pe": np.bincount(particle, minlength=n).astype(np.int64),
    }


def deflect_photoelectrons(
    times: FloatArray, deflector: Deflector, rng: np.random.Generator
) -> dict[str, FloatArray]:
    """Positions of the photoelectrons on the detector (mm) and their ring angle (rad)."""
    hits = deflect(times, deflector, rng)
    return {"x": hits.x, "y": hits.y, "theta": np.mod(np.arctan2(hits.y, hits.x), TWO_PI)}


def anode_for(config: RunConfig) -> ResistiveRing | DelayLineRing:
    """The anode of the run's readout (default geometry: 10 mm radius, cut at angle 0)."""
    return DelayLineRing() if config.readout == "delay-line" else ResistiveRing()


def waveform_config(config: RunConfig, sweep_phase: float) -> WaveformSimConfig:
    """Anode, MCP, front end and digitizer of the run (resistive ring or delay line, 5 GS/s,
    12 bit)."""
    digitizer = Digitizer()
    return WaveformSimConfig(
        anode=anode_for(config),
        mcp=MCPChevron(mean_gain=config.detector.mcp_gain),
        digitizer=digitizer,
        rate=1.0 / config.setup.particle_spacing,
        rf_frequency=config.setup.rf_frequency,
        sweep_phase=TWO_PI * sweep_phase,
        n_samples=round(config.detector.record_length * digitizer.sampling_rate),
        pretrigger=config.detector.pretrigger,
    )


def deflector_for(config: RunConfig, sweep_phase: float) -> Deflector:
    """The deflector: a circle of the ring's radius, phase ``sweep_phase`` (turns) at t = 0."""
    ring = anode_for(config)
    return Deflector(
        frequency=config.setup.rf_frequency,
        ellipse=SweepEllipse(0.0, 0.0, ring.radius, ring.radius, 0.0),
        phase0=TWO_PI * sweep_phase,
        spot_sigma=config.detector.spot_sigma,
    )


class _GivenHits(WaveformSimulator):
    """The waveform simulator fed with given photoelectrons instead of its Poisson train."""

    def __init__(
        self, config: WaveformSimConfig, seed: int, time: FloatArray, theta: FloatArray
    ) -> None:
        self._time, self._theta, self._next = time, theta, 0
        super().__init__(config, seed)

    def _generate(self, n: int) -> _Hits:
        start = self._next
        stop = min(start + n, self._time.size)
        self._next = stop
        time, theta = self._time[start:stop], self._theta[start:stop]
        if stop > start:
            # the train ends with the last given hit: past it, the clock jumps far ahead so
            # that every buffered hit is final
            last = float(self._time[-1]) + EXHAUSTED
            self.clock = float(time[-1]) if stop < self._time.size else last
        return self.hits_at(time, theta)


def simulate_waveforms(
    path: Path,
    sim: WaveformSimConfig,
    time: FloatArray,
    theta: FloatArray,
    n_records: int,
    seed: int,
    *,
    provenance: Mapping[str, Any] | None = None,
    block_events: int = 500,
) -> int:
    """Simulate the records of given photoelectrons (sorted by time) into a waveform file.

    Returns
    -------
    int
        Records written (one per particle that gave light).
    """
    simulator = _GivenHits(sim, seed, time, theta)
    digitizer = sim.digitizer
    calibration = DigitizerCalibration(
        adc_bits=digitizer.bits,
        adc_offset=float(digitizer.baseline_code),
        adc_lsb_mV=digitizer.lsb / MILLIVOLT,
        polarity=digitizer.polarity,
        sampling_rate_GHz=digitizer.sampling_rate / GHz,
    )
    with write_waveform_run(
        path,
        anode=sim.anode.kind,
        n_channels=sim.anode.n_channels,
        n_samples=sim.n_samples,
        calibration=calibration,
        config={"waveforms": sim.as_dict(), "run": dict(provenance or {})},
        seed=seed,
        attributes=sim.file_attributes(),
    ) as writer:
        done = 0
        while done < n_records:
            block = simulator.next_block(min(block_events, n_records - done))
            writer.append_waveforms(block.waveforms)
            writer.append_truth(block.truth, {k: TRUTH_UNITS[k] for k in block.truth})
            done += block.waveforms["event"].size // sim.anode.n_channels
    return done


# ----------------------------------------------------------------------------- reconstruction


def pulse_charges(hits_path: Path, n_records: int) -> tuple[FloatArray, FloatArray]:
    """The largest pulse charge per record on channels 0 and 1 (0 where none was found)."""
    with open_input(hits_path) as file:
        hits = read_table(file, "hits")
    charges = np.zeros((2, n_records))
    event = hits["event"].astype(np.int64)
    channel = hits["channel"].astype(np.int64)
    inside = (event >= 0) & (event < n_records) & (channel >= 0) & (channel < 2)
    np.maximum.at(charges, (channel[inside], event[inside]), hits["charge"][inside])
    return charges[0], charges[1]


def record_triggers(waveforms_path: Path, n_records: int) -> FloatArray:
    """Trigger (MCP) time of every record of a waveform file, ns."""
    with open_input(waveforms_path) as file:
        event = file["waveforms/event"][...].astype(np.int64)
        trigger = file["waveforms/trigger_time"][...]
    times = np.zeros(n_records)
    inside = (event >= 0) & (event < n_records)
    times[event[inside]] = trigger[inside] * ns
    return times


def pulse_times(hits_path: Path, n_records: int) -> tuple[FloatArray, FloatArray]:
    """Time (ns, the clock of the run) of the largest pulse per record on channels 0 and 1
    (NaN where none was found)."""
    with open_input(hits_path) as file:
        hits = read_table(file, "hits")
    times = np.full((2, n_records), np.nan)
    event = hits["event"].astype(np.int64)
    channel = hits["channel"].astype(np.int64)
    inside = (event >= 0) & (event < n_records) & (channel >= 0) & (channel < 2)
    # ascending charge: the largest pulse's time is written last and stays
    order = np.argsort(hits["charge"][inside], kind="stable")
    times[channel[inside][order], event[inside][order]] = hits["time"][inside][order] * ns
    return times[0], times[1]


def channel_noise(hits_path: Path) -> tuple[float, float]:
    """Noise RMS of the hit-finding waveform (ADC) on channels 0 and 1 (medians of the run)."""
    with open_input(hits_path) as file:
        status = read_table(file, "waveform_status")
    channel = status["channel"].astype(np.int64)
    rms = status["rms_shaped"]
    return sampled_noise(rms[channel == 0]), sampled_noise(rms[channel == 1])


def window_bias(q0: FloatArray, q1: FloatArray, noise: tuple[float, float]) -> float:
    """Mean fraction bias of the DSP's integration window for records ``q0``, ``q1``.

    The model (:func:`rfpmt.readout.charge_window.window_fraction_bias`) is evaluated at the mean
    fraction of the records, with the thresholds and window of :data:`DSP_CHAIN`.
    """
    from rfpmt.dsp.chain import load_chain  # noqa: PLC0415 - heavy or optional, imported when used

    total = q0 + q1
    lit = total > 0
    if not np.any(lit):
        return 0.0
    chain = load_chain(DSP_CHAIN)
    u = float(np.clip(np.mean(q1[lit] / total[lit]), 0.0, 1.0))
    bias = window_fraction_bias(
        u,
        total[lit],
        noise,
        ResistiveRing(),
        Shaper(),
        arm=chain.arm,
        disarm=chain.disarm,
        pre=chain.pre,
        post=chain.post,
    )
    return float(np.mean(bias))


def delay_line_phases(
    t0: FloatArray, t1: FloatArray, t_ref: FloatArray, sweep_phase: float
) -> dict[str, npt.NDArray[Any]]:
    """Angle from the end times of the delay line and the phase of every record.

    Parameters
    ----------
    t0, t1 : ndarray
        Pulse times (ns) at the two ends; NaN where a pulse is missing.
    t_ref : ndarray
        Time of the trigger (the MCP signal) of each record, ns: the reference of the sum.
    sweep_phase : float
        Deflector phase at t = 0 (turns).

    Returns
    -------
    dict of ndarray
        ``time_sum`` (ns, NaN where a pulse is missing), ``theta`` (rad), ``phase`` (turns)
        and ``valid`` (both pulses and a time sum within :data:`TIME_SUM_TOLERANCE` of the
        run's median, which calibrates the common electronics delay).
    """
    line = DelayLineRing()
    both = np.isfinite(t0) & np.isfinite(t1)
    sums = time_sum(t0, t1, t_ref)
    offset = float(np.median(sums[both])) - line.line_delay if np.any(both) else 0.0
    valid = both & time_sum_ok(t0, t1, t_ref, line, TIME_SUM_TOLERANCE, offset)
    theta = np.where(
        both, reconstruct_angle(np.where(both, t0, 0.0), np.where(both, t1, 0.0), line), 0.0
    )
    phase = np.mod(theta / TWO_PI - sweep_phase, 1.0)
    return {"time_sum": sums, "theta": theta, "phase": phase, "valid": valid}


def flat_field_calibration(fractions: FloatArray) -> FractionCalibration:
    """Charge-division calibration from fractions under uniform illumination."""
    knots = max(3, min(201, fractions.size // 10))
    return FractionCalibration.from_uniform(fractions, n_knots=knots)


def record_phases(
    q0: FloatArray, q1: FloatArray, calibration: FractionCalibration | None, sweep_phase: float
) -> dict[str, npt.NDArray[Any]]:
    """Charge division and the phase on the circle of every record.

    Returns
    -------
    dict of ndarray
        ``fraction``, ``theta`` (rad), ``phase`` (turns in [0, 1)) and ``valid`` (both
        channels have a pulse).
    """
    position = reconstruct(q0, q1, ResistiveRing(), calibration)
    valid = position.valid & (q0 > 0) & (q1 > 0)
    fraction = np.divide(q1, q0 + q1, out=np.zeros_like(q0), where=position.valid)
    phase = np.mod(position.theta / TWO_PI - sweep_phase, 1.0)
    return {"fraction": fraction, "theta": position.theta, "phase": phase, "valid": valid}


# ----------------------------------------------------------------------------- estimation


@dataclass(frozen=True)
class StageResult:
    """Estimate of one stage with its uncertainties and the truth.

    Attributes
    ----------
    stage : str
        ``"triplet"`` or ``"pair"``.
    quantity : str
        ``"length"`` (mm) for the triplet, ``"p"`` (MeV) for the pair.
    value, stat, truth : float
        Estimate, statistical uncertainty and simulated truth.
    systematics : dict of str to float
        Systematic uncertainties by source.
    estimate : PairEstimate or TripletEstimate
        The full estimate.
    """

    stage: str
    quantity: str
    value: float
    stat: float
    truth: float
    systematics: dict[str, float]
    estimate: PairEstimate | TripletEstimate

    @property
    def syst(self) -> float:
        """Systematic uncertainties in quadrature."""
        return math.sqrt(sum(v * v for v in self.systematics.values()))

    @property
    def error(self) -> float:
        """Total uncertainty."""
        return math.hypot(self.stat, self.syst)

    @property
    def pull(self) -> float:
        """``(value - truth) / error``."""
        return (self.value - self.truth) / self.error

    def to_dict(self) -> dict[str, Any]:
        """Plain dictionary with units in the keys."""
        unit = "mm" if self.quantity == "length" else "MeV"
        e = self.estimate
        out: dict[str, Any] = {
            "species": list(e.species),
            f"{self.quantity}_{unit}": self.value,
            f"{self.quantity}_true_{unit}": self.truth,
            f"{self.quantity}_stat_{unit}": self.stat,
            f"{self.quantity}_syst_{unit}": self.syst,
            f"{self.quantity}_error_{unit}": self.error,
            "systematics": {f"{k}_{unit}": v for k, v in self.systematics.items()},
            "pull": self.pull,
            "events": e.events,
            "time_offsets_ps": {k: v / ps for k, v in e.time_offsets.items()},
        }
        if isinstance(e, TripletEstimate):
            out.update(p_MeV=e.p, p_error_MeV=e.p_error, t_ref_ns=e.t_ref, condition=e.condition)
            out.update(dt1_ps=e.dt1 / ps, dt2_ps=e.dt2 / ps)
        else:
            out.update(dt_ps=e.dt / ps, dt_error_ps=e.dt_error / ps)
            out.update(length_assumed_mm=e.length, length_error_mm=e.length_error)
            out.update(p_error_length_MeV=e.p_error_length)
        return out


POSITION_SYSTEMATIC = {"delay-line": "line_velocity", "pixel": "ellipse_fit"}
"""Name of the position systematic by readout (``charge_division`` for the resistive ring)."""

Estimator = Callable[[Mapping[str, FloatArray], Mapping[str, float] | None], float]


Halves = tuple[Mapping[str, FloatArray], Mapping[str, FloatArray]]


def _systematics(
    estimator: Estimator,
    phases: Mapping[str, FloatArray],
    halves: Halves | None,
    delays: Mapping[str, float],
    config: RunConfig,
    position_offsets: Mapping[str, float] | None,
    alternative: Mapping[str, FloatArray] | None,
) -> dict[str, float]:
    central = estimator(phases, None)
    model = config.systematics.radiator_model
    radiator = abs(estimator(phases, {k: model * v for k, v in delays.items()}) - central)
    drift = math.sqrt(
        sum(
            (estimator(phases, {name: config.systematics.phase_drift}) - central) ** 2
            for name in phases
        )
    )
    if halves is not None:
        position = abs(estimator(halves[0], None) - estimator(halves[1], None)) / 2.0
    elif position_offsets is not None:
        position = abs(estimator(phases, position_offsets) - central)
    else:
        position = 0.0
    name = POSITION_SYSTEMATIC.get(config.readout, "charge_division")
    out = {"radiator_model": radiator, "phase_drift": drift, name: position}
    if alternative is not None:
        method = "centroid" if config.readout == "pixel" else "rf_removal"
        out[method] = abs(estimator(alternative, None) - central)
    return out


def _delays(stage: Stage, radiator: Radiator) -> dict[str, float]:
    return {s: float(radiator_delay(s, stage.momentum, radiator)) for s in stage.species}


def estimate_triplet_stage(
    phases: Mapping[str, FloatArray],
    halves: Halves | None,
    config: RunConfig,
    *,
    position_offsets: Mapping[str, float] | None = None,
    alternative: Mapping[str, FloatArray] | None = None,
) -> StageResult:
    """The path ``L`` from the triplet phases, with statistical and systematic errors.

    ``halves`` are the same phases reconstructed with the calibrations of the two halves of
    the flat-field run (``"flat-field"`` charge division); otherwise ``position_offsets``
    are the modelled time biases (ns) of the positions per species (ballistic deficit or
    line speed); either gives the position systematic (see the module notes).
    ``alternative`` are the phases from the DSP with :data:`DSP_ALTERNATIVE` (the
    ``rf_removal`` systematic; none without them).
    """
    stage = config.triplet
    radiator = stage_radiator("triplet")
    species = (stage.species[0], stage.species[1], stage.species[2])

    def solve(values: Mapping[str, FloatArray], offsets: Mapping[str, float] | None) -> Any:
        return estimate_triplet(
            values,
            species,
            period=1.0 / config.setup.rf_frequency,
            p_nominal=stage.momentum,
            length_nominal=config.setup.length,
            time_offsets=offsets,
            radiator=radiator if config.radiator_correction else None,
        )

    estimate = solve(phases, None)
    systematics = _systematics(
        lambda v, o: float(solve(v, o).length),
        phases,
        halves,
        _delays(stage, radiator),
        config,
        position_offsets,
        alternative,
    )
    return StageResult(
        "triplet",
        "length",
        estimate.length,
        estimate.length_error,
        config.setup.length,
        systematics,
        estimate,
    )


def estimate_pair_stage(
    phases: Mapping[str, FloatArray],
    halves: Halves | None,
    config: RunConfig,
    length: float,
    length_error: float,
    *,
    position_offsets: Mapping[str, float] | None = None,
    alternative: Mapping[str, FloatArray] | None = None,
) -> StageResult:
    """The momentum from the pair phases with the path ``length`` (mm) and its error.

    The statistical uncertainty includes the path's (``p_error`` of the estimate: timing and
    path in quadrature); the systematics are those of the pair's own measurement
    (``halves``, ``position_offsets`` and ``alternative`` as in
    :func:`estimate_triplet_stage`).
    """
    stage = config.pair
    radiator = stage_radiator("pair")
    species = (stage.species[0], stage.species[1])

    def solve(values: Mapping[str, FloatArray], offsets: Mapping[str, float] | None) -> Any:
        return estimate_pair(
            values,
            species,
            length,
            period=1.0 / config.setup.rf_frequency,
            p_nominal=stage.momentum,
            time_offsets=offsets,
            length_error=length_error,
            radiator=radiator if config.radiator_correction else None,
        )

    estimate = solve(phases, None)
    systematics = _systematics(
        lambda v, o: float(solve(v, o).p),
        phases,
        halves,
        _delays(stage, radiator),
        config,
        position_offsets,
        alternative,
    )
    return StageResult(
        "pair", "p", estimate.p, estimate.p_error, stage.momentum, systematics, estimate
    )


# ----------------------------------------------------------------------------- the chain


@dataclass(frozen=True)
class SpeciesRun:
    """Files and reconstructed phases of one species of one stage.

    With the pixel readout ``waveforms`` is the raw ``.tpx3`` file and ``hits`` the clusters
    file; ``halves`` are the phases with the two half-run calibrations (flat field or
    ellipse), None where the run has none.
    """

    stage: str
    species: str
    waveforms: Path
    hits: Path
    positions: Path
    phase: FloatArray
    phase_true: FloatArray
    halves: tuple[FloatArray, FloatArray] | None
    position_offset: float
    n_particles: int
    n_pe: IntArray


def write_table(
    path: Path, name: str, columns: Mapping[str, Any], units: Mapping[str, str], config: RunConfig
) -> None:
    """One table ``name`` in a new HDF5 file with the run's provenance (atomically)."""
    with create_output(path) as file:
        write_provenance(file, config.to_dict(), config.seed)
        create_table(file, name, columns, units)


def simulate_species(
    out: Path, stage_name: str, species: str, config: RunConfig, seed: int, *, bunched: bool = True
) -> tuple[Path, dict[str, npt.NDArray[Any]], int]:
    """Stages 1-4 for one species: particles, photoelectrons, circle, waveform file.

    Returns the waveform path, the particle table (with ``n_pe`` and the true phase of each
    particle's mean photoelectron time) and the number of records.
    """
    stage = config.triplet if stage_name == "triplet" else config.pair
    rng = np.random.default_rng(seed)
    particles = simulate_particles(species, stage, config, rng, bunched=bunched)
    tube = Phototube(qe=QuantumEfficiency(values=(config.detector.qe,)), tts=config.detector.tts)
    pes = photoelectrons(species, stage.momentum, particles, stage_radiator(stage_name), tube, rng)
    on_circle = deflect_photoelectrons(pes["time"], deflector_for(config, stage.sweep_phase), rng)
    lit = pes["n_pe"] > 0
    mean_time = np.bincount(pes["particle"], weights=pes["time"], minlength=lit.size)
    mean_time = np.divide(mean_time, np.maximum(pes["n_pe"], 1))
    particles = {**particles, "n_pe": pes["n_pe"], "mean_pe_time": mean_time}
    tag = f"{stage_name}_{file_tag(species)}" if bunched else "flatfield"
    path = out / f"waveforms_{tag}.h5"
    records = simulate_waveforms(
        path,
        waveform_config(config, stage.sweep_phase),
        pes["time"],
        on_circle["theta"],
        int(np.count_nonzero(lit)),
        seed,
        provenance={"stage": stage_name, "species": species, **config.to_dict()},
    )
    return path, {k: v[lit] for k, v in particles.items()}, records


def record_positions(
    hits_path: Path,
    waveforms_path: Path,
    n_records: int,
    calibration: FractionCalibration | None,
    config: RunConfig,
    sweep_phase: float,
) -> tuple[dict[str, npt.NDArray[Any]], dict[str, FloatArray]]:
    """Positions and phases of every record from a hit file, for the run's readout.

    The waveform file gives the records' trigger times for the delay line's time sum.

    Returns
    -------
    positions, measured
        :func:`delay_line_phases` or :func:`record_phases`; and the measured inputs: the end
        times ``t0``, ``t1`` (ns, NaN where missing) or the charges ``q0``, ``q1``.
    """
    if config.readout == "delay-line":
        t0, t1 = pulse_times(hits_path, n_records)
        t_ref = record_triggers(waveforms_path, n_records)
        return delay_line_phases(t0, t1, t_ref, sweep_phase), {
            "t0": t0,
            "t1": t1,
        }
    q0, q1 = pulse_charges(hits_path, n_records)
    return record_phases(q0, q1, calibration, sweep_phase), {"q0": q0, "q1": q1}


def reconstruct_species(
    out: Path,
    stage_name: str,
    species: str,
    hits_path: Path,
    waveforms_path: Path,
    particles: Mapping[str, npt.NDArray[Any]],
    calibrations: tuple[FractionCalibration, FractionCalibration, FractionCalibration] | None,
    config: RunConfig,
) -> tuple[Path, FloatArray, FloatArray, tuple[FloatArray, FloatArray] | None, float]:
    """Stage 6 for one species: positions and phases; writes ``positions_*.h5``.

    ``calibrations`` (full run and its two halves) are needed for the ``"flat-field"`` charge
    division only.

    Returns
    -------
    path, phase, phase_true, halves, position_offset
        The positions file, the phases and true phases of the valid records, the phases with
        the two half-run calibrations (``"flat-field"`` only, else None) and the modelled time
        bias of the species' position (ns, see the module notes).
    """
    stage = config.triplet if stage_name == "triplet" else config.pair
    n = particles["t_emit"].size
    period = 1.0 / config.setup.rf_frequency
    columns: dict[str, npt.NDArray[Any]]
    units: dict[str, str]
    halves: tuple[FloatArray, FloatArray] | None = None
    full, measured = record_positions(
        hits_path,
        waveforms_path,
        n,
        calibrations[0] if calibrations else None,
        config,
        stage.sweep_phase,
    )
    valid = full["valid"]
    if config.readout == "delay-line":
        t0, t1 = measured["t0"], measured["t1"]
        u = float(np.mean(full["theta"][valid])) / TWO_PI if np.any(valid) else 0.5
        offset = config.systematics.line_velocity * (u - 0.5) * period
        both = np.isfinite(t0) & np.isfinite(t1)
        columns = {
            "t0": np.where(both, t0, 0.0) / ns,
            "t1": np.where(both, t1, 0.0) / ns,
            "time_sum": np.where(both, full["time_sum"], 0.0) / ns,
        }
        units = {"t0": "ns", "t1": "ns", "time_sum": "ns"}
    else:
        q0, q1 = measured["q0"], measured["q1"]
        offset = 0.0
        if config.charge_division == "flat-field" and calibrations is not None:
            a, b = (record_phases(q0, q1, c, stage.sweep_phase) for c in calibrations[1:])
            halves = (a["phase"][valid], b["phase"][valid])
        else:
            offset = window_bias(q0[valid], q1[valid], channel_noise(hits_path)) * period
        columns = {"q0": q0, "q1": q1, "fraction": full["fraction"]}
        units = {"q0": "ADC*ns", "q1": "ADC*ns", "fraction": ""}
    phase_true = np.mod(particles["mean_pe_time"] * config.setup.rf_frequency, 1.0)
    radius = anode_for(config).radius
    columns |= {
        "theta": full["theta"],
        "x": radius * np.cos(full["theta"]) / mm,
        "y": radius * np.sin(full["theta"]) / mm,
        "phase": full["phase"],
        "valid": valid,
        "phase_true": phase_true,
        "p_true": particles["p"] / MeV,
        "length_true": particles["length"] / mm,
        "tof_true": particles["tof"] / ns,
        "n_pe": particles["n_pe"],
    }
    units |= dict.fromkeys(("phase", "valid", "phase_true", "n_pe"), "") | {
        "theta": "rad",
        "x": "mm",
        "y": "mm",
        "p_true": "MeV",
        "length_true": "mm",
        "tof_true": "ns",
    }
    path = out / f"positions_{stage_name}_{file_tag(species)}.h5"
    write_table(path, "positions", columns, units, config)
    return path, full["phase"][valid], phase_true[valid], halves, offset


def circular_residual(phase: FloatArray, truth: FloatArray) -> FloatArray:
    """Phase minus truth wrapped to [-0.5, 0.5) turns."""
    return np.mod(phase - truth + 0.5, 1.0) - 0.5


def summary_of(species_runs: Mapping[str, SpeciesRun], config: RunConfig) -> dict[str, Any]:
    """Per-species numbers for ``summary.json``: photoelectrons, phases, resolution."""
    period = 1.0 / config.setup.rf_frequency
    out: dict[str, Any] = {}
    for key, run in species_runs.items():
        residual = circular_residual(run.phase, run.phase_true) * period
        out[key] = {
            "stage": run.stage,
            "species": run.species,
            "particles_with_light": run.n_particles,
            "reconstructed": int(run.phase.size),
            "mean_photoelectrons": float(np.mean(run.n_pe)),
            "mean_phase": circular_mean(run.phase) if run.phase.size else math.nan,
            "time_resolution_ps": float(np.std(residual)) / ps,
            "time_bias_ps": float(np.mean(residual)) / ps,
            "modelled_position_bias_ps": run.position_offset / ps,
            "files": dict(
                zip(
                    ("raw", "clusters", "positions")
                    if config.readout == "pixel"
                    else ("waveforms", "hits", "positions"),
                    (run.waveforms.name, run.hits.name, run.positions.name),
                    strict=True,
                )
            ),
        }
    return out


def write_results(path: Path, results: list[StageResult], config: RunConfig) -> None:
    """The stage results as a table (one row per stage) in ``results.h5``."""
    columns = {
        "stage": np.array([r.stage for r in results], dtype="S8"),
        "quantity": np.array([r.quantity for r in results], dtype="S8"),
        "value": np.array([r.value for r in results]),
        "stat": np.array([r.stat for r in results]),
        "syst": np.array([r.syst for r in results]),
        "truth": np.array([r.truth for r in results]),
        "pull": np.array([r.pull for r in results]),
    }
    units = dict.fromkeys(columns, "")
    write_table(path, "results", columns, units, config)


def _waveform_runs(
    config: RunConfig,
    out: Path,
    *,
    workers: int | None,
    scheduler: str | None,
    progress: bool,
) -> tuple[dict[str, SpeciesRun], dict[str, dict[str, FloatArray]], dict[str, Any]]:
    """Stages 1-6 of the waveform readouts (resistive ring, delay line) for every species.

    Returns the species runs by ``"stage/species"``, the phases with :data:`DSP_ALTERNATIVE`
    by stage and species, and the summary's ``flat_field`` section (empty without one).
    """
    from tqdm import tqdm  # noqa: PLC0415 - heavy or optional, imported when used

    from rfpmt.chain.process_file import process_file  # noqa: PLC0415 - heavy or optional, imported when used
    from rfpmt.chain.scaleout import map_files  # noqa: PLC0415 - heavy or optional, imported when used
    from rfpmt.core.errors import DataFileError  # noqa: PLC0415 - heavy or optional, imported when used

    jobs = [("triplet", s) for s in config.triplet.species] + [
        ("pair", s) for s in config.pair.species
    ]
    flat_field = config.readout == "resistive" and config.charge_division == "flat-field"
    simulated: dict[str, tuple[str, str, Path, dict[str, npt.NDArray[Any]], int]] = {}
    inputs: list[Path] = []
    with tqdm(
        total=len(jobs) + flat_field, desc="simulate", unit="file", disable=not progress
    ) as bar:
        if flat_field:
            flat_path, flat_particles, _ = simulate_species(
                out, "triplet", config.triplet.species[0], config, config.seed, bunched=False
            )
            inputs.append(flat_path)
            bar.update(1)
        for index, (stage_name, species) in enumerate(jobs):
            key = f"{stage_name}/{species}"
            path, particles, records = simulate_species(
                out, stage_name, species, config, config.seed + 1 + index
            )
            simulated[key] = (stage_name, species, path, particles, records)
            inputs.append(path)
            bar.update(1)
    outputs = [p.with_name(p.name.replace("waveforms_", "hits_")) for p in inputs]
    with tqdm(total=len(inputs), desc="dsp", unit="file", disable=not progress) as bar:
        done = map_files(
            process_file,
            inputs,
            outputs,
            DSP_CHAIN,
            workers=workers,
            scheduler=scheduler,
            progress=bar.update,
        )
    bunched = inputs[len(inputs) - len(simulated) :]
    alternatives = [p.with_name(p.name.replace("waveforms_", "hits-rf-fit_")) for p in bunched]
    with tqdm(total=len(bunched), desc="dsp (rf fit)", unit="file", disable=not progress) as bar:
        done += map_files(
            process_file,
            bunched,
            alternatives,
            DSP_ALTERNATIVE,
            workers=workers,
            scheduler=scheduler,
            progress=bar.update,
        )
    failed = [f"{r.in_path.name}: {r.error}" for r in done if not r.ok]
    if failed:
        raise DataFileError("DSP failed for " + "; ".join(failed))
    calibrations = None
    summary: dict[str, Any] = {}
    if flat_field:
        q0, q1 = pulse_charges(outputs[0], flat_particles["t_emit"].size)
        # every record with charge counts, also those near the cut where one contact saw no
        # pulse (fraction 0 or 1): leaving them out would stretch the calibration over the gap
        lit = q0 + q1 > 0
        fractions = q1[lit] / (q0[lit] + q1[lit])
        calibrations = (
            flat_field_calibration(fractions),
            flat_field_calibration(fractions[0::2]),
            flat_field_calibration(fractions[1::2]),
        )
        summary["flat_field"] = {
            "records": int(fractions.size),
            "knots": calibrations[0].u_knots.size,
        }
    runs: dict[str, SpeciesRun] = {}
    alternative: dict[str, dict[str, FloatArray]] = {"triplet": {}, "pair": {}}
    for (key, (stage_name, species, path, particles, _)), hits, hits_alt in zip(
        simulated.items(), outputs[len(outputs) - len(simulated) :], alternatives, strict=True
    ):
        positions, phase, truth, halves, offset = reconstruct_species(
            out, stage_name, species, hits, path, particles, calibrations, config
        )
        stage = config.triplet if stage_name == "triplet" else config.pair
        other, _ = record_positions(
            hits_alt,
            path,
            particles["t_emit"].size,
            calibrations[0] if calibrations else None,
            config,
            stage.sweep_phase,
        )
        alternative[stage_name][species] = other["phase"][other["valid"]]
        runs[key] = SpeciesRun(
            stage_name,
            species,
            path,
            hits,
            positions,
            phase,
            truth,
            halves,
            offset,
            int(particles["t_emit"].size),
            particles["n_pe"],
        )
    return runs, alternative, summary


def stage_inputs(
    runs: Mapping[str, SpeciesRun], alternative: Mapping[str, FloatArray], stage_name: str
) -> dict[str, Any]:
    """Keyword arguments of :func:`estimate_triplet_stage` or :func:`estimate_pair_stage`
    (less ``config``) from the species runs of one stage: the phases, the half-run phases
    where the runs have them (else the modelled position offsets) and the alternative
    phases."""
    chosen = [r for r in runs.values() if r.stage == stage_name]
    halves: Halves | None = None
    offsets: dict[str, float] | None = None
    pairs = [(r.species, r.halves) for r in chosen if r.halves is not None]
    if len(pairs) == len(chosen):
        halves = ({k: v[0] for k, v in pairs}, {k: v[1] for k, v in pairs})
    else:
        offsets = {r.species: r.position_offset for r in chosen}
    return {
        "phases": {r.species: r.phase for r in chosen},
        "halves": halves,
        "position_offsets": offsets,
        "alternative": alternative,
    }


def run_pipeline(
    config: RunConfig,
    out: Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """The whole chain: both stages, every species, files in ``out``; returns the summary.

    With ``config.readout == "pixel"`` stages 4-6 are those of :mod:`rfpmt.chain.pixel`
    (serial: ``workers`` and ``scheduler`` are for the DSP of waveform files).

    Raises
    ------
    ConfigError
        If the record cannot hold the far end's pulse of the delay line.
    DataFileError
        If the DSP of any waveform file failed (the others are still processed; all failures
        are named).
    """
    check_record(config.detector, config.readout)
    out.mkdir(parents=True, exist_ok=True)
    summary: dict[str, Any] = {"config": config.to_dict()}
    log.info("%s readout, %d particles per species, into %s", config.readout, config.particles, out)
    if config.readout == "pixel":
        from rfpmt.chain.pixel import pixel_runs  # noqa: PLC0415 - imports this module

        runs, alternative, summary["pixel"] = pixel_runs(config, out, progress=progress)
    else:
        runs, alternative, extra = _waveform_runs(
            config, out, workers=workers, scheduler=scheduler, progress=progress
        )
        summary |= extra
    log.info("simulated and reconstructed %d runs; estimating the triplet and the pair", len(runs))
    triplet = estimate_triplet_stage(
        config=config, **stage_inputs(runs, alternative["triplet"], "triplet")
    )
    pair = estimate_pair_stage(
        config=config,
        length=triplet.value,
        length_error=triplet.error,
        **stage_inputs(runs, alternative["pair"], "pair"),
    )
    write_results(out / "results.h5", [triplet, pair], config)
    summary |= {
        "species": summary_of(runs, config),
        "chain_triplet": triplet.to_dict(),
        "chain_pair": pair.to_dict(),
    }
    from rfpmt.chain.figures import run_figures, save_figures  # noqa: PLC0415 - imports this module

    log.info("L = %.1f mm, p = %.4f MeV/c; writing figures", triplet.value, pair.value)
    figures = run_figures(runs, triplet, pair, config)
    summary["figures"] = [p.name for p in save_figures(figures, out)]
    return summary

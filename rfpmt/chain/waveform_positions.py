"""Positions and phases of the records of a waveform readout, from its DSP hit file.

Charge division on the resistive ring (:func:`record_phases`, linear or with a
:class:`~rfpmt.readout.resistive_anode.FractionCalibration` from a uniform illumination run,
:func:`flat_field_calibration`) or the time difference of the two ends of a delay line
(:func:`delay_line_phases`, with the time-sum check), and the phase on the circle.

Units are hepunits: MeV, mm, ns.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from hepunits import ns

from rfpmt.chain.config import Readout
from rfpmt.core.typing import FloatArray
from rfpmt.dsp.chain import load_chain
from rfpmt.dsp.pulses import ChainLike
from rfpmt.io.hdf5 import open_input, read_table
from rfpmt.readout.charge_window import sampled_noise, window_fraction_bias
from rfpmt.readout.delay_line import DelayLineRing, reconstruct_angle, time_sum, time_sum_ok
from rfpmt.readout.frontend import Shaper
from rfpmt.readout.resistive_anode import FractionCalibration, ResistiveRing, reconstruct

__all__ = [
    "TIME_SUM_TOLERANCE",
    "channel_noise",
    "delay_line_phases",
    "flat_field_calibration",
    "pulse_charges",
    "pulse_times",
    "record_phases",
    "record_positions",
    "record_triggers",
    "window_bias",
]

TIME_SUM_TOLERANCE = 1.0 * ns
"""Accepted deviation of a delay-line record's time sum from the run's median (pulses of
two different hits or a missed pulse are tens of ns off)."""


def pulse_charges(hits_path: Path, n_records: int) -> tuple[FloatArray, FloatArray]:
    """The largest pulse charge per record on channels 0 and 1.

    Parameters
    ----------
    hits_path : pathlib.Path
        A hit file (:func:`rfpmt.chain.files.process_file`).
    n_records : int
        Records of the run; hits of other records are ignored.

    Returns
    -------
    q0, q1 : ndarray, shape (n_records,)
        Charges (ADC*ns), 0 where no pulse was found.
    """
    with open_input(hits_path) as file:
        hits = read_table(file, "hits")
    charges = np.zeros((2, n_records))
    event = hits["event"].astype(np.int64)
    channel = hits["channel"].astype(np.int64)
    inside = (event >= 0) & (event < n_records) & (channel >= 0) & (channel < 2)
    np.maximum.at(charges, (channel[inside], event[inside]), hits["charge"][inside])
    return charges[0], charges[1]


def record_triggers(waveforms_path: Path, n_records: int) -> FloatArray:
    """Trigger (MCP) time of every record of a waveform file.

    Returns
    -------
    ndarray, shape (n_records,)
        Times, ns (0 for a record the file does not hold).
    """
    with open_input(waveforms_path) as file:
        event = file["waveforms/event"][...].astype(np.int64)
        trigger = file["waveforms/trigger_time"][...]
    times = np.zeros(n_records)
    inside = (event >= 0) & (event < n_records)
    times[event[inside]] = trigger[inside] * ns
    return times


def pulse_times(hits_path: Path, n_records: int) -> tuple[FloatArray, FloatArray]:
    """Time of the largest pulse per record on channels 0 and 1.

    Returns
    -------
    t0, t1 : ndarray, shape (n_records,)
        Times (ns, the clock of the run), NaN where no pulse was found.
    """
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
    """Noise RMS of the hit-finding waveform on channels 0 and 1 of a hit file.

    Returns
    -------
    tuple of float
        The run's medians (ADC) of ``rms_shaped`` of the two channels.
    """
    with open_input(hits_path) as file:
        status = read_table(file, "waveform_status")
    channel = status["channel"].astype(np.int64)
    rms = status["rms_shaped"]
    return sampled_noise(rms[channel == 0]), sampled_noise(rms[channel == 1])


def window_bias(
    q0: FloatArray, q1: FloatArray, noise: tuple[float, float], dsp: ChainLike
) -> float:
    """Mean fraction bias of the DSP's integration window for records ``q0``, ``q1``.

    The model (:func:`rfpmt.readout.charge_window.window_fraction_bias`) is evaluated at the mean
    fraction of the records, with the thresholds and window of the DSP chain ``dsp``.

    Parameters
    ----------
    q0, q1 : ndarray, shape (n,)
        Charges of the records on channels 0 and 1 (ADC*ns; 0 where none).
    noise : tuple of float
        Noise RMS (ADC) of the hit-finding waveform of channels 0 and 1 (:func:`channel_noise`).
    dsp : mapping or Chain
        The DSP chain (:func:`rfpmt.dsp.chain.load_chain` input).

    Returns
    -------
    float
        Mean bias of the fraction ``q1 / (q0 + q1)`` (0 without any charge).
    """
    total = q0 + q1
    lit = total > 0
    if not np.any(lit):
        return 0.0
    chain = load_chain(dsp)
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
    phase = np.mod(theta / math.tau - sweep_phase, 1.0)
    return {"time_sum": sums, "theta": theta, "phase": phase, "valid": valid}


def flat_field_calibration(fractions: FloatArray) -> FractionCalibration:
    """Charge-division calibration from fractions ``q1 / (q0 + q1)`` under uniform
    illumination (one knot per 10 records, 3 to 201)."""
    knots = max(3, min(201, fractions.size // 10))
    return FractionCalibration.from_uniform(fractions, n_knots=knots)


def record_phases(
    q0: FloatArray, q1: FloatArray, calibration: FractionCalibration | None, sweep_phase: float
) -> dict[str, npt.NDArray[Any]]:
    """Charge division and the phase on the circle of every record.

    Parameters
    ----------
    q0, q1 : ndarray, shape (n,)
        Charges of the two contacts (ADC*ns; 0 where no pulse).
    calibration : FractionCalibration or None
        Flat-field calibration; None: the linear split.
    sweep_phase : float
        Deflector phase at t = 0 (turns).

    Returns
    -------
    dict of ndarray
        ``fraction``, ``theta`` (rad), ``phase`` (turns in [0, 1)) and ``valid`` (both
        channels have a pulse).
    """
    position = reconstruct(q0, q1, ResistiveRing(), calibration)
    valid = position.valid & (q0 > 0) & (q1 > 0)
    fraction = np.divide(q1, q0 + q1, out=np.zeros_like(q0), where=position.valid)
    phase = np.mod(position.theta / math.tau - sweep_phase, 1.0)
    return {"fraction": fraction, "theta": position.theta, "phase": phase, "valid": valid}


def record_positions(
    hits_path: Path,
    waveforms_path: Path,
    n_records: int,
    calibration: FractionCalibration | None,
    readout: Readout,
    sweep_phase: float,
) -> tuple[dict[str, npt.NDArray[Any]], dict[str, FloatArray]]:
    """Positions and phases of every record from a hit file, for the run's readout.

    Parameters
    ----------
    hits_path : pathlib.Path
        The DSP's hit file of the run.
    waveforms_path : pathlib.Path
        The waveform file: the records' trigger times for the delay line's time sum.
    n_records : int
        Records of the run.
    calibration : FractionCalibration or None
        Charge-division calibration (resistive ring; None: linear).
    readout : {"resistive", "delay-line"}
        The anode.
    sweep_phase : float
        Deflector phase at t = 0 (turns).

    Returns
    -------
    positions, measured
        :func:`delay_line_phases` or :func:`record_phases`; and the measured inputs: the end
        times ``t0``, ``t1`` (ns, NaN where missing) or the charges ``q0``, ``q1``.
    """
    if readout == "delay-line":
        t0, t1 = pulse_times(hits_path, n_records)
        t_ref = record_triggers(waveforms_path, n_records)
        return delay_line_phases(t0, t1, t_ref, sweep_phase), {
            "t0": t0,
            "t1": t1,
        }
    q0, q1 = pulse_charges(hits_path, n_records)
    return record_phases(q0, q1, calibration, sweep_phase), {"q0": q0, "q1": q1}

"""RF deflector: time -> position -> phase -> time, spot size and the deflector resolution."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hepunits import megahertz, mm, ps
from hypothesis import given
from hypothesis import strategies as st

from rfpmt.calib.circle import SweepEllipse, fit_ellipse, phase_from_xy
from rfpmt.readout import deflector as dfl
from rfpmt.readout.errors import ReadoutValueError


def time_residual(reconstructed: np.ndarray, true: np.ndarray, period: float) -> np.ndarray:
    return (reconstructed - true + 0.5 * period) % period - 0.5 * period


@given(
    x0=st.floats(-3, 3),
    y0=st.floats(-3, 3),
    ax=st.floats(5, 20),
    ay=st.floats(5, 20),
    delta=st.floats(-0.5, 0.5),
    phase0=st.floats(-10, 10),
    seed=st.integers(0, 2**32 - 1),
)
def test_round_trip_time_position_phase_time(
    x0: float, y0: float, ax: float, ay: float, delta: float, phase0: float, seed: int
) -> None:
    device = dfl.Deflector(
        ellipse=SweepEllipse(x0, y0, ax, ay, delta), phase0=phase0, spot_sigma=0.0
    )
    times = np.random.default_rng(seed).uniform(0.0, 1e6, 50)  # up to 1 ms: absolute times
    hits = dfl.deflect(times, device)
    phase = phase_from_xy(hits.x, hits.y, device.ellipse, device.phase_ref)
    np.testing.assert_array_equal(hits.t, times)
    residual = time_residual(phase * device.period, times, device.period)
    np.testing.assert_allclose(residual, 0.0, atol=1e-6)  # 1 fs


def test_round_trip_through_a_fitted_ellipse() -> None:
    """Positions with a spot: fit the ellipse, then times come back within D/v."""
    truth = SweepEllipse(0.8, -0.4, 10.0 * mm, 9.2 * mm, 0.08)
    device = dfl.Deflector(ellipse=truth, phase0=1.0, spot_sigma=0.05 * mm)
    times = np.random.default_rng(30).uniform(0.0, 1e4, 20_000)
    hits = dfl.deflect(times, device, rng=31)
    fitted = fit_ellipse(hits.x, hits.y)
    phase = phase_from_xy(hits.x, hits.y, fitted, device.phase_ref)
    residual = time_residual(phase * device.period, times, device.period)
    # the tangential spot component maps to time with the local speed; RMS over the sweep
    speed = (
        2
        * np.pi
        * device.frequency
        * np.hypot(
            truth.ax * np.sin(2 * np.pi * phase + 1.0),
            truth.ay * np.cos(2 * np.pi * phase + 1.0 + 0.08),
        )
    )
    expected = math.sqrt(np.mean((0.05 * mm / speed) ** 2))
    assert np.std(residual) == pytest.approx(expected, rel=0.05)
    assert abs(np.mean(residual)) < 4 * expected / math.sqrt(times.size)


def test_circle_resolution_is_spot_over_speed() -> None:
    device = dfl.Deflector(spot_sigma=0.1 * mm)
    times = np.random.default_rng(32).uniform(0.0, 100.0, 50_000)
    hits = dfl.deflect(times, device, rng=33)
    phase = phase_from_xy(hits.x, hits.y, device.ellipse, device.phase_ref)
    residual = time_residual(phase * device.period, times, device.period)
    expected = dfl.time_resolution(0.1 * mm, 10.0 * mm)
    assert abs(np.std(residual) / expected - 1.0) < 4.0 / math.sqrt(2 * times.size) + 0.005
    # spot on the detector: the scatter around the true points is spot_sigma per axis
    x_true = 10.0 * np.cos(2 * np.pi * device.frequency * times)
    assert np.std(hits.x - x_true) == pytest.approx(0.1, rel=4 / math.sqrt(2 * times.size))


def test_design_numbers() -> None:
    # DESIGN.md: 26.0 ps/mm at 612.25 MHz and R = 10 mm; one 55 um pixel ~ 1.4 ps
    assert 1.0 / dfl.scanning_speed(10 * mm) / (ps / mm) == pytest.approx(26.0, abs=0.05)
    assert dfl.time_resolution(0.055 * mm, 10 * mm) / ps == pytest.approx(1.43, abs=0.01)
    # the paper: 1 GHz, D = 0.1 mm, R = 15.9 mm -> ~1 ps
    assert dfl.time_resolution(0.1 * mm, 15.9 * mm, 1000 * megahertz) / ps == pytest.approx(
        1.0, abs=0.01
    )
    assert dfl.time_resolution(0.03, 10.0, position_resolution=0.04) == pytest.approx(
        dfl.time_resolution(0.05, 10.0)
    )


def test_bad_inputs() -> None:
    with pytest.raises(ReadoutValueError, match="frequency=0"):
        dfl.Deflector(frequency=0.0)
    with pytest.raises(ReadoutValueError, match="spot_sigma"):
        dfl.Deflector(spot_sigma=-1.0)
    with pytest.raises(ReadoutValueError, match="finite"):
        dfl.deflect([0.0, np.nan])
    with pytest.raises(ReadoutValueError, match="radius"):
        dfl.scanning_speed(0.0)

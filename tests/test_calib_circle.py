"""Scanning ellipse: phase round trips, fit with errors (pulls), phase reference, drift."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from rfpmt.calib import circle
from rfpmt.calib.errors import CircleFitError, PhysicsValueError

TRUE = circle.SweepEllipse(x0=0.3, y0=-0.2, ax=10.0, ay=9.0, delta=0.1)


def circular_difference(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return (a - b + 0.5) % 1.0 - 0.5


ellipses = st.builds(
    circle.SweepEllipse,
    x0=st.floats(-5, 5),
    y0=st.floats(-5, 5),
    ax=st.floats(2, 30),
    ay=st.floats(2, 30),
    delta=st.one_of(st.floats(-1.2, 1.2), st.floats(math.pi - 1.2, math.pi + 1.2)),
)


@given(ellipse=ellipses, phase_ref=st.floats(-3, 3), seed=st.integers(0, 2**32 - 1))
def test_phase_round_trip(ellipse: circle.SweepEllipse, phase_ref: float, seed: int) -> None:
    phases = np.random.default_rng(seed).random(64)
    x, y = circle.xy_from_phase(phases, ellipse, phase_ref)
    back = circle.phase_from_xy(x, y, ellipse, phase_ref)
    assert np.all((back >= 0.0) & (back < 1.0))
    np.testing.assert_allclose(circular_difference(back, phases), 0.0, atol=1e-9)


def test_sweep_phase_is_not_the_polar_angle() -> None:
    ellipse = circle.SweepEllipse(0.0, 0.0, 10.0, 5.0, 0.0)
    x, y = circle.xy_from_phase(np.array([0.125]), ellipse)
    # the point at psi = 45 deg lies at polar angle atan(5/10) = 26.57 deg
    assert math.degrees(math.atan2(float(y[0]), float(x[0]))) == pytest.approx(26.565, abs=1e-3)
    assert circle.phase_from_xy(x, y, ellipse)[0] == pytest.approx(0.125, abs=1e-12)


def test_clockwise_sense() -> None:
    ellipse = circle.SweepEllipse(0.0, 0.0, 10.0, 10.0, math.pi)
    _, y = circle.xy_from_phase(np.array([0.0, 0.25]), ellipse)
    assert ellipse.clockwise
    assert float(y[1]) == pytest.approx(-10.0)  # a quarter period later: below the centre


class TestFit:
    def test_exact_points(self) -> None:
        x, y = circle.xy_from_phase(np.linspace(0, 1, 50, endpoint=False), TRUE)
        fitted = circle.fit_ellipse(x, y)
        for name in circle.PARAMETERS:
            assert getattr(fitted, name) == pytest.approx(getattr(TRUE, name), abs=1e-9)

    def test_pulls(self) -> None:
        """Over 60 noisy samples the pulls have mean 0 and width 1 (4-sigma bounds)."""
        rng = np.random.default_rng(20)
        pulls = []
        for _ in range(60):
            x, y = circle.xy_from_phase(rng.random(300), TRUE)
            x = x + rng.normal(0.0, 0.05, x.size)
            y = y + rng.normal(0.0, 0.05, y.size)
            fit = circle.fit_ellipse_with_covariance(x, y)
            errors = fit.errors
            assert fit.residual_rms == pytest.approx(0.05, rel=0.25)
            pulls.append(
                [
                    (getattr(fit.ellipse, k) - getattr(TRUE, k)) / errors[k]
                    for k in circle.PARAMETERS
                ]
            )
        values = np.array(pulls)
        n = values.shape[0]
        assert np.all(np.abs(values.mean(axis=0)) < 4.0 / math.sqrt(n))
        assert np.all(np.abs(values.std(axis=0, ddof=1) - 1.0) < 4.0 / math.sqrt(2 * (n - 1)))

    def test_clockwise_fit(self) -> None:
        truth = circle.SweepEllipse(1.0, 2.0, 12.0, 8.0, math.pi - 0.15)
        phases = np.random.default_rng(21).random(200)
        x, y = circle.xy_from_phase(phases, truth)
        fitted = circle.fit_ellipse(x, y, clockwise=True)
        assert fitted.clockwise
        assert math.remainder(fitted.delta - truth.delta, 2 * math.pi) == pytest.approx(0, abs=1e-9)
        back = circle.phase_from_xy(x, y, fitted)
        np.testing.assert_allclose(circular_difference(back, phases), 0.0, atol=1e-8)

    def test_bad_inputs(self) -> None:
        with pytest.raises(CircleFitError, match="at least 6"):
            circle.fit_ellipse([0, 1, 2, 3, 4], [0, 1, 0, 1, 0])
        with pytest.raises(CircleFitError, match="ellipse"):
            circle.fit_ellipse(np.arange(10.0), 2 * np.arange(10.0))
        with pytest.raises(PhysicsValueError, match="same shape"):
            circle.fit_ellipse(np.zeros(7), np.zeros(8))
        with pytest.raises(PhysicsValueError, match="ax=-1"):
            circle.SweepEllipse(0, 0, -1.0, 1.0, 0.0)
        with pytest.raises(PhysicsValueError, match="line"):
            circle.SweepEllipse(0, 0, 1.0, 1.0, math.pi / 2)


def test_phase_reference_across_the_wrap() -> None:
    rng = np.random.default_rng(22)
    peak = (0.97 + rng.normal(0.0, 0.02, 500)) % 1.0
    x, y = circle.xy_from_phase(peak, TRUE)
    ref = circle.phase_reference(circle.phase_from_xy(x, y, TRUE), expected_phase=0.2)
    moved = circle.phase_from_xy(x, y, TRUE, phase_ref=ref)
    angle = 2 * np.pi * moved
    mean = math.atan2(np.mean(np.sin(angle)), np.mean(np.cos(angle))) / (2 * np.pi)
    assert mean == pytest.approx(0.2, abs=1e-12)


def test_drift_tracking_and_correction() -> None:
    """A drift of 0.4 periods over the run (crossing the wrap) is tracked within its errors."""
    rng = np.random.default_rng(23)
    n = 40_000
    times = np.sort(rng.uniform(0.0, 1e9, n))  # 1 s run
    drift = 0.4 * times / 1e9
    phases = (0.85 + drift + rng.normal(0.0, 0.01, n)) % 1.0
    tracked = circle.track_phase_drift(times, phases, block=5e7, expected_phase=0.85)
    truth = 0.4 * tracked.times / 1e9
    pulls = (tracked.drift - truth) / tracked.error
    assert tracked.drift.size == 20
    assert np.all(np.abs(pulls) < 4.0)
    assert np.all(np.abs(tracked.error - 0.01 / np.sqrt(tracked.counts)) < 0.2 * tracked.error)
    corrected = circle.correct_drift(times, phases, tracked)
    residual = circular_difference(corrected, np.full(n, 0.85))
    # within a block the drift is linear: interpolation leaves ~ the peak width only
    assert np.std(residual) == pytest.approx(0.01, rel=0.05)
    with pytest.raises(PhysicsValueError, match="min_count"):
        circle.track_phase_drift(times[:5], phases[:5], block=1e3)

"""Tests of the ballistic-deficit model of the DSP integration window (rfpmt.readout.charge_window)."""

from __future__ import annotations

import numpy as np
import pytest
from hepunits import ns
from hypothesis import given, settings
from hypothesis import strategies as st

from rfpmt.core.errors import ConfigError
from rfpmt.readout.charge_window import contact_pulses, window_fraction_bias
from rfpmt.readout.frontend import Shaper
from rfpmt.readout.resistive_anode import ResistiveRing

RING = ResistiveRing()  # RC = 10 ns
SHAPER = Shaper()  # CR-RC^2, 1 ns
WINDOW = {"arm": 5.0, "disarm": 2.0, "pre": 1.0 * ns, "post": 6.0 * ns}


@pytest.mark.parametrize("u", [0.05, 0.3, 0.5, 0.8])
def test_pulses_carry_the_geometric_split(u: float) -> None:
    step = 0.005 * ns
    p0, p1 = contact_pulses(u, RING, SHAPER, step, 60.0 * ns)
    # charge conservation at full integration: Q0 -> 1 - u, Q1 -> u; the midpoint rule on
    # the near contact's sharp onset and the shaper's unit-area kernel err by < 1e-3
    assert np.sum(p0) * step == pytest.approx(1.0 - u, abs=1e-3)
    assert np.sum(p1) * step == pytest.approx(u, abs=1e-3)


def test_a_long_window_has_no_deficit() -> None:
    # opening 20 ns early (before any charge) and closing 6 RC after the disarm crossing, when
    # the slowest mode has decayed by exp(-6 pi^2) ~ 1e-26: the window holds all the charge
    charges = np.array([50.0, 300.0, 3000.0])
    bias = window_fraction_bias(
        0.25, charges, (1.1, 1.1), RING, SHAPER, arm=5.0, disarm=2.0, pre=20 * ns, post=60 * ns
    )
    # what is left is the grid's discretisation of the shaper kernel
    np.testing.assert_allclose(bias, 0.0, atol=1e-5)


def test_small_pulses_lose_the_far_tail() -> None:
    # near contact 0 (u = 0.25) the far contact 1 is slow: an early window cuts its tail, so
    # the fraction Q1/(Q0+Q1) is low, and less so for large pulses (later disarm)
    bias = window_fraction_bias(
        0.25, np.array([200.0, 20000.0]), (1.1, 1.1), RING, SHAPER, **WINDOW
    )
    assert bias[0] < 0.0
    assert abs(bias[1]) < abs(bias[0])


@settings(max_examples=20, deadline=None)
@given(u=st.floats(0.05, 0.95), charge=st.floats(100.0, 5000.0))
def test_mirror_symmetry(u: float, charge: float) -> None:
    # swapping the contacts maps u -> 1 - u and the fraction f -> 1 - f
    a = window_fraction_bias(u, [charge], (1.0, 1.0), RING, SHAPER, step=0.02 * ns, **WINDOW)
    b = window_fraction_bias(1 - u, [charge], (1.0, 1.0), RING, SHAPER, step=0.02 * ns, **WINDOW)
    assert a[0] == pytest.approx(-b[0], abs=1e-9)


def test_bad_input() -> None:
    with pytest.raises(ConfigError, match=r"u=1.5 is out of range"):
        window_fraction_bias(1.5, [1.0], (1.0, 1.0), RING, SHAPER, **WINDOW)
    with pytest.raises(ConfigError, match=r"need arm >= disarm"):
        window_fraction_bias(
            0.5, [1.0], (1.0, 1.0), RING, SHAPER, arm=1.0, disarm=2.0, pre=0.0, post=1.0
        )

"""The example configurations shipped in data/ load and describe what their comments say."""

from __future__ import annotations

from pathlib import Path

import pytest
from hepunits import MeV, cm, ns

from rfpmt.chain.config import load

DATA = Path(__file__).resolve().parents[1] / "data"


def test_delay_line_example_loads() -> None:
    config = load(DATA / "spekc_delay_line.toml")
    assert config.readout == "delay-line"
    assert config.particles == 2000
    assert config.setup.length == pytest.approx(853 * cm)
    assert config.triplet.momentum == pytest.approx(800 * MeV)
    assert config.pair.species == ("e", "pi")
    assert config.detector.record_length == pytest.approx(128 * ns)

"""``rfpmt fw cfd`` and the word-width study behind it."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

import numpy as np
import pytest
from hepunits import ps

from rfpmt.cli import main
from rfpmt.firmware_models.cfd_word_width import WidthResult, narrowest_width, width_study
from rfpmt.firmware_models.errors import FirmwareValueError
from rfpmt.firmware_models.fixed_point import Rounding
from rfpmt.firmware_models.synthetic_pulses import PulseTrain, pulse_train
from rfpmt.firmware_models.trigger import TriggerConfig

FAST = ["--pulses", "300", "--seed", "3"]


@pytest.fixture(scope="module")
def train() -> PulseTrain:
    rng = np.random.default_rng(2)
    return pulse_train(
        400,
        sample_period=1.0,
        shaping=1.5,
        amplitude=rng.uniform(0.1, 0.8, 400),
        noise=0.002,
        spacing=48,
        seed=4,
    )


def _result(bits: int, extra: float) -> WidthResult:
    return WidthResult(bits, 10, 0.08, 0.08, extra, 0.0, extra)


class TestWidthStudy:
    @pytest.mark.parametrize("mode", ["fraction", "cfd"])
    def test_extra_resolution_shrinks_with_the_word(
        self, train: PulseTrain, mode: Literal["fraction", "cfd"]
    ) -> None:
        # a 16-bit multiplier and 14 fine bits leave the digitisation as the only limit
        config = TriggerConfig(
            threshold=1,
            mode=mode,
            delay=3,
            fraction=0.3,
            fraction_bits=16,
            fine_bits=14,
        )
        results = width_study(train, config, [6, 8, 10, 12], threshold=0.05, hysteresis=0.02)
        assert [r.n_pulses for r in results] == [400] * 4
        extra = np.array([r.extra_resolution for r in results])
        # digitisation noise halves per bit: 2 bits more must win at least a factor 2
        assert np.all(extra[1:] < extra[:-1] / 2.0)
        # the float chain does not depend on the word; the fixed one converges to it
        assert len({r.float_resolution for r in results}) == 1
        assert abs(results[-1].resolution - results[-1].float_resolution) < 0.5 * ps

    def test_fraction_bits_set_the_bias(self, train: PulseTrain) -> None:
        # f = 0.3 is 77/256 with 8 bits (0.26 % high, a later crossing) but exact to 2e-5
        # with 16 bits: the bias must drop with the wider multiplier
        biases = []
        for fraction_bits in (8, 16):
            config = TriggerConfig(
                threshold=1,
                mode="fraction",
                fraction=0.3,
                fraction_bits=fraction_bits,
                fine_bits=14,
                rounding=Rounding.HALF_UP,
            )
            (result,) = width_study(train, config, [16], threshold=0.05)
            biases.append(result.bias)
        assert biases[0] > 0.5 * ps
        assert abs(biases[1]) < 0.2 * biases[0]

    def test_narrowest_width(self) -> None:
        results = [_result(8, 10 * ps), _result(10, 2 * ps), _result(12, 0.5 * ps)]
        assert narrowest_width(results, 3 * ps) == results[1]
        assert narrowest_width(results, 0.1 * ps) is None
        with pytest.raises(
            FirmwareValueError, match=r"max_extra=0 ns is out of range: allowed > 0 ns"
        ):
            narrowest_width(results, 0.0)

    def test_exceptions(self, train: PulseTrain) -> None:
        config = TriggerConfig(threshold=1)
        with pytest.raises(
            FirmwareValueError, match=r"bits=3 is out of range: allowed integers 4 to 24"
        ):
            width_study(train, config, [3], threshold=0.05)
        with pytest.raises(FirmwareValueError, match=r"threshold=1\.5 must be in"):
            width_study(train, config, [8], threshold=1.5)


class TestCommand:
    def test_json_and_recommendation(self, capsys: pytest.CaptureFixture[str]) -> None:
        status = main(["fw", "cfd", "--bits", "6", "8", "10", "12", "--json",
                       "--max-extra-resolution", "5 ps", *FAST])  # fmt: skip
        assert status == 0
        payload = json.loads(capsys.readouterr().out)
        widths = payload["widths"]
        assert [w["bits"] for w in widths] == [6, 8, 10, 12]
        passing = [w["bits"] for w in widths if w["extra_resolution_ps"] <= 5.0]
        assert passing  # 12 bits add well under 5 ps
        assert payload["recommended_bits"] == min(passing)
        assert payload["recommended_bits"] > 6

    def test_table_and_plot(self, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
        status = main(["fw", "cfd", "--bits", "8", "12", "--out", str(tmp_path),
                       "--max-extra-resolution", "1 fs", *FAST])  # fmt: skip
        assert status == 0
        out = capsys.readouterr().out
        assert "extra (ps)" in out
        assert "no width adds less than" in out
        png = tmp_path / "fw_cfd.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    def test_plot_file(self, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
        target = tmp_path / "sub" / "widths.png"
        assert main(["fw", "cfd", "--bits", "10", "--plot", str(target), *FAST]) == 0
        assert target.stat().st_size > 1000
        assert "plot:" in capsys.readouterr().out

    def test_bad_options(self, capsys: pytest.CaptureFixture[str]) -> None:
        with pytest.raises(SystemExit) as refused:
            main(["fw", "cfd", "--bits", "3", *FAST])
        assert refused.value.code == 2
        assert "argument --bits: '3' is out of range: allowed integers 4 to 24" in (
            capsys.readouterr().err
        )
        assert main(["fw", "cfd", "--amplitude", "0.5", "0.2", *FAST]) == 2
        assert "--amplitude" in capsys.readouterr().err
        with pytest.raises(SystemExit):
            main(["fw", "cfd", "--max-extra-resolution", "1 mm"])

"""``rfpmt rates`` in-process: JSON payload, table, PNG plot, bad options."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from rfpmt.cli import main
from rfpmt.commands import rates as rates_command
from rfpmt.studies.rates import READOUTS

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def test_json_and_plot(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    status = main(
        [
            "rates",
            "--readout",
            "resistive",
            "--rates",
            "1e4:1e7",
            "--points",
            "4",
            "--hits",
            "1000",
            "--out",
            str(tmp_path),
            "--json",
        ]
    )
    assert status == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload["readout"] == "resistive"
    assert payload["rates_Hz"] == pytest.approx([1e4, 1e5, 1e6, 1e7])
    for key in ("efficiency", "corrupted_fraction", "time_resolution_ps", "position_resolution_mm"):
        assert len(payload[key]) == 4
    assert all(0.0 <= e <= 1.0 for e in payload["efficiency"])
    assert payload["efficiency"][0] > payload["efficiency"][-1]
    assert len(payload["analytic"]["output_paralyzable"]) == 4
    plot = Path(payload["plot"])
    assert plot == tmp_path / "rates-resistive.png"
    assert plot.read_bytes()[:8] == PNG_SIGNATURE
    assert not list(tmp_path.glob("*.part"))


def test_table_with_units(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    argv = ["rates", "--readout", "delay-line", "--rates", "10 kHz:1 MHz", "--points", "2"]
    board = ["--event-builder", "--link-bits-per-tick", "1", "--fifo-depth", "64"]
    status = main([*argv, *board, "--hits", "1000", "--out", str(tmp_path)])
    assert status == 0
    out = capsys.readouterr().out
    assert "efficiency" in out
    assert "event_builder_overflow" in out
    assert "link_max_hit_rate_MHz = 0.9766" in out  # 1 bit x 250 MHz / (4 x 64 bits)
    assert "1e+04" in out
    assert "1e+06" in out
    assert (tmp_path / "rates-delay-line.png").is_file()


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--rates", "1e8:1e3"], "LOW must not exceed HIGH"),
        (["--rates", "1e3"], "LOW:HIGH"),
        (["--rates", "1 mm:1e5"], "frequency"),
        (["--points", "0"], "--points"),
        (["--readout", "wire"], "invalid choice"),
        (["--hits", "5"], "--hits: '5' is out of range: allowed integers 100 to 10000000"),
        (["--rates", "1e3:inf"], "--rates: 'inf' is not a finite number"),
    ],
)
def test_bad_options(argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        main(["rates", *argv])
    assert exit_info.value.code == 2
    assert message in capsys.readouterr().err


def test_readout_choices_are_the_built_in_readouts() -> None:
    # the command names them without importing the study (start-up time)
    assert rates_command.READOUT_CHOICES == READOUTS

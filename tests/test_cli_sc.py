"""``rfpmt sc status|set|ramp|monitor|simulate`` against a simulated crate on a virtual bus."""

from __future__ import annotations

import json
import re
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import pytest
from hepunits import ms, ohm

from rfpmt.cli import main
from rfpmt.io import hdf5
from rfpmt.slow_control import recording
from rfpmt.slow_control.nodes import SimulatedCrate, simulated_crate

pytestmark = pytest.mark.usefixtures("quiet_canopen")


@pytest.fixture
def bus_options() -> Iterator[tuple[list[str], SimulatedCrate]]:
    channel = f"cli-{uuid.uuid4().hex}"
    with simulated_crate(channel, heartbeat_time=20 * ms) as crate:  # wall clock
        # a patient SDO timeout: a VM can hold the simulated crate's thread back for longer than
        # the default 500 ms (seen once in a fresh-clone CI run: "HV supply did not answer")
        yield ["--interface", "virtual", "--channel", channel, "--timeout", "5 s"], crate


def test_status_json(
    bus_options: tuple[list[str], SimulatedCrate], capsys: pytest.CaptureFixture[str]
) -> None:
    options, _ = bus_options
    assert main(["sc", "status", *options, "--json"]) == 0
    payload = json.loads(capsys.readouterr().out)
    assert set(payload["hv"]) == {"photocathode", "MCP-in", "MCP-out", "anode gap"}
    assert payload["rf"]["frequency_Hz"] == 612.25e6
    assert payload["env"]["interlock_closed"] is True


def test_set_then_status_table(
    bus_options: tuple[list[str], SimulatedCrate], capsys: pytest.CaptureFixture[str]
) -> None:
    options, crate = bus_options
    assert main(["sc", "set", "hv.anode gap.voltage", "150 V", *options]) == 0
    assert main(["sc", "set", "hv.anode gap.ramp-rate", "40 V/s", *options]) == 0
    assert main(["sc", "set", "hv.anode gap.trip-current", "20 uA", *options]) == 0
    assert main(["sc", "set", "rf.phase", "12.5 deg", *options]) == 0
    assert main(["sc", "set", "env.pressure-threshold", "2e-6 mbar", *options]) == 0
    assert crate.hv.read(0x2010, 4) == pytest.approx(150.0)
    assert crate.hv.read(0x2013, 4) == pytest.approx(40.0)
    assert crate.hv.read(0x2014, 4) == pytest.approx(20.0)
    assert crate.rf.read(0x2012, 0) == pytest.approx(12.5)
    assert crate.env.read(0x2022, 0) == pytest.approx(2e-6)
    capsys.readouterr()
    assert main(["sc", "status", *options]) == 0
    out = capsys.readouterr().out
    assert "anode gap    150.0" in out
    assert "612.250000 MHz (2449 MHz / 4)" in out


def test_refusals_exit_with_their_status(
    bus_options: tuple[list[str], SimulatedCrate], capsys: pytest.CaptureFixture[str]
) -> None:
    options, _ = bus_options
    # refused by the device: a runtime failure (1); refused on the host: a usage error (2)
    assert main(["sc", "set", "hv.anode gap.voltage", "1 V", *options, "--no-start"]) == 1
    assert "0x08000022" in capsys.readouterr().err  # still PRE-OPERATIONAL
    assert main(["sc", "set", "hv.photocathode.voltage", "9 kV", *options]) == 2
    assert "safety limit allows 0 to 3000 V" in capsys.readouterr().err
    assert main(["sc", "set", "rf.divider", "1", *options]) == 1
    assert "0x06090032" in capsys.readouterr().err
    assert main(["sc", "set", "hv.MCP.voltage", "1 V", *options]) == 2
    assert "not an HV channel" in capsys.readouterr().err
    assert main(["sc", "set", "rf.colour", "1", *options]) == 2
    assert "is not known" in capsys.readouterr().err


def test_ramp_waits_for_the_voltage(
    bus_options: tuple[list[str], SimulatedCrate], capsys: pytest.CaptureFixture[str]
) -> None:
    options, crate = bus_options
    assert main(["sc", "ramp", "anode gap", "30 V", "--rate", "100 V/s", *options]) == 0
    assert "anode gap: 30.0 V" in capsys.readouterr().out
    assert crate.hv.read(0x2011, 4) == pytest.approx(30.0)


def _screen(text: str) -> list[str]:
    """The lines a terminal shows for ``text``: a carriage return overwrites from column 0."""
    lines = []
    for line in text.split("\n"):
        shown: list[str] = []
        for part in line.split("\r"):
            shown[: len(part)] = part
        lines.append("".join(shown).rstrip())
    return [line for line in lines if line]


def test_failed_ramp_closes_the_bar_once_and_reports_once(
    bus_options: tuple[list[str], SimulatedCrate],
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr("sys.stderr.isatty", lambda: True)  # the bar is drawn on a terminal only
    options, crate = bus_options
    assert main(["sc", "set", "hv.anode gap.trip-current", "5 uA", *options]) == 0
    assert main(["sc", "set", "hv.anode gap.trip-time", "10 ms", *options]) == 0
    crate.hv.set_leakage("anode gap", 4e6 * ohm, crate.clock.now())  # trips above 20 V
    capsys.readouterr()
    assert main(["sc", "ramp", "anode gap", "100 V", "--rate", "100 V/s", *options]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    error = r"rfpmt: error: anode gap ramp to 100 V stopped at \d+\.\d V: \['trip'\]"
    assert len(re.findall(error, captured.err)) == 1
    # the bar was drawn (progress went to stderr) ...
    assert re.search(r"\d+/100 \[", captured.err)
    # ... and closed before the error: all a terminal shows at the end is the error, once
    screen = _screen(captured.err)
    assert len(screen) == 1
    assert re.fullmatch(error, screen[0])


def test_monitor_records(
    bus_options: tuple[list[str], SimulatedCrate],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    options, _ = bus_options
    output, traffic = tmp_path / "sc.h5", tmp_path / "sc.blf"
    command = ["sc", "monitor", "--period", "50 ms", "--duration", "120 ms", "--json"]
    assert main([*command, "--output", str(output), "--traffic", str(traffic), *options]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert 2 <= len(lines) <= 4
    assert json.loads(lines[0])["rf"]["locked"] in (True, False)
    with hdf5.open_input(output) as file:
        assert hdf5.table_length(file, "slow_control") == len(lines)
    with can.LogReader(traffic) as reader:
        assert any(frame.arbitration_id == 0x58A for frame in reader)


def test_failed_monitor_leaves_no_files(
    bus_options: tuple[list[str], SimulatedCrate],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    options, crate = bus_options
    iter_samples = recording.iter_samples

    def samples_then_silence(*args: Any) -> Iterator[dict[str, Any]]:
        for number, sample in enumerate(iter_samples(*args)):
            yield sample
            if number == 1:  # two samples recorded, then the HV supply falls silent
                crate.disconnect("hv")

    monkeypatch.setattr(recording, "iter_samples", samples_then_silence)
    output, traffic = tmp_path / "sc.h5", tmp_path / "sc.asc"
    command = ["sc", "monitor", "--period", "20 ms", "--duration", "3 s"]
    files = ["--output", str(output), "--traffic", str(traffic)]
    assert main([*command, *files, *options, "--timeout", "50 ms"]) == 1  # the last --timeout
    assert re.search(r"HV supply \(node 10\) did not answer", capsys.readouterr().err)
    assert list(tmp_path.iterdir()) == []  # neither a partial HDF5 file nor a partial log


def test_simulate_for_a_moment(capsys: pytest.CaptureFixture[str]) -> None:
    channel = f"cli-sim-{uuid.uuid4().hex}"
    assert (
        main(
            [
                "sc",
                "simulate",
                "--interface",
                "virtual",
                "--channel",
                channel,
                "--duration",
                "50 ms",
            ]
        )
        == 0
    )
    assert "HV node 10, RF node 11, environment node 12" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("command", "message"),
    [
        (
            ["sc", "monitor", "--period", "0 s"],
            r"argument --period: '0 s' is out of range: allowed > 0 s",
        ),
        (
            ["sc", "status", "--timeout", "-1 s"],
            r"argument --timeout: '-1 s' is out of range: allowed > 0 s",
        ),
        (
            ["sc", "monitor", "--duration", "-2 s"],
            r"argument --duration: '-2 s' is out of range: allowed >= 0 s",
        ),
        (
            ["sc", "ramp", "MCP-in", "-5 V"],
            r"argument voltage: '-5 V' is out of range: allowed >= 0 V",
        ),
        (["sc", "status", "--sdo-channel", "-1"], r"argument --sdo-channel: '-1' is out of range"),
        (
            ["sc", "ramp", "MCP", "1 V", "2 V", "--rate", "-5 V/s"],
            r"'-5 V/s' is out of range: allowed > 0 V/s",
        ),
        (["sc", "ramp", "MCP-in", "1 V", "--rate", "5 V"], r"'5 V' must be a voltage per second"),
    ],
)
def test_out_of_range_options_are_refused_in_one_line(
    command: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as stop:
        main(command)
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1
    assert re.search(message, err)


def test_sdo_channel_option(
    bus_options: tuple[list[str], SimulatedCrate], capsys: pytest.CaptureFixture[str]
) -> None:
    options, _ = bus_options
    assert main(["sc", "status", *options, "--json", "--sdo-channel", "16"]) == 0
    assert json.loads(capsys.readouterr().out)["rf"]["frequency_Hz"] == 612.25e6
    assert main(["sc", "status", *options, "--sdo-channel", "17"]) == 2
    assert "sdo_channel=17 is not an SDO channel; use 0 to 16" in capsys.readouterr().err


def test_ramp_of_the_mcp_group_needs_two_voltages_and_a_rate(
    bus_options: tuple[list[str], SimulatedCrate], capsys: pytest.CaptureFixture[str]
) -> None:
    options, _ = bus_options
    assert main(["sc", "ramp", "MCP", "800 V", "--rate", "50 V/s", *options]) == 2
    assert "MCP takes two voltages (MCP-in, MCP-out); got 1" in capsys.readouterr().err
    assert main(["sc", "ramp", "MCP", "800 V", "2000 V", *options]) == 2
    assert "ramping the MCP group needs --rate" in capsys.readouterr().err
    assert main(["sc", "ramp", "MCP-in", "800 V", "900 V", *options]) == 2
    assert "MCP-in takes one voltage; got 2" in capsys.readouterr().err

"""Host checks of the MCP differential along trajectories (issue 23, point 1).

The guarded client plans the path of V(MCP-out) - V(MCP-in) from the measured voltages, the set
points, the on states and both ramp rates. Checked here: the path extremes are exact; the
issue's command sequence through ``rfpmt sc`` is refused where its path would reverse-bias the
chevron; a ramp of one MCP channel is slowed to stay behind the other; the MCP group ramps in
lockstep; and random command sequences from several clients keep the invariant at every
integration step of the simulated voltages (hypothesis).
"""

from __future__ import annotations

import contextlib
import logging
import uuid
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from hepunits import kilovolt, ms, s, volt
from hypothesis import HealthCheck, given, settings, target
from hypothesis import strategies as st

from rfpmt.cli import main
from rfpmt.slow_control import devices as can_devices
from rfpmt.slow_control.bus import open_bus
from rfpmt.slow_control.devices import HV_VOLTAGE, SimulatedClock
from rfpmt.slow_control.errors import DeviceRefusedError, SafetyLimitError
from rfpmt.slow_control.limits import GAP_TOLERANCE, ChannelPath, SafetyLimits, gap_range
from rfpmt.slow_control.master import SlowControl
from rfpmt.slow_control.nodes import SimulatedCrate, simulated_crate

MCP_IN, MCP_OUT = 2, 3  # HV sub-indices
LIMITS = SafetyLimits()
LOW, HIGH = LIMITS.mcp_differential


pytestmark = pytest.mark.usefixtures("quiet_canopen")


class GapRecorder:
    """V(MCP-out) - V(MCP-in) and both voltages at the end of every integration step."""

    def __init__(self, crate: SimulatedCrate) -> None:
        self.crate = crate
        self.gaps: list[float] = []
        self.voltages: list[tuple[float, float]] = []
        crate.hv.add_step_listener(self._record)

    def _record(self, t: float) -> None:
        del t
        v_in = float(self.crate.hv.read(HV_VOLTAGE, MCP_IN)) * volt
        v_out = float(self.crate.hv.read(HV_VOLTAGE, MCP_OUT)) * volt
        self.gaps.append(v_out - v_in)
        self.voltages.append((v_in, v_out))

    def clear(self) -> None:
        self.gaps.clear()
        self.voltages.clear()


def _advance(crate: SimulatedCrate, duration: float) -> None:
    """Advance in pieces of 1 s: the model integrates each in its own steps."""
    for _ in range(round(duration / s)):
        crate.advance(1 * s)


# -- exact extremes ------------------------------------------------------------------------------

_volts = st.floats(0, 3500).map(lambda v: v * volt)
_rates = st.floats(1, 100).map(lambda r: r * volt / s)


@given(_volts, _volts, _rates, _volts, _volts, _rates)
def test_gap_range_bounds_and_attains_the_sampled_path(
    in_start: float,
    in_target: float,
    in_rate: float,
    out_start: float,
    out_target: float,
    out_rate: float,
) -> None:
    mcp_in = ChannelPath(in_start, in_target, in_rate)
    mcp_out = ChannelPath(out_start, out_target, out_rate)
    lowest, highest = gap_range(mcp_in, mcp_out)
    end = max(mcp_in.arrival, mcp_out.arrival)
    times = np.linspace(0.0, end, 2001)
    sampled = np.array([mcp_out.at(t) - mcp_in.at(t) for t in times])
    # a bound: no sample outside it (1e-9 V of float rounding)
    assert sampled.min() >= lowest - 1e-9 * volt
    assert sampled.max() <= highest + 1e-9 * volt
    # and tight: between samples the gap moves at most (rate_in + rate_out) * spacing
    slack = (in_rate + out_rate) * (times[1] - times[0]) + 1e-9 * volt
    assert sampled.min() <= lowest + slack
    assert sampled.max() >= highest - slack


def test_a_jump_is_seen_at_its_start_and_after_it() -> None:
    # MCP-out discharging (a trip) while MCP-in holds 800 V: reverse bias at once
    lowest, highest = gap_range(
        ChannelPath(800 * volt, 800 * volt, 10 * volt / s),
        ChannelPath(2000 * volt, 0.0, float("inf")),
    )
    assert [lowest, highest] == pytest.approx([-800 * volt, 1200 * volt])


# -- the issue's sequence through the CLI ---------------------------------------------------------


@pytest.fixture
def options(channel: str, crate: SimulatedCrate) -> list[str]:
    del crate
    return ["--interface", "virtual", "--channel", channel, "--timeout", "5 s"]


def test_issue_sequence_is_refused_where_the_path_reverse_biases(
    crate: SimulatedCrate, options: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    recorder = GapRecorder(crate)
    steps = [
        ("hv.MCP-out.ramp-rate", "5 V/s"),
        ("hv.MCP-out.voltage", "1500 V"),
        ("hv.MCP-out.on", "on"),
        ("hv.MCP-in.ramp-rate", "100 V/s"),
        ("hv.MCP-in.voltage", "800 V"),
    ]
    for setting, value in steps:
        assert main(["sc", "set", setting, value, *options]) == 0
        crate.advance(1 * s)  # the operator types the next command
    capsys.readouterr()
    # MCP-in at 100 V/s would reach 800 V in 8 s, while MCP-out (5 V/s) is below 100 V
    assert main(["sc", "set", "hv.MCP-in.on", "on", *options]) == 2
    error = capsys.readouterr().err
    assert "MCP-in switching on refused: MCP-out - MCP-in would reach -7" in error
    _advance(crate, 20 * s)  # more than the 8 s of MCP-in's ramp that was refused
    assert crate.hv.read(0x2000, MCP_IN) == 0  # never switched on
    assert min(recorder.gaps) >= 0.0
    assert list(recorder.voltages[-1]) == pytest.approx([0.0, 115 * volt])  # 23 s at 5 V/s


def test_ramp_of_mcp_in_follows_a_slow_mcp_out(
    crate: SimulatedCrate, options: list[str], caplog: pytest.LogCaptureFixture
) -> None:
    recorder = GapRecorder(crate)
    for setting, value in [
        ("hv.MCP-out.ramp-rate", "20 V/s"),
        ("hv.MCP-out.voltage", "1500 V"),
        ("hv.MCP-out.on", "on"),
    ]:
        assert main(["sc", "set", setting, value, *options]) == 0
    crate.advance(1 * s)  # MCP-out at 20 V
    command = ["sc", "ramp", "MCP-in", "800 V", "--rate", "100 V/s", "--no-wait", *options]
    with caplog.at_level(logging.WARNING, logger="rfpmt.slow_control.master"):
        assert main(command) == 0
    assert "MCP-in ramps at 20.5 V/s instead of 100 V/s" in caplog.text
    # the fastest safe rate: MCP-in arrives at 800 V as MCP-out passes it (to the bisection's
    # 1e-3 and the GAP_TOLERANCE the check allows)
    rate = float(crate.hv.read(0x2013, MCP_IN))
    assert rate == pytest.approx(20 * 800 / 780, rel=2e-3)
    _advance(crate, 40 * s)
    assert min(recorder.gaps) >= -GAP_TOLERANCE
    assert list(recorder.voltages[-1]) == pytest.approx([800 * volt, 820 * volt])


def test_mcp_group_ramps_in_lockstep(
    crate: SimulatedCrate, options: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    recorder = GapRecorder(crate)
    command = ["sc", "ramp", "MCP", "800 V", "2000 V", "--rate", "50 V/s", "--no-wait"]
    assert main([*command, *options]) == 0
    out = capsys.readouterr().out
    assert "MCP-in: 0.0 V (set 800.0 V, 20 V/s)" in out
    assert "MCP-out: 0.0 V (set 2000.0 V, 50 V/s)" in out
    _advance(crate, 41 * s)
    voltages = np.array(recorder.voltages)
    moving = voltages[:, 1] < 2000 * volt
    # MCP-in stays at 0.4 of MCP-out all the way (REAL32 rates: 1e-6), both arrive together
    np.testing.assert_allclose(voltages[moving, 0], 0.4 * voltages[moving, 1], rtol=1e-6)
    arrivals = [int(np.argmax(voltages[:, n] >= target)) for n, target in ((0, 800), (1, 2000))]
    assert abs(arrivals[0] - arrivals[1]) <= 1  # the same integration step, or the next
    assert min(recorder.gaps) >= 0.0


@pytest.fixture
def client(crate: SimulatedCrate, channel: str) -> Iterator[SlowControl]:
    del crate
    with SlowControl(open_bus("virtual", channel), sdo_channel=1) as client:
        client.wait_for_nodes()
        client.start()
        yield client


def test_mcp_group_refuses_a_path_outside_the_range(
    crate: SimulatedCrate, client: SlowControl
) -> None:
    with pytest.raises(SafetyLimitError, match=r"would reach 2500\.0 V on the way"):
        client.hv.ramp_mcp(0.0, 2.5 * kilovolt, 50 * volt / s)
    with pytest.raises(SafetyLimitError, match=r"MCP-in voltage 1600 V refused"):
        client.hv.ramp_mcp(1.6 * kilovolt, 2 * kilovolt, 50 * volt / s)
    assert crate.hv.read(0x2000, MCP_OUT) == 0  # nothing was sent


# -- random commands from several clients -----------------------------------------------------

_CLIENTS = 3
# hypothesis favours small values; from lists, the larger ones come first, so that the
# voltages move far and the examples are not mostly a few volts
_in_volts = st.sampled_from([1500, 800, 1200, 300, 1000, 500, 0]).map(lambda v: v * volt)
_out_volts = st.sampled_from([3500, 2000, 1500, 2800, 1000, 2400, 500, 0]).map(lambda v: v * volt)
_gap = st.sampled_from([1200, 2000, 600, 2200, 0, -200]).map(lambda v: v * volt)
_rate = st.sampled_from([100.0, 50.0, 25.0, 10.0]).map(lambda r: r * volt / s)
_who = st.integers(0, _CLIENTS - 1)
_channel_volts = st.one_of(
    st.tuples(st.just("MCP-in"), _in_volts), st.tuples(st.just("MCP-out"), _out_volts)
)
_command = st.one_of(
    st.tuples(st.just("voltage"), _who, _channel_volts),
    st.tuples(st.just("rate"), _who, st.sampled_from(["MCP-in", "MCP-out"]), _rate),
    st.tuples(st.just("switch"), _who, st.sampled_from(["MCP-in", "MCP-out"]), st.booleans()),
    st.tuples(st.just("ramp"), _who, _channel_volts, _rate),
    st.tuples(st.just("group"), _who, st.tuples(_in_volts, _gap), _rate),
    st.tuples(st.just("wait"), st.sampled_from([20 * s, 5 * s, 60 * s, 1 * s, 100 * ms])),
)


@pytest.fixture(scope="module")
def shared() -> Iterator[tuple[SimulatedCrate, list[SlowControl], GapRecorder]]:
    channel = f"traj-prop-{uuid.uuid4().hex}"
    with simulated_crate(channel, clock=SimulatedClock(), heartbeat_time=20 * ms) as crate:
        clients = [
            SlowControl(open_bus("virtual", channel), sdo_channel=n + 1, heartbeat_timeout=5 * s)
            for n in range(_CLIENTS)
        ]
        try:
            clients[0].wait_for_nodes()
            clients[0].start()
            yield crate, clients, GapRecorder(crate)
        finally:
            for client in clients:
                client.close()


def _run(client: SlowControl, command: tuple[Any, ...]) -> None:
    kind, *arguments = command
    hv = client.hv
    if kind == "voltage":
        hv.set_voltage(*arguments[0])
    elif kind == "rate":
        hv.set_ramp_rate(*arguments)
    elif kind == "switch":
        hv.switch(*arguments)
    elif kind == "ramp":
        (channel, volts), rate = arguments
        hv.ramp(channel, volts, rate)
    else:
        (mcp_in, gap), rate = arguments
        hv.ramp_mcp(mcp_in, max(0.0, mcp_in + gap), rate)


def _keep_the_differential(
    shared: tuple[SimulatedCrate, list[SlowControl], GapRecorder],
    commands: list[tuple[Any, ...]],
) -> None:
    """Run ``commands``; assert the invariant at every integration step of the voltages."""
    crate, clients, recorder = shared
    crate.hv.reset()  # power-on values: every channel off at 0 V
    recorder.clear()
    for command in commands:
        if command[0] == "wait":
            crate.advance(command[1])
            continue
        client = clients[command[1]]
        with contextlib.suppress(SafetyLimitError, DeviceRefusedError):  # refused: by the
            _run(client, (command[0], *command[2:]))  # host's checks or the device's ratings
    crate.advance(30 * s)  # what was commanded last plays out
    gaps = np.array(recorder.gaps)
    if gaps.size:
        # steer the search towards the edges of the range (hypothesis' targeted search)
        target(float(-gaps.min() / volt), label="reverse bias (V)")
        target(float(gaps.max() / volt), label="MCP differential (V)")
        # never reverse biased, never over the differential (the host's checks allow
        # GAP_TOLERANCE for REAL32 rounding; the 5 V slack of the issue is not needed)
        assert gaps.min() >= LOW - GAP_TOLERANCE
        assert gaps.max() <= HIGH + GAP_TOLERANCE
        voltages = np.array(recorder.voltages)
        assert voltages[:, 0].max() <= LIMITS.max_voltage["MCP-in"]
        assert voltages[:, 1].max() <= LIMITS.max_voltage["MCP-out"]


_PROPERTY = settings(
    max_examples=30,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


@_PROPERTY
@given(commands=st.lists(_command, min_size=3, max_size=12))
def test_random_commands_of_several_clients_keep_the_differential(
    shared: tuple[SimulatedCrate, list[SlowControl], GapRecorder],
    commands: list[tuple[Any, ...]],
) -> None:
    _keep_the_differential(shared, commands)


@_PROPERTY
@given(commands=st.lists(_command, min_size=3, max_size=12))
def test_the_host_alone_keeps_the_differential(
    shared: tuple[SimulatedCrate, list[SlowControl], GapRecorder],
    commands: list[tuple[Any, ...]],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # the supply without its MCP group (every channel ramps as commanded, as before issue 23):
    # what keeps the invariant is then the host's trajectory checks alone
    monkeypatch.setattr(can_devices, "group_move", lambda _start, wanted, _differential: wanted)
    _keep_the_differential(shared, commands)

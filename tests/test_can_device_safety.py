"""Protection in the HV supply and RF driver models (issue 23): the detector's ratings and the
MCP group, checked on every integration step of the simulated voltages."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import can
import canopen
import pytest
from canopen.sdo.exceptions import SdoAbortedError
from hepunits import ms, ohm, s, volt
from hypothesis import given, settings
from hypothesis import strategies as st

from rfpmt.slow_control import devices as dev
from rfpmt.slow_control.devices import SimulatedClock
from rfpmt.slow_control.errors import DeviceStateError, SetValueLimitError
from rfpmt.slow_control.nodes import SimulatedCrate, simulated_crate
from rfpmt.slow_control.object_dictionary import (
    DEVICE_NODE_IDS,
    device_defaults,
    eds_path,
    load_object_dictionary,
)

IN, OUT = dev.MCP_IN, dev.MCP_OUT
#: sampling slack of the issue's acceptance (V): the invariant itself holds to rounding
SLACK = 5.0
#: rounding of the group's arithmetic (V): a few ulps of kV values
ROUNDING = 1e-9


def _hv() -> dev.HvSupply:
    hv = dev.HvSupply(device_defaults(load_object_dictionary("hv")))
    hv.advance_to(0.0)
    return hv


@dataclass
class Trace:
    """Every integration step of an HV model: time and the four voltages (V)."""

    hv: dev.HvSupply
    steps: list[tuple[float, tuple[float, ...]]] = field(default_factory=list)
    emcy: list[tuple[int, bytes]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.hv.add_step_listener(self._record)
        self.hv.add_emcy_listener(lambda code, data: self.emcy.append((code, data)))

    def _record(self, t: float) -> None:
        self.steps.append((t, tuple(ch.voltage / volt for ch in self.hv.channels)))

    def gaps(self) -> list[float]:
        """V(MCP-out) - V(MCP-in) at every step (V)."""
        return [v[OUT - 1] - v[IN - 1] for _, v in self.steps]


def _write(hv: dev.HvSupply, t: float, index: int, channel: int, value: float) -> None:
    hv.write_at(t, index, channel, value)


def _switch_on(hv: dev.HvSupply, t: float, channel: int, voltage: float, rate: float) -> None:
    _write(hv, t, dev.HV_RAMP_RATE, channel, rate)
    _write(hv, t, dev.HV_VOLTAGE_SET, channel, voltage)
    _write(hv, t, dev.HV_COMMAND, channel, 1)


# -- group_move, the constraint itself -------------------------------------------------------------


class TestGroupMove:
    def test_basic(self) -> None:
        # allowed moves are taken whole
        assert dev.group_move((100.0, 300.0), (110.0, 305.0), 1000.0) == (110.0, 305.0)
        # MCP-in rising faster than MCP-out from equal voltages: it follows MCP-out
        assert dev.group_move((100.0, 100.0), (110.0, 100.5), 1000.0) == (100.5, 100.5)
        # MCP-out rising beyond the differential: it stops at it
        assert dev.group_move((0.0, 195.0), (0.0, 210.0), 200.0) == (0.0, 200.0)

    def test_moving_apart_both_ways_takes_the_common_fraction(self) -> None:
        # MCP-in down 10, MCP-out up 10, gap 190 of 200: half of each move
        a, b = dev.group_move((100.0, 290.0), (90.0, 300.0), 200.0)
        assert (a, b) == pytest.approx((95.0, 295.0))

    def test_never_worsens_a_gap_already_outside(self) -> None:
        assert dev.group_move((100.0, 90.0), (120.0, 80.0), 200.0) == (100.0, 90.0)
        assert dev.group_move((100.0, 90.0), (95.0, 90.0), 200.0) == (95.0, 90.0)

    @given(
        st.tuples(st.floats(0, 3000), st.floats(0, 500)),
        st.tuples(st.floats(-5, 5), st.floats(-5, 5)),
        st.floats(1, 3000),
    )
    def test_result_in_range_and_between_start_and_wish(
        self, start: tuple[float, float], move: tuple[float, float], differential: float
    ) -> None:
        a0 = start[0]
        b0 = a0 + min(start[1], differential)
        wish = (a0 + move[0], b0 + move[1])
        a, b = dev.group_move((a0, b0), wish, differential)
        assert -ROUNDING <= b - a <= differential + ROUNDING * differential
        assert min(a0, wish[0]) <= a <= max(a0, wish[0])
        assert min(b0, wish[1]) <= b <= max(b0, wish[1])


# -- ratings -----------------------------------------------------------------------------------


def test_power_on_ratings_are_the_detectors() -> None:
    hv = _hv()
    limits = [hv.read(dev.HV_VOLTAGE_LIMIT, n) for n in range(1, 5)]
    assert limits == pytest.approx([3000.0, 1500.0, 3500.0, 500.0], rel=1e-15)
    assert {hv.read(dev.HV_RAMP_LIMIT, n) for n in range(1, 5)} == {100.0}
    assert {hv.read(dev.HV_CURRENT_LIMIT, n) for n in range(1, 5)} == {100.0}
    assert hv.read(dev.HV_MCP_DIFFERENTIAL, 0) == pytest.approx(2000.0, rel=1e-15)
    rf = dev.RfDriver(device_defaults(load_object_dictionary("rf")))
    assert rf.read(dev.RF_AMPLITUDE_LIMIT, 0) == 30.0


@pytest.mark.parametrize(
    ("index", "channel", "value", "match"),
    [
        (dev.HV_VOLTAGE_SET, 1, 10000.0, "photocathode: 10000 V is above the channel's limit 3000"),
        (dev.HV_VOLTAGE_SET, IN, 1500.5, "MCP-in: 1500.5 V is above the channel's limit 1500"),
        (dev.HV_RAMP_RATE, OUT, 500.0, "MCP-out: 500 V/s is above the channel's limit 100"),
        (dev.HV_TRIP_CURRENT, 4, 150.0, "anode gap: 150 uA is above the channel's limit 100"),
    ],
)
def test_set_values_beyond_the_ratings_are_refused(
    index: int, channel: int, value: float, match: str
) -> None:
    hv = _hv()
    before = hv.read(index, channel)
    with pytest.raises(SetValueLimitError, match=match) as error:
        _write(hv, 0.0, index, channel, value)
    assert error.value.too_high
    assert hv.read(index, channel) == before
    assert int(hv.read(dev.HV_STATUS, channel)) & dev.HV_INPUT_ERROR


def test_rf_amplitude_beyond_its_rating_is_refused_and_a_lower_limit_clamps() -> None:
    rf = dev.RfDriver(device_defaults(load_object_dictionary("rf")))
    rf.write_at(0.0, dev.RF_AMPLITUDE_SET, 0, 30.0)
    with pytest.raises(SetValueLimitError, match="40 V is above the limit 30 V"):
        rf.write_at(0.0, dev.RF_AMPLITUDE_SET, 0, 40.0)
    rf.write_at(0.0, dev.RF_AMPLITUDE_LIMIT, 0, 20.0)
    assert rf.read(dev.RF_AMPLITUDE_SET, 0) == 20.0


def test_lowering_a_rating_clamps_and_never_cuts_under_a_live_channel() -> None:
    hv = _hv()
    _switch_on(hv, 0.0, 1, 1000.0, 100.0)
    hv.advance_to(11 * s)
    with pytest.raises(SetValueLimitError, match="voltage limit 900 V is below the present"):
        _write(hv, 11 * s, dev.HV_VOLTAGE_LIMIT, 1, 900.0)
    _write(hv, 11 * s, dev.HV_RAMP_LIMIT, 1, 50.0)
    assert hv.read(dev.HV_RAMP_RATE, 1) == 50.0
    _write(hv, 11 * s, dev.HV_VOLTAGE_LIMIT, 1, 1200.0)  # above the set value: kept
    assert hv.read(dev.HV_VOLTAGE_SET, 1) == pytest.approx(1000.0, rel=1e-15)
    _write(hv, 11 * s, dev.HV_CURRENT_LIMIT, 1, 20.0)
    assert hv.read(dev.HV_TRIP_CURRENT, 1) == 20.0


def test_current_above_the_current_limit_trips_at_once() -> None:
    hv = _hv()
    trace = Trace(hv)
    _switch_on(hv, 0.0, 1, 1000.0, 100.0)
    _write(hv, 0.0, dev.HV_TRIP_TIME, 1, 10000)  # 10 s: the trip time would not trip it
    hv.advance_to(11 * s)
    hv.set_leakage(1, 5e6 * ohm, 11 * s)  # 200 uA > 100 uA current limit
    hv.advance_to(11 * s + 2 * dev.HvSupply.step)
    assert int(hv.read(dev.HV_STATUS, 1)) & dev.HV_TRIP
    assert trace.emcy == [(dev.EMCY_OVER_CURRENT, bytes([1]))]


# -- the MCP group -----------------------------------------------------------------------------


def test_issue_sequence_mcp_in_follows_a_slow_mcp_out() -> None:
    """Issue 23, 1: MCP-out at 5 V/s, then MCP-in at 100 V/s; scaled to 100 V / 80 V."""
    hv = _hv()
    trace = Trace(hv)
    _switch_on(hv, 0.0, OUT, 100.0, 5.0)
    _switch_on(hv, 0.0, IN, 80.0, 100.0)
    hv.advance_to(10 * s)
    assert min(trace.gaps()) >= -ROUNDING  # never reverse biased, not even by rounding
    # MCP-in waits for MCP-out: both at 50 V after 10 s, MCP-in held
    assert hv.read(dev.HV_VOLTAGE, IN) == pytest.approx(50.0, rel=1e-9)
    assert int(hv.read(dev.HV_STATUS, IN)) & dev.HV_HELD
    assert hv.error_register == dev.ERROR_GENERIC | dev.ERROR_VOLTAGE
    assert trace.emcy == [(dev.EMCY_GROUP_HELD, bytes([IN, dev.HELD_REVERSE]))]
    hv.advance_to(21 * s)
    assert hv.read(dev.HV_VOLTAGE, IN) == pytest.approx(80.0)
    assert hv.read(dev.HV_VOLTAGE, OUT) == pytest.approx(100.0)
    assert not int(hv.read(dev.HV_STATUS, IN)) & dev.HV_HELD
    assert int(hv.read(dev.HV_EVENTS, IN)) & dev.HV_HELD  # latched
    assert trace.emcy[-1] == (dev.EMCY_RESET, b"")
    assert hv.error_register == 0


def test_mcp_in_on_with_mcp_out_off_stays_at_zero() -> None:
    """Issue 23, 2: MCP-in on at 1500 V with MCP-out off."""
    hv = _hv()
    trace = Trace(hv)
    _switch_on(hv, 0.0, IN, 1500.0, 100.0)
    hv.advance_to(5 * s)
    assert hv.read(dev.HV_VOLTAGE, IN) == 0.0
    assert hv.read(dev.HV_STATUS, IN) == dev.HV_ON | dev.HV_HELD
    assert trace.emcy == [(dev.EMCY_GROUP_HELD, bytes([IN, dev.HELD_REVERSE]))]
    steps = len(trace.steps)
    hv.advance_to(100 * s)  # nothing can move: one step, not 95,000
    assert len(trace.steps) <= steps + 1
    _switch_on(hv, 100 * s, OUT, 1600.0, 100.0)  # now both rise, MCP-in behind MCP-out
    hv.advance_to(120 * s)
    assert min(trace.gaps()) >= -ROUNDING
    assert hv.read(dev.HV_VOLTAGE, IN) == pytest.approx(1500.0)
    assert hv.read(dev.HV_VOLTAGE, OUT) == pytest.approx(1600.0)


def test_mcp_out_off_ramps_both_down() -> None:
    hv = _hv()
    trace = Trace(hv)
    _switch_on(hv, 0.0, OUT, 200.0, 100.0)
    _switch_on(hv, 0.0, IN, 160.0, 100.0)
    hv.advance_to(3 * s)
    _write(hv, 3 * s, dev.HV_RAMP_RATE, IN, 20.0)  # MCP-in comes down slower than MCP-out
    _write(hv, 3 * s, dev.HV_COMMAND, OUT, 0)
    assert hv.read(dev.HV_COMMAND, IN) == 0  # the group switches off together
    hv.advance_to(4 * s)  # MCP-out (100 V/s) has caught up with MCP-in (20 V/s) at 3.5 s
    assert hv.read(dev.HV_VOLTAGE, IN) == pytest.approx(140.0)
    assert hv.read(dev.HV_VOLTAGE, OUT) == pytest.approx(140.0)  # held to MCP-in
    assert int(hv.read(dev.HV_STATUS, OUT)) & dev.HV_HELD
    hv.advance_to(12 * s)
    assert (hv.read(dev.HV_VOLTAGE, IN), hv.read(dev.HV_VOLTAGE, OUT)) == (0.0, 0.0)
    assert min(trace.gaps()) >= -ROUNDING


def test_mcp_out_waits_at_the_differential() -> None:
    hv = _hv()
    trace = Trace(hv)
    _switch_on(hv, 0.0, OUT, 3000.0, 100.0)
    hv.advance_to(25 * s)
    assert hv.read(dev.HV_VOLTAGE, OUT) == pytest.approx(2000.0)
    assert trace.emcy == [(dev.EMCY_GROUP_HELD, bytes([OUT, dev.HELD_DIFFERENTIAL]))]
    _switch_on(hv, 25 * s, IN, 1200.0, 100.0)
    hv.advance_to(45 * s)
    assert hv.read(dev.HV_VOLTAGE, OUT) == pytest.approx(3000.0)
    assert max(trace.gaps()) <= 2000.0 * (1 + ROUNDING)
    with pytest.raises(SetValueLimitError, match="differential limit 1000 V is below"):
        _write(hv, 45 * s, dev.HV_MCP_DIFFERENTIAL, 0, 1000.0)


def test_a_trip_in_the_group_discharges_both_together() -> None:
    hv = _hv()
    trace = Trace(hv)
    _switch_on(hv, 0.0, OUT, 1200.0, 100.0)
    _switch_on(hv, 0.0, IN, 1000.0, 100.0)
    hv.advance_to(13 * s)
    _write(hv, 13 * s, dev.HV_TRIP_CURRENT, OUT, 5.0)  # 1200 V on 200 MOhm: 6 uA, trips
    hv.advance_to(14 * s)
    assert int(hv.read(dev.HV_STATUS, OUT)) & dev.HV_TRIP
    assert hv.read(dev.HV_COMMAND, IN) == 0
    assert hv.read(dev.HV_VOLTAGE, IN) < 1.0  # discharged in 1 s = 20 time constants
    gaps = trace.gaps()
    assert min(gaps) >= -ROUNDING
    with pytest.raises(DeviceStateError, match=r"trip of MCP-out \(MCP group\) is latched"):
        _write(hv, 14 * s, dev.HV_COMMAND, IN, 1)


# -- the property: random commands from several clients, the invariant on every step ------------


@dataclass(frozen=True)
class Command:
    """One client's command at ``delay`` (ns) after the previous one."""

    client: int
    delay: float
    action: str
    channel: int
    value: float


ACTIONS = (
    "voltage",
    "on",
    "off",
    "ramp",
    "trip",
    "clear",
    "interlock",
    "leak",
    "differential",
    "limit",
    "reset",
)
commands = st.builds(
    Command,
    client=st.integers(0, 3),
    delay=st.sampled_from([0.0, 1 * ms, 37 * ms, 0.3 * s, 1.1 * s]),
    action=st.sampled_from(ACTIONS),
    channel=st.sampled_from([IN, OUT, IN, OUT, 1, 4]),
    value=st.floats(0.0, 1.0),
)


def _apply(hv: dev.HvSupply, t: float, command: Command) -> None:
    """Carry out one command as a client would; refusals are the device's right."""
    n, x = command.channel, command.value
    ch = hv.channels[n - 1]
    try:
        if command.action == "voltage":  # 0 to 120 % of the rating: some are refused
            _write(hv, t, dev.HV_VOLTAGE_SET, n, round(1.2 * x * ch.voltage_limit / volt, 1))
        elif command.action in ("on", "off"):
            _write(hv, t, dev.HV_COMMAND, n, int(command.action == "on"))
        elif command.action == "ramp":
            _write(hv, t, dev.HV_RAMP_RATE, n, 1.0 + 499.0 * x)
        elif command.action == "trip":
            _write(hv, t, dev.HV_TRIP_CURRENT, n, 0.1 + 10.0 * x)
        elif command.action == "clear":
            _write(hv, t, dev.HV_EVENTS, n, dev.HV_TRIP | dev.HV_INPUT_ERROR)
        elif command.action == "interlock":
            hv.set_interlock(x > 0.3, t)
        elif command.action == "leak":
            hv.set_leakage(n, 1e6 * ohm if x < 0.2 else math.inf, t)
        elif command.action == "limit":  # a voltage rating changed while the channel may be on
            _write(hv, t, dev.HV_VOLTAGE_LIMIT, n, round(3500.0 * x, 1))
        elif command.action == "reset":  # NMT reset node, mid-ramp or not: power-on state
            hv.advance_to(t)
            hv.reset()
        else:  # a lower differential makes the group's limit bite at low voltages
            _write(hv, t, dev.HV_MCP_DIFFERENTIAL, 0, 5.0 + 2000.0 * x)
    except (SetValueLimitError, DeviceStateError):
        pass


@settings(max_examples=120)
@given(st.lists(commands, min_size=1, max_size=25))
def test_random_commands_never_break_the_mcp_range_nor_a_rating(sequence: list[Command]) -> None:
    hv = _hv()
    _write(hv, 0.0, dev.HV_MCP_DIFFERENTIAL, 0, 300.0)  # reachable within a few seconds
    for n in range(1, 5):  # fast ramps: a sequence reaches the limits it tests
        _write(hv, 0.0, dev.HV_RAMP_LIMIT, n, 500.0)
    bad: list[str] = []
    worst = [0.0]  # the most negative gap seen (V)

    def check(t: float) -> None:
        mcp_in, mcp_out = hv.mcp_pair
        gap = (mcp_out.voltage - mcp_in.voltage) / volt
        worst[0] = min(worst[0], gap)
        # the invariant to rounding, at both ends (the acceptance's 5 V slack is for sampling)
        if not -ROUNDING <= gap <= hv.mcp_differential / volt * (1 + ROUNDING):
            bad.append(f"t = {t / s:.3f} s: gap {gap:.3f} V")
        for number, ch in enumerate(hv.channels, start=1):
            if ch.voltage > ch.voltage_limit:
                bad.append(f"t = {t / s:.3f} s: channel {number} at {ch.voltage / volt} V")

    hv.add_step_listener(check)
    t = 0.0
    for command in sequence:
        t += command.delay
        _apply(hv, t, command)
        check(t)
    hv.advance_to(t + 2 * s)
    assert bad == []
    assert worst[0] >= -ROUNDING  # the gap holds to rounding, far inside the acceptance slack


# -- over CAN: a bare canopen master (issue 23, 2) ------------------------------------------------


@pytest.fixture
def bare_master(
    quiet_canopen: None, channel: str
) -> Iterator[tuple[SimulatedCrate, dict[str, canopen.RemoteNode]]]:
    """The crate on a virtual bus and a plain canopen master, its nodes from the EDS files."""
    del quiet_canopen
    with simulated_crate(channel, clock=SimulatedClock()) as crate:
        network = canopen.Network(can.Bus(interface="virtual", channel=channel))
        network.connect()
        try:
            nodes = {
                device: network.add_node(DEVICE_NODE_IDS[device], str(eds_path(device)))
                for device in ("hv", "rf")
            }
            for node in nodes.values():
                node.sdo.RESPONSE_TIMEOUT = 2.0
            yield crate, nodes
        finally:
            network.disconnect()


def _abort_code(action: Callable[[], object]) -> int:
    with pytest.raises(SdoAbortedError) as error:
        action()
    return int(error.value.code)


def _measured_gaps(crate: SimulatedCrate, hv: canopen.RemoteNode, duration: float) -> list[float]:
    """Advance the crate in 100 ms steps; V(out) - V(in) read over SDO after each (V)."""
    gaps = []
    for _ in range(round(duration / (100 * ms))):
        crate.advance(100 * ms)
        gaps.append(hv.sdo[0x2011][OUT].raw - hv.sdo[0x2011][IN].raw)
    return gaps


def test_bare_master_cannot_reverse_bias_nor_over_volt(
    bare_master: tuple[SimulatedCrate, dict[str, canopen.RemoteNode]],
) -> None:
    crate, nodes = bare_master
    hv, rf = nodes["hv"], nodes["rf"]
    steps: list[float] = []

    def record(t: float) -> None:
        del t
        mcp_in, mcp_out = crate.hv.mcp_pair
        steps.append((mcp_out.voltage - mcp_in.voltage) / volt)

    crate.hv.add_step_listener(record)
    hv.nmt.state = "OPERATIONAL"
    rf.nmt.state = "OPERATIONAL"
    # MCP-in on at 1500 V with MCP-out off: accepted, held at 0 V
    hv.sdo[0x2013][IN].raw = 100.0
    hv.sdo[0x2010][IN].raw = 1500.0
    hv.sdo[0x2000][IN].raw = 1
    gaps = _measured_gaps(crate, hv, 3 * s)
    assert min(gaps) >= -SLACK
    assert min(steps) >= -ROUNDING
    assert hv.sdo[0x2011][IN].raw == 0.0
    assert hv.sdo[0x2001][IN].raw & dev.HV_HELD
    hv.sdo[0x1001].raw  # noqa: B018  (a round trip: the EMCY sent before it has arrived)
    (emcy,) = [e for e in hv.emcy.log if e.code == dev.EMCY_GROUP_HELD]
    assert emcy.data[:2] == bytes([IN, dev.HELD_REVERSE])
    assert emcy.register == hv.sdo[0x1001].raw == dev.ERROR_GENERIC | dev.ERROR_VOLTAGE
    assert hv.sdo[0x1003][1].raw == dev.EMCY_GROUP_HELD | IN << 16
    # the issue's sequence 1 then: MCP-out at 5 V/s; MCP-in follows it
    hv.sdo[0x2013][OUT].raw = 5.0
    hv.sdo[0x2010][OUT].raw = 1500.0
    hv.sdo[0x2000][OUT].raw = 1
    gaps = _measured_gaps(crate, hv, 4 * s)
    assert min(gaps) >= -SLACK
    assert min(steps) >= -ROUNDING
    assert hv.sdo[0x2011][IN].raw == pytest.approx(20.0, rel=1e-6)
    # beyond the detector's ratings: refused by the device
    assert _abort_code(lambda: setattr(hv.sdo[0x2010][1], "raw", 10000.0)) == 0x06090031
    assert _abort_code(lambda: setattr(hv.sdo[0x2013][1], "raw", 500.0)) == 0x06090031
    assert _abort_code(lambda: setattr(rf.sdo[0x2010], "raw", 40.0)) == 0x06090031
    assert hv.sdo[0x2010][1].raw == 0.0
    assert rf.sdo[0x2010].raw == 0.0
    # the ratings themselves change in PRE-OPERATIONAL only
    assert _abort_code(lambda: setattr(hv.sdo[0x2030][1], "raw", 10000.0)) == 0x08000022
    hv.nmt.state = "PRE-OPERATIONAL"
    hv.sdo[0x2030][1].raw = 4000.0
    assert _abort_code(lambda: setattr(hv.sdo[0x2010][1], "raw", 3500.0)) == 0x08000022
    hv.nmt.state = "OPERATIONAL"
    hv.sdo[0x2010][1].raw = 3500.0
    assert max(ch.voltage / volt for ch in crate.hv.channels) <= 1500.0

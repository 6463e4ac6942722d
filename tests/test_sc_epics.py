"""The EPICS bridge against the simulated crate, read and written by caproto's CA client."""

from __future__ import annotations

import time
from collections.abc import Iterator
from dataclasses import replace
from typing import Any

import pytest
from hepunits import kelvin, microampere, ms, ohm, s, volt

from rfpmt.slow_control.devices import CELSIUS_ZERO
from rfpmt.slow_control.epics_pvs import SEVERITIES, Alarm, Pv, alarm_of, pv_table
from rfpmt.slow_control.limits import GAP_TOLERANCE, SafetyLimits
from rfpmt.slow_control.nodes import SimulatedCrate

caproto_client = pytest.importorskip("caproto.sync.client", reason="caproto is in the test group")
from caproto import AlarmStatus, ErrorResponseReceived
from caproto.threading import client as threading_client
from epics_bridge import (
    PERIOD,
    PREFIX,
    THRESHOLDS,
    serve_bridge,
    tap_uploads,
    wait_cycles,
    wait_for,
)

from rfpmt.slow_control.epics_server import EpicsBridge, read_device

pytestmark = pytest.mark.usefixtures("quiet_canopen")


@pytest.fixture
def bridge(
    crate: SimulatedCrate, channel: str, monkeypatch: pytest.MonkeyPatch
) -> Iterator[EpicsBridge]:
    del crate
    with serve_bridge(channel, monkeypatch.setenv) as served:
        yield served.bridge


def read(name: str, data_type: str = "time") -> Any:
    return caproto_client.read(PREFIX + name, data_type=data_type, timeout=5.0, repeater=False)


def write(name: str, value: Any) -> None:
    caproto_client.write(PREFIX + name, value, notify=True, timeout=5.0, repeater=False)


def test_every_pv_reads_with_its_units_and_limits(bridge: EpicsBridge) -> None:
    readings = {device: read_device(bridge.master, device) for device in ("hv", "rf", "env")}
    alarmed = set()
    for pv in bridge.pvs:
        response = read(pv.name, "control")
        if pv.device in readings:
            value = pv.get(readings[pv.device])
            assert response.metadata.severity == SEVERITIES[alarm_of(pv, value)[1]], pv.name
        if response.metadata.severity:
            alarmed.add(pv.name)
        if pv.device in readings and pv.record in ("ai", "ao", "longin", "longout"):
            expected = pv.get(readings[pv.device])
            assert response.data[0] == pytest.approx(expected, rel=1e-6, abs=1e-9), pv.name
        elif pv.states:
            assert list(response.metadata.enum_strings) == [n.encode() for n, _ in pv.states]
    assert read("Heartbeat").data[0] >= 1
    assert alarmed == {"RF:Lock"}  # at rest only the PLL of the RF driver, off, is unlocked
    vset = read("HV:MCPIn:VSet", "control").metadata
    assert vset.units == b"V"
    assert (vset.lower_ctrl_limit, vset.upper_ctrl_limit) == (0.0, 1500.0)  # safety limit
    assert vset.upper_disp_limit == 3000.0  # EDS range
    assert vset.precision == 1
    freq = read("RF:Freq")
    assert freq.data[0] == pytest.approx(612.25e6)
    assert abs(freq.metadata.timestamp - time.time()) < 5.0
    status = read("HV:PC:Status", "control")
    assert b"Trip" in status.metadata.enum_strings


def test_a_put_goes_through_the_master_and_ramps(
    bridge: EpicsBridge, crate: SimulatedCrate
) -> None:
    write("HV:Gap:RampRate", 50.0)
    write("HV:Gap:VSet", 100.0)
    write("HV:Gap:On", "On")
    assert crate.hv.read(0x2010, 4) == pytest.approx(100.0)
    seen: list[float] = []
    for _ in range(5):
        crate.advance(0.4 * s)
        before = bridge.cycles
        wait_for(lambda b=before: bridge.cycles > b + 1)
        seen.append(float(read("HV:Gap:VMon").data[0]))
    assert seen == sorted(seen)
    assert seen[0] == pytest.approx(20.0, abs=0.5)
    assert seen[-1] == pytest.approx(100.0, abs=0.5)
    assert read("HV:Gap:Status", "control").data[0] in (1, 2)


def test_a_refused_put_fails_and_leaves_the_pv(
    bridge: EpicsBridge, crate: SimulatedCrate, caplog: pytest.LogCaptureFixture
) -> None:
    write("HV:MCPIn:VSet", 200.0)
    with pytest.raises(ErrorResponseReceived, match="safety limit allows 0 to 1500 V"):
        write("HV:MCPIn:VSet", 2000.0)  # above the 1500 V safety limit
    # the reason once, as the bridge's warning; not caproto's traceback of a server error
    assert [(r.name, r.levelname) for r in caplog.records if "2000" in r.getMessage()] == [
        ("rfpmt.slow_control.epics_server", "WARNING")
    ]
    assert crate.hv.read(0x2010, 2) == pytest.approx(200.0)
    assert read("HV:MCPIn:VSet").data[0] == pytest.approx(200.0)
    last = bytes(read("LastError").data).rstrip(b"\0").decode()
    assert last.startswith("HV:MCPIn:VSet = 2000.0 refused")
    assert last == bridge.last_error
    assert "safety limit allows 0 to 1500 V" in last


def test_a_put_the_device_refuses_fails(bridge: EpicsBridge, crate: SimulatedCrate) -> None:
    with pytest.raises(ErrorResponseReceived):
        write("RF:Divider", 1)  # below the EDS range: the device aborts the SDO download
    assert "0x06090032" in bridge.last_error
    assert read("RF:Divider").data[0] == 4
    assert crate.rf.read(0x2001, 0) == 4


def test_a_trip_raises_a_major_alarm(bridge: EpicsBridge, crate: SimulatedCrate) -> None:
    bridge.master.hv.set_trip("anode gap", 5 * microampere, 10 * ms)
    crate.hv.set_leakage("anode gap", 4e6 * ohm, crate.clock.now())  # trips above 20 V
    bridge.master.hv.set_ramp_rate("anode gap", 100 * volt / s)
    bridge.master.hv.set_voltage("anode gap", 100 * volt)
    bridge.master.hv.switch("anode gap", True)
    assert read("HV:Gap:Trip").metadata.severity == 0
    crate.advance(1 * s)
    wait_for(lambda: read("HV:Gap:Trip").data[0] == 1)
    trip = read("HV:Gap:Trip")
    assert trip.metadata.severity == 2  # MAJOR
    assert read("HV:Gap:Status").metadata.severity == 2


def test_node_loss_makes_its_pvs_invalid_and_others_stay(
    bridge: EpicsBridge, crate: SimulatedCrate
) -> None:
    assert read("RF:Conn").data[0] == 1
    crate.disconnect("rf")
    wait_for(lambda: read("RF:Lock").metadata.severity == 3)  # INVALID
    assert read("RF:Conn").data[0] == 0  # Lost
    assert read("HV:PC:VMon").metadata.severity == 0
    with pytest.raises(ErrorResponseReceived):
        write("RF:Phase", 10.0)
    assert "heartbeat lost" in bridge.last_error


def test_a_lost_node_recovers(bridge: EpicsBridge, crate: SimulatedCrate) -> None:
    assert "rf" not in bridge.lost
    node = crate.nodes["rf"]
    network = node.network
    crate.disconnect("rf")
    wait_for(lambda: read("RF:Conn").data[0] == 0)
    assert bridge.lost == {"rf"}
    node.associate_network(network)
    node.boot(20 * ms)  # power cycled: PRE-OPERATIONAL; the bridge starts it again
    wait_for(lambda: read("RF:Conn").data[0] == 1)
    assert read("RF:Freq").metadata.severity == 0  # valid again
    wait_for(lambda: node.nmt.state == "OPERATIONAL")
    write("RF:Phase", 10.0)
    assert crate.rf.read(0x2012, 0) == pytest.approx(10.0)


def test_a_monitor_follows_a_ramp(bridge: EpicsBridge, crate: SimulatedCrate) -> None:
    context = threading_client.Context()
    (pv,) = context.get_pvs(PREFIX + "HV:PC:VMon", timeout=5.0)
    pv.wait_for_connection(timeout=5.0)
    updates: list[tuple[float, float]] = []
    subscription = pv.subscribe(data_type="time")

    def on_update(sub: Any, response: Any) -> None:
        del sub
        updates.append((response.metadata.timestamp, float(response.data[0])))

    subscription.add_callback(on_update)  # held by a weak reference: keep on_update alive
    try:
        write("HV:PC:RampRate", 100.0)
        write("HV:PC:VSet", 300.0)
        write("HV:PC:On", 1)
        for _ in range(6):
            crate.advance(0.5 * s)
            before = bridge.cycles
            wait_for(lambda b=before: bridge.cycles > b + 1)
        wait_for(lambda: bool(updates) and updates[-1][1] == pytest.approx(300.0))
    finally:
        subscription.clear()
        context.disconnect()
    values = [value for _, value in updates]
    assert values == sorted(values)
    assert len({round(v) for v in values if 0 < v < 300}) >= 4  # seen on the way up
    times = [stamp for stamp, _ in updates]
    assert times == sorted(times)


def test_a_warm_rack_warns_then_opens_the_interlock(
    bridge: EpicsBridge, crate: SimulatedCrate
) -> None:
    def settle(temperature: float) -> Any:
        crate.env.set_temperature_target(
            "rack", temperature * kelvin + CELSIUS_ZERO, crate.clock.now()
        )
        crate.advance(3600 * s)
        before = bridge.cycles
        wait_for(lambda: bridge.cycles > before + 1)
        return read("ENV:TRack").metadata

    warm = settle(THRESHOLDS["temperature"] - 2.0)  # above HIGH = threshold - 5 degC
    assert (AlarmStatus(warm.status), warm.severity) == (AlarmStatus.HIGH, 1)
    assert read("ENV:Interlock").data[0] == 1  # still closed
    hot = settle(THRESHOLDS["temperature"] + 5.0)
    assert (AlarmStatus(hot.status), hot.severity) == (AlarmStatus.HIHI, 2)
    chain = read("ENV:Interlock").metadata
    assert read("ENV:Interlock").data[0] == 0
    assert (AlarmStatus(chain.status), chain.severity) == (AlarmStatus.STATE, 2)
    assert read("ENV:Interlock:temperature").data[0] == 0


def test_timestamps_are_those_of_the_can_frames(bridge: EpicsBridge, channel: str) -> None:
    with tap_uploads(channel, bridge.master.clients["hv"].node.id) as answers:
        wait_cycles(bridge, 3)
        vmon = read("HV:PC:VMon").metadata.timestamp
        imon = read("HV:PC:IMon").metadata.timestamp
    # CA carries ns; a float64 of the epoch resolves ~2.4e-7 s: equal to 1 us
    assert min(abs(vmon - t) for t in answers[0x2011, 1]) < 1e-6
    assert min(abs(imon - t) for t in answers[0x2012, 1]) < 1e-6
    # one reading: the voltages first, then each channel's current (HvClient.statuses)
    assert vmon < imon < vmon + PERIOD / s


def test_the_mcp_differential_alarms_beyond_the_safety_range() -> None:
    limits = SafetyLimits()
    pv = next(p for p in pv_table(limits, THRESHOLDS) if p.name == "HV:MCP:VDiff")
    low, high = (v / volt for v in limits.mcp_differential)  # 0 and 2000 V
    slack = GAP_TOLERANCE / volt  # the master's own slack for REAL32 rounding
    quiet = ("NO_ALARM", "NO_ALARM")
    assert alarm_of(pv, low) == quiet  # both channels off
    assert alarm_of(pv, low - slack / 2) == quiet
    assert alarm_of(pv, low - 2 * slack) == ("LOLO", "MAJOR")  # the chevron reverse biased
    assert alarm_of(pv, high) == quiet
    assert alarm_of(pv, high + 2 * slack) == ("HIHI", "MAJOR")
    # a PV with LOW and LOLO: EPICS alarms at the limit itself (VAL <= LOW), LOLO first
    both = replace(pv, alarm=Alarm(low=50.0, lolo=10.0))
    assert [alarm_of(both, v) for v in (60.0, 50.0, 30.0, 10.0, 0.0)] == [
        quiet,
        ("LOW", "MINOR"),
        ("LOW", "MINOR"),
        ("LOLO", "MAJOR"),
        ("LOLO", "MAJOR"),
    ]


@pytest.fixture
def low_warning_bridge(
    crate: SimulatedCrate, channel: str, monkeypatch: pytest.MonkeyPatch
) -> Iterator[EpicsBridge]:
    """The bridge with LOW = 50 V and LOLO = 10 V on the MCP differential (a test table:
    the crate's MCP group never lets the real LOLO, a reverse bias, be reached)."""
    del crate

    def warn(pvs: list[Pv]) -> list[Pv]:
        alarm = Alarm(low=50.0, lolo=10.0)
        return [replace(pv, alarm=alarm) if pv.name == "HV:MCP:VDiff" else pv for pv in pvs]

    with serve_bridge(channel, monkeypatch.setenv, warn) as served:
        yield served.bridge


def test_low_and_lolo_reach_the_client(
    low_warning_bridge: EpicsBridge, crate: SimulatedCrate
) -> None:
    hv = low_warning_bridge.master.hv

    def settle() -> tuple[float, AlarmStatus, int]:
        crate.advance(2 * s)
        wait_cycles(low_warning_bridge)
        response = read("HV:MCP:VDiff")
        metadata = response.metadata
        return float(response.data[0]), AlarmStatus(metadata.status), metadata.severity

    limits = read("HV:MCP:VDiff", "control").metadata
    assert (limits.lower_warning_limit, limits.lower_alarm_limit) == (50.0, 10.0)
    assert settle() == (0.0, AlarmStatus.LOLO, 2)  # MCP-in and MCP-out off
    hv.set_ramp_rate("MCP-out", 100 * volt / s)
    hv.set_voltage("MCP-out", 30 * volt)
    hv.switch("MCP-out", True)
    assert settle() == (pytest.approx(30.0), AlarmStatus.LOW, 1)
    hv.set_voltage("MCP-out", 100 * volt)
    assert settle() == (pytest.approx(100.0), AlarmStatus.NO_ALARM, 0)

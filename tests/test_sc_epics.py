"""The EPICS bridge against the simulated crate, read and written by caproto's CA client."""

from __future__ import annotations

import asyncio
import contextlib
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import replace
from typing import Any

import pytest
from hepunits import kelvin, microampere, ms, ohm, s, volt

from rfpmt.slow_control import open_bus
from rfpmt.slow_control.devices import CELSIUS_ZERO
from rfpmt.slow_control.epics_pvs import SEVERITIES, Alarm, Pv, alarm_of, pv_table
from rfpmt.slow_control.errors import SlowControlError
from rfpmt.slow_control.limits import GAP_TOLERANCE, SafetyLimits
from rfpmt.slow_control.master import SlowControl
from rfpmt.slow_control.nodes import SimulatedCrate

caproto_client = pytest.importorskip("caproto.sync.client", reason="caproto is in the test group")
from caproto import AccessRights, AlarmStatus, ChannelType, ErrorResponseReceived
from caproto.threading import client as threading_client
from epics_bridge import (
    PERIOD,
    PREFIX,
    THRESHOLDS,
    ca_environment,
    serve_bridge,
    tap_uploads,
    unclosed_after_gc,
    wait_cycles,
    wait_for,
)

from rfpmt.slow_control.epics_server import ChannelAccessServerError, EpicsBridge, read_device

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
            reading = readings[pv.device]
            value = pv.get(reading)
            assert response.metadata.severity == SEVERITIES[alarm_of(pv, value, reading)[1]]
        if response.metadata.severity:
            alarmed.add(pv.name)
        if pv.device in readings and pv.record in ("ai", "ao", "longin", "longout"):
            expected = pv.get(readings[pv.device])
            assert response.data[0] == pytest.approx(expected, rel=1e-6, abs=1e-9), pv.name
        elif pv.states:
            assert list(response.metadata.enum_strings) == [n.encode() for n, _ in pv.states]
    assert read("Heartbeat").data[0] >= 1
    # at rest nothing alarms: the PLL of the RF driver is unlocked, but its output is off
    assert alarmed == set()
    assert read("RF:Lock").data[0] == 0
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
    wait_for(lambda: read("RF:Conn").data[0] == 0)  # Lost: the heartbeat's
    assert read("RF:Lock").metadata.severity == 3  # INVALID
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
    wait_for(lambda: read("RF:Conn").data[0] == 1)  # the heartbeat's, at once
    wait_for(lambda: read("RF:Freq").metadata.severity == 0)  # valid again at the next reading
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
    # the voltages first, then each channel's current (HvClient.statuses); IMon, read second,
    # is of the same poll or a later one (how much later depends on the machine's load)
    assert vmon < imon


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


def test_only_output_pvs_are_writable(bridge: EpicsBridge, crate: SimulatedCrate) -> None:
    context = threading_client.Context()
    try:
        pvs = context.get_pvs(*(PREFIX + pv.name for pv in bridge.pvs), timeout=5.0)
        for pv in pvs:
            pv.wait_for_connection(timeout=5.0)
        rights = {pv.name.removeprefix(PREFIX): pv.access_rights for pv in pvs}
    finally:
        context.disconnect()
    read_write = AccessRights.READ | AccessRights.WRITE
    assert rights == {p.name: read_write if p.writable else AccessRights.READ for p in bridge.pvs}
    assert sum(p.writable for p in bridge.pvs) == 4 * 3 + 4  # VSet, RampRate, On; RF: 4 outputs
    # caproto's client puts whatever the access rights say: the server refuses it
    for name, value in (
        ("ENV:Interlock", "Open"),
        ("HV:PC:VMon", 1234.0),
        ("HV:Gap:Trip", "Tripped"),
        ("RF:Conn", "Lost"),
    ):
        before = read(name).data[0]
        with pytest.raises(ErrorResponseReceived, match="cannot write"):
            write(name, value)
        wait_cycles(bridge)
        assert read(name).data[0] == before, name
    assert crate.env.read(0x2021, 0) == 1  # the chain: closed, as the PV says
    assert read("HV:PC:VMon").data[0] == 0.0


def test_a_state_put_takes_a_name_or_an_index(bridge: EpicsBridge, crate: SimulatedCrate) -> None:
    write("HV:Gap:On", "1")  # caput of an index as a string
    assert crate.hv.read(0x2000, 4) == 1
    write("HV:Gap:On", "Off")
    assert crate.hv.read(0x2000, 4) == 0
    with pytest.raises(ErrorResponseReceived):
        write("HV:Gap:On", "2")
    assert bridge.last_error == (
        "HV:Gap:On = 2 refused: HV:Gap:On: '2' is not a state; use one of Off, On or its "
        "index 0 to 1"
    )


def test_a_set_point_at_its_limit_and_rf_off_raise_no_alarm(
    bridge: EpicsBridge, crate: SimulatedCrate
) -> None:
    limits = SafetyLimits()
    table = {pv.name: pv for pv in pv_table(limits, THRESHOLDS)}
    vmax = limits.max_voltage["photocathode"] / volt  # 3000 V
    slack = GAP_TOLERANCE / volt
    vmon = table["HV:PC:VMon"]
    assert alarm_of(vmon, vmax) == ("NO_ALARM", "NO_ALARM")
    assert alarm_of(vmon, vmax + 2 * slack) == ("HIHI", "MAJOR")  # beyond the limit
    lock = table["RF:Lock"]
    assert alarm_of(lock, 0, {"on": False}) == ("NO_ALARM", "NO_ALARM")
    assert alarm_of(lock, 0, {"on": True}) == ("STATE", "MAJOR")
    assert alarm_of(lock, 1, {"on": True}) == ("NO_ALARM", "NO_ALARM")
    # served: the photocathode ramped to its safety limit sits there without an alarm
    write("HV:PC:RampRate", 100.0)
    write("HV:PC:VSet", vmax)
    write("HV:PC:On", 1)
    crate.advance(31 * s)
    wait_cycles(bridge)
    response = read("HV:PC:VMon")
    assert response.data[0] == pytest.approx(vmax)
    assert (AlarmStatus(response.metadata.status), response.metadata.severity) == (
        AlarmStatus.NO_ALARM,
        0,
    )


def test_the_alarm_limits_follow_the_device_thresholds(
    bridge: EpicsBridge, crate: SimulatedCrate
) -> None:
    threshold = THRESHOLDS["temperature"] - 10.0  # 35 degC
    bridge.master.env.set_temperature_threshold(threshold * kelvin + CELSIUS_ZERO)
    crate.env.set_temperature_target(
        "rack", (threshold - 2.0) * kelvin + CELSIUS_ZERO, crate.clock.now()
    )
    crate.advance(3600 * s)
    wait_cycles(bridge)
    limits = read("ENV:TRack", "control").metadata
    assert (limits.upper_alarm_limit, limits.upper_warning_limit) == (threshold, threshold - 5.0)
    rack = read("ENV:TRack")
    assert rack.data[0] == pytest.approx(threshold - 2.0, abs=0.01)
    assert (AlarmStatus(rack.metadata.status), rack.metadata.severity) == (AlarmStatus.HIGH, 1)


def test_an_sdo_clash_invalidates_and_the_bridge_keeps_serving(
    bridge: EpicsBridge, channel: str
) -> None:
    stop = threading.Event()

    def hammer(master: SlowControl) -> None:  # a second client on the bridge's SDO channel
        while not stop.is_set():
            with contextlib.suppress(SlowControlError):  # its share of the clash
                master.snapshot()

    invalid: set[str] = set()
    with SlowControl(open_bus("virtual", channel), heartbeat_timeout=200 * ms) as second:
        second.wait_for_nodes()
        thread = threading.Thread(target=hammer, args=(second,), daemon=True)
        thread.start()
        try:
            deadline = time.monotonic() + 5.0
            while not invalid and time.monotonic() < deadline:
                for name in ("HV:PC:VMon", "RF:Freq", "ENV:TRack"):
                    if read(name).metadata.severity == SEVERITIES["INVALID"]:
                        invalid.add(name)
        finally:
            stop.set()
            thread.join(5.0)
    assert invalid, "no reading of the bridge clashed"
    assert "reading failed" in bridge.last_error
    wait_for(lambda: not bridge.unread)
    wait_cycles(bridge, 3)  # the serve task still polls (serve_bridge checks it is running)
    for name in ("HV:PC:VMon", "RF:Freq", "ENV:TRack", "HV:Conn", "RF:Conn", "ENV:Conn"):
        assert read(name).metadata.severity == 0, name


@pytest.fixture
def bridge_without_start(
    crate: SimulatedCrate, channel: str, monkeypatch: pytest.MonkeyPatch
) -> Iterator[EpicsBridge]:
    """The bridge of ``rfpmt sc ioc --no-start``."""
    del crate
    with serve_bridge(channel, monkeypatch.setenv, restart=False) as served:
        yield served.bridge


def test_no_start_leaves_a_recovered_node_pre_operational(
    bridge_without_start: EpicsBridge, crate: SimulatedCrate
) -> None:
    node = crate.nodes["rf"]
    network = node.network
    crate.disconnect("rf")
    wait_for(lambda: read("RF:Conn").data[0] == 0)
    node.associate_network(network)
    node.boot(20 * ms)  # power cycled: PRE-OPERATIONAL
    wait_for(lambda: read("RF:Conn").data[0] == 1)
    wait_cycles(bridge_without_start, 4)
    assert node.nmt.state == "PRE-OPERATIONAL"  # no NMT start sent
    nmt = read("RF:NMT", "control")
    assert nmt.metadata.enum_strings[nmt.data[0]] == b"PRE-OPERATIONAL"
    assert nmt.metadata.severity == SEVERITIES["MINOR"]
    with pytest.raises(ErrorResponseReceived, match="0x08000022"):
        write("RF:Phase", 10.0)  # the node refuses set values before NMT start


def test_a_rebooted_node_is_seen_and_started(
    bridge: EpicsBridge, crate: SimulatedCrate, caplog: pytest.LogCaptureFixture
) -> None:
    node = crate.nodes["env"]
    nmt = read("ENV:NMT", "control")
    assert (nmt.metadata.enum_strings[nmt.data[0]], nmt.metadata.severity) == (b"OPERATIONAL", 0)
    node.boot(20 * ms)  # a reboot shorter than the heartbeat timeout: never lost
    due = "env: node is PRE-OPERATIONAL after its boot-up message (it rebooted); NMT start"
    wait_for(lambda: due in caplog.text)
    wait_for(lambda: node.nmt.state == "OPERATIONAL")
    assert "env" not in bridge.lost
    wait_cycles(bridge)
    assert read("ENV:NMT").data[0] == 2  # OPERATIONAL


def state_of(name: str) -> tuple[str, int]:
    """The state string of an enum PV and its severity."""
    response = read(name, "control")
    return response.metadata.enum_strings[response.data[0]].decode(), response.metadata.severity


def test_a_stopped_node_shows_stopped_and_recovers(
    bridge: EpicsBridge, crate: SimulatedCrate
) -> None:
    """A node STOPPED by an NMT command keeps its heartbeat but answers no SDO: its values
    are INVALID, its NMT and connection follow the heartbeat; started, all recover."""
    operator = bridge.master.clients["env"]  # any master's NMT command does it
    wait_for(lambda: state_of("ENV:NMT") == ("OPERATIONAL", SEVERITIES["NO_ALARM"]))
    operator.nmt("STOPPED")
    wait_for(lambda: state_of("ENV:NMT") == ("STOPPED", SEVERITIES["MINOR"]))
    assert state_of("ENV:Conn") == ("OK", SEVERITIES["NO_ALARM"])
    for name in ("ENV:TRack", "ENV:Pressure", "ENV:Interlock"):
        assert read(name).metadata.severity == SEVERITIES["INVALID"], name
    assert bridge.last_error.startswith("env: node is STOPPED")
    assert read("HV:PC:VMon").metadata.severity == 0  # the other nodes are read as usual
    wait_cycles(bridge, 3)
    assert crate.nodes["env"].nmt.state == "STOPPED"  # the bridge leaves it so
    operator.nmt("OPERATIONAL")
    wait_for(lambda: read("ENV:TRack").metadata.severity == SEVERITIES["NO_ALARM"])
    assert state_of("ENV:NMT") == ("OPERATIONAL", SEVERITIES["NO_ALARM"])
    assert state_of("ENV:Conn") == ("OK", SEVERITIES["NO_ALARM"])
    assert not bridge.unread


def test_an_operators_pre_operational_stays(
    bridge: EpicsBridge, crate: SimulatedCrate, caplog: pytest.LogCaptureFixture
) -> None:
    """An NMT command to PRE-OPERATIONAL (no boot-up message, no loss) is not undone."""
    wait_for(lambda: state_of("RF:NMT") == ("OPERATIONAL", SEVERITIES["NO_ALARM"]))
    wait_cycles(bridge)  # the bridge has seen it OPERATIONAL: its start-up is over
    caplog.clear()
    bridge.master.clients["rf"].nmt("PRE-OPERATIONAL")
    wait_for(lambda: state_of("RF:NMT") == ("PRE-OPERATIONAL", SEVERITIES["MINOR"]))
    wait_cycles(bridge, 4)
    assert crate.nodes["rf"].nmt.state == "PRE-OPERATIONAL"
    assert "NMT start" not in caplog.text
    assert read("RF:Freq").metadata.severity == 0  # read as usual: SDO answers there


def test_a_stopped_node_is_not_started_at_the_bridges_start(
    crate: SimulatedCrate,
    channel: str,
    monkeypatch: pytest.MonkeyPatch,
    caplog: pytest.LogCaptureFixture,
) -> None:
    """``rfpmt sc ioc``'s start-up: the PRE-OPERATIONAL nodes are started, a STOPPED one not."""
    crate.nodes["env"].nmt.send_command(0x02)  # stopped before the bridge (CiA 301 stop)
    with serve_bridge(channel, monkeypatch.setenv, start=False) as served:
        wait_for(lambda: {crate.nodes[d].nmt.state for d in ("hv", "rf")} == {"OPERATIONAL"})
        wait_cycles(served.bridge, 3)
        assert crate.nodes["env"].nmt.state == "STOPPED"
        assert state_of("ENV:NMT") == ("STOPPED", SEVERITIES["MINOR"])
    assert "env: node is STOPPED at the bridge's start: not started" in caplog.text


def test_values_caproto_cannot_convert_are_refused_and_told(
    bridge: EpicsBridge, caplog: pytest.LogCaptureFixture
) -> None:
    """An enum index beyond the states, a string that is no number: caproto refuses them
    before the put hook; the bridge logs why once and shows it in LastError."""
    before = read("HV:PC:On").data[0], read("RF:Phase").data[0]
    for name, value, kind, reason in (
        ("HV:PC:On", [5], ChannelType.ENUM, "HV:PC:On = 5 refused: Invalid enum index"),
        ("RF:Phase", "abc", ChannelType.STRING, "RF:Phase = abc refused: could not convert"),
    ):
        with pytest.raises(ErrorResponseReceived):
            caproto_client.write(
                PREFIX + name, value, data_type=kind, notify=True, timeout=5.0, repeater=False
            )
        assert bridge.last_error.startswith(reason), bridge.last_error
        shown = bytes(read("LastError").data).rstrip(b"\0").decode()
        assert shown == bridge.last_error
        assert [m for m in caplog.messages if m.startswith(reason)] == [bridge.last_error]
    assert (read("HV:PC:On").data[0], read("RF:Phase").data[0]) == before
    assert "Invalid write request" not in caplog.text  # caproto's traceback: dropped


def test_a_server_that_cannot_bind_ends_serve(
    crate: SimulatedCrate, channel: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    del crate
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as holder:
        holder.bind(("127.0.0.1", 0))  # without SO_REUSEADDR: caproto's UDP bind fails
        port = holder.getsockname()[1]
        for name, value in ca_environment(port).items():
            monkeypatch.setenv(name, value)
        with SlowControl(open_bus("virtual", channel), heartbeat_timeout=200 * ms) as master:
            master.wait_for_nodes()
            bridge = EpicsBridge(master, pv_table(master.limits, THRESHOLDS), PREFIX, PERIOD)
            told: list[str] = []
            serving = bridge.serve(["127.0.0.1"], lambda: told.append("ready"))
            with pytest.raises(ChannelAccessServerError, match=rf"127\.0\.0\.1 port {port}: "):
                asyncio.run(asyncio.wait_for(serving, 5.0))
    assert unclosed_after_gc() == []  # the socket whose bind failed was closed too
    assert told == []
    assert bridge.cycles == 0  # nothing polled for a server that never listened

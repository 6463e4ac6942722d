"""Host client: typed methods, safety limits before sending, typed errors, heartbeat loss,
thread safety, and recording (HDF5 time series, ASC/BLF raw traffic)."""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import can
import numpy as np
import pytest
from hepunits import degree, hertz, kelvin, kilovolt, microampere, millibar, ms, s, volt

from rfpmt import h5io
from rfpmt.firmware_models.can_bus import open_bus
from rfpmt.firmware_models.can_devices import CELSIUS_ZERO, SimulatedClock
from rfpmt.firmware_models.can_nodes import SimulatedCrate, simulated_crate
from rfpmt.readout.errors import (
    DeviceRefusedError,
    NodeTimeoutError,
    SafetyLimitError,
    SlowControlError,
)
from rfpmt.readout.slow_control import (
    HV_CHANNELS,
    SafetyLimits,
    SlowControl,
    SlowControlRecorder,
    TrafficLog,
)


@pytest.fixture(autouse=True)
def _quiet_canopen() -> Iterator[None]:
    logger = logging.getLogger("canopen")
    level = logger.level
    logger.setLevel(logging.WARNING)
    yield
    logger.setLevel(level)


@pytest.fixture
def channel() -> str:
    return f"sc-{uuid.uuid4().hex}"


@pytest.fixture
def crate(channel: str) -> Iterator[SimulatedCrate]:
    with simulated_crate(channel, clock=SimulatedClock(), heartbeat_time=20 * ms) as crate:
        yield crate


@pytest.fixture
def client(crate: SimulatedCrate, channel: str) -> Iterator[SlowControl]:
    del crate
    with SlowControl(open_bus("virtual", channel), heartbeat_timeout=200 * ms) as client:
        client.wait_for_nodes()
        client.start()
        yield client


def test_ramp_and_status_in_hepunits(crate: SimulatedCrate, client: SlowControl) -> None:
    client.hv.ramp("photocathode", 2.5 * kilovolt, 50 * volt / s)
    crate.advance(10 * s)
    status = client.hv.status("photocathode")
    assert status.voltage == pytest.approx(500 * volt, rel=1e-6)
    assert status.voltage_set == pytest.approx(2.5 * kilovolt, rel=1e-7)
    assert status.ramp_rate == pytest.approx(50 * volt / s, rel=1e-7)
    assert status.current == pytest.approx(0.05 * microampere, rel=1e-6)  # 500 V / 10 GOhm
    assert status.flags == {"on", "ramping"}
    crate.advance(41 * s)
    assert client.hv.status("photocathode").flags == {"on"}


def test_safety_limits_refuse_before_sending(
    crate: SimulatedCrate, client: SlowControl, channel: str
) -> None:
    del crate
    spy = can.Bus(interface="virtual", channel=channel)
    with pytest.raises(
        SafetyLimitError, match=r"photocathode voltage 3500 V refused: .* 0 to 3000 V"
    ):
        client.hv.set_voltage("photocathode", 3.5 * kilovolt)
    with pytest.raises(SafetyLimitError, match=r"ramp rate 200 V/s refused"):
        client.hv.set_ramp_rate("MCP-in", 200 * volt / s)
    with pytest.raises(SafetyLimitError, match=r"RF amplitude 35 V refused"):
        client.rf.set_amplitude(35 * volt)
    frames = []
    while (frame := spy.recv(timeout=0)) is not None:  # what is queued, no waiting
        frames.append(frame.arbitration_id)
    spy.shutdown()
    assert not {0x60A, 0x60B} & set(frames)  # no SDO request went out


def test_mcp_differential(crate: SimulatedCrate, client: SlowControl) -> None:
    del crate
    with pytest.raises(SafetyLimitError, match="MCP-out - MCP-in would head for -1000 V"):
        client.hv.ramp("MCP-in", 1 * kilovolt)
    with pytest.raises(SafetyLimitError, match="would head for 3000 V"):
        client.hv.ramp("MCP-out", 3 * kilovolt)  # alone, 3 kV across the chevron
    client.hv.ramp("MCP-out", 2 * kilovolt)
    client.hv.ramp("MCP-in", 1 * kilovolt)
    client.hv.ramp("MCP-out", 3 * kilovolt)
    with pytest.raises(SafetyLimitError, match="would head for 2800 V"):
        client.hv.set_voltage("MCP-in", 0.2 * kilovolt)
    with pytest.raises(SafetyLimitError, match="switching off refused"):
        client.hv.switch("MCP-out", False)
    client.hv.set_voltage("MCP-out", 2 * kilovolt)  # down in the reverse order
    client.hv.switch("MCP-in", False)
    client.hv.switch("MCP-out", False)
    custom = SafetyLimits(mcp_differential=(0.0, 1 * kilovolt))
    assert custom.max_voltage["MCP-out"] == 3.5 * kilovolt
    with pytest.raises(SlowControlError, match="max_voltage must name exactly"):
        SafetyLimits(max_voltage={"MCP-in": 1.0})


def test_device_refusals_are_typed_and_explained(
    crate: SimulatedCrate, client: SlowControl
) -> None:
    client.rf.switch(True)
    with pytest.raises(
        DeviceRefusedError, match=r"RF driver \(node 11\) refused to set divider = 3: 0x08000022"
    ) as error:
        client.rf.set_divider(3)
    assert error.value.code == 0x08000022  # type: ignore[attr-defined]
    with pytest.raises(DeviceRefusedError, match="0x06090032 Value of parameter written too low"):
        client.rf.set_phase(-200 * degree)
    crate.env.set_door(False, crate.clock.now())
    with pytest.raises(DeviceRefusedError, match="refused to set photocathode on/off = 1"):
        client.hv.switch("photocathode", True)
    assert client.env.interlock().failed == {"door"}
    assert not client.hv.interlock_closed()
    with pytest.raises(DeviceRefusedError, match="interlock reset"):
        client.env.reset_interlock()
    crate.env.set_door(True, crate.clock.now())
    client.env.reset_interlock()
    assert client.env.interlock().closed
    with pytest.raises(SlowControlError, match="channel='MCP' is not an HV channel"):
        client.hv.status("MCP")


def test_rf_and_environment_readings(crate: SimulatedCrate, client: SlowControl) -> None:
    crate.advance(crate.rf.lock_time)
    assert client.rf.frequency() == pytest.approx(612.25e6 * hertz, rel=1e-15)
    client.rf.set_divider(3)
    crate.advance(crate.rf.lock_time)
    assert client.rf.frequency() == pytest.approx(2449e6 / 3 * hertz, rel=1e-15)
    assert client.rf.lock_status().locked
    crate.rf.set_reference(False, crate.clock.now())
    assert client.rf.lock_status() == type(client.rf.lock_status())(False, False, 1)
    temperatures = client.env.temperatures()
    assert temperatures == {
        name: pytest.approx(22 * kelvin + CELSIUS_ZERO, rel=1e-7) for name in temperatures
    }
    assert client.env.pressure() == pytest.approx(1e-7 * millibar, rel=1e-6)
    client.env.set_pressure_threshold(1e-6 * millibar)
    client.env.set_temperature_threshold(40 * kelvin + CELSIUS_ZERO)
    assert client.env.read(0x2023) == pytest.approx(40.0)


def test_trip_through_the_client(crate: SimulatedCrate, client: SlowControl) -> None:
    client.hv.ramp("MCP-out", 2 * kilovolt, 100 * volt / s)
    client.hv.set_trip("MCP-out", 5 * microampere, 50 * ms)
    crate.advance(12 * s)
    status = client.hv.status("MCP-out")
    assert status.flags == {"trip"}
    assert {"trip", "limit"} <= status.events
    with pytest.raises(DeviceRefusedError, match="0x08000022"):
        client.hv.switch("MCP-out", True)
    client.hv.clear_events("MCP-out", frozenset({"trip"}))
    client.hv.switch("MCP-out", True)
    assert "on" in client.hv.status("MCP-out").flags


def test_heartbeat_loss_detected_within_the_timeout(
    crate: SimulatedCrate, client: SlowControl
) -> None:
    lost = threading.Event()
    when: list[float] = []
    client.on_node_lost(
        lambda device: (when.append(time.monotonic()), lost.set()) if device == "rf" else None
    )
    assert client.lost_nodes() == set()
    start = time.monotonic()
    crate.disconnect("rf")
    assert lost.wait(timeout=2.0)
    # 200 ms timeout + 20 ms watchdog period + one 20 ms heartbeat period of phase, and 250 ms
    # of slack for thread scheduling on a loaded machine
    assert when[0] - start < 0.2 + 0.02 + 0.02 + 0.25
    assert when[0] - start > 0.2 - 0.02 - 0.001
    assert client.lost_nodes() == {"rf"}
    with pytest.raises(NodeTimeoutError, match=r"RF driver \(node 11\): heartbeat lost"):
        client.rf.lock_status()
    assert client.hv.status("MCP-in").voltage == 0.0  # the others still answer


def test_silent_node_times_out(channel: str) -> None:
    with SlowControl(open_bus("virtual", channel), timeout=50 * ms) as lonely:
        with pytest.raises(NodeTimeoutError, match=r"HV supply \(node 10\) did not answer"):
            lonely.hv.status("MCP-in")
        with pytest.raises(NodeTimeoutError, match=r"no heartbeat within 0\.1 s"):
            lonely.wait_for_nodes(timeout=100 * ms)


def test_concurrent_threads_do_not_corrupt_transfers(
    crate: SimulatedCrate, client: SlowControl
) -> None:
    del crate
    errors: list[BaseException] = []

    def writer(channel: str, values: np.ndarray) -> None:
        try:
            for value in values:
                client.hv.set_voltage(channel, value * volt)
                assert client.hv.status(channel).voltage_set == pytest.approx(
                    value * volt, rel=1e-6
                )
        except BaseException as error:  # noqa: BLE001  (reported below)
            errors.append(error)

    def reader() -> None:
        try:
            for _ in range(15):
                assert client.rf.frequency() == pytest.approx(612.25e6 * hertz, rel=1e-15)
                assert client.env.pressure() == pytest.approx(1e-7 * millibar, rel=1e-6)
        except BaseException as error:  # noqa: BLE001
            errors.append(error)

    rng = np.random.default_rng(8)
    threads = [
        threading.Thread(target=writer, args=(name, rng.uniform(0, 400, 15)))
        for name in ("photocathode", "anode gap")
    ] + [threading.Thread(target=reader) for _ in range(2)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=30)
    assert errors == []


def test_recorder_writes_an_lh5_table_atomically(
    crate: SimulatedCrate, client: SlowControl, tmp_path: Path
) -> None:
    path = tmp_path / "sc.h5"
    client.hv.ramp("photocathode", 1 * kilovolt, 100 * volt / s)
    with SlowControlRecorder(path, {"run": 7}, flush_rows=2) as recorder:
        for t in range(5):
            recorder.record(client.snapshot(), t=t * 1_000_000_000)
            crate.advance(1 * s)
    with h5io.open_input(path) as file:
        table = h5io.read_table(file, "slow_control")
        units = h5io.table_units(file, "slow_control")
        assert file.attrs["config_json"] == '{"run": 7}'
    assert units["hv_voltage"] == "V"
    assert units["time"] == "ns"
    assert units["temperature"] == "K"
    assert table["hv_voltage"].shape == (5, len(HV_CHANNELS))
    np.testing.assert_allclose(table["hv_voltage"][:, 0], [0, 100, 200, 300, 400], rtol=1e-6)
    assert table["time"].dtype == np.int64
    np.testing.assert_array_equal(table["time"], np.arange(5) * 1_000_000_000)
    assert table["rf_locked"].dtype == np.bool_
    failed = tmp_path / "failed.h5"
    recorder = SlowControlRecorder(failed)
    recorder.record(client.snapshot())
    recorder.__exit__(RuntimeError, RuntimeError("run failed"), None)  # as a with-block would
    assert list(tmp_path.iterdir()) == [path]
    with pytest.raises(SlowControlError, match="no snapshot was recorded"):
        SlowControlRecorder(tmp_path / "empty.h5").close()
    assert list(tmp_path.iterdir()) == [path]


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_traffic_log_is_readable_by_python_can(
    client: SlowControl, tmp_path: Path, suffix: str
) -> None:
    path = tmp_path / f"traffic{suffix}"
    log = TrafficLog(client, path)
    client.hv.status("MCP-in")
    client.sync()
    time.sleep(0.05)
    log.close()
    with can.LogReader(path) as reader:
        frames = list(reader)
    ids = {frame.arbitration_id for frame in frames}
    assert {0x58A, 0x18A, 0x70A} <= ids  # SDO responses, a TPDO, heartbeats
    responses = [f for f in frames if f.arbitration_id == 0x58A]
    assert all(len(f.data) == 8 for f in responses)

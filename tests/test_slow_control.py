"""Host client: typed methods, safety limits before sending, typed errors, heartbeat loss,
thread safety, and recording (HDF5 time series, ASC/BLF raw traffic)."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import can
import numpy as np
import pytest
from hepunits import degree, hertz, kelvin, kilovolt, microampere, millibar, ms, s, volt

from rfpmt.io import hdf5
from rfpmt.slow_control.bus import open_bus
from rfpmt.slow_control.devices import CELSIUS_ZERO, HV_CHANNELS
from rfpmt.slow_control.errors import (
    DeviceRefusedError,
    NodeTimeoutError,
    SafetyLimitError,
    SlowControlError,
    SlowControlValueError,
)
from rfpmt.slow_control.limits import SafetyLimits
from rfpmt.slow_control.master import SlowControl
from rfpmt.slow_control.nodes import SimulatedCrate
from rfpmt.slow_control.recording import SlowControlRecorder, TrafficLog

pytestmark = pytest.mark.usefixtures("quiet_canopen")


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
    with pytest.raises(
        SafetyLimitError, match=r"MCP-out - MCP-in would reach -1000\.0 V on the way"
    ):
        client.hv.ramp("MCP-in", 1 * kilovolt)
    with pytest.raises(SafetyLimitError, match=r"would reach 3000\.0 V"):
        client.hv.ramp("MCP-out", 3 * kilovolt)  # alone, 3 kV across the chevron
    client.hv.ramp("MCP-out", 2 * kilovolt)
    client.hv.ramp("MCP-in", 1 * kilovolt)
    client.hv.ramp("MCP-out", 3 * kilovolt)
    with pytest.raises(SafetyLimitError, match=r"would reach 2800\.0 V"):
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

    def on_lost(device: str) -> None:
        if device == "rf":
            when.append(time.monotonic())
            lost.set()

    client.on_node_lost(on_lost)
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
    with hdf5.open_input(path) as file:
        table = hdf5.read_table(file, "slow_control")
        units = hdf5.table_units(file, "slow_control")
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


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".log"])
def test_traffic_log_holds_both_directions(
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
    received = {frame.arbitration_id for frame in frames if frame.is_rx}
    sent = {frame.arbitration_id for frame in frames if not frame.is_rx}
    assert {0x58A, 0x18A, 0x70A} <= received  # SDO responses, a TPDO, heartbeats
    assert {0x60A, 0x080} <= sent  # SDO requests and the SYNC
    assert not sent & received
    requests = [f for f in frames if f.arbitration_id == 0x60A]
    responses = [f for f in frames if f.arbitration_id == 0x58A]
    assert len(requests) == len(responses) == 8  # the eight objects of a channel status
    assert all(len(f.data) == 8 for f in requests + responses)
    # in the order they were on the bus: each request before its response
    order = [f.arbitration_id for f in frames if f.arbitration_id in (0x60A, 0x58A)]
    assert order == [0x60A, 0x58A] * 8


def test_traffic_log_of_an_extra_sdo_channel(
    crate: SimulatedCrate, channel: str, tmp_path: Path
) -> None:
    del crate
    path = tmp_path / "traffic.asc"
    with (
        SlowControl(open_bus("virtual", channel), sdo_channel=5) as other,
        TrafficLog(other, path),
    ):
        other.hv.read(0x2011, 2)
    with can.LogReader(path) as reader:
        frames = [(f.arbitration_id, f.is_rx, f.is_extended_id) for f in reader]
    # channel 5 of node 10: 29-bit (5 << 16) | 0x60A and | 0x58A
    assert (0x5060A, False, True) in frames
    assert (0x5058A, True, True) in frames
    assert not {0x60A, 0x58A} & {f[0] for f in frames}


class _Counter(can.Listener):
    """Counts the frames with one identifier that the notifier delivered."""

    def __init__(self, identifier: int, wanted: int) -> None:
        self.identifier = identifier
        self.wanted = wanted
        self.count = 0
        self.done = threading.Event()

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id == self.identifier:
            self.count += 1
            if self.count >= self.wanted:
                self.done.set()


_PROBE_ID = 0x321  # no CANopen object of the crate uses it


def _probe(number: int) -> can.Message:
    return can.Message(
        arbitration_id=_PROBE_ID, data=number.to_bytes(4, "little"), is_extended_id=False
    )


def _probe_numbers(path: Path) -> list[int]:
    with can.LogReader(path) as reader:
        return [
            int.from_bytes(frame.data, "little")
            for frame in reader
            if frame.arbitration_id == _PROBE_ID
        ]


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".asc.gz"])
def test_traffic_log_holds_every_frame(
    client: SlowControl, channel: str, tmp_path: Path, suffix: str
) -> None:
    path = tmp_path / f"traffic{suffix}"
    notifier = client.network.notifier
    assert notifier is not None
    counter = _Counter(_PROBE_ID, 300)
    sender = can.Bus(interface="virtual", channel=channel)
    with TrafficLog(client, path) as log:
        notifier.add_listener(counter)
        for number in range(300):
            sender.send(_probe(number))
        assert counter.done.wait(timeout=2.0)  # every probe went through the notifier
        assert not path.exists()  # written under a temporary name until closed
    notifier.remove_listener(counter)
    sender.shutdown()
    assert log not in notifier.listeners
    assert _probe_numbers(path) == list(range(300))  # all of them, in order
    assert list(tmp_path.iterdir()) == [path]  # no temporary left beside it


def test_failed_or_aborted_traffic_log_leaves_no_file(client: SlowControl, tmp_path: Path) -> None:
    path = tmp_path / "traffic.asc"

    def failing_run() -> None:
        with TrafficLog(client, path):
            client.hv.status("MCP-in")  # traffic is being written
            msg = "run failed"
            raise RuntimeError(msg)

    with pytest.raises(RuntimeError, match="run failed"):
        failing_run()
    assert list(tmp_path.iterdir()) == []
    log = TrafficLog(client, path)
    client.hv.status("MCP-in")
    log.abort()
    assert list(tmp_path.iterdir()) == []
    assert client.network.notifier is not None
    assert log not in client.network.notifier.listeners
    log.close()  # after abort: nothing left to do, still no file
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(
        SlowControlValueError, match=r"traffic\.h5' names no CAN log format.* \.asc, \.blf"
    ):
        TrafficLog(client, tmp_path / "traffic.h5")
    assert list(tmp_path.iterdir()) == []


def test_traffic_log_write_failure_stays_off_the_notifier_thread(
    client: SlowControl, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def disk_full(self: can.ASCWriter, msg: can.Message) -> None:
        del self, msg
        raise OSError(28, "No space left on device")

    path = tmp_path / "traffic.asc"
    log = TrafficLog(client, path)
    monkeypatch.setattr(can.ASCWriter, "on_message_received", disk_full)
    client.hv.status("MCP-in")  # frames arrive, writing fails
    # the notifier thread survived: the client still gets its SDO answers
    assert client.hv.status("MCP-in").voltage == 0.0
    assert client.network.notifier is not None
    assert client.network.notifier.exception is None
    with pytest.raises(SlowControlError, match=r"traffic\.asc: a frame could not be written"):
        log.close()
    assert list(tmp_path.iterdir()) == []


def test_traffic_log_that_cannot_be_completed_is_discarded(
    client: SlowControl, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def flush_fails(self: can.ASCWriter) -> None:
        del self
        raise OSError(28, "No space left on device")

    path = tmp_path / "traffic.asc"
    log = TrafficLog(client, path)
    client.hv.status("MCP-in")
    monkeypatch.setattr(can.ASCWriter, "stop", flush_fails)
    with pytest.raises(SlowControlError, match=r"traffic\.asc: the log could not be completed"):
        log.close()
    assert list(tmp_path.iterdir()) == []


def test_traffic_log_closes_while_frames_arrive(
    client: SlowControl, channel: str, tmp_path: Path
) -> None:
    notifier = client.network.notifier
    assert notifier is not None
    stop = threading.Event()
    sent: list[int] = []

    def send() -> None:
        sender = can.Bus(interface="virtual", channel=channel)
        number = 0
        while not stop.is_set():
            sender.send(_probe(number))
            sent.append(number)
            number += 1
            time.sleep(0.0002)  # a busy bus, not a busy loop
        sender.shutdown()

    thread = threading.Thread(target=send)
    thread.start()
    try:
        for round_ in range(10):  # each close races the deliveries of the notifier thread
            path = tmp_path / f"traffic-{round_}.asc"
            log = TrafficLog(client, path)
            counter = _Counter(_PROBE_ID, 20)
            notifier.add_listener(counter)  # after the log: what it counts, the log got first
            assert counter.done.wait(timeout=2.0)
            log.close()
            notifier.remove_listener(counter)
            numbers = _probe_numbers(path)
            assert numbers  # some frames made it in ...
            # ... consecutive ones, each whole: nothing lost or torn in between
            assert numbers == list(range(numbers[0], numbers[0] + len(numbers)))
    finally:
        stop.set()
        thread.join(timeout=5)
    assert notifier.exception is None
    assert len(sent) > 0
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        f"traffic-{n}.asc" for n in range(10)
    )


def test_traffic_log_close_waits_for_the_frame_being_written(
    client: SlowControl, channel: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    entered, release = threading.Event(), threading.Event()
    write = can.ASCWriter.on_message_received

    def slow_write(self: can.ASCWriter, msg: can.Message) -> None:
        if msg.arbitration_id == _PROBE_ID:
            entered.set()  # the notifier thread is inside the writer ...
            release.wait(timeout=2.0)  # ... for as long as the test says
        write(self, msg)

    monkeypatch.setattr(can.ASCWriter, "on_message_received", slow_write)
    path = tmp_path / "traffic.asc"
    log = TrafficLog(client, path)
    sender = can.Bus(interface="virtual", channel=channel)
    sender.send(_probe(7))
    assert entered.wait(timeout=2.0)
    closer = threading.Thread(target=log.close)
    closer.start()  # close while the frame is being written
    time.sleep(0.05)
    release.set()
    closer.join(timeout=2.0)
    sender.shutdown()
    assert not closer.is_alive()
    assert client.network.notifier is not None
    assert client.network.notifier.exception is None
    assert _probe_numbers(path) == [7]  # the frame in flight is in the file, whole


def test_binary_logs_cannot_be_gzipped(client: SlowControl, tmp_path: Path) -> None:
    with pytest.raises(
        SlowControlValueError, match=r"\.blf logs cannot be gzip-compressed.*\.asc, \.csv"
    ):
        TrafficLog(client, tmp_path / "traffic.blf.gz")
    assert list(tmp_path.iterdir()) == []


def test_snapshot_reads_the_hv_voltages_back_to_back(client: SlowControl, channel: str) -> None:
    # the MCP differential of a record is V(MCP-out) - V(MCP-in) read at (nearly) one moment:
    # read within two whole channel statuses, a ramp of 100 V/s skewed it by ~8 V on a loaded
    # machine (the 8 exchanges of MCP-in's status between the two voltages)
    with open_bus("virtual", channel) as spy:
        client.snapshot()
        requests = []
        while (frame := spy.recv(timeout=0)) is not None:
            if frame.arbitration_id == 0x600 + 10 and frame.data[0] == 0x40:  # HV uploads
                requests.append((int.from_bytes(frame.data[1:3], "little"), frame.data[3]))
    voltages = [(0x2011, n) for n in range(1, 5)]
    first = requests.index(voltages[0])
    assert requests[first : first + 4] == voltages
    assert requests.count(voltages[0]) == 1

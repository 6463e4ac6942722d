"""The monitor's crate readbacks: read-only (the nodes stay PRE-OPERATIONAL), in engineering
units, lost nodes and failures shown."""

from __future__ import annotations

import socket
import threading
import time
import uuid
from collections.abc import Callable
from typing import TYPE_CHECKING

import pytest
from hepunits import MHz, ms, s

from rfpmt.monitor.crate import CrateReader, crate_html
from rfpmt.slow_control import HV_CHANNELS
from rfpmt.slow_control.bus import open_bus
from rfpmt.slow_control.errors import BusUnavailableError, SlowControlError
from rfpmt.slow_control.master import SlowControl
from rfpmt.slow_control.nodes import simulated_crate

if TYPE_CHECKING:
    from rfpmt.slow_control.nodes import SimulatedCrate

pytestmark = pytest.mark.usefixtures("quiet_canopen")


def test_reader_reads_without_starting_the_nodes() -> None:
    channel = f"monitor-{uuid.uuid4().hex}"

    def connect() -> SlowControl:  # the reader's to close
        client = SlowControl.connect("virtual", channel, timeout=5 * s)
        client.wait_for_nodes(timeout=5 * s)
        return client

    with simulated_crate(channel, heartbeat_time=20 * ms) as crate:
        reader = CrateReader(connect, 50 * ms)
        reader.start()
        deadline = time.monotonic() + 10
        while reader.latest is None and time.monotonic() < deadline:
            time.sleep(0.02)
        reader.stop()
        latest = reader.latest
        assert latest is not None, reader.error
        assert list(latest["hv"]) == list(HV_CHANNELS)
        assert latest["rf"]["frequency_MHz"] == pytest.approx(crate.rf.frequency / MHz)
        assert latest["interlock_closed"] is crate.env.chain_closed
        assert latest["lost"] == []
        # read-only: no NMT start was sent
        assert {node.nmt.state for node in crate.nodes.values()} == {"PRE-OPERATIONAL"}
        text = crate_html(reader)
        assert "HV: " in text
        assert "interlock: " in text


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def _until(condition: Callable[[], bool], seconds: float = 10.0) -> bool:
    deadline = time.monotonic() + seconds
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.01)
    return condition()


def test_without_a_broker_the_reader_keeps_trying_and_says_why() -> None:
    """No socketcand broker at the port: every interval a new attempt, the page's lines say
    why there is no reading, and stop() ends the thread."""
    port = _free_port()
    reader = CrateReader(
        lambda: SlowControl.connect("socketcand", host="127.0.0.1", port=port, timeout=0.2 * s),
        20 * ms,
    )
    reader.start()
    assert _until(lambda: reader.attempts >= 3)
    reader.stop()
    assert not reader._thread.is_alive()
    assert reader.client is None
    assert reader.latest is None
    text = crate_html(reader)
    assert text.startswith(f"crate: not connected (no socketcand broker at 127.0.0.1:{port}")
    assert "trying again every 0.02 s" in text


def test_the_reader_reads_on_its_own_sdo_channel_beside_a_master_on_channel_0(
    crate: SimulatedCrate, channel: str
) -> None:
    """The crate is reached at the third attempt; from then on the reader reads on SDO
    channel 16 while another master (rfpmt sc, the EPICS bridge) reads on channel 0 all the
    time: neither sees an answer to the other's request. At stop the reader closes its
    master."""
    del crate
    attempts: list[int] = []

    def connect() -> SlowControl:
        attempts.append(1)
        if len(attempts) < 3:
            msg = "no socketcand broker (not yet)"
            raise BusUnavailableError(msg)
        client = SlowControl(open_bus("virtual", channel), sdo_channel=16, timeout=5 * s)
        client.wait_for_nodes(timeout=5 * s)
        return client

    errors: list[Exception] = []
    readings = 0
    stop = threading.Event()
    with SlowControl(open_bus("virtual", channel), timeout=5 * s) as other:
        other.wait_for_nodes(timeout=5 * s)

        def read_all_the_time() -> None:
            nonlocal readings
            while not stop.is_set():
                try:
                    other.snapshot()
                    readings += 1
                except SlowControlError as error:
                    errors.append(error)

        thread = threading.Thread(target=read_all_the_time)
        thread.start()
        reader = CrateReader(connect, 20 * ms)
        reader.start()
        try:
            assert _until(lambda: reader.client is not None)
            assert reader.client is not None
            client = reader.client
            assert client.sdo_channel == 16
            first = reader.latest
            assert _until(lambda: reader.latest is not first and reader.latest is not None)
            assert _until(lambda: reader.attempts == 3 and readings >= 5)
            before = reader.latest
            assert _until(lambda: reader.latest is not before)  # still reading
        finally:
            stop.set()
            thread.join(timeout=30)
            reader.stop()
    assert errors == []
    assert reader.error is None
    assert len(attempts) == 3
    assert reader.client is None  # closed at stop

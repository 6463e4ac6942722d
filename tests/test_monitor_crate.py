"""The monitor's crate readbacks: read-only (the nodes stay PRE-OPERATIONAL), in engineering
units, lost nodes and failures shown."""

from __future__ import annotations

import time
import uuid

import pytest
from hepunits import MHz, ms, s

from rfpmt.monitor.crate import CrateReader, crate_html
from rfpmt.slow_control import HV_CHANNELS
from rfpmt.slow_control.master import SlowControl
from rfpmt.slow_control.nodes import simulated_crate

pytestmark = pytest.mark.usefixtures("quiet_canopen")


def test_reader_reads_without_starting_the_nodes() -> None:
    channel = f"monitor-{uuid.uuid4().hex}"
    with (
        simulated_crate(channel, heartbeat_time=20 * ms) as crate,
        SlowControl.connect("virtual", channel, timeout=5 * s) as client,
    ):
        client.wait_for_nodes(timeout=5 * s)
        reader = CrateReader(client, 50 * ms)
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

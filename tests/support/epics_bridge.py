"""Test-only: the EPICS bridge serving a simulated crate on loopback, for the CA client tests.

``serve_bridge`` is what the ``bridge`` fixtures of tests/test_sc_epics*.py wrap: the bridge's
asyncio loop runs in a thread of the test process, on a free loopback port of its own, and the
environment a Channel Access client needs to find it (loopback only, that port) is returned
with it.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import socket
import threading
import time
import warnings
from collections import defaultdict
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import can
from hepunits import ms

from rfpmt.slow_control import open_bus
from rfpmt.slow_control.epics_pvs import Pv, eds_thresholds, pv_table
from rfpmt.slow_control.epics_server import EpicsBridge
from rfpmt.slow_control.master import SlowControl
from rfpmt.slow_control.object_dictionary import sdo_channel_cob_ids

PREFIX = "TEST:"
#: the environment's interlock thresholds the tests' tables start with (degC, mbar): the
#: crate's power-on values (the bridge takes the device's present ones from each reading)
THRESHOLDS = eds_thresholds()
#: poll period of the tests' bridges
PERIOD = 50 * ms


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A port that is free on 127.0.0.1 now (TCP by default)."""
    with socket.socket(socket.AF_INET, kind) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def ca_environment(port: int) -> dict[str, str]:
    """EPICS variables for a server on 127.0.0.1:``port`` and a client that looks only there."""
    return {
        "EPICS_CAS_INTF_ADDR_LIST": "127.0.0.1",
        "EPICS_CAS_BEACON_ADDR_LIST": "127.0.0.1",  # not caproto's default 255.255.255.255
        "EPICS_CAS_AUTO_BEACON_ADDR_LIST": "NO",
        "EPICS_CA_ADDR_LIST": "127.0.0.1",
        "EPICS_CA_AUTO_ADDR_LIST": "NO",
        "EPICS_CAS_SERVER_PORT": str(port),
        "EPICS_CA_SERVER_PORT": str(port),
    }


@dataclass
class Served:
    """A running bridge and the client environment that reaches it."""

    bridge: EpicsBridge
    environment: dict[str, str]


@contextlib.contextmanager
def serve_bridge(
    channel: str,
    setenv: Callable[[str, str], None],
    edit: Callable[[list[Pv]], list[Pv]] | None = None,
    *,
    restart: bool = True,
    start: bool = True,
) -> Iterator[Served]:
    """Connect a master to the crate on ``channel`` and serve its PVs until the block ends.

    ``setenv`` (``monkeypatch.setenv``) sets the EPICS variables in this process (caproto's
    server and client read them); ``edit`` may change the table before it is served;
    ``restart`` is the bridge's (False: ``rfpmt sc ioc --no-start``); ``start`` sends NMT
    start to every node before (False: as ``rfpmt sc ioc``, the bridge starts those it should).
    """
    environment = ca_environment(free_port())
    for name, value in environment.items():
        setenv(name, value)
    with SlowControl(open_bus("virtual", channel), heartbeat_timeout=200 * ms) as master:
        master.wait_for_nodes()
        if start:
            master.start()
        pvs = pv_table(master.limits, THRESHOLDS)
        table = pvs if edit is None else edit(pvs)
        bridge = EpicsBridge(master, table, PREFIX, PERIOD, restart=restart)
        loop = asyncio.new_event_loop()
        ready = threading.Event()
        task = loop.create_task(bridge.serve(["127.0.0.1"], ready.set))

        def run() -> None:
            with contextlib.suppress(asyncio.CancelledError):
                loop.run_until_complete(task)

        thread = threading.Thread(target=run, daemon=True)
        thread.start()
        assert ready.wait(10.0)
        try:
            yield Served(bridge, environment)
            assert not task.done(), task  # still serving at the end of the test
        finally:
            loop.call_soon_threadsafe(task.cancel)
            thread.join(10.0)
            loop.close()


def unclosed_after_gc() -> list[str]:
    """The ResourceWarnings (unclosed sockets, ...) that a garbage collection gives now."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ResourceWarning)
        gc.collect()
    return [str(w.message) for w in caught if issubclass(w.category, ResourceWarning)]


def wait_for(predicate: Callable[[], object], timeout: float = 5.0) -> None:
    """Poll ``predicate`` every 20 ms until it is true; fail after ``timeout`` seconds."""
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, "condition not met in time"
        time.sleep(0.02)


def wait_cycles(bridge: EpicsBridge, cycles: int = 2) -> None:
    """Wait until the bridge has polled ``cycles`` more times (every node read and posted)."""
    before = bridge.cycles
    wait_for(lambda: bridge.cycles >= before + cycles)


@contextlib.contextmanager
def tap_uploads(channel: str, node_id: int) -> Iterator[dict[tuple[int, int], list[float]]]:
    """Listen on the virtual bus ``channel``: the timestamps of the SDO upload responses of
    node ``node_id`` (default SDO channel) by object (index, sub-index), while the block runs.

    The virtual bus stamps a frame once, when it is sent, for every receiver: what the tap
    records is the very timestamp the master's SDO client got.
    """
    _, from_node = sdo_channel_cob_ids(node_id, 0)
    answers: dict[tuple[int, int], list[float]] = defaultdict(list)

    def on_frame(message: can.Message) -> None:  # an SDO upload (initiate) response
        data = message.data
        if message.arbitration_id == from_node and data[0] & 0xE0 == 0x40:
            answers[int.from_bytes(data[1:3], "little"), data[3]].append(message.timestamp)

    with can.Bus(interface="virtual", channel=channel) as tap:
        notifier = can.Notifier(tap, [on_frame])
        try:
            yield answers
        finally:
            notifier.stop()

"""Additional SDO server channels (CiA 301 objects 0x1201 ff.): identifiers and isolation."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import can
import canopen
import pytest
from canopen.sdo.client import BlockUploadStream
from canopen.sdo.exceptions import SdoAbortedError

from rfpmt.slow_control.broker import SocketcandBroker
from rfpmt.slow_control.bus import open_bus
from rfpmt.slow_control.devices import SimulatedClock
from rfpmt.slow_control.errors import DeviceValueError
from rfpmt.slow_control.nodes import simulated_crate
from rfpmt.slow_control.object_dictionary import SDO_CHANNELS, eds_path, sdo_channel_cob_ids


def test_channel_zero_is_the_default_sdo() -> None:
    assert sdo_channel_cob_ids(10, 0) == (0x60A, 0x58A)


def test_additional_channels_are_29_bit_and_all_distinct() -> None:
    ids = [
        cob
        for node in range(1, 128)
        for k in range(SDO_CHANNELS + 1)
        for cob in sdo_channel_cob_ids(node, k)
    ]
    assert len(set(ids)) == len(ids)
    extended = [
        sdo_channel_cob_ids(n, k) for n in range(1, 128) for k in range(1, SDO_CHANNELS + 1)
    ]
    assert all(0x7FF < cob <= 0x1FFFFFFF for pair in extended for cob in pair)
    assert sdo_channel_cob_ids(10, 3) == (0x3060A, 0x3058A)


@pytest.mark.parametrize(
    ("node_id", "channel", "match"),
    [
        (0, 1, "node_id=0"),
        (128, 1, "node_id=128"),
        (10, -1, "channel=-1"),
        (10, SDO_CHANNELS + 1, f"channel={SDO_CHANNELS + 1}"),
    ],
)
def test_exceptions(node_id: int, channel: int, match: str) -> None:
    with pytest.raises(DeviceValueError, match=match):
        sdo_channel_cob_ids(node_id, channel)


# -- the servers on the bus ----------------------------------------------------------------------

RECV_TIMEOUT = 2.0  # s; every wait for an answer that must come is bounded


@pytest.fixture
def crate_channel(quiet_canopen: None, channel: str) -> Iterator[str]:
    del quiet_canopen
    with simulated_crate(channel, clock=SimulatedClock()):
        yield channel


class Client:
    """One host program: its own bus connection, network and node 10 on SDO channel ``k``."""

    def __init__(self, bus_channel: str, sdo_channel: int) -> None:
        self.network = canopen.Network(can.Bus(interface="virtual", channel=bus_channel))
        self.network.connect()
        self.node = self.network.add_node(10, str(eds_path("hv")))
        self.sdo = self.node.sdo
        if sdo_channel:
            self.sdo = self.node.add_sdo(*sdo_channel_cob_ids(10, sdo_channel))
            # canopen 2.4 subscribes a channel added to an associated node but leaves its
            # client without the network it sends on
            self.sdo.network = self.network
        self.sdo.RESPONSE_TIMEOUT = RECV_TIMEOUT

    def close(self) -> None:
        self.network.disconnect()


def test_twelve_clients_on_their_own_channels_get_only_their_own_answers(
    crate_channel: str,
) -> None:
    clients = [Client(crate_channel, k) for k in range(1, 13)]
    try:
        clients[0].node.nmt.state = "OPERATIONAL"
        clients[0].sdo[0x1017].raw  # noqa: B018  (round trip: the start has been processed)
        results: dict[int, list[str]] = {}

        def work(number: int, client: Client) -> None:
            outcome = []
            trip_time = client.sdo[0x2015][4]
            for write in range(20):
                refused = write % 2 == 1  # 20 s is above the EDS limit of 10 s
                try:
                    trip_time.raw = 20000 if refused else 100
                    outcome.append("refused reported done" if refused else "ok")
                except SdoAbortedError as error:
                    right = refused and error.code == 0x06090031
                    outcome.append("ok" if right else f"valid reported {error}")
                if trip_time.raw != 100:
                    outcome.append("read back wrong")
            results[number] = outcome

        threads = [threading.Thread(target=work, args=pair) for pair in enumerate(clients)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=60)
        bad = {n: [o for o in outcome if o != "ok"] for n, outcome in results.items()}
        assert sorted(results) == list(range(12))
        assert all(len(outcome) == 20 for outcome in results.values())
        assert {n: b for n, b in bad.items() if b} == {}
    finally:
        for client in clients:
            client.close()


def test_a_channel_serves_the_whole_dictionary_and_names_its_cob_ids(crate_channel: str) -> None:
    client = Client(crate_channel, 7)
    try:
        assert client.sdo[0x1207][1].raw == 0x20070000 | 0x60A
        assert client.sdo[0x1207][2].raw == 0x20070000 | 0x58A
        assert client.sdo[0x1008].raw == "RFPMT-HV"  # segmented upload on the channel
        with pytest.raises(SdoAbortedError) as error:
            client.sdo[0x2010][1].raw = 100.0  # PRE-OPERATIONAL: the same checks as channel 0
        assert error.value.code == 0x08000022
    finally:
        client.close()


@pytest.mark.parametrize("sdo_channel", [0, 16])
@pytest.mark.parametrize(
    ("index", "subindex", "data"),
    [(0x1008, 0, b"RFPMT-HV"), (0x100A, 0, b"rfpmt-0.1"), (0x1018, 2, b"\x01\0\0\0")],
)
def test_block_upload_with_canopens_client(
    crate_channel: str, sdo_channel: int, index: int, subindex: int, data: bytes
) -> None:
    client = Client(crate_channel, sdo_channel)
    try:
        with client.sdo.open(index, subindex, "rb", block_transfer=True) as stream:
            assert stream.read() == data
    finally:
        client.close()


def test_block_upload_in_blocks_of_one_segment(
    crate_channel: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(BlockUploadStream, "blksize", 1)  # "rfpmt-0.1": two blocks
    client = Client(crate_channel, 3)
    try:
        with client.sdo.open(0x100A, 0, "rb", block_transfer=True) as stream:
            assert stream.read() == b"rfpmt-0.1"
        assert client.sdo[0x1008].raw == "RFPMT-HV"  # the channel is free again
    finally:
        client.close()


def _exchange(bus: can.BusABC, request: bytes, channel: int = 0) -> bytes:
    rx, tx = sdo_channel_cob_ids(10, channel)
    bus.send(can.Message(arbitration_id=rx, data=request, is_extended_id=rx > 0x7FF))
    deadline = time.monotonic() + RECV_TIMEOUT
    while (remaining := deadline - time.monotonic()) > 0:
        frame = bus.recv(timeout=remaining)
        if frame is not None and frame.arbitration_id == tx:
            return bytes(frame.data)
    msg = f"no SDO answer to {request.hex()}"
    raise AssertionError(msg)


def test_block_upload_protocol_errors_and_switch(crate_channel: str) -> None:
    bus = can.Bus(interface="virtual", channel=crate_channel)
    try:
        abort = b"\x80\x08\x10\x00"
        # a download after a block upload's initiate ends the block upload
        assert _exchange(bus, b"\xa0\x08\x10\x00\x7f\x00\0\0")[:1] == b"\xc2"
        assert _exchange(bus, b"\x2b\x17\x10\x00\x64\0\0\0")[:1] == b"\x60"  # heartbeat
        assert _exchange(bus, b"\xa3\0\0\0\0\0\0\0")[4:] == b"\x01\x00\x04\x05"
        # block size 0: abort "invalid block size"
        assert _exchange(bus, b"\xa4\x08\x10\x00\x00\x00\0\0") == abort + b"\x02\x00\x04\x05"
        # start without an initiate: abort "command specifier not valid"
        assert _exchange(bus, b"\xa3\0\0\0\0\0\0\0")[4:] == b"\x01\x00\x04\x05"
        # protocol switch threshold above the size: a plain (segmented) upload answers
        answer = _exchange(bus, b"\xa0\x08\x10\x00\x7f\x10\0\0", channel=2)
        assert answer == b"\x41\x08\x10\x00\x08\0\0\0"
        # the block upload itself, by hand: initiate, start, one block of 2 segments, end
        assert _exchange(bus, b"\xa0\x08\x10\x00\x7f\x00\0\0", channel=2) == (
            b"\xc2\x08\x10\x00\x08\0\0\0"
        )
        assert _exchange(bus, b"\xa3\0\0\0\0\0\0\0", channel=2) == b"\x01RFPMT-H"
        assert bus.recv(timeout=RECV_TIMEOUT).data == b"\x82V\0\0\0\0\0\0"  # type: ignore[union-attr]
        assert _exchange(bus, b"\xa2\x02\x7f\0\0\0\0\0", channel=2) == b"\xd9\0\0\0\0\0\0\0"
        bus.send(can.Message(arbitration_id=sdo_channel_cob_ids(10, 2)[0], data=b"\xa1" + bytes(7)))
        assert _exchange(bus, b"\x40\x08\x10\x00\0\0\0\0", channel=2)[:1] == b"\x41"  # free again
    finally:
        bus.shutdown()


def test_a_channel_through_the_loopback_socketcand_broker() -> None:
    """29-bit identifiers survive the socketcand protocol (8 hex digits) both ways."""
    with SocketcandBroker() as broker:
        port = broker.port
        with simulated_crate("sdo", "socketcand", clock=SimulatedClock(), port=port):
            network = canopen.Network(open_bus("socketcand", "sdo", port=port))
            network.connect()
            try:
                node = network.add_node(10, str(eds_path("hv")))
                sdo = node.add_sdo(*sdo_channel_cob_ids(10, 5))
                sdo.network = network
                sdo.RESPONSE_TIMEOUT = RECV_TIMEOUT
                assert sdo[0x1205][1].raw == 0x2005060A
            finally:
                network.disconnect()

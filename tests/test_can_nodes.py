"""The device nodes against an independent CANopen master (canopen RemoteNode) and raw frames."""

from __future__ import annotations

import math
import struct
import time
import uuid
from collections.abc import Iterator

import can
import canopen
import pytest
from canopen.objectdictionary import ODVariable
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError
from hepunits import ms, s

from rfpmt.slow_control.devices import SimulatedClock
from rfpmt.slow_control.nodes import SimulatedCrate, simulated_crate
from rfpmt.slow_control.object_dictionary import (
    DEVICE_NODE_IDS,
    eds_path,
    iter_variables,
    load_object_dictionary,
)

# s; every wait for a frame that must come is bounded, with room for the stalls of a VM
RECV_TIMEOUT = 2.0


pytestmark = pytest.mark.usefixtures("quiet_canopen")


class Master:
    """A canopen master plus a raw python-can bus on the crate's channel."""

    def __init__(self, channel: str) -> None:
        self.network = canopen.Network(
            can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        )
        self.network.NOTIFIER_CYCLE = 0.05
        self.network.connect()
        self.nodes = {
            device: self.network.add_node(node_id, str(eds_path(device)))
            for device, node_id in DEVICE_NODE_IDS.items()
        }
        for node in self.nodes.values():  # answers that must come (tests of silence set less)
            node.sdo.RESPONSE_TIMEOUT = RECV_TIMEOUT
        self.raw = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)

    def start(self) -> None:
        for node in self.nodes.values():
            node.nmt.state = "OPERATIONAL"

    def send(self, can_id: int, data: bytes) -> None:
        self.raw.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))

    def receive(self, can_id: int, timeout: float = RECV_TIMEOUT) -> can.Message | None:
        """Next frame with ``can_id`` within ``timeout`` seconds, else None."""
        deadline = time.monotonic() + timeout
        while (remaining := deadline - time.monotonic()) > 0:
            message = self.raw.recv(timeout=remaining)
            if message is not None and message.arbitration_id == can_id:
                return message
        return None

    def drain(self) -> None:
        """Forget the frames received so far."""
        while self.raw.recv(timeout=0) is not None:
            pass

    def close(self) -> None:
        self.raw.shutdown()
        self.network.disconnect()


@pytest.fixture
def setup() -> Iterator[tuple[SimulatedCrate, Master]]:
    channel = f"nodes-{uuid.uuid4().hex}"
    with simulated_crate(channel, clock=SimulatedClock(), heartbeat_time=50 * ms) as crate:
        master = Master(channel)
        try:
            yield crate, master
        finally:
            master.close()


def _sdo(node: canopen.RemoteNode, var: ODVariable) -> canopen.sdo.base.Variable:
    entry = node.sdo[var.index]
    return (
        entry[var.subindex]
        if not isinstance(node.object_dictionary[var.index], ODVariable)
        else entry
    )


#: objects whose write is an action, not a stored value (events cleared, chain reset)
ACTIONS = {("hv", 0x2002), ("env", 0x2024)}


@pytest.mark.parametrize("device", sorted(DEVICE_NODE_IDS))
def test_every_object_reads_and_writes_as_its_eds_says(
    setup: tuple[SimulatedCrate, Master], device: str
) -> None:
    crate, master = setup
    node = master.nodes[device]
    ratings = crate.nodes[device].model.configuration_indices
    counted = {"read": 0, "write": 0, "ro": 0, "rating": 0}
    # limits of REAL objects from the EDS (canopen's reader leaves them out)
    variables = list(iter_variables(load_object_dictionary(device)))
    # the ratings first, in PRE-OPERATIONAL; left at their EDS maxima for the set values
    for var in (var for var in variables if var.index in ratings and var.writable):
        for written in (var.min, var.default, var.max):
            _sdo(node, var).raw = written
            assert _sdo(node, var).raw == pytest.approx(written, rel=1e-7), var.qualname
        counted["rating"] += 1
    master.start()
    for var in (var for var in variables if not (var.index in ratings and var.writable)):
        sdo = _sdo(node, var)
        assert var.readable
        if var.index == 0x1003 and var.subindex > 0:  # empty error history: no entries
            assert _abort(lambda sdo=sdo: sdo.raw) == 0x08000024  # type: ignore[misc]
            continue
        value = sdo.raw
        counted["read"] += 1
        if var.access_type == "const":
            assert value == var.default
        if not var.writable:
            with pytest.raises(SdoAbortedError) as error:
                sdo.raw = var.default if var.default is not None else 0
            assert error.value.code == 0x06010002
            counted["ro"] += 1
            continue
        for written in (var.max, var.min, var.default):
            sdo.raw = written
            expected = 0 if (device, var.index) in ACTIONS else written
            assert sdo.raw == pytest.approx(expected, rel=1e-7), var.qualname
        counted["write"] += 1
    assert counted["rating"] >= len(ratings)
    assert min(counted["read"], counted["write"], counted["ro"]) >= 3


def _abort(action: object) -> int:
    with pytest.raises(SdoAbortedError) as error:
        action()  # type: ignore[operator]
    return int(error.value.code)


def test_abort_codes(setup: tuple[SimulatedCrate, Master]) -> None:
    crate, master = setup
    hv, rf, env = (master.nodes[d] for d in ("hv", "rf", "env"))

    def write(node: canopen.RemoteNode, index: int, sub: int, value: object) -> None:
        entry = node.sdo[index]
        (entry[sub] if sub else entry).raw = value

    # refused in PRE-OPERATIONAL: set values need OPERATIONAL
    assert _abort(lambda: write(hv, 0x2010, 1, 100.0)) == 0x08000022
    master.start()
    write(hv, 0x2010, 1, 100.0)
    assert _abort(lambda: write(hv, 0x2010, 1, 10000.5)) == 0x06090031
    assert _abort(lambda: write(hv, 0x2010, 1, -0.5)) == 0x06090032
    assert _abort(lambda: write(hv, 0x2010, 1, math.nan)) == 0x06090030
    assert _abort(lambda: write(hv, 0x2015, 1, 10001)) == 0x06090031
    assert _abort(lambda: write(rf, 0x2001, 0, 1)) == 0x06090032
    assert _abort(lambda: write(hv, 0x2011, 1, 1.0)) == 0x06010002
    assert _abort(lambda: write(rf, 0x1008, 0, "x")) == 0x06010002
    assert _abort(lambda: hv.sdo.download(0x2010, 1, b"\x00\x00")) == 0x06070010
    assert _abort(lambda: hv.sdo.download(0x2000, 1, b"\x01\x00\x00\x00")) == 0x06070010
    assert _abort(lambda: hv.sdo.upload(0x3000, 0)) == 0x06020000
    assert _abort(lambda: hv.sdo.download(0x3000, 0, b"\x01")) == 0x06020000
    assert _abort(lambda: hv.sdo.upload(0x2010, 9)) == 0x06090011
    # refused in the present device state
    crate.env.set_door(False, crate.clock.now())
    assert _abort(lambda: write(hv, 0x2000, 1, 1)) == 0x08000022
    assert _abort(lambda: write(env, 0x2024, 0, 1)) == 0x08000022
    write(rf, 0x2020, 0, 1)
    assert _abort(lambda: write(rf, 0x2001, 0, 3)) == 0x08000022
    # the refused set values left the stored values alone
    assert hv.sdo[0x2010][1].raw == 100.0
    assert rf.sdo[0x2001].raw == 4


def test_raw_malformed_sdo_frames(setup: tuple[SimulatedCrate, Master]) -> None:
    _, master = setup
    master.start()
    cases = [
        (bytes([0xE0, 0x10, 0x20, 1, 0, 0, 0, 0]), 0x05040001),  # no such command specifier
        (bytes([0x00, 0, 0, 0, 0, 0, 0, 0]), 0x05040001),  # segment without an initiate
        (bytes([0x60, 0, 0, 0, 0, 0, 0, 0]), 0x05040001),  # upload segment without an initiate
        (bytes([0x23, 0x10, 0x20, 9, 0, 0, 0, 0]), 0x06090011),  # no sub-index 9
    ]
    for request, code in cases:
        master.send(0x60A, request)
        response = master.receive(0x58A)
        assert response is not None
        assert response.data[0] == 0x80
        assert struct.unpack_from("<L", response.data, 4)[0] == code
    # frames shorter than 8 bytes are not SDO requests: no answer, and no harm
    master.send(0x60A, bytes([0x40, 0x10, 0x20]))
    master.send(0x60A, b"")
    assert master.receive(0x58A, timeout=0.2) is None
    assert master.nodes["hv"].sdo[0x1018][2].raw == 1


def test_nmt_stopped_node_is_silent_and_malformed_nmt_is_ignored(
    setup: tuple[SimulatedCrate, Master],
) -> None:
    crate, master = setup
    hv = master.nodes["hv"]
    hv.sdo.RESPONSE_TIMEOUT = 0.2
    master.send(0x000, bytes([0x01]))  # one byte: not an NMT command
    master.send(0x000, bytes([0x01, 0x0A, 0x00]))
    assert crate.nodes["hv"].nmt.state == "PRE-OPERATIONAL"
    hv.nmt.state = "STOPPED"
    with pytest.raises(SdoCommunicationError):
        hv.sdo[0x1017].raw  # noqa: B018
    hv.nmt.state = "OPERATIONAL"
    # a heartbeat the node sent before it took the command may still arrive (seen on a slow
    # machine): the next ones must report the new state
    deadline = time.monotonic() + RECV_TIMEOUT
    while (remaining := deadline - time.monotonic()) > 0:
        if hv.nmt.wait_for_heartbeat(timeout=remaining) == "OPERATIONAL":
            break
    assert hv.nmt.state == "OPERATIONAL"
    assert hv.sdo[0x1017].raw == 50


def _wait_for_bootup(master: Master, can_id: int) -> None:
    """Skip heartbeats until the boot-up frame (one byte 0) arrives; bounded."""
    for _ in range(20):
        frame = master.receive(can_id)
        assert frame is not None
        if bytes(frame.data) == b"\x00":
            return
    pytest.fail("no boot-up message")


def test_nmt_resets(setup: tuple[SimulatedCrate, Master]) -> None:
    _, master = setup
    hv = master.nodes["hv"]
    master.start()
    hv.sdo[0x2010][2].raw = 123.0
    hv.sdo[0x1017].raw = 70
    hv.nmt.state = "RESET COMMUNICATION"
    _wait_for_bootup(master, 0x70A)
    assert hv.sdo[0x1017].raw == 100  # EDS default again
    hv.nmt.state = "OPERATIONAL"
    assert hv.sdo[0x2010][2].raw == 123.0  # application values kept
    hv.nmt.state = "RESET"
    _wait_for_bootup(master, 0x70A)
    assert hv.sdo[0x2010][2].raw == 0.0  # power-on value
    assert master.receive(0x70A) is not None
    assert hv.nmt.wait_for_heartbeat(timeout=RECV_TIMEOUT) == "PRE-OPERATIONAL"


def test_tpdos_on_sync(setup: tuple[SimulatedCrate, Master]) -> None:
    crate, master = setup
    hv = master.nodes["hv"]
    master.network.sync.transmit()
    assert master.receive(0x18A, timeout=0.2) is None  # no PDO before OPERATIONAL
    master.start()
    hv.sdo[0x2013][1].raw = 100.0
    hv.sdo[0x2010][1].raw = 1000.0
    hv.sdo[0x2000][1].raw = 1
    crate.advance(4 * s)
    master.network.sync.transmit()
    frame = master.receive(0x18A)
    assert frame is not None
    assert struct.unpack("<ff", frame.data) == pytest.approx((400.0, 0.0), rel=1e-6)
    currents = master.receive(0x38A)
    assert currents is not None
    assert struct.unpack("<ff", currents.data)[0] == pytest.approx(400 / 10e9 * 1e6, rel=1e-6)
    rf_frame = master.receive(0x18B)
    assert rf_frame is not None
    assert struct.unpack("<d", rf_frame.data)[0] == 612.25e6
    hv.sdo[0x1800][2].raw = 2  # every second SYNC
    master.drain()
    for _ in range(4):
        master.network.sync.transmit()
    assert master.receive(0x18A) is not None
    assert master.receive(0x18A) is not None
    assert master.receive(0x18A, timeout=0.2) is None


def _emcy(node: canopen.RemoteNode, code: int) -> canopen.emcy.EmcyError | None:
    """The first EMCY with ``code`` the master has logged, waiting up to RECV_TIMEOUT."""
    deadline = time.monotonic() + RECV_TIMEOUT
    while time.monotonic() < deadline:
        for entry in list(node.emcy.log):
            if entry.code == code:
                return entry
        time.sleep(0.005)
    return None


def test_rpdos_apply_through_the_same_checks(setup: tuple[SimulatedCrate, Master]) -> None:
    _, master = setup
    hv = master.nodes["hv"]
    master.send(0x20A, struct.pack("<ff", 1.0, 2.0))  # PRE-OPERATIONAL: ignored
    master.start()
    hv.sdo[0x1017].raw  # noqa: B018  (round trip: the NMT start has been processed)
    assert hv.sdo[0x2010][1].raw == 0.0
    master.send(0x20A, struct.pack("<ff", 1500.0, 300.0))
    hv.sdo[0x1017].raw  # noqa: B018
    assert (hv.sdo[0x2010][1].raw, hv.sdo[0x2010][2].raw) == (1500.0, 300.0)
    master.send(0x20A, struct.pack("<ff", 20000.0, 1.0))  # out of range: nothing applied
    assert _emcy(hv, 0x6320) is not None
    assert (hv.sdo[0x2010][1].raw, hv.sdo[0x2010][2].raw) == (1500.0, 300.0)
    master.send(0x20A, b"\x00\x00")
    assert _emcy(hv, 0x8210) is not None
    hv.sdo[0x1400][2].raw = 0  # synchronous: applied at the next SYNC
    master.send(0x20A, struct.pack("<ff", 700.0, 800.0))
    assert hv.sdo[0x2010][1].raw == 1500.0
    master.network.sync.transmit()
    hv.sdo[0x1017].raw  # noqa: B018
    assert hv.sdo[0x2010][1].raw == 700.0
    master.send(0x40A, bytes([1, 0, 0, 0]))  # RPDO3: channel commands
    hv.sdo[0x1017].raw  # noqa: B018
    assert hv.sdo[0x2000][1].raw == 1


def _trip_mcp_out(crate: SimulatedCrate, master: Master) -> canopen.RemoteNode:
    """Start the nodes, ramp MCP-out (200 MOhm) past its 5 uA trip current; return the HV node."""
    hv = master.nodes["hv"]
    master.start()
    hv.sdo[0x2014][3].raw = 5.0
    hv.sdo[0x2013][3].raw = 100.0
    hv.sdo[0x2010][3].raw = 2000.0
    hv.sdo[0x2000][3].raw = 1
    crate.advance(11 * s)  # 5 uA at 1 kV, reached after 10 s
    return hv


def test_an_rpdo_refused_for_the_device_state_applies_nothing(
    setup: tuple[SimulatedCrate, Master],
) -> None:
    # RPDO3 switches the four channels at once: with MCP-out's trip latched MCP-in may not be
    # switched on, and the photocathode before it in the same PDO must stay off too
    crate, master = setup
    hv = _trip_mcp_out(crate, master)
    assert hv.sdo[0x2001][3].raw & 0x04  # MCP-out tripped, latched
    master.send(0x40A, bytes([1, 1, 0, 0]))
    assert _emcy(hv, 0x6320) is not None
    assert [hv.sdo[0x2000][n].raw for n in range(1, 5)] == [0, 0, 0, 0]
    master.send(0x40A, bytes([1, 0, 0, 0]))  # the photocathode alone may
    hv.sdo[0x1017].raw  # noqa: B018  (round trip: the RPDO has been processed)
    assert hv.sdo[0x2000][1].raw == 1


def test_emcy_on_trip_reaches_the_master(setup: tuple[SimulatedCrate, Master]) -> None:
    hv = _trip_mcp_out(*setup)
    emcy = _emcy(hv, 0x2310)
    assert emcy is not None
    assert emcy.data[0] == 3
    assert emcy.register & 0x02
    assert hv.sdo[0x2001][3].raw & 0x04
    assert hv.sdo[0x1001].raw & 0x02


def test_emcy_carries_the_error_register_and_fills_the_error_field(
    setup: tuple[SimulatedCrate, Master],
) -> None:
    _, master = setup
    hv = master.nodes["hv"]
    master.start()
    assert hv.sdo[0x1003][0].raw == 0
    master.send(0x20A, b"\x00\x00")  # RPDO1 of the wrong length: EMCY 0x8210
    emcy = _emcy(hv, 0x8210)
    assert emcy is not None
    # generic + communication error, latched until the error field is cleared
    assert emcy.register == hv.sdo[0x1001].raw == 0x11
    assert hv.sdo[0x1003][0].raw == 1
    assert hv.sdo[0x1003][1].raw == 0x8210 | 1 << 16  # vendor byte 0: the PDO number
    with pytest.raises(SdoAbortedError) as error:
        hv.sdo[0x1003][2].raw  # noqa: B018  (one entry only)
    assert error.value.code == 0x08000024
    with pytest.raises(SdoAbortedError) as error:
        hv.sdo.download(0x1003, 0, b"\x01")  # only 0 may be written
    assert error.value.code == 0x06090030
    hv.sdo[0x1003][0].raw = 0
    assert (hv.sdo[0x1003][0].raw, hv.sdo[0x1001].raw) == (0, 0)
    reset = _emcy(hv, 0x0000)
    assert reset is not None
    assert reset.register == 0

"""Fuzz the device nodes with random frames: they never crash, never accept a set value
outside the limits of their EDS or beyond the detector's ratings, and keep the MCP range."""

from __future__ import annotations

import logging
import uuid
from collections.abc import Iterator

import can
import pytest
from hepunits import volt
from hypothesis import given, settings
from hypothesis import strategies as st

from rfpmt.slow_control.devices import SimulatedClock
from rfpmt.slow_control.nodes import SimulatedCrate, simulated_crate
from rfpmt.slow_control.object_dictionary import (
    DEVICE_NODE_IDS,
    SDO_CHANNELS,
    eds_limits,
    iter_variables,
    sdo_channel_cob_ids,
)


@pytest.fixture(scope="module")
def fuzzed_crate() -> Iterator[tuple[SimulatedCrate, can.BusABC]]:
    """The crate and a bare bus for the whole module (canopen quiet up to CRITICAL: the fuzzed
    traffic is malformed on purpose)."""
    logger = logging.getLogger("canopen")
    level = logger.level
    logger.setLevel(logging.CRITICAL)
    channel = f"fuzz-{uuid.uuid4().hex}"
    with simulated_crate(channel, clock=SimulatedClock()) as crate:
        bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        try:
            yield crate, bus
        finally:
            bus.shutdown()
            logger.setLevel(level)


node_ids = st.sampled_from(sorted(DEVICE_NODE_IDS.values()))
manufacturer = st.integers(0x2000, 0x2034)
sdo_servers = st.tuples(node_ids, st.integers(0, SDO_CHANNELS)).map(
    lambda pair: sdo_channel_cob_ids(*pair)[0]
)
sdo_requests = st.builds(
    lambda ccs, flags, index, sub, payload: (
        bytes([ccs << 5 | flags]) + index.to_bytes(2, "little") + bytes([sub]) + payload
    ),
    st.integers(0, 7),
    st.integers(0, 31),
    st.one_of(manufacturer, st.integers(0, 0xFFFF)),
    st.integers(0, 9),
    st.binary(min_size=0, max_size=4),
)
frames = st.one_of(
    st.tuples(sdo_servers, sdo_requests),
    st.tuples(node_ids.map(lambda n: 0x600 + n), st.binary(max_size=8)),
    st.tuples(
        node_ids.flatmap(lambda n: st.sampled_from([0x200 + n, 0x300 + n, 0x400 + n])),
        st.binary(max_size=8),
    ),
    st.tuples(st.just(0x000), st.binary(max_size=3)),
    st.tuples(st.just(0x000), st.sampled_from([b"\x01\x00", b"\x80\x00", b"\x01\x0a"])),
    st.tuples(st.just(0x080), st.binary(max_size=2)),
)


def _in_limits(crate: SimulatedCrate) -> list[str]:
    """Every set value whose present value lies outside its EDS limits (none expected)."""
    bad = []
    for device, node in crate.nodes.items():
        limits = eds_limits(device)
        for var in iter_variables(node.object_dictionary):
            key = (var.index, var.subindex)
            if key not in limits or not var.writable or var.index < 0x2000:
                continue
            value = var.decode_raw(node.get_data(*key))
            low, high = limits[key]
            if not (low is None or value >= var.min) or not (high is None or value <= var.max):
                bad.append(f"{device} 0x{var.index:04X}:{var.subindex} = {value}")
    return bad


@settings(max_examples=150, derandomize=True)
@given(st.lists(frames, min_size=1, max_size=12))
def test_random_frames_never_crash_nor_break_limits(
    fuzzed_crate: tuple[SimulatedCrate, can.BusABC], sequence: list[tuple[int, bytes]]
) -> None:
    sim, bus = fuzzed_crate
    start_all = (0x000, b"\x01\x00")  # OPERATIONAL, so that set values get range-checked
    for can_id, data in [start_all, *sequence, start_all]:
        bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=can_id > 0x7FF))
    # a full SDO round trip to every node after the frames: they still work, in order
    for device, node_id in DEVICE_NODE_IDS.items():
        bus.send(
            can.Message(
                arbitration_id=0x600 + node_id,
                data=b"\x40\x18\x10\x02\0\0\0\0",
                is_extended_id=False,
            )
        )
        reply = None
        for _ in range(200):
            frame = bus.recv(timeout=1.0)
            assert frame is not None, f"{device} stopped answering"
            if frame.arbitration_id == 0x580 + node_id and frame.data[:4] == b"\x43\x18\x10\x02":
                reply = frame
                break
        assert reply is not None
    sim.advance(0.1e9)
    assert sim.network.notifier is not None
    assert sim.network.notifier.exception is None
    assert _in_limits(sim) == []
    assert _beyond_ratings(sim) == []


def _beyond_ratings(crate: SimulatedCrate) -> list[str]:
    """Set values above the detector's ratings, and an MCP gap out of range (none expected)."""
    bad = []
    for number, ch in enumerate(crate.hv.channels, start=1):
        for value, limit in (
            (ch.voltage_set, ch.voltage_limit),
            (ch.voltage, ch.voltage_limit),
            (ch.ramp_rate, ch.ramp_limit),
            (ch.trip_current, ch.current_limit),
        ):
            if value > limit:
                bad.append(f"HV channel {number}: {value} > {limit}")
    mcp_in, mcp_out = crate.hv.mcp_pair
    if not -1e-9 * volt <= mcp_out.voltage - mcp_in.voltage <= crate.hv.mcp_differential:
        bad.append(f"MCP gap {(mcp_out.voltage - mcp_in.voltage) / volt} V")
    if crate.rf.amplitude_set > crate.rf.amplitude_limit:
        bad.append(f"RF amplitude {crate.rf.amplitude_set / volt} V")
    return bad

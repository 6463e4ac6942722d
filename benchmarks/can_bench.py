"""Slow-control bus throughput on python-can's virtual bus.

* SDO round trips per second: expedited uploads of 0x1018:02 by a canopen master, from canopen's
  stock ``LocalNode`` (baseline: no NMT gating, no device model) and from our ``DeviceNode`` (NMT
  and length checks, model behind the manufacturer objects); plus uploads of a model-backed object
  (HV measured voltage) and through ``SlowControl.hv.read``.
* Sustained PDO throughput: SYNC frames sent back to back, TPDO frames received per second at the
  master until the last one arrives (the crate answers each SYNC with 10 TPDOs), against the raw
  virtual bus frame rate.

Run ``python benchmarks/can_bench.py [--quick]``; it prints each rate and the ratios.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
import uuid

import can
import canopen

from rfpmt.slow_control import NOTIFIER_CYCLE, eds_path, simulated_crate
from rfpmt.slow_control.devices import SimulatedClock
from rfpmt.slow_control.master import SlowControl


def _master(channel: str) -> canopen.Network:
    network = canopen.Network(can.Bus(interface="virtual", channel=channel))
    network.NOTIFIER_CYCLE = NOTIFIER_CYCLE
    network.connect()
    return network


def _rate(action: object, count: int) -> float:
    start = time.perf_counter()
    for _ in range(count):
        action()  # type: ignore[operator]
    return count / (time.perf_counter() - start)


def sdo_baseline(count: int) -> float:
    """Round trips/s against canopen's stock LocalNode with the HV EDS."""
    channel = f"bench-{uuid.uuid4().hex}"
    server = _master(channel)
    server.create_node(10, str(eds_path("hv")))
    client = _master(channel)
    node = client.add_node(10, str(eds_path("hv")))
    try:
        return _rate(lambda: node.sdo.upload(0x1018, 2), count)
    finally:
        client.disconnect()
        server.disconnect()


def sdo_ours(count: int) -> dict[str, float]:
    """Round trips/s against the simulated crate."""
    channel = f"bench-{uuid.uuid4().hex}"
    with simulated_crate(channel, clock=SimulatedClock()):
        network = _master(channel)
        node = network.add_node(10, str(eds_path("hv")))
        node.nmt.state = "OPERATIONAL"
        rates = {
            "communication object 0x1018:02": _rate(lambda: node.sdo.upload(0x1018, 2), count),
            "model object 0x2011:01": _rate(lambda: node.sdo.upload(0x2011, 1), count),
            "download 0x2010:01": _rate(
                lambda: node.sdo.download(0x2010, 1, b"\0\0\x80\x3f"), count
            ),
        }
        network.disconnect()
        with SlowControl(can.Bus(interface="virtual", channel=channel)) as client:
            rates["SlowControl.hv.read 0x2011:01"] = _rate(lambda: client.hv.read(0x2011, 1), count)
    return rates


def pdo_throughput(syncs: int) -> tuple[float, float]:
    """(TPDO frames/s received, fraction of the expected frames) for ``syncs`` SYNCs.

    The SYNCs go out back to back; the rate is frames received over the time from the first
    SYNC to the last TPDO, i.e. what the crate sustains.
    """
    channel = f"bench-{uuid.uuid4().hex}"
    with simulated_crate(channel, clock=SimulatedClock()):
        network = _master(channel)
        for node_id in (10, 11, 12):
            network.send_message(0, bytes([1, node_id]))
        received = [0, 0.0]
        lock = threading.Lock()

        def count(can_id: int, data: bytearray, timestamp: float) -> None:
            del can_id, data, timestamp
            with lock:
                received[0] += 1
                received[1] = time.perf_counter()

        tpdos = [base + node for base in (0x180, 0x280, 0x380, 0x480) for node in (10, 11, 12)]
        for cob_id in tpdos:
            network.subscribe(cob_id, count)
        time.sleep(0.05)
        start = time.perf_counter()
        for _ in range(syncs):
            network.sync.transmit()
        expected = syncs * 10  # HV 4, RF 3, environment 3 TPDOs per SYNC
        previous = -1
        while received[0] != previous and received[0] < expected:  # until the frames stop
            previous = int(received[0])
            time.sleep(0.2)
        network.disconnect()
    return received[0] / (received[1] - start), received[0] / expected


def raw_frames(duration: float) -> float:
    """Frames/s from one virtual bus to another, no CANopen (the bus's own ceiling)."""
    channel = f"bench-{uuid.uuid4().hex}"
    sender = can.Bus(interface="virtual", channel=channel)
    receiver = can.Bus(interface="virtual", channel=channel)
    message = can.Message(arbitration_id=0x18A, data=bytes(8), is_extended_id=False)
    count, start = 0, time.perf_counter()
    while time.perf_counter() - start < duration:
        sender.send(message)
        receiver.recv(timeout=1.0)
        count += 1
    elapsed = time.perf_counter() - start
    sender.shutdown()
    receiver.shutdown()
    return count / elapsed


def main() -> None:
    """Run the benchmarks and print the rates."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer transfers, shorter runs")
    args = parser.parse_args()
    logging.getLogger("canopen").setLevel(logging.WARNING)
    count, duration, syncs = (300, 1.0, 500) if args.quick else (3000, 5.0, 5000)
    baseline = sdo_baseline(count)
    print(f"SDO round trips/s, canopen LocalNode (baseline): {baseline:9.0f}")
    for name, rate in sdo_ours(count).items():
        print(f"SDO round trips/s, DeviceNode {name:32s} {rate:9.0f}  ({rate / baseline:.2f} x)")
    raw = raw_frames(duration)
    tpdo, fraction = pdo_throughput(syncs)
    print(f"raw virtual-bus frames/s (send + recv, no CANopen): {raw:9.0f}")
    print(
        f"sustained TPDO frames/s on SYNC ({syncs} SYNCs, {fraction:.1%} of the frames "
        f"received): {tpdo:9.0f} ({tpdo / raw:.2f} x raw)"
    )


if __name__ == "__main__":
    main()

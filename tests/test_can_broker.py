"""The loopback socketcand broker: protocol, and a crate in another process."""

from __future__ import annotations

import logging
import os
import re
import selectors
import socket
import subprocess
import sys
import time
from collections.abc import Iterator

import can
import pytest
from hepunits import kilovolt, ms, s, volt

from rfpmt.errors import ConfigError
from rfpmt.firmware_models.can_broker import HANDSHAKE_HOLD_OFF, SocketcandBroker
from rfpmt.firmware_models.can_bus import check_loopback, open_bus
from rfpmt.readout.slow_control import SlowControl


@pytest.fixture(autouse=True)
def _quiet_canopen() -> Iterator[None]:
    logger = logging.getLogger("canopen")
    level = logger.level
    logger.setLevel(logging.WARNING)
    yield
    logger.setLevel(level)


def _recv_text(sock: socket.socket, timeout: float = 1.0) -> str:
    sock.settimeout(timeout)
    return sock.recv(4096).decode("ascii")


def test_handshake_and_frame_forwarding() -> None:
    with SocketcandBroker() as broker:
        a = socket.create_connection(("127.0.0.1", broker.port), timeout=1)
        b = socket.create_connection(("127.0.0.1", broker.port), timeout=1)
        for sock in (a, b):
            assert _recv_text(sock) == "< hi >"
            sock.sendall(b"< open can0 >")
            assert _recv_text(sock) == "< ok >"
            sock.sendall(b"< rawmode >")
            assert _recv_text(sock) == "< ok >"
        time.sleep(HANDSHAKE_HOLD_OFF * 2)
        a.sendall(b"< send 123 3 1 a ff >< send 1FFFFFFF 0  >< send 800 1 1 >< bogus >")
        text = ""
        deadline = time.monotonic() + 1.0
        while text.count("< frame") < 2 and time.monotonic() < deadline:
            text += _recv_text(b)
        frames = re.findall(r"< frame (\w+) (\d+\.\d{6}) (\w*) >", text)
        assert [(f[0], f[2]) for f in frames] == [("123", "010AFF"), ("1FFFFFFF", "")]
        deadline = time.monotonic() + 1.0  # the broker handles the rest of the line meanwhile
        while broker.dropped < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert broker.dropped == 2  # an 11-bit ID above 0x7FF written with 3 digits, and junk
        a.close()
        b.close()


def test_python_can_clients_share_the_bus() -> None:
    with SocketcandBroker() as broker:
        one = can.Bus(interface="socketcand", channel="can0", host="127.0.0.1", port=broker.port)
        two = can.Bus(interface="socketcand", channel="can0", host="127.0.0.1", port=broker.port)
        time.sleep(HANDSHAKE_HOLD_OFF * 2)
        sent = can.Message(
            arbitration_id=0x18A, data=b"\x01\x02\x03\x04\x05\x06\x07\x08", is_extended_id=False
        )
        one.send(sent)
        received = two.recv(timeout=1.0)
        assert received is not None
        assert received.arbitration_id == 0x18A
        assert bytes(received.data) == bytes(sent.data)
        assert not received.is_extended_id
        assert one.recv(timeout=0.1) is None  # no echo to the sender
        one.shutdown()
        two.shutdown()


def test_only_loopback_addresses() -> None:
    assert check_loopback("127.0.0.1") == "127.0.0.1"
    assert check_loopback("::1") == "::1"
    with pytest.raises(ConfigError, match=r"host='192\.168\.1\.5' is not a loopback address"):
        SocketcandBroker(host="192.168.1.5")
    with pytest.raises(ConfigError, match="not a loopback"):
        open_bus("socketcand", host="example.invalid")
    with pytest.raises(ConfigError, match="interface='pcan' is not supported"):
        open_bus("pcan")


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def _wait_for_line(process: subprocess.Popen[str], pattern: str, timeout: float) -> re.Match[str]:
    assert process.stdout is not None
    selector = selectors.DefaultSelector()
    selector.register(process.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout
    seen = []
    while time.monotonic() < deadline:
        if selector.select(timeout=deadline - time.monotonic()):
            line = process.stdout.readline()
            seen.append(line)
            if match := re.search(pattern, line):
                return match
            if not line:
                break
    pytest.fail(f"no line matching {pattern!r} within {timeout} s; got {seen}")


def test_crate_in_another_process_through_the_broker() -> None:
    # the 'rfpmt sc simulate' command module, run on its own in a second interpreter
    script = (
        "import argparse, sys\n"
        "from rfpmt.commands import sc_simulate\n"
        "parser = argparse.ArgumentParser()\n"
        "sc_simulate.add_arguments(parser)\n"
        "sys.exit(sc_simulate.run(parser.parse_args(sys.argv[1:])))\n"
    )
    command = [sys.executable, "-c", script, "--interface", "socketcand", "--port", "0"]
    command += ["--duration", "20 s", "--heartbeat", "50 ms"]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    process = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env
    )
    try:
        port = int(_wait_for_line(process, r"listening on 127\.0\.0\.1:(\d+)", 20.0).group(1))
        _wait_for_line(process, r"crate running", 10.0)
        with SlowControl.connect(
            "socketcand", "can0", port=port, heartbeat_timeout=300 * ms
        ) as client:
            client.wait_for_nodes(timeout=3 * s)
            client.start()
            client.hv.ramp("photocathode", 1 * kilovolt, 100 * volt / s)
            status = client.hv.status("photocathode")
            assert status.voltage_set == pytest.approx(1 * kilovolt, rel=1e-7)
            assert "on" in status.flags
            assert client.rf.frequency() == pytest.approx(612.25e6 * 1e-9, rel=1e-15)
            # the crate runs on the wall clock: the voltage grows at 100 V/s
            time.sleep(0.3)
            assert 10 * volt < client.hv.status("photocathode").voltage < 1 * kilovolt
            process.terminate()
            process.wait(timeout=10)
            lost = time.monotonic()
            while client.lost_nodes() != {"hv", "rf", "env"} and time.monotonic() - lost < 3:
                time.sleep(0.02)
            assert client.lost_nodes() == {"hv", "rf", "env"}
    finally:
        if process.poll() is None:
            process.kill()
        process.wait(timeout=10)
        assert process.stdout is not None
        process.stdout.close()


def test_no_broker_is_a_clear_error() -> None:
    port = _free_port()
    with pytest.raises(ConfigError, match=f"no socketcand broker at 127.0.0.1:{port}"):
        open_bus("socketcand", port=port)

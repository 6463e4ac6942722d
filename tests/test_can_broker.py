"""The loopback socketcand broker: protocol, and a crate in another process."""

from __future__ import annotations

import gc
import logging
import os
import re
import selectors
import socket
import subprocess
import sys
import threading
import time
import weakref
from collections.abc import Callable

import can
import pytest
from hepunits import kilovolt, ms, s, volt

from rfpmt.cli import main
from rfpmt.core.errors import ConfigError
from rfpmt.slow_control.broker import HANDSHAKE_HOLD_OFF, SocketcandBroker
from rfpmt.slow_control.bus import check_loopback, open_bus, quiet_socketcand_parser
from rfpmt.slow_control.errors import (
    BusUnavailableError,
    DeviceValueError,
    SlowControlProtocolError,
)
from rfpmt.slow_control.master import SlowControl

pytestmark = pytest.mark.usefixtures("quiet_canopen")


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


def _open_raw(port: int, bus: str) -> socket.socket:
    """A socketcand client in raw mode on ``bus`` (protocol by hand)."""
    sock = socket.create_connection(("127.0.0.1", port), timeout=1)
    assert _recv_text(sock) == "< hi >"
    sock.sendall(f"< open {bus} >".encode())
    assert _recv_text(sock) == "< ok >"
    sock.sendall(b"< rawmode >")
    assert _recv_text(sock) == "< ok >"
    return sock


def _wait_until(condition: Callable[[], bool], timeout: float = 2.0) -> bool:
    deadline = time.monotonic() + timeout
    while not condition() and time.monotonic() < deadline:
        time.sleep(0.005)
    return condition()


def test_short_connections_leave_no_threads_behind() -> None:
    with SocketcandBroker() as broker:
        served: list[weakref.ref[threading.Thread]] = []
        for _ in range(50):
            with _open_raw(broker.port, "can0") as sock:
                name = f"socketcand-client-{sock.getsockname()[1]}"
                (thread,) = [t for t in threading.enumerate() if t.name == name]
                served.append(weakref.ref(thread))
                del thread
        assert _wait_until(lambda: broker.connections == 0)

        def all_finished() -> bool:
            return all((t := ref()) is None or not t.is_alive() for ref in served)

        assert _wait_until(all_finished)
        with _open_raw(broker.port, "can0"):  # a new client: the accept loop moved on
            assert _wait_until(lambda: broker.connections == 1)
            gc.collect()
            # the broker keeps no finished client thread: every one of them is gone
            assert [ref for ref in served if ref() is not None] == []


def test_counters_are_exact_under_concurrent_clients() -> None:
    clients, frames, junk = 8, 300, 60
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)  # switch threads as often as the interpreter allows
    try:
        with SocketcandBroker() as broker:
            # a bus each, so that nobody has to read the forwarded frames
            socks = [_open_raw(broker.port, f"bus{n}") for n in range(clients)]
            text = "".join(f"< send {n % 0x800:03X} 1 {n % 256:X} >" for n in range(frames))
            text += "< bogus >" * junk
            senders = [
                threading.Thread(target=sock.sendall, args=(text.encode(),)) for sock in socks
            ]
            for sender in senders:
                sender.start()
            for sender in senders:
                sender.join(timeout=5)
            expected = (clients * frames, clients * junk)
            assert _wait_until(lambda: (broker.frames, broker.dropped) == expected, timeout=4.0)
            time.sleep(0.05)  # and no more than that
            assert (broker.frames, broker.dropped) == expected
            for sock in socks:
                sock.close()
    finally:
        sys.setswitchinterval(interval)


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
    with pytest.raises(BusUnavailableError, match=f"no socketcand broker at 127.0.0.1:{port}"):
        open_bus("socketcand", port=port)


def test_no_broker_is_a_runtime_failure(capsys: pytest.CaptureFixture[str]) -> None:
    # nothing listens: a device that cannot be reached is exit 1, not a usage error
    port = _free_port()
    assert main(["sc", "status", "--port", str(port), "--timeout", "200 ms"]) == 1
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith(f"rfpmt: error: no socketcand broker at 127.0.0.1:{port}")


def _raw_frames(sock: socket.socket, wanted: int, timeout: float = 5.0) -> int:
    """Count ``< frame`` messages read from a raw client until ``wanted`` or the timeout."""
    sock.settimeout(timeout)
    text, deadline = "", time.monotonic() + timeout
    while text.count("< frame") < wanted and time.monotonic() < deadline:
        chunk = sock.recv(65536).decode("ascii")
        if not chunk:
            break
        text += chunk
    return text.count("< frame")


def test_a_client_that_stops_reading_is_dropped_and_logged(
    caplog: pytest.LogCaptureFixture,
) -> None:
    frames = 5000
    with SocketcandBroker(queue_size=64, send_buffer=4096) as broker:
        slow = socket.socket()
        slow.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # fills after a few frames
        slow.connect(("127.0.0.1", broker.port))
        slow.settimeout(1)
        assert slow.recv(4096) == b"< hi >"
        slow.sendall(b"< open can0 >")
        assert slow.recv(4096) == b"< ok >"
        slow.sendall(b"< rawmode >")
        assert slow.recv(4096) == b"< ok >"
        sender, reader = _open_raw(broker.port, "can0"), _open_raw(broker.port, "can0")
        batch = "".join(f"< send 123 1 {n:X} >" for n in range(50)).encode()
        with caplog.at_level(logging.WARNING, logger="rfpmt.slow_control.broker"):
            received = 0
            for _ in range(frames // 50):  # in batches that fit the reader's queue
                sender.sendall(batch)
                received += _raw_frames(reader, 50)
            # the others get every frame although one client reads none of them
            assert received == frames
            assert _wait_until(lambda: broker.slow_drops == 1)
        assert "dropped the client on port" in caplog.text
        assert broker.connections == 2
        for sock in (slow, sender, reader):
            sock.close()


def test_connections_are_capped() -> None:
    with SocketcandBroker(max_clients=2) as broker:
        first, second = _open_raw(broker.port, "can0"), _open_raw(broker.port, "can0")
        with socket.create_connection(("127.0.0.1", broker.port), timeout=1) as third:
            assert _recv_text(third) == "< error 2 clients connected >"
            assert _recv_text(third) == ""  # and closed
        assert broker.refused == 1
        with pytest.raises(SlowControlProtocolError, match="greeted b'< error 2 clients"):
            SlowControl.connect("socketcand", port=broker.port)
        first.close()
        assert _wait_until(lambda: broker.connections == 1)
        with _open_raw(broker.port, "can0"):  # a place is free again
            assert broker.connections == 2
        second.close()


def test_frames_right_after_the_handshake_are_kept() -> None:
    with SocketcandBroker() as broker:
        sender = _open_raw(broker.port, "can0")
        listener = _open_raw(broker.port, "can0")  # read its '< ok >' alone, sent nothing
        sender.sendall(b"< send 181 2 1 2 >")  # at once, inside the hold-off
        assert _raw_frames(listener, 1) == 1  # queued and delivered, not dropped
        listener.sendall(b"< send 182 0  >")  # a client that speaks gets its frames at once
        assert _raw_frames(sender, 1) == 1
        sender.close()
        listener.close()


def test_only_loopback_is_bound() -> None:
    with pytest.raises(ConfigError, match=r"host='0\.0\.0\.0' is not a loopback address"):
        SocketcandBroker(host="0.0.0.0")
    with SocketcandBroker(host="::1") as broker, _open_raw_v6(broker.port):
        assert _wait_until(lambda: broker.connections == 1)


def _open_raw_v6(port: int) -> socket.socket:
    sock = socket.create_connection(("::1", port), timeout=1)
    assert _recv_text(sock) == "< hi >"
    return sock


def test_broker_limits_are_checked() -> None:
    with pytest.raises(
        DeviceValueError, match="max_clients=0 is out of range: allowed integers >= 1"
    ):
        SocketcandBroker(max_clients=0)
    with pytest.raises(DeviceValueError, match=r"send_timeout=0 is out of range: allowed > 0"):
        SocketcandBroker(send_timeout=0)


def test_status_against_a_silent_peer_fails_within_its_timeout(
    capsys: pytest.CaptureFixture[str],
) -> None:
    # a TCP listener that accepts (the kernel does, from its backlog) and never says a word
    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen(8)
        port = silent.getsockname()[1]
        command = ["sc", "status", "--interface", "socketcand", "--port", str(port)]
        status: list[int] = []
        runner = threading.Thread(
            target=lambda: status.append(main([*command, "--timeout", "300 ms"]))
        )
        runner.start()
        runner.join(timeout=20)  # python-can alone waits for ever
        assert not runner.is_alive()
    assert status == [1]
    err = capsys.readouterr().err
    expected = f"the socketcand peer at 127.0.0.1:{port} did not greet within 300 ms"
    assert err.splitlines() == [f"rfpmt: error: {expected}"]


def test_a_peer_that_is_not_a_broker_is_a_clear_error() -> None:
    with socket.socket() as peer:
        peer.bind(("127.0.0.1", 0))
        peer.listen(8)
        port = peer.getsockname()[1]

        def greet_wrongly() -> None:
            connection, _ = peer.accept()
            with connection:
                connection.sendall(b"SSH-2.0-OpenSSH\r\n")

        thread = threading.Thread(target=greet_wrongly)
        thread.start()
        error = rf"127.0.0.1:{port} is not a socketcand broker: it greeted b'SSH-2.0"
        with pytest.raises(SlowControlProtocolError, match=error):
            SlowControl.connect("socketcand", port=port, timeout=300 * ms)
        thread.join(timeout=5)
        assert not thread.is_alive()


def test_incomplete_message_warnings_are_debug_records(caplog: pytest.LogCaptureFixture) -> None:
    quiet_socketcand_parser()
    quiet_socketcand_parser()  # idempotent: one filter
    logger = logging.getLogger("can.interfaces.socketcand.socketcand")
    assert len(logger.filters) == 1
    with caplog.at_level(logging.DEBUG, logger=logger.name):
        logger.warning("Got incomplete message => waiting for more data")
        logger.warning("Could not parse ascii message: < junk >")
    assert [(r.levelno, r.getMessage()[:14]) for r in caplog.records] == [
        (logging.DEBUG, "Got incomplete"),
        (logging.WARNING, "Could not pars"),
    ]
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger=logger.name):  # debug not wanted: dropped
        logger.warning("Got incomplete message => waiting for more data")
    assert caplog.records == []

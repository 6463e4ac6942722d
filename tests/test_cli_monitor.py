"""``rfpmt monitor``: loopback by default, another interface only when asked (and warned),
refused sources and ports before any server starts."""

from __future__ import annotations

import argparse
import base64
import http.client
import json
import logging
import os
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from hepunits import ms, s

from rfpmt.cli import main
from rfpmt.monitor import MonitorError, RunModel
from rfpmt.monitor.address import check_address, origin, websocket_origins


@pytest.mark.parametrize("host", ["127.0.0.1", "127.3.0.9", "::1", "localhost"])
def test_loopback_hosts_are_accepted_silently(host: str, caplog: pytest.LogCaptureFixture) -> None:
    check_address(host, 8080)
    assert caplog.records == []


@pytest.mark.parametrize("host", ["0.0.0.0", "192.0.2.7", "::", "2001:db8::1"])
def test_other_interfaces_need_allow_remote_and_warn(
    host: str, caplog: pytest.LogCaptureFixture
) -> None:
    with pytest.raises(MonitorError, match=f"host='{host}' is not a loopback address"):
        check_address(host, 8080)
    with caplog.at_level(logging.WARNING):
        check_address(host, 8080, allow_remote=True)  # only checked: nothing binds here
    assert [r.levelno for r in caplog.records] == [logging.WARNING]
    assert "non-loopback" in caplog.records[0].getMessage()


def test_host_names_and_ports_out_of_range_are_refused() -> None:
    with pytest.raises(MonitorError, match=r"host='example\.org' must be 'localhost' or an IP"):
        check_address("example.org", 8080)
    with pytest.raises(MonitorError, match=r"port=70000 must be in \[0, 65535\]"):
        check_address("127.0.0.1", 70000)


def test_a_page_served_to_the_network_accepts_its_websocket_by_any_name() -> None:
    """A browser elsewhere names the host as it reaches it (an address, a DNS name): with the
    page open to that network, Bokeh's origin check must not refuse the plots' websocket;
    on loopback only this host's names."""
    assert websocket_origins("0.0.0.0", 8080) == ["*"]
    assert websocket_origins("192.0.2.10", 8080) == ["*"]
    assert websocket_origins("::1", 8080) == ["[::1]:8080", "localhost:8080"]
    assert websocket_origins("localhost", 8080) == [
        "localhost:8080",
        "127.0.0.1:8080",
        "[::1]:8080",
    ]


def _handshake(port: int, page: str, address: str = "127.0.0.1") -> int:
    """The HTTP status of a websocket upgrade to the monitor at ``address`` from a page at
    ``page``."""
    connection = http.client.HTTPConnection(address, port, timeout=5)
    key = base64.b64encode(os.urandom(16)).decode()
    headers = {"Upgrade": "websocket", "Connection": "Upgrade", "Origin": page}
    headers |= {"Sec-WebSocket-Version": "13", "Sec-WebSocket-Key": key}
    connection.request("GET", "/ws", headers=headers)
    status = connection.getresponse().status
    connection.close()
    return status


def test_the_plots_websocket_opens_from_this_hosts_names_on_a_free_port(tmp_path: Path) -> None:
    """--port 0: the port taken is the one the origins name (both names of loopback are
    let in: 101 Switching Protocols); a page of another site is refused (403)."""
    from rfpmt.monitor.server import make_server

    server = make_server(RunModel([tmp_path]), "127.0.0.1", 0, 1 * s)
    server.start()
    port = server.port
    assert port
    statuses: list[int] = []

    def browse() -> None:
        for page in (f"http://127.0.0.1:{port}", f"http://localhost:{port}", "http://example.org"):
            statuses.append(_handshake(port, page))
        server.io_loop.add_callback(server.io_loop.stop)

    thread = threading.Thread(target=browse)
    thread.start()
    server.io_loop.start()
    thread.join()
    server.stop()
    assert statuses == [101, 101, 403]


def test_served_on_localhost_the_page_opens_by_either_loopback_name() -> None:
    """--host localhost binds every address localhost resolves to (127.0.0.1, and ::1 with
    IPv6) on one free port: a page opened as localhost, 127.0.0.1 or [::1] gets its
    websocket (it was refused as 127.0.0.1: 403), at each address bound; another site 403."""
    from rfpmt.monitor.server import make_server

    server = make_server(RunModel([Path.cwd()]), "localhost", 0, 1 * s)
    port = server.port
    assert port
    resolved = socket.getaddrinfo("localhost", port, type=socket.SOCK_STREAM)
    addresses = sorted({str(info[4][0]) for info in resolved})  # those bound
    assert "127.0.0.1" in addresses
    pages = [f"http://{name}:{port}" for name in ("localhost", "127.0.0.1", "[::1]")]
    statuses: dict[str, list[int]] = {}

    def browse() -> None:
        try:
            for address in addresses:
                statuses[address] = [_handshake(port, page, address) for page in pages]
                statuses[address].append(_handshake(port, "http://example.org", address))
        finally:
            server.io_loop.add_callback(server.io_loop.stop)

    server.start()
    thread = threading.Thread(target=browse)
    thread.start()
    server.io_loop.start()
    thread.join()
    server.stop()
    assert statuses == {address: [101, 101, 101, 403] for address in addresses}


def test_origin_brackets_ipv6() -> None:
    assert origin("::1", 8080) == "[::1]:8080"
    assert origin("127.0.0.1", 8080) == "127.0.0.1:8080"


def test_command_refuses_before_serving(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["monitor", str(tmp_path)], check_only=True) == 0
    status = main(["monitor", str(tmp_path), "--host", "192.0.2.7"], check_only=True)
    assert status != 0
    assert "--allow-remote" in capsys.readouterr().err
    assert main(["monitor", str(tmp_path / "no" / "run")], check_only=True) != 0
    assert "source=" in capsys.readouterr().err
    assert main(["monitor", str(tmp_path / "missing.h5")], check_only=True) != 0
    assert "source=" in capsys.readouterr().err


def test_command_says_it_waits_for_a_folder_to_come(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    """A folder that does not exist yet is waited for, said on stderr (a typo must show),
    and stdout keeps the page's address as JSON alone."""
    served: list[tuple[list[Path], str, int, bool, object]] = []

    def serve(
        model: RunModel,
        host: str,
        port: int,
        interval: float,
        *,
        allow_remote: bool,
        crate: object,
        started: Callable[[str], None],
    ) -> None:
        assert interval > 0
        served.append((model.sources, host, port, allow_remote, crate))
        started(f"http://{host}:{port}/")

    monkeypatch.setattr("rfpmt.monitor.server.serve", serve)
    out = tmp_path / "out"
    assert main(["monitor", str(out), str(tmp_path), "--json"]) == 0
    printed = capsys.readouterr()
    assert json.loads(printed.out) == {"url": "http://127.0.0.1:8080/"}
    assert printed.err.splitlines() == [f"waiting for {out} (a run in progress writes .out.*.part)"]
    part = tmp_path / f".out.{os.getpid()}.part"
    part.mkdir()
    assert main(["monitor", str(out)]) == 0
    printed = capsys.readouterr()
    assert printed.out == "run monitor at http://127.0.0.1:8080/\n"
    assert printed.err.splitlines() == [
        f"following {part}, the folder of a run in progress that becomes {out}"
    ]
    assert served == [
        ([out, tmp_path], "127.0.0.1", 8080, False, None),
        ([out], "127.0.0.1", 8080, False, None),
    ]


def test_command_names_the_missing_extra(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr("rfpmt.commands.monitor.EXTRA", ("bokeh", "no_such_module_rfpmt"))
    assert main(["monitor", str(tmp_path)], check_only=True) == 1
    err = capsys.readouterr().err
    assert "no_such_module_rfpmt" in err
    assert "pip install 'rfpmt[monitor]'" in err
    assert "bokeh" not in err.split("needs", 1)[1].split("of the optional")[0]


def test_with_crate_and_no_broker_the_monitor_serves_and_shows_why(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    """--crate with no broker at the port: the page is served all the same, the crate's
    line says why there is no reading while the reader tries again every --interval, on
    SDO channel 16 by default (0 is rfpmt sc's and the EPICS bridge's)."""
    from rfpmt.monitor.crate import CrateReader, crate_html

    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    seen: list[str] = []

    def serve(model: RunModel, *args: object, crate: CrateReader, **kwargs: object) -> None:
        del model, args, kwargs
        assert crate.connect.args[0].sdo_channel == 16  # type: ignore[attr-defined]
        deadline = time.monotonic() + 10
        while crate.attempts < 3 and time.monotonic() < deadline:
            time.sleep(0.01)
        seen.append(crate_html(crate))

    monkeypatch.setattr("rfpmt.monitor.server.serve", serve)
    arguments = ["monitor", str(tmp_path), "--crate", "--crate-port", str(port)]
    arguments += ["--crate-timeout", "200 ms", "--interval", "50 ms"]
    assert main(arguments) == 0
    assert len(seen) == 1
    assert seen[0].startswith(f"crate: not connected (no socketcand broker at 127.0.0.1:{port}")
    assert "trying again every 0.05 s" in seen[0]
    status = main([*arguments, "--crate-sdo-channel", "17"], check_only=True)
    assert status != 0
    assert "--crate-sdo-channel=17 is not an SDO channel; use 0 to 16" in capsys.readouterr().err


@pytest.mark.usefixtures("quiet_canopen")
def test_with_crate_the_monitor_reads_and_leaves_the_nodes_pre_operational(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``rfpmt monitor --crate`` connects with ``rfpmt sc``'s own connect, which starts the
    nodes unless told not to: after the monitor's reader has read the simulated crate, every
    node is still PRE-OPERATIONAL; the same options with ``no_start=False`` start them (so
    the check can fail)."""
    import uuid

    from rfpmt.commands._sc_options import connect
    from rfpmt.monitor.crate import CrateReader
    from rfpmt.slow_control.nodes import simulated_crate

    channel = f"monitor-{uuid.uuid4().hex}"
    states: list[set[str]] = []
    used: list[argparse.Namespace] = []

    with simulated_crate(channel, heartbeat_time=20 * ms) as crate:

        def serve(model: RunModel, *args: object, crate: CrateReader, **kwargs: object) -> None:
            del model, args, kwargs
            deadline = time.monotonic() + 10
            while crate.latest is None and time.monotonic() < deadline:
                time.sleep(0.01)
            assert crate.latest is not None, crate.error
            used.append(crate.connect.args[0])  # type: ignore[attr-defined]

        monkeypatch.setattr("rfpmt.monitor.server.serve", serve)
        arguments = ["monitor", str(tmp_path), "--crate", "--crate-interface", "virtual"]
        arguments += ["--crate-channel", channel, "--crate-timeout", "2 s", "--interval", "50 ms"]
        assert main(arguments) == 0
        states.append({node.nmt.state for node in crate.nodes.values()})
        assert [options.no_start for options in used] == [True]
        # the same options with no_start=False (rfpmt sc's own masters): the nodes start
        connect(argparse.Namespace(**{**vars(used[0]), "no_start": False})).close()
        states.append({node.nmt.state for node in crate.nodes.values()})
    assert states == [{"PRE-OPERATIONAL"}, {"OPERATIONAL"}]

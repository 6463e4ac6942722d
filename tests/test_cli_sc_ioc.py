"""``rfpmt sc ioc``: the PV listing, and the command serving a simulated crate to a CA client."""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator

import pytest
from hepunits import volt

from rfpmt.cli import main
from rfpmt.slow_control.epics_pvs import eds_thresholds, pv_table
from rfpmt.slow_control.limits import GAP_TOLERANCE, SafetyLimits
from rfpmt.slow_control.object_dictionary import DEVICE_NODE_IDS

caproto_client = pytest.importorskip("caproto.sync.client", reason="caproto is in the test group")
from epics_bridge import unclosed_after_gc


def test_list_documents_every_pv_with_its_eds_origin(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sc", "ioc", "--list", "--json", "--prefix", "LAB:"]) == 0
    rows = json.loads(capsys.readouterr().out)
    table = pv_table(SafetyLimits(), eds_thresholds())
    assert [row["name"] for row in rows] == ["LAB:" + pv.name for pv in table]
    assert len({row["name"] for row in rows}) == len(rows)
    bridge_own = {"LAB:Heartbeat", "LAB:LastError"}
    for row in rows:
        if row["name"] in bridge_own:
            assert row["eds"] is None
        elif row["name"].endswith((":Conn", ":NMT")):  # the heartbeat, COB-ID 0x700 + node
            device = row["name"].split(":")[1].lower()
            assert row["eds"] == f"{device} heartbeat 0x{0x700 + DEVICE_NODE_IDS[device]:03X}"
        else:
            assert re.fullmatch(r"(hv|rf|env) 0x[0-9A-F]{4}:\d", row["eds"]), row
    assert next(row for row in rows if row["name"] == "LAB:HV:NMT")["eds"] == "hv heartbeat 0x70A"
    vset = next(row for row in rows if row["name"] == "LAB:HV:PC:VSet")
    assert (vset["record"], vset["egu"], vset["drive"]) == ("ao", "V", [0.0, 3000.0])
    assert vset["eds"] == "hv 0x2010:1"
    # alarm limits: the MCP differential at the safety range (with the master's rounding
    # slack), the rack at the EDS's power-on temperature threshold and 5 degC below it
    low, high = (v / volt for v in SafetyLimits().mcp_differential)
    slack = GAP_TOLERANCE / volt
    vdiff = next(row for row in rows if row["name"] == "LAB:HV:MCP:VDiff")
    assert (vdiff["low"], vdiff["high"]) == (None, None)
    assert vdiff["lolo"] == pytest.approx(low - slack, rel=1e-12)
    assert vdiff["hihi"] == pytest.approx(high + slack, rel=1e-12)  # hepunits' rounding
    rack = next(row for row in rows if row["name"] == "LAB:ENV:TRack")
    threshold = eds_thresholds()["temperature"]
    assert (rack["hihi"], rack["high"], rack["low"], rack["lolo"]) == (
        threshold,
        threshold - 5.0,
        None,
        None,
    )
    capsys.readouterr()
    assert main(["sc", "ioc", "--list"]) == 0
    listing = capsys.readouterr().out
    assert "RFPMT:ENV:Pressure" in listing
    (line,) = [line for line in listing.splitlines() if "RFPMT:HV:MCP:VDiff" in line]
    assert f"LOLO {low - slack:g} HIHI {high + slack:g}" in line


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


def _start(command: list[str], env: dict[str, str]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "rfpmt", *command],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )


@pytest.fixture
def processes() -> Iterator[list[subprocess.Popen[str]]]:
    started: list[subprocess.Popen[str]] = []
    yield started
    for process in reversed(started):  # the bridge first, then the crate
        if process.poll() is None:
            process.send_signal(signal.SIGINT)
        try:  # reading what it still says: a full pipe must not keep it from exiting
            process.communicate(timeout=10.0)
        except subprocess.TimeoutExpired:
            process.kill()
            process.communicate(timeout=10.0)


def _start_crate(
    processes: list[subprocess.Popen[str]], monkeypatch: pytest.MonkeyPatch
) -> tuple[dict[str, str], str]:
    """``rfpmt sc simulate`` on a free port: the environment of CA clients and the bridge
    (a free CA port, loopback) and the crate's socketcand port."""
    ca_port = str(_free_port(socket.SOCK_STREAM))
    env = {
        **os.environ,
        "EPICS_CA_ADDR_LIST": "127.0.0.1",
        "EPICS_CA_AUTO_ADDR_LIST": "NO",
        "EPICS_CAS_SERVER_PORT": ca_port,
        "EPICS_CA_SERVER_PORT": ca_port,
    }
    for name in ("EPICS_CAS_INTF_ADDR_LIST", "EPICS_CAS_BEACON_ADDR_LIST"):
        env.pop(name, None)  # the command's own defaults: loopback, beacons to 127.0.0.1
    for name in ("EPICS_CA_ADDR_LIST", "EPICS_CA_AUTO_ADDR_LIST", "EPICS_CA_SERVER_PORT"):
        monkeypatch.setenv(name, env[name])
    crate = _start(["sc", "simulate", "--port", "0", "--heartbeat", "50 ms"], env)
    processes.append(crate)
    assert crate.stdout is not None
    line = crate.stdout.readline()
    match = re.search(r"listening on 127\.0\.0\.1:(\d+)", line)
    assert match, line
    return env, match.group(1)


def test_ioc_serves_a_simulated_crate(
    processes: list[subprocess.Popen[str]], monkeypatch: pytest.MonkeyPatch
) -> None:
    env, port = _start_crate(processes, monkeypatch)
    ioc = _start(["sc", "ioc", "--port", port, "--period", "100 ms", "--timeout", "5 s"], env)
    processes.append(ioc)
    assert ioc.stdout is not None
    before = []  # without a CA repeater on this host, one warning about the beacons
    while not (line := ioc.stdout.readline()).startswith("serving"):
        assert line, before
        before.append(line)
    listed = len(pv_table(SafetyLimits(), eds_thresholds()))  # what --list shows
    assert re.match(rf"serving {listed} PVs RFPMT:\* on 127\.0\.0\.1", line), line
    assert all("repeater" in line for line in before), before
    deadline = time.monotonic() + 10.0
    while True:
        try:
            response = caproto_client.read("RFPMT:RF:Freq", timeout=2.0, repeater=False)
            break
        except TimeoutError:
            assert time.monotonic() < deadline
    assert response.data[0] == pytest.approx(612.25e6)
    caproto_client.write("RFPMT:HV:Gap:VSet", 42.0, notify=True, timeout=5.0, repeater=False)
    response = caproto_client.read("RFPMT:HV:Gap:VSet", timeout=5.0, repeater=False)
    assert response.data[0] == pytest.approx(42.0)
    ioc.send_signal(signal.SIGINT)  # Ctrl-C stops the bridge promptly
    assert ioc.wait(10.0) == 130
    rest = ioc.stdout.read()
    assert "Traceback" not in rest, rest  # a refused beacon is told once, not at every period


def test_the_ioc_starts_no_stopped_node(
    processes: list[subprocess.Popen[str]], monkeypatch: pytest.MonkeyPatch
) -> None:
    """At its start the bridge starts the PRE-OPERATIONAL nodes, not one an operator
    STOPPED (``rfpmt sc set``'s connect starts every node)."""
    from rfpmt.slow_control.master import SlowControl

    env, port = _start_crate(processes, monkeypatch)
    with SlowControl.connect("socketcand", "can0", port=int(port)) as operator:
        operator.wait_for_nodes()
        operator.env.nmt("STOPPED")
        command = ["sc", "ioc", "--port", port, "--period", "100 ms", "--timeout", "1 s"]
        ioc = _start(command, env)  # 1 s: the STOPPED node's thresholds are not read
        processes.append(ioc)
        assert ioc.stdout is not None
        told = []
        while not (line := ioc.stdout.readline()).startswith("serving"):
            assert line, told
            told.append(line)
        deadline = time.monotonic() + 5.0
        while {operator.clients[d].heartbeat_state for d in ("hv", "rf")} != {5}:
            assert time.monotonic() < deadline, "hv and rf not started"
            time.sleep(0.05)
        time.sleep(0.5)  # 5 polls
        assert operator.env.heartbeat_state == 4  # STOPPED
    assert any("env: node is STOPPED at the bridge's start: not started" in t for t in told), told


def test_on_loopback_the_beacons_stay_on_loopback(monkeypatch: pytest.MonkeyPatch) -> None:
    import caproto

    from rfpmt.commands.sc_ioc import _interfaces

    for name in (
        "EPICS_CAS_INTF_ADDR_LIST",
        "EPICS_CAS_BEACON_ADDR_LIST",
        "EPICS_CAS_AUTO_BEACON_ADDR_LIST",
    ):
        # set first: a delenv of an unset variable registers nothing to restore, and what
        # the call sets would outlive the test
        monkeypatch.setenv(name, "")
        monkeypatch.delenv(name)
    assert caproto.get_beacon_address_list()[0][0] == "255.255.255.255"  # caproto's default
    assert _interfaces(argparse.Namespace(bind=None)) == ["127.0.0.1"]
    assert {host for host, _ in caproto.get_beacon_address_list()} == {"127.0.0.1"}


def test_another_interface_is_named_and_warned_about(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    from rfpmt.commands.sc_ioc import _interfaces
    from rfpmt.core.validation import OptionError

    monkeypatch.setenv("EPICS_CAS_BEACON_ADDR_LIST", "")  # restored afterwards (see above)
    monkeypatch.delenv("EPICS_CAS_BEACON_ADDR_LIST")
    # only parsed here: nothing is bound or sent
    assert _interfaces(argparse.Namespace(bind=["192.0.2.10"])) == ["192.0.2.10"]
    assert "serving on 192.0.2.10: every client on that network can put" in caplog.text
    assert "EPICS_CAS_BEACON_ADDR_LIST" not in os.environ  # the lab's beacons are the lab's
    with pytest.raises(OptionError, match=r"--bind 'lab' is not an IP address"):
        _interfaces(argparse.Namespace(bind=["lab"]))


def test_a_bind_that_fails_ends_the_command(
    crate: object,
    channel: str,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """A UDP port that another socket holds (loopback; no SO_REUSEADDR, so caproto's bind is
    refused with EADDRINUSE): exit 1 naming address and port, never 'serving'."""
    del crate
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as holder:
        holder.bind(("127.0.0.1", 0))
        port = holder.getsockname()[1]
        for name, value in (
            ("EPICS_CAS_SERVER_PORT", str(port)),
            ("EPICS_CA_SERVER_PORT", str(port)),  # caproto's server takes its UDP port here
            ("EPICS_CAS_BEACON_ADDR_LIST", "127.0.0.1"),
            ("EPICS_CAS_AUTO_BEACON_ADDR_LIST", "NO"),
        ):
            monkeypatch.setenv(name, value)
        command = ["sc", "ioc", "--interface", "virtual", "--channel", channel, "--bind"]
        assert main([*command, "127.0.0.1"]) == 1
    assert unclosed_after_gc() == []  # the socket whose bind failed was closed too
    captured = capsys.readouterr()
    assert "serving" not in captured.out
    assert f"cannot serve on 127.0.0.1 port {port}: " in captured.err
    assert "Address already in use" in captured.err


@pytest.mark.parametrize("period", ["1 ns", "99 ms"])
def test_a_period_below_100_ms_is_refused(period: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_status:
        main(["sc", "ioc", "--list", "--period", period])
    assert exit_status.value.code == 2
    assert f"--period: '{period}' is out of range: allowed >= 100 ms" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("prefix", "message"),
    [
        ("LAB RFPMT:", "an EPICS name takes letters, digits and _-:.;[]<> only"),
        ("X" * 45, "is too long"),
    ],
)
def test_a_bad_prefix_is_refused(
    prefix: str, message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["sc", "ioc", "--list", "--prefix", prefix]) == 2
    err = capsys.readouterr().err
    assert f"--prefix {prefix!r}" in err
    assert message in err


def test_the_longest_prefix_fits_epics_names(capsys: pytest.CaptureFixture[str]) -> None:
    longest = max(len(pv.name) for pv in pv_table(SafetyLimits(), eds_thresholds()))
    prefix = "X" * (60 - longest)
    assert main(["sc", "ioc", "--list", "--json", "--period", "100 ms", "--prefix", prefix]) == 0
    names = [row["name"] for row in json.loads(capsys.readouterr().out)]
    assert max(len(name) for name in names) == 60
    assert main(["sc", "ioc", "--list", "--prefix", prefix + "X"]) == 2
    assert f"a prefix of at most {60 - longest}" in capsys.readouterr().err


def test_the_bridge_has_an_sdo_channel_of_its_own(capsys: pytest.CaptureFixture[str]) -> None:
    from rfpmt.commands import sc_ioc

    parser = argparse.ArgumentParser()
    sc_ioc.add_arguments(parser)
    assert parser.parse_args([]).sdo_channel == 15
    assert parser.parse_args(["--sdo-channel", "3"]).sdo_channel == 3
    with pytest.raises(SystemExit):
        main(["sc", "ioc", "--help"])
    assert "default 15, the bridge's own" in " ".join(capsys.readouterr().out.split())

"""The EPICS bridge against the simulated crate, through pyepics: libca, EPICS' own C client.

The client runs in a subprocess (tests/support/pyepics_client.py) with the server's EPICS
variables in its environment: libca reads them once, when its context is made, and keeps its
threads and channel cache for the life of the process, so each test gets a fresh client and
the pytest process never loads libca. No CA repeater runs: libca starts one (``caRepeater``)
only from the PATH, and the client's PATH holds only the Python interpreter's folder, where
the pyepics wheel installs none; the repeater port is a free port of the test's own (a
repeater would relay beacons, which these tests do not need: channels are found by search).
libca still binds its UDP sockets to 0.0.0.0 (ephemeral ports, and the repeater port for a
moment, to see whether a repeater holds it: strace shows it); no EPICS variable moves them
to loopback. It sends only to EPICS_CA_ADDR_LIST, 127.0.0.1.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from hepunits import microampere, ms, ohm, s, volt

pytest.importorskip("epics", reason="pyepics is in the test group")
pytest.importorskip("caproto", reason="caproto is in the test group")
from caproto import AlarmStatus
from epics_bridge import PREFIX, free_port, serve_bridge, tap_uploads, wait_cycles, wait_for

from rfpmt.slow_control.epics_pvs import SEVERITIES, alarm_of
from rfpmt.slow_control.epics_server import EpicsBridge, read_device
from rfpmt.slow_control.nodes import SimulatedCrate

pytestmark = pytest.mark.usefixtures("quiet_canopen")

CLIENT = Path(__file__).parent / "support" / "pyepics_client.py"
ECA_NORMAL = 1  # the status of a put that the server carried out (caerr.h)


class Client:
    """The pyepics subprocess: one JSON request a line, one JSON answer a line."""

    def __init__(self, environment: dict[str, str]) -> None:
        self.repeater_port = free_port(socket.SOCK_DGRAM)
        env = {
            **{k: v for k, v in os.environ.items() if not k.startswith("EPICS_")},
            **environment,
            "EPICS_CA_REPEATER_PORT": str(self.repeater_port),
            "PATH": str(Path(sys.executable).parent),
        }
        self.process = subprocess.Popen(
            [sys.executable, str(CLIENT)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        hello = self._answer()
        assert hello["version"].startswith("3.")

    def _answer(self) -> dict[str, Any]:
        assert self.process.stdout is not None
        line = self.process.stdout.readline()
        assert line, f"the pyepics client ended: {self._stderr()}"
        answer: dict[str, Any] = json.loads(line)
        assert answer.pop("ok"), answer["error"]
        return answer

    def _stderr(self) -> str:
        self.process.kill()
        _, err = self.process.communicate(timeout=10)
        return err

    def request(self, op: str, name: str | None = None, **fields: Any) -> dict[str, Any]:
        if name is not None:
            fields["name"] = PREFIX + name
        assert self.process.stdin is not None
        self.process.stdin.write(json.dumps({"op": op, **fields}) + "\n")
        self.process.stdin.flush()
        return self._answer()

    def get(self, name: str) -> dict[str, Any]:
        return self.request("get", name)

    def get_many(self, names: list[str]) -> list[dict[str, Any]]:
        return list(self.request("get_many", names=[PREFIX + n for n in names])["answers"])

    def put(self, name: str, value: float) -> int:
        """The ECA status of the put's completion."""
        return int(self.request("put", name, value=value)["status"])

    def close(self) -> str:
        """Ask the client to exit; its stderr (libca's messages)."""
        assert self.process.stdin is not None
        self.process.stdin.write('{"op": "exit"}\n')
        self.process.stdin.flush()
        _, err = self.process.communicate(timeout=10)
        assert self.process.returncode == 0, err
        return err


@pytest.fixture
def bridge(
    crate: SimulatedCrate, channel: str, monkeypatch: pytest.MonkeyPatch
) -> Iterator[tuple[EpicsBridge, Client]]:
    del crate
    with serve_bridge(channel, monkeypatch.setenv) as served:
        client = Client(served.environment)
        try:
            yield served.bridge, client
        finally:
            err = client.close()
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
                probe.bind(("127.0.0.1", client.repeater_port))  # no repeater holds the port
            assert 'Unable to start "CA Repeater"' in err, err  # libca tried and found none


def test_every_pv_reads_with_its_fields(bridge: tuple[EpicsBridge, Client]) -> None:
    server, client = bridge
    readings = {device: read_device(server.master, device) for device in ("hv", "rf", "env")}
    for pv, got in zip(server.pvs, client.get_many([pv.name for pv in server.pvs]), strict=True):
        assert got["write_access"] == pv.writable, pv.name  # libca refuses a put then
        if pv.device not in readings:  # Heartbeat and LastError: the bridge's own
            continue
        reading = readings[pv.device]
        value = pv.get(reading)
        status, severity = alarm_of(pv, value, reading)
        assert (got["status"], got["severity"]) == (AlarmStatus[status], SEVERITIES[severity]), (
            pv.name
        )
        if pv.states:
            assert got["enum_strs"] == [name for name, _ in pv.states], pv.name
            assert got["value"] == value, pv.name
            continue
        assert got["value"] == pytest.approx(value, rel=1e-6, abs=1e-9), pv.name
        assert got["caget"] == pytest.approx(value, rel=1e-6, abs=1e-9), pv.name
        if pv.record not in ("ai", "ao"):
            continue
        assert (got["units"], got["precision"]) == (pv.egu, pv.prec), pv.name
        if pv.display is not None:
            assert (got["lower_disp_limit"], got["upper_disp_limit"]) == pv.display, pv.name
        if pv.drive is not None:
            assert (got["lower_ctrl_limit"], got["upper_ctrl_limit"]) == pv.drive, pv.name
        alarm = pv.alarm_at(reading)  # the device's present thresholds
        for field, limit in (
            ("upper_alarm_limit", alarm.hihi),
            ("upper_warning_limit", alarm.high),
            ("lower_warning_limit", alarm.low),
            ("lower_alarm_limit", alarm.lolo),
        ):
            if limit is not None:
                assert got[field] == pytest.approx(limit), (pv.name, field)
    vset = client.get("HV:MCPIn:VSet")
    assert (vset["lower_ctrl_limit"], vset["upper_ctrl_limit"]) == (0.0, 1500.0)  # safety limit
    assert vset["upper_disp_limit"] == 3000.0  # EDS range
    lock = client.get("RF:Lock")
    assert (lock["value"], lock["severity"]) == (0, SEVERITIES["NO_ALARM"])  # unlocked, RF off
    assert sum(pv.writable for pv in server.pvs) == 16
    assert client.get("Heartbeat")["value"] >= 1


def test_a_monitor_follows_a_ramp(
    bridge: tuple[EpicsBridge, Client], crate: SimulatedCrate, channel: str
) -> None:
    server, client = bridge

    def updates() -> list[list[float]]:
        return list(client.request("updates", "HV:PC:VMon")["updates"])

    with tap_uploads(channel, server.master.clients["hv"].node.id) as answers:
        client.request("monitor", "HV:PC:VMon")
        assert client.put("HV:PC:RampRate", 100.0) == ECA_NORMAL
        assert client.put("HV:PC:VSet", 300.0) == ECA_NORMAL
        assert client.put("HV:PC:On", 1) == ECA_NORMAL
        for _ in range(6):
            crate.advance(0.5 * s)
            wait_cycles(server)
        wait_for(lambda: updates()[-1][1] == pytest.approx(300.0))
    seen = updates()
    # each update carries the time of the CAN frame that brought its value (to 1 us: CA's
    # ns in a float64 of the epoch), from a reading taken after the tap started
    frames = answers[0x2011, 1]
    for stamp, _, _ in seen[1:]:
        assert min(abs(stamp - t) for t in frames) < 1e-6
    values = [value for _, value, _ in seen]
    assert values == sorted(values)
    # 6 steps of 0.5 s at 100 V/s: 50, 100, ..., 300 V, each seen on the way up
    assert {round(v) for v in values} >= {50, 100, 150, 200, 250, 300}
    stamps = [stamp for stamp, _, _ in seen]
    assert stamps == sorted(stamps)
    assert all(severity == 0 for _, _, severity in seen)


def test_an_unsafe_put_fails_and_leaves_the_pv(
    bridge: tuple[EpicsBridge, Client], crate: SimulatedCrate
) -> None:
    server, client = bridge
    assert client.put("HV:MCPIn:VSet", 200.0) == ECA_NORMAL
    assert client.put("HV:MCPIn:VSet", 2000.0) != ECA_NORMAL  # above the 1500 V safety limit
    assert crate.hv.read(0x2010, 2) == pytest.approx(200.0)
    wait_cycles(server)
    assert client.get("HV:MCPIn:VSet")["value"] == pytest.approx(200.0)
    last = client.get("LastError")["text"]
    assert last.startswith("HV:MCPIn:VSet = 2000.0 refused")
    assert "safety limit allows 0 to 1500 V" in last


def test_a_trip_raises_a_major_alarm(
    bridge: tuple[EpicsBridge, Client], crate: SimulatedCrate
) -> None:
    server, client = bridge
    server.master.hv.set_trip("anode gap", 5 * microampere, 10 * ms)
    crate.hv.set_leakage("anode gap", 4e6 * ohm, crate.clock.now())  # trips above 20 V
    server.master.hv.set_ramp_rate("anode gap", 100 * volt / s)
    server.master.hv.set_voltage("anode gap", 100 * volt)
    assert client.put("HV:Gap:On", 1) == ECA_NORMAL
    assert client.get("HV:Gap:Trip")["severity"] == SEVERITIES["NO_ALARM"]
    crate.advance(1 * s)
    wait_for(lambda: client.get("HV:Gap:Trip")["value"] == 1)
    assert client.get("HV:Gap:Trip")["severity"] == SEVERITIES["MAJOR"]
    status = client.get("HV:Gap:Status")
    assert status["enum_strs"][status["value"]] == "Trip"
    assert status["severity"] == SEVERITIES["MAJOR"]


def test_node_loss_is_invalid_and_recovers(
    bridge: tuple[EpicsBridge, Client], crate: SimulatedCrate
) -> None:
    server, client = bridge
    node = crate.nodes["rf"]
    network = node.network
    assert client.get("RF:Conn")["value"] == 1
    crate.disconnect("rf")
    wait_for(lambda: client.get("RF:Conn")["value"] == 0)  # Lost: the heartbeat's
    assert client.get("RF:Freq")["severity"] == SEVERITIES["INVALID"]
    assert client.get("RF:Conn")["severity"] == SEVERITIES["INVALID"]
    assert client.get("HV:PC:VMon")["severity"] == SEVERITIES["NO_ALARM"]  # other nodes stay
    assert client.put("RF:Phase", 10.0) != ECA_NORMAL
    assert "heartbeat lost" in client.get("LastError")["text"]
    node.associate_network(network)
    node.boot(20 * ms)  # power cycled: PRE-OPERATIONAL; the bridge starts it again
    wait_for(lambda: client.get("RF:Conn")["value"] == 1)  # the heartbeat's, at once
    # valid again at the bridge's next reading (after its NMT start)
    wait_for(lambda: client.get("RF:Freq")["severity"] == SEVERITIES["NO_ALARM"])
    wait_for(lambda: node.nmt.state == "OPERATIONAL")
    assert client.put("RF:Phase", 10.0) == ECA_NORMAL
    assert crate.rf.read(0x2012, 0) == pytest.approx(10.0)
    assert server.lost == set()

"""Test-only: a pyepics (libca) Channel Access client driven over stdin/stdout, one JSON a line.

Run as a subprocess by tests/test_sc_epics_pyepics.py, with the EPICS variables of the server
under test in its environment: libca reads them once, when its context is made, and keeps
process-wide state (its threads, the channel cache), so each test gets a fresh process and the
pytest process never loads libca.

Requests (one JSON object a line) and their answers:

- ``{"op": "get", "name": N}``: the value with the DBR_CTRL and DBR_TIME metadata (severity,
  status, units, precision, limits, state strings, timestamp), libca's ``write_access``, and
  ``epics.caget`` of it as a
  value (``caget``) and as a string (``text``);
- ``{"op": "get_many", "names": [N, ...]}``: ``{"answers": [...]}``, those of ``get``;
- ``{"op": "put", "name": N, "value": V}``: a put with completion (``ca_array_put_callback``);
  the answer is the ECA status the server's put response carried (1 = ECA_NORMAL). pyepics'
  own ``caput(wait=True)`` waits for that response but drops its status, hence libca directly;
- ``{"op": "monitor", "name": N}``: subscribe (``epics.PV`` with a callback);
- ``{"op": "updates", "name": N}``: the ``(timestamp, value, severity)`` the callback saw;
- ``{"op": "exit"}``.

Every answer is ``{"ok": true, ...}`` or ``{"ok": false, "error": "..."}``.
"""

from __future__ import annotations

import ctypes
import json
import sys
import threading
from typing import Any

import epics
from epics import ca, dbr

TIMEOUT = 5.0  # s: a loopback server answers in milliseconds

_monitors: dict[str, epics.PV] = {}
_updates: dict[str, list[tuple[float, float, int]]] = {}
_put_done: dict[int, tuple[threading.Event, list[int]]] = {}
_lock = threading.Lock()


def _plain(value: Any) -> Any:
    """JSON-able: numpy scalars and arrays to Python, bytes to str."""
    if hasattr(value, "tolist"):
        return value.tolist()
    if isinstance(value, bytes):
        return value.decode(errors="replace")
    if isinstance(value, list | tuple):
        return [_plain(item) for item in value]
    return value


def _timeout(name: str, what: str) -> TimeoutError:
    msg = f"{name}: {what} in {TIMEOUT} s"
    return TimeoutError(msg)


def _channel(name: str) -> Any:
    """A connected channel id (libca searches all names of a batch at once)."""
    chid = ca.create_channel(name, connect=False, auto_cb=False)
    if not ca.connect_channel(chid, timeout=TIMEOUT):
        raise _timeout(name, "not connected")
    return chid


def get_many(names: list[str]) -> dict[str, Any]:
    """:func:`get` of each name, their channels searched together."""
    for name in names:
        ca.create_channel(name, connect=False, auto_cb=False)
    return {"answers": [get(name) for name in names]}


def get(name: str) -> dict[str, Any]:
    """Value with its DBR_CTRL and DBR_TIME metadata."""
    chid = _channel(name)
    ctrl = ca.get_with_metadata(chid, ftype=ca.promote_type(chid, use_ctrl=True), timeout=TIMEOUT)
    stamped = ca.get_with_metadata(
        chid, ftype=ca.promote_type(chid, use_time=True), timeout=TIMEOUT
    )
    if ctrl is None or stamped is None:
        raise _timeout(name, "no answer to a get")
    answer = {key: _plain(value) for key, value in ctrl.items()}
    answer["timestamp"] = stamped["timestamp"]
    answer["write_access"] = bool(ca.write_access(chid))
    answer["caget"] = _plain(epics.caget(name, timeout=TIMEOUT))
    answer["text"] = _plain(epics.caget(name, as_string=True, timeout=TIMEOUT))
    return answer


def _on_put(args: Any) -> None:
    """libca's put-completion callback: keep the ECA status of the server's answer."""
    with _lock:
        event, status = _put_done[int(args.usr)]
    status.append(int(args.status))
    event.set()


_PUT_CALLBACK = dbr.make_callback(_on_put, dbr.event_handler_args)


def put(name: str, value: float) -> dict[str, Any]:
    """Put ``value`` (native type of the channel) with completion; the ECA status."""
    chid = _channel(name)
    ftype = ca.field_type(chid)
    data = (1 * dbr.Map[ftype])()
    data[0] = type(data[0])(value) if isinstance(data[0], int | float) else value
    event, status = threading.Event(), []
    with _lock:
        key = len(_put_done)
        _put_done[key] = (event, status)
    code = ca.libca.ca_array_put_callback(
        ftype, 1, chid, data, _PUT_CALLBACK, ctypes.py_object(key)
    )
    ca.PySEVCHK("put", code)
    ca.flush_io()
    if not event.wait(TIMEOUT):
        raise _timeout(name, "no put response")
    return {"status": status[0], "normal": status[0] == dbr.ECA_NORMAL}


def monitor(name: str) -> dict[str, Any]:
    """Subscribe to ``name``; the callback keeps every update."""
    _updates[name] = []

    def on_update(value: Any = None, timestamp: Any = None, severity: Any = None, **_: Any) -> None:
        _updates[name].append((float(timestamp), float(value), int(severity)))

    pv = epics.PV(name, form="time", callback=on_update, auto_monitor=True)
    if not pv.wait_for_connection(timeout=TIMEOUT):
        raise _timeout(name, "not connected")
    _monitors[name] = pv
    return {}


def main() -> None:
    """Answer requests until ``exit`` or the end of stdin."""
    operations = {
        "get": lambda r: get(r["name"]),
        "get_many": lambda r: get_many(r["names"]),
        "put": lambda r: put(r["name"], r["value"]),
        "monitor": lambda r: monitor(r["name"]),
        "updates": lambda r: {"updates": list(_updates[r["name"]])},
    }
    print(json.dumps({"ok": True, "version": epics.__version__}), flush=True)
    for line in sys.stdin:
        request = json.loads(line)
        if request["op"] == "exit":
            break
        try:
            answer = {"ok": True, **operations[request["op"]](request)}
        except Exception as error:  # noqa: BLE001  # reported to the test, which fails on it
            answer = {"ok": False, "error": f"{type(error).__name__}: {error}"}
        print(json.dumps(answer), flush=True)
    for pv in _monitors.values():
        pv.clear_callbacks()
        pv.disconnect()
    ca.finalize_libca()


if __name__ == "__main__":
    main()

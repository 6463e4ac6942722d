"""Slow-control readbacks beside the run: a crate read in a thread, never written to.

The reader only reads (SDO uploads of the master's
:meth:`~rfpmt.slow_control.master.SlowControl.snapshot`): no NMT start, no set value, so the
nodes stay in whatever state the operators left them. It connects in its own thread, and
again every interval while the crate cannot be reached: the page is served meanwhile and
shows why there is no reading.
"""

from __future__ import annotations

import html
import threading
from collections.abc import Callable
from typing import Any

from hepunits import MHz, microampere, s, volt

from rfpmt.slow_control.errors import SlowControlError
from rfpmt.slow_control.master import SlowControl

__all__ = ["CrateReader", "crate_html", "readback"]


def readback(snapshot: dict[str, Any], lost: set[str]) -> dict[str, Any]:
    """The page's subset of a crate snapshot, in engineering units.

    Returns
    -------
    dict
        ``hv`` (per channel ``voltage_V``, ``current_uA``, ``flags``), ``rf``
        (``frequency_MHz``, ``amplitude_V``, ``locked``), ``interlock_closed``,
        ``interlock_failed`` and ``lost`` (nodes without heartbeat).
    """
    return {
        "hv": {
            name: {
                "voltage_V": channel.voltage / volt,
                "current_uA": channel.current / microampere,
                "flags": sorted(channel.flags),
            }
            for name, channel in snapshot["hv"].items()
        },
        "rf": {
            "frequency_MHz": snapshot["rf"]["frequency"] / MHz,
            "amplitude_V": snapshot["rf"]["amplitude"] / volt,
            "locked": snapshot["rf"]["lock"].locked,
        },
        "interlock_closed": snapshot["interlock"].closed,
        "interlock_failed": sorted(snapshot["interlock"].failed),
        "lost": sorted(lost),
    }


class CrateReader:
    """Connect to a crate and read it every ``interval`` in a daemon thread; keep the latest
    readback.

    Parameters
    ----------
    connect : callable
        Returns a connected master whose nodes have been heard (not started: the reader
        sends no NMT command), or raises :class:`~rfpmt.slow_control.errors.SlowControlError`
        or :class:`OSError` (no broker, no heartbeat); called in the reader's thread, again
        every ``interval`` until it succeeds, and again after a reading lost the connection
        (:class:`ConnectionError`).
    interval : float
        Time between two readings or connection attempts (time, > 0).

    Attributes
    ----------
    client : SlowControl or None
        The master, None while not connected. The reader closes it when it stops.
    latest : dict or None
        The last :func:`readback`, ``None`` before the first.
    error : str or None
        Why the last connection attempt or reading failed (``None`` if it did not).
    attempts : int
        Connection attempts so far.
    """

    def __init__(self, connect: Callable[[], SlowControl], interval: float) -> None:
        self.connect = connect
        self.interval = interval
        self.client: SlowControl | None = None
        self.latest: dict[str, Any] | None = None
        self.error: str | None = None
        self.attempts = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="crate-reader", daemon=True)

    def start(self) -> None:
        """Start connecting and reading."""
        self._thread.start()

    def stop(self) -> None:
        """Stop reading and close the client (waits for the reader's thread, at most twice
        the interval or 2 s; a connection attempt under way is bounded by its timeout)."""
        self._stop.set()
        self._thread.join(timeout=max(2 * self.interval / s, 2.0))

    def read_once(self) -> None:
        """One connection attempt if not connected, then one reading: update ``latest`` or
        ``error``."""
        if self.client is None:
            self.attempts += 1
            try:
                self.client = self.connect()
            except (SlowControlError, OSError) as problem:
                self.error = (
                    f"not connected ({problem}); trying again every {self.interval / s:g} s"
                )
                return
        try:
            self.latest = readback(self.client.snapshot(), self.client.lost_nodes())
            self.error = None
        except (SlowControlError, OSError) as problem:
            self.error = str(problem)
            if isinstance(problem, ConnectionError):  # reconnect at the next reading
                self._close()

    def _close(self) -> None:
        client, self.client = self.client, None
        if client is not None:
            client.close()

    def _loop(self) -> None:
        try:
            while not self._stop.is_set():
                self.read_once()
                self._stop.wait(self.interval / s)
        finally:
            self._close()


def crate_html(reader: CrateReader) -> str:
    """The crate's lines of the page (HV, RF, interlock, lost nodes, a reading's failure)."""
    latest = reader.latest
    if latest is None:
        return "crate: " + html.escape(reader.error or "no reading yet")
    lines = [
        "HV: "
        + ", ".join(
            f"{html.escape(name)} {hv['voltage_V']:.1f} V {hv['current_uA']:.3f} &micro;A"
            f"{' [' + ','.join(hv['flags']) + ']' if hv['flags'] else ''}"
            for name, hv in latest["hv"].items()
        ),
        f"RF: {latest['rf']['frequency_MHz']:.6g} MHz, {latest['rf']['amplitude_V']:.3g} V, "
        + ("locked" if latest["rf"]["locked"] else "<b>NOT LOCKED</b>"),
        "interlock: "
        + (
            "closed"
            if latest["interlock_closed"]
            else "<b>OPEN</b> (" + html.escape(", ".join(latest["interlock_failed"])) + ")"
        ),
    ]
    if latest["lost"]:
        lines.append("<b>nodes lost: " + html.escape(", ".join(latest["lost"])) + "</b>")
    if reader.error:
        lines.append("last reading failed: " + html.escape(reader.error))
    return "<br>".join(lines)

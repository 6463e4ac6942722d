"""Slow-control readbacks beside the run: a crate read in a thread, never written to.

The reader only reads (SDO uploads of the master's
:meth:`~rfpmt.slow_control.master.SlowControl.snapshot`): no NMT start, no set value, so the
nodes stay in whatever state the operators left them.
"""

from __future__ import annotations

import html
import threading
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
    """Read a crate every ``interval`` in a daemon thread; keep the latest readback.

    Parameters
    ----------
    client : SlowControl
        A connected master (not started: the reader sends no NMT command).
    interval : float
        Time between two readings (time, > 0).

    Attributes
    ----------
    latest : dict or None
        The last :func:`readback`, ``None`` before the first.
    error : str or None
        Why the last reading failed (``None`` if it did not).
    """

    def __init__(self, client: SlowControl, interval: float) -> None:
        self.client = client
        self.interval = interval
        self.latest: dict[str, Any] | None = None
        self.error: str | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="crate-reader", daemon=True)

    def start(self) -> None:
        """Start reading."""
        self._thread.start()

    def stop(self) -> None:
        """Stop reading (the client stays open)."""
        self._stop.set()
        self._thread.join(timeout=max(2 * self.interval / s, 2.0))

    def read_once(self) -> None:
        """One reading: update ``latest`` or ``error``."""
        try:
            self.latest = readback(self.client.snapshot(), self.client.lost_nodes())
            self.error = None
        except (SlowControlError, OSError) as problem:
            self.error = str(problem)

    def _loop(self) -> None:
        while True:
            self.read_once()
            if self._stop.wait(self.interval / s):
                return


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

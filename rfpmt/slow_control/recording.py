"""Recording a crate: raw CAN traffic to a python-can log, snapshots to an HDF5 table.

:class:`TrafficLog` writes every raw CAN frame, received and sent, to ASC, BLF or candump
``.log`` through python-can's writers (as python-can's ``can.io`` loggers do), which standard
CAN tools read; :class:`SlowControlRecorder` streams :meth:`SlowControl.snapshot` rows to an
HDF5 table. Both are written atomically: the file appears under its name only when the
recording ends well.
"""

from __future__ import annotations

import abc
import contextlib
import copy
import gzip
import math
import threading
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from types import TracebackType
from typing import Any, Final, Self, cast

import can
import h5py
import numpy as np
from hepunits import hertz, kelvin, microampere, millibar, s, volt

from rfpmt.core.typing import PathLike
from rfpmt.io import hdf5
from rfpmt.slow_control.devices import ENV_SENSORS, HV_CHANNELS, HV_STATUS_BITS
from rfpmt.slow_control.errors import SlowControlError, SlowControlValueError
from rfpmt.slow_control.master import SlowControl

__all__ = ["SlowControlRecorder", "TrafficLog", "iter_samples", "snapshot_row"]


def _text_log_formats() -> list[str]:
    """Suffixes of the python-can log formats written as text (those that gzip)."""
    text = can.io.generic.TextIOMessageWriter
    return sorted(key for key, kind in can.io.MESSAGE_WRITERS.items() if issubclass(kind, text))


class _AtomicRecording(abc.ABC):
    """A recording that appears under its final name only if it ends well.

    As a context manager: :meth:`close` (complete and move into place) when the block ends
    normally, :meth:`abort` (discard, no file left) when it raises.
    """

    @abc.abstractmethod
    def close(self) -> None:
        """Complete the recording and move it into place."""

    @abc.abstractmethod
    def abort(self) -> None:
        """Discard the recording."""

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        if kind is None:
            self.close()
        else:
            self.abort()


class TrafficLog(_AtomicRecording, can.Listener):
    """Every frame a client receives and sends, to a python-can log file (``.asc``, ``.blf``, ...).

    Received frames come from the client's notifier, sent ones from its network as they are
    handed to the bus (``is_rx=False``: ``Tx`` in ASC, the transmit direction in BLF, ``T``
    in a candump ``.log``), through python-can's own writers, so the usual CAN tools open the
    log.

    The log is written under a temporary name beside ``path`` and renamed to ``path`` only by
    a :meth:`close` that succeeds (through :func:`rfpmt.io.hdf5.atomic_output`): a run that fails
    (an exception in the ``with`` block, :meth:`abort`, or a frame that could not be written)
    leaves no file under ``path`` and removes the temporary, so no partial log ever remains.
    Use it as a context manager.

    Received frames are delivered by the notifier thread of the client's bus, sent ones by
    the thread that sends them. A write error there
    (disk full, ...) is kept, not raised in that thread (which would stop the client's
    reception): the following frames are dropped and :meth:`close` raises it. Writer use is
    serialised by a lock: closing waits for a frame being written, then detaches the log from
    the notifier and stops the writer, so no frame ever goes to a closed writer.

    Parameters
    ----------
    client : SlowControl
        The client whose bus is recorded (from now until :meth:`close`).
    path : path-like
        Output file; the suffix selects the format (``.asc``, ``.blf``, or another of the
        python-can log formats in :data:`can.io.MESSAGE_WRITERS`); a text format may be
        gzip-compressed with a further ``.gz`` (``traffic.asc.gz``).

    Raises
    ------
    SlowControlError
        If the client is not connected or the suffix names no log format.
    """

    def __init__(self, client: SlowControl, path: PathLike) -> None:
        self.path = Path(path)
        suffixes = [suffix.lower() for suffix in self.path.suffixes]
        compressed = len(suffixes) >= 2 and suffixes[-1] == ".gz"  # the format comes before
        log_format = suffixes[-2] if compressed else "".join(suffixes[-1:])
        if log_format not in can.io.MESSAGE_WRITERS:
            msg = (
                f"path={str(self.path)!r} names no CAN log format; end it in one of "
                f"{', '.join(sorted(can.io.MESSAGE_WRITERS))} (optionally followed by .gz)"
            )
            raise SlowControlValueError(msg)
        writer = can.io.MESSAGE_WRITERS[log_format]
        if compressed and not issubclass(writer, can.io.generic.TextIOMessageWriter):
            msg = (
                f"path={str(self.path)!r}: {log_format} logs cannot be gzip-compressed; "
                f"compress a text format ({', '.join(_text_log_formats())})"
            )
            raise SlowControlValueError(msg)
        notifier = client.network.notifier
        if notifier is None:
            msg = "the client is not connected to a bus"
            raise SlowControlError(msg)
        self._notifier = notifier
        self._sent_listeners = client.network.sent_listeners
        self._lock = threading.Lock()  # writer use: notifier and sending threads against close
        self._closed = False
        self._error: Exception | None = None
        self._writer: can.io.generic.MessageWriter
        with contextlib.ExitStack() as stack:
            temporary = stack.enter_context(hdf5.atomic_output(self.path))
            if compressed:  # python-can picks compression by the name; the temporary has none
                text = cast("type[can.io.generic.TextIOMessageWriter]", writer)  # checked above
                with contextlib.ExitStack() as opened:  # closed here if the writer fails
                    stream = opened.enter_context(gzip.open(temporary, "wt", encoding="utf-8"))
                    self._writer = text(file=stream)
                    opened.pop_all()  # the writer owns the stream: it closes it on stop()
            else:
                self._writer = writer(temporary)
            self._output = stack.pop_all()
        self._notifier.add_listener(self)
        self._sent_listeners.append(self)

    def on_message_received(self, message: can.Message) -> None:
        """Write one frame (python-can :class:`can.Listener` protocol)."""
        number = can.util.channel2int(message.channel)
        if number is None or not 0 <= number < 255:
            # log formats number their channels 1..255; a bus name like "sc-af31" (or ending in
            # a long number) has no channel number: log it on the default channel
            message = copy.copy(message)
            message.channel = None
        with self._lock:
            if self._closed or self._error is not None:
                return
            try:
                self._writer.on_message_received(message)
            except Exception as error:  # noqa: BLE001  (raised by close, not in this thread)
                self._error = error

    def _finish_writing(self) -> bool:
        """Wait for a frame in flight, detach from the notifier, stop the writer.

        Returns False if the log was already closed or aborted.
        """
        with self._lock:
            if self._closed:
                return False
            self._notifier.remove_listener(self)
            self._sent_listeners.remove(self)
            self._closed = True
            try:
                self._writer.stop()  # the last flush (and a gzip trailer) may fail
            except OSError as error:
                file = getattr(self._writer, "file", None)
                if file is not None:  # the log is discarded: at least release the file
                    with contextlib.suppress(OSError):
                        file.close()
                msg = f"traffic log {self.path}: the log could not be completed ({error})"
                raise SlowControlError(msg) from error
        return True

    def close(self) -> None:
        """Stop recording and move the complete log into place under ``path``.

        Raises
        ------
        SlowControlError
            If a frame could not be written (the log is then discarded).
        """
        try:
            if not self._finish_writing():
                return
            if self._error is not None:
                msg = f"traffic log {self.path}: a frame could not be written ({self._error})"
                raise SlowControlError(msg) from self._error
        except BaseException as error:
            self._output.__exit__(type(error), error, error.__traceback__)
            raise
        self._output.close()

    def abort(self) -> None:
        """Stop recording and discard the log (neither it nor its temporary is left)."""
        try:
            self._finish_writing()
        finally:
            self._output.__exit__(SlowControlError, SlowControlError("traffic log aborted"), None)


_COLUMNS: Final[dict[str, str]] = {
    "time": "ns",
    "hv_voltage_set": "V",
    "hv_voltage": "V",
    "hv_current": "uA",
    "hv_status": "",
    "rf_frequency": "Hz",
    "rf_amplitude": "V",
    "rf_locked": "",
    "temperature": "K",
    "pressure": "mbar",
    "interlock_closed": "",
}


def snapshot_row(snapshot: Mapping[str, Any], t: int) -> dict[str, np.ndarray]:
    """One table row (arrays of length 1) from :meth:`SlowControl.snapshot` taken at ``t``.

    ``t`` is an absolute time stamp, int64 ns since the Unix epoch (float64 would round it to
    256 ns).
    """
    hv = [snapshot["hv"][channel] for channel in HV_CHANNELS]
    rf = snapshot["rf"]
    row = {
        "time": [t],
        "hv_voltage_set": [[c.voltage_set / volt for c in hv]],
        "hv_voltage": [[c.voltage / volt for c in hv]],
        "hv_current": [[c.current / microampere for c in hv]],
        "hv_status": [[sum(HV_STATUS_BITS[f] for f in c.flags) for c in hv]],
        "rf_frequency": [rf["frequency"] / hertz],
        "rf_amplitude": [rf["amplitude"] / volt],
        "rf_locked": [rf["lock"].locked],
        "temperature": [[snapshot["temperatures"][n] / kelvin for n in ENV_SENSORS]],
        "pressure": [snapshot["pressure"] / millibar],
        "interlock_closed": [snapshot["interlock"].closed],
    }
    dtypes = {
        "time": np.int64,
        "hv_status": np.uint16,
        "rf_locked": np.bool_,
        "interlock_closed": np.bool_,
    }
    return {key: np.asarray(value, dtype=dtypes.get(key, np.float64)) for key, value in row.items()}


class SlowControlRecorder(_AtomicRecording):
    """Stream slow-control snapshots to an HDF5 table ``slow_control`` (LH5 style, atomic).

    The file appears under ``path`` only when :meth:`close` succeeds; an exception in between
    leaves no partial file (use it as a context manager).

    Parameters
    ----------
    path : path-like
        Output HDF5 file.
    config : mapping, optional
        Recorded in the provenance attributes.
    flush_rows : int
        Rows buffered before they are appended to the file.
    """

    def __init__(
        self, path: PathLike, config: Mapping[str, Any] | None = None, flush_rows: int = 64
    ) -> None:
        self._stack = contextlib.ExitStack()
        temporary = self._stack.enter_context(hdf5.atomic_output(path))
        self._file = self._stack.enter_context(h5py.File(temporary, "w"))
        hdf5.write_provenance(self._file, config, None)
        self._appender: hdf5.TableAppender | None = None
        self._rows: list[dict[str, np.ndarray]] = []
        self.flush_rows = flush_rows
        self.rows = 0

    def record(self, snapshot: Mapping[str, Any], t: int | None = None) -> None:
        """Add one snapshot taken at ``t`` (int64 ns since the Unix epoch; now by default)."""
        t = time.time_ns() if t is None else t
        self._rows.append(snapshot_row(snapshot, t))
        self.rows += 1
        if len(self._rows) >= self.flush_rows:
            self._flush()

    def _flush(self) -> None:
        if not self._rows:
            return
        block = {key: np.concatenate([row[key] for row in self._rows]) for key in _COLUMNS}
        self._rows = []
        if self._appender is None:
            self._appender = hdf5.TableAppender(self._file, "slow_control", block, _COLUMNS)
        else:
            self._appender.append(block)

    def close(self) -> None:
        """Write the remaining rows and move the file into place."""
        self._flush()
        if self._appender is None:
            self.abort()
            msg = "no snapshot was recorded; refusing to write an empty slow-control file"
            raise SlowControlError(msg)
        self._stack.close()

    def abort(self) -> None:
        """Discard the recording (no file is left behind)."""
        self._stack.__exit__(SlowControlError, SlowControlError("recording aborted"), None)


def iter_samples(client: SlowControl, period: float, duration: float) -> Iterator[dict[str, Any]]:
    """Yield :meth:`SlowControl.snapshot` every ``period`` (ns) for ``duration`` (ns, wall clock).

    ``duration = math.inf`` runs until the caller stops iterating.
    """
    start = time.monotonic()
    count = 0
    while True:
        yield client.snapshot()
        count += 1
        next_time = start + count * period / s
        if math.isfinite(duration) and next_time - start > duration / s:
            return
        time.sleep(max(0.0, next_time - time.monotonic()))

"""Stream an HDF5 waveform run through the chain into a hit table: :func:`process_file`.

Input layout (written by :mod:`rfpmt.io.waveform_files`): a table ``/waveforms`` with columns
``event`` (int64), ``channel`` (int16), ``t0`` (float64 ns, absolute time of the first sample),
``dt`` (float64 ns) and ``values`` (int16 ADC codes, ``(n_rows, n_samples)``, chunked along
rows); group attributes ``adc_offset``, ``adc_lsb_mV``, ``polarity`` and ``adc_bits``.

Output: a table ``/hits`` (``event``, ``channel``, ``wf`` = input row, ``time`` = absolute ns,
``amplitude`` and ``charge`` in ADC units, ``flags``) and a table ``/waveform_status`` (one row
per input row), with provenance at the root. The run is read ``chunk_rows`` rows at a time, so
memory stays bounded for any file size, and written through
:func:`rfpmt.io.hdf5.create_output`: a damaged or truncated input, or digitizer attributes out
of range (``polarity`` not +1 or -1, ``adc_bits`` not 1 to 32, ...), raise
:class:`~rfpmt.dsp.errors.WaveformFileError` naming the file and the attribute and leave no
output file; the output is never the input.
"""

from __future__ import annotations

import json
import os
import time
import tomllib
from collections.abc import Callable, Generator, Mapping
from concurrent.futures import ThreadPoolExecutor
from contextlib import closing
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import numpy.typing as npt

from rfpmt.core.errors import DataFileError
from rfpmt.core.typing import PathLike
from rfpmt.dsp.chain import Chain, load_chain
from rfpmt.dsp.errors import DspValueError, WaveformFileError
from rfpmt.dsp.flags import count_flags
from rfpmt.dsp.pulses import PULSE_DTYPE, STATUS_DTYPE, ChainLike, run_chain, warn_silent
from rfpmt.io.hdf5 import TableAppender, create_output, open_input, write_provenance
from rfpmt.io.waveform_files import check_waveform_attributes

__all__ = ["WRITE_ROWS", "process_file"]

WRITE_ROWS = 65536
"""Hits are buffered and written in blocks of at least this many rows."""


def _explicit_polarity(config: ChainLike) -> bool:
    if config is None:
        return False
    if isinstance(config, Chain):
        return True
    if isinstance(config, Mapping):
        return "polarity" in config
    try:
        return "polarity" in tomllib.loads(Path(config).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return True  # load_chain reports the problem


class _Buffered:
    """Collect table blocks and append them to an HDF5 table in large blocks."""

    def __init__(self, parent: h5py.Group, name: str, units: dict[str, str]) -> None:
        self.parent = parent
        self.name = name
        self.units = units
        self.blocks: list[dict[str, npt.NDArray[Any]]] = []
        self.rows = 0
        self.appender: TableAppender | None = None

    def add(self, block: dict[str, npt.NDArray[Any]]) -> None:
        self.blocks.append(block)
        self.rows += len(next(iter(block.values())))
        if self.rows >= WRITE_ROWS:
            self.flush()

    def flush(self) -> None:
        if not self.blocks:
            return
        merged = {key: np.concatenate([b[key] for b in self.blocks]) for key in self.units}
        if self.appender is None:
            rows = max(1024, min(WRITE_ROWS, len(merged["wf"])))
            self.appender = TableAppender(
                self.parent, self.name, merged, self.units, chunk_rows=rows
            )
        else:
            self.appender.append(merged)
        self.blocks = []
        self.rows = 0


def _layout(group: h5py.Group, path: PathLike) -> tuple[int, int]:
    where = f"{os.fspath(path)}:/waveforms"
    for key in ("event", "channel", "t0", "dt", "values"):
        if key not in group or not isinstance(group[key], h5py.Dataset):
            msg = f"{where} has no column {key!r}; it is not a waveform table"
            raise WaveformFileError(msg)
    values = group["values"]
    if values.ndim != 2 or not np.issubdtype(values.dtype, np.integer):
        msg = f"{where}/values must be a 2-D integer array, got {values.dtype} {values.shape}"
        raise WaveformFileError(msg)
    n_rows = values.shape[0]
    for key in ("event", "channel", "t0", "dt"):
        if group[key].shape != (n_rows,):
            msg = (
                f"{where}/{key} has shape {group[key].shape}, expected ({n_rows},) like "
                "values: the file is truncated or damaged"
            )
            raise WaveformFileError(msg)
    return n_rows, int(values.shape[1])


def process_file(
    in_path: PathLike,
    out_path: PathLike,
    config: ChainLike = None,
    *,
    chunk_rows: int = 16384,
    threads: int | None = None,
    progress: Callable[[int], None] | None = None,
) -> dict[str, Any]:
    """Process a waveform run into a hit file.

    Parameters
    ----------
    in_path : path
        HDF5 waveform file (layout in the module docstring).
    out_path : path
        Hit file to write (replaced atomically on success).
    config : Chain, mapping, path or None
        Chain configuration; the file's ``polarity`` attribute is used unless the
        configuration sets ``polarity``, and its ADC range sets the saturation limits unless
        the configuration has a ``[saturation]`` section.
    chunk_rows : int
        Waveforms read and processed at a time (memory ~ ``chunk_rows * n_samples * 12`` B,
        plus the next chunk, read meanwhile).
    threads : int, optional
        Worker threads (default: the chain's).
    progress : callable, optional
        Called with the number of waveforms done after every chunk.

    Returns
    -------
    dict
        ``n_waveforms``, ``n_samples``, ``n_hits``, ``flags`` (hit counts per flag),
        ``waveform_flags``, ``no_thresholds`` (waveforms without pre-trigger noise while
        ``hits.noise_floor`` is 0), ``seconds`` and ``samples_per_second``.

    Warns
    -----
    DspWarning
        Once per run, if some waveforms got no thresholds (``no_thresholds > 0``).

    Raises
    ------
    WaveformFileError
        The input is missing, not HDF5, truncated, damaged or not a waveform table.
    ChainConfigError
        The configuration is invalid or does not fit the records.

    Examples
    --------
    Four records of 256 samples, each with one negative pulse over the noise:

    >>> import tempfile
    >>> import numpy as np
    >>> from pathlib import Path
    >>> from rfpmt.io.waveform_files import write_waveform_file
    >>> rng = np.random.default_rng(1)
    >>> values = np.rint(2048 + 3 * rng.standard_normal((4, 256))).astype(np.int16)
    >>> values[:, 120:126] -= np.array([100, 300, 400, 300, 150, 50], dtype=np.int16)
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     write_waveform_file(Path(folder) / "run.h5", values, dt=0.2)
    ...     summary = process_file(Path(folder) / "run.h5", Path(folder) / "hits.h5")
    >>> summary["n_waveforms"], summary["n_samples"], summary["n_hits"]
    (4, 256, 4)
    """
    if chunk_rows < 1:
        msg = f"chunk_rows={chunk_rows!r} must be a positive number of waveforms"
        raise DspValueError(msg)
    chain = load_chain(config)
    began = time.perf_counter()
    try:
        source = open_input(in_path)
    except DataFileError as error:
        raise WaveformFileError(str(error)) from error
    with source:
        if "waveforms" not in source or not isinstance(source["waveforms"], h5py.Group):
            msg = f"{os.fspath(in_path)} has no /waveforms table"
            raise WaveformFileError(msg)
        group = source["waveforms"]
        n_rows, n_samples = _layout(group, in_path)
        attrs = dict(group.attrs)
        try:
            check_waveform_attributes(attrs, f"{os.fspath(in_path)}:/waveforms")
        except DataFileError as error:
            raise WaveformFileError(str(error)) from error
        if "polarity" in attrs and not _explicit_polarity(config):
            chain = chain.replace(polarity=int(attrs["polarity"]))
        if chain.saturation is None and "adc_bits" in attrs:
            chain = chain.replace(saturation=(0.0, float(2 ** int(attrs["adc_bits"]) - 1)))
        with create_output(out_path, inputs=(in_path,)) as out:
            summary = _stream(
                source, group, out, chain, n_rows, n_samples, chunk_rows, threads, progress
            )
            write_provenance(out, {**chain.source, "input": os.fspath(in_path)}, None)
            out.attrs["input_config_hash"] = str(source.attrs.get("config_hash", ""))
            out.attrs["summary_json"] = json.dumps(summary, sort_keys=True)
    warn_silent(summary["no_thresholds"], n_rows, stacklevel=2)  # once for the whole run
    summary["seconds"] = time.perf_counter() - began
    summary["samples_per_second"] = n_rows * n_samples / max(summary["seconds"], 1e-12)
    return summary


Chunk = tuple[npt.NDArray[Any], ...]
"""The columns ``values, event, channel, t0, dt`` of a run of rows of a waveform table."""


def _read_chunk(
    source: h5py.File, group: h5py.Group, start: int, stop: int, values: npt.NDArray[Any]
) -> Chunk:
    """Rows ``start:stop`` of the waveform table (:data:`Chunk`), the samples read into the
    first ``stop - start`` rows of ``values`` (a buffer of the table's dtype and row length).

    Raises
    ------
    WaveformFileError
        The rows cannot be read (a truncated or damaged file).
    """
    try:
        rows = values[: stop - start]
        group["values"].read_direct(rows, np.s_[start:stop])
        return (rows, *(group[key][start:stop] for key in ("event", "channel", "t0", "dt")))
    except (OSError, KeyError, ValueError) as error:
        msg = (
            f"{source.filename}: /waveforms rows {start}:{stop} cannot be read "
            f"(truncated or damaged file): {error}"
        )
        raise WaveformFileError(msg) from error


def _read_ahead(
    source: h5py.File, group: h5py.Group, n_rows: int, chunk_rows: int
) -> Generator[tuple[int, int, Chunk], None, None]:
    """``(start, stop, chunk)`` for consecutive runs of ``chunk_rows`` rows (:func:`_read_chunk`).

    A reader thread reads the next run while the caller processes this one: h5py releases
    the GIL while it reads, and the chain's kernels release it too, so reading overlaps the
    processing (a read error comes out when its chunk is due). The samples go into two
    buffers in turn, so a chunk's ``values`` are valid until the caller asks for the next
    chunk: new arrays for every chunk cost a page fault per 4 kB (reading 2e5 x 1024 int16
    samples in chunks of 16384: 0.18 to 0.23 s, into the same buffers 0.06 s).
    """
    runs = [(start, min(start + chunk_rows, n_rows)) for start in range(0, n_rows, chunk_rows)]
    if not runs:
        return
    dataset = group["values"]
    buffers = [np.empty((runs[0][1] - runs[0][0], *dataset.shape[1:]), dataset.dtype)]
    if len(runs) > 1:
        buffers.append(np.empty_like(buffers[0]))
    with ThreadPoolExecutor(max_workers=1) as reader:
        ahead = reader.submit(_read_chunk, source, group, *runs[0], buffers[0])
        for index, (start, stop) in enumerate(runs):
            chunk = ahead.result()
            if index + 1 < len(runs):
                following = buffers[(index + 1) % 2]
                ahead = reader.submit(_read_chunk, source, group, *runs[index + 1], following)
            yield start, stop, chunk


def _stream(
    source: h5py.File,
    group: h5py.Group,
    out: h5py.File,
    chain: Chain,
    n_rows: int,
    n_samples: int,
    chunk_rows: int,
    threads: int | None,
    progress: Callable[[int], None] | None,
) -> dict[str, Any]:
    adc = "ADC"
    hit_units = {
        "event": "",
        "channel": "",
        "wf": "",
        "time": "ns",
        "amplitude": adc,
        "charge": f"{adc}*ns",
        "flags": "",
    }
    status_units = {
        "wf": "",
        "event": "",
        "channel": "",
        "baseline": adc,
        "rms": adc,
        "rms_shaped": adc,
        "rf_amplitude": adc,
        "n_hits": "",
        "flags": "",
    }
    flag_totals: dict[str, int] = {}
    wf_totals: dict[str, int] = {}
    n_hits = 0
    n_silent = 0
    with closing(_read_ahead(source, group, n_rows, chunk_rows)) as chunks:
        hits = _Buffered(out, "hits", hit_units)
        statuses = _Buffered(out, "waveform_status", status_units)
        for start, stop, (values, event, channel, t0, dt) in chunks:
            if not (np.all(np.isfinite(dt)) and np.all(dt == dt[0]) and dt[0] > 0):
                msg = (
                    f"{source.filename}: /waveforms/dt must be one positive sample spacing; "
                    f"rows {start}:{stop} hold {np.unique(dt)[:5]} ns"
                )
                raise WaveformFileError(msg)
            if not np.all(np.isfinite(t0)):
                msg = (
                    f"{source.filename}: /waveforms/t0 has non-finite values in rows {start}:{stop}"
                )
                raise WaveformFileError(msg)
            pulses, status, silent = run_chain(values, float(dt[0]), chain, threads, None)
            n_silent += silent
            local = pulses["wf"]
            hits.add(
                {
                    "event": event[local],
                    "channel": channel[local],
                    "wf": local + start,
                    "time": t0[local] + pulses["time"],
                    "amplitude": pulses["amplitude"],
                    "charge": pulses["charge"],
                    "flags": pulses["flags"],
                }
            )
            statuses.add(
                {
                    "wf": status["wf"] + start,
                    "event": event,
                    "channel": channel,
                    "baseline": status["baseline"],
                    "rms": status["rms"],
                    "rms_shaped": status["rms_shaped"],
                    "rf_amplitude": status["rf_amplitude"],
                    "n_hits": status["n_hits"],
                    "flags": status["flags"],
                }
            )
            for name, value in count_flags(pulses["flags"]).items():
                flag_totals[name] = flag_totals.get(name, 0) + value
            for name, value in count_flags(status["flags"]).items():
                wf_totals[name] = wf_totals.get(name, 0) + value
            n_hits += len(pulses)
            if progress is not None:
                progress(stop - start)
        if n_rows == 0:  # empty tables with the column types a non-empty run has
            types = {"event": group["event"].dtype, "channel": group["channel"].dtype}
            types.update({name: PULSE_DTYPE[name] for name in PULSE_DTYPE.names or ()})
            hits.add({key: np.zeros(0, types[key]) for key in hit_units})
            types.update({name: STATUS_DTYPE[name] for name in STATUS_DTYPE.names or ()})
            statuses.add({key: np.zeros(0, types[key]) for key in status_units})
        hits.flush()
        statuses.flush()
        for name in ("adc_lsb_mV", "adc_offset"):
            if name in group.attrs:
                out["hits"].attrs[name] = group.attrs[name]
        out["hits"].attrs["polarity"] = chain.polarity
    return {
        "n_waveforms": n_rows,
        "n_samples": n_samples,
        "n_hits": n_hits,
        "no_thresholds": n_silent,
        "flags": flag_totals,
        "waveform_flags": wf_totals,
    }

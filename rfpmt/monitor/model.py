"""The state of a run as its files appear: file watching and histograms filled incrementally.

The model knows no browser. :meth:`RunModel.poll` reads every run file that appeared since
the last call, once, and adds its rows to `boost-histogram`_ histograms; nothing is ever
recomputed from the files already read. :meth:`RunModel.snapshot` gives the state as plain
numbers for a page.

Two kinds of files are read, those of a :doc:`run folder </formats/run-folder>` and the hit
files of ``rfpmt process``:

- ``positions_<stage>_<species>.h5`` (table ``/positions``): the reconstructed ``x``, ``y``
  (mm) and ``phase`` (turns) of the valid rows fill the hit map on the scanning circle and
  the species' phase histogram, and the sums of the phase's unit vector that give the
  circular mean phase of the species;
- ``hits_<stage>_<species>.h5`` and ``<stem>.hits.h5`` (table ``/hits``, :doc:`hit file
  </formats/hits>`; ``rfpmt process -o FOLDER`` writes the second): the pulses and their
  flag bits fill the hit and flag counts.

A folder that does not exist yet is waited for; while it is missing, the newest temporary of
a run writing it (``rfpmt run --out FOLDER`` writes ``.FOLDER.<pid>.part``, renamed to
``FOLDER`` when the run ends; :func:`rfpmt.io.hdf5.atomic_folder`) is read in its place. A
file is known by its folder source and its name, so that the rename reads nothing twice.

.. _boost-histogram: https://boost-histogram.readthedocs.io
"""

from __future__ import annotations

import glob
import json
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import boost_histogram as bh
import numpy as np
from hepunits import MHz, mm, ns, s

from rfpmt.chain.photons import file_tag
from rfpmt.core.errors import DataFileError
from rfpmt.core.typing import FloatArray, PathLike
from rfpmt.dsp.flags import NAMES as FLAG_NAMES
from rfpmt.io.hdf5 import open_input, read_table, temporaries_of
from rfpmt.monitor.errors import MonitorError

__all__ = [
    "PHASE_BINS",
    "RunModel",
    "SpeciesPhases",
    "folder_sources",
    "following_text",
    "hitmap_histogram",
    "phase_histogram",
    "run_temporaries",
]

PHASE_BINS = 100
"""Bins of a phase histogram over one RF turn, [0, 1)."""

_FLAG_BITS = 32


def phase_histogram() -> bh.Histogram[bh.storage.Int64]:
    """An empty phase histogram: :data:`PHASE_BINS` bins over one turn (phase in turns)."""
    return bh.Histogram(bh.axis.Regular(PHASE_BINS, 0.0, 1.0), storage=bh.storage.Int64())


def hitmap_histogram(extent: float, bins: int) -> bh.Histogram[bh.storage.Int64]:
    """An empty hit map: ``bins`` x ``bins`` over the square of half side ``extent`` (mm in
    the axes, like the ``x``, ``y`` columns)."""
    axis = bh.axis.Regular(bins, -extent / mm, extent / mm)
    return bh.Histogram(axis, axis, storage=bh.storage.Int64())


@dataclass
class SpeciesPhases:
    """The phases of one species so far: histogram and sums for the circular mean.

    Attributes
    ----------
    histogram : boost_histogram.Histogram
        Phase histogram (turns).
    count : int
        Valid rows.
    cos_sum, sin_sum : float
        Sums of cos(2 pi phase) and sin(2 pi phase).
    """

    histogram: bh.Histogram[bh.storage.Int64] = field(default_factory=phase_histogram)
    count: int = 0
    cos_sum: float = 0.0
    sin_sum: float = 0.0

    def fill(self, phase: FloatArray) -> None:
        """Add the phases (turns) of one file."""
        self.histogram.fill(phase)
        angle = 2.0 * np.pi * phase
        self.count += int(phase.size)
        self.cos_sum += float(np.sum(np.cos(angle)))
        self.sin_sum += float(np.sum(np.sin(angle)))

    def mean(self) -> tuple[float, float]:
        """Circular mean phase and its standard error, turns (NaN below two rows or for a
        uniform spread)."""
        if self.count < 2:
            return math.nan, math.nan
        resultant = math.hypot(self.cos_sum, self.sin_sum) / self.count
        if resultant <= 0.0:
            return math.nan, math.nan
        mean = math.atan2(self.sin_sum, self.cos_sum) / (2.0 * math.pi) % 1.0
        spread = math.sqrt(-2.0 * math.log(min(resultant, 1.0)))
        return mean, spread / (2.0 * math.pi * math.sqrt(self.count))


def run_temporaries(folder: Path) -> list[Path]:
    """The temporary folders of runs still writing ``folder``, newest first.

    They are the ``.<name>.<pid>.part`` folders of :func:`rfpmt.io.hdf5.atomic_folder` beside
    ``folder`` whose process still runs (:func:`rfpmt.io.hdf5.temporaries_of` names the
    others, left by a run that was killed); the ``.<name>.<pid>.old.part`` of a run moving
    a finished folder aside is not one. Newest is by modification time (a folder's changes
    when a file is added to it).

    Parameters
    ----------
    folder : pathlib.Path
        The folder a run writes (``rfpmt run --out``).

    Returns
    -------
    list of pathlib.Path
        Existing folders, newest first (none if the parent does not exist).
    """
    if not folder.parent.is_dir():
        return []
    prefix, suffix = f".{folder.name}.", ".part"
    stale = set(temporaries_of(folder))
    found = []
    for candidate in folder.parent.glob(f"{glob.escape(prefix)}*{suffix}"):
        pid = candidate.name[len(prefix) : -len(suffix)]
        if pid.isdigit() and candidate not in stale:
            try:
                if candidate.is_dir():
                    found.append((candidate.stat().st_mtime_ns, candidate.name, candidate))
            except OSError:  # renamed or removed since the listing
                continue
    return [path for _, _, path in sorted(found, reverse=True)]


def _kind(path: Path) -> str:
    """``"positions"`` or ``"hits"`` for a run file's name, else ``""`` (hidden files too)."""
    if path.suffix != ".h5" or path.name.startswith("."):
        return ""
    for kind in ("positions", "hits"):
        if path.name.startswith(kind + "_"):
            return kind
    return "hits" if path.name.endswith(".hits.h5") else ""


def folder_sources(sources: Sequence[PathLike]) -> list[Path]:
    """The folder sources among ``sources``, after checking every source.

    A source is a run file (``positions_*.h5``, ``hits_*.h5``, ``*.hits.h5``) that exists,
    a folder, or a folder to come: a path that does not exist, whose parent folder does, and
    whose name does not end in ``.h5`` (a missing run file is refused, not waited for).

    Parameters
    ----------
    sources : sequence of path-like
        The sources of a :class:`RunModel`.

    Returns
    -------
    list of pathlib.Path
        The sources that are folders or folders to come, in order.

    Raises
    ------
    MonitorError
        If ``sources`` is empty or a source is none of these.
    """
    if not sources:
        msg = "sources=[] is empty; give a run folder or run files"
        raise MonitorError(msg)
    folders = []
    for source in map(Path, sources):
        if source.is_file() and _kind(source):
            continue
        to_come = not source.exists() and source.suffix != ".h5" and source.parent.is_dir()
        if not (source.is_dir() or to_come):
            msg = (
                f"source={str(source)!r} is neither a folder (one to come needs an existing "
                "parent folder) nor an existing positions_*.h5, hits_*.h5 or *.hits.h5 file"
            )
            raise MonitorError(msg)
        folders.append(source)
    return folders


def following_text(source: Path, folder: Path | None) -> str:
    """What is read for a folder source, in words (for the page and the command line).

    Parameters
    ----------
    source : pathlib.Path
        The folder source.
    folder : pathlib.Path or None
        The folder read for it (``RunModel.following``): itself, the temporary folder of
        a run writing it, or None while neither exists.
    """
    if folder is None:
        return f"waiting for {source} (a run in progress writes .{source.name}.*.part)"
    if folder == source:
        return f"following {source}"
    return f"following {folder}, the folder of a run in progress that becomes {source}"


def _tag(path: Path, kind: str) -> tuple[str, str]:
    """``(stage, species tag)`` of ``<kind>_<stage>_<species>.h5``."""
    stage, _, species = path.stem[len(kind) + 1 :].partition("_")
    return stage, species


class RunModel:
    """What a run's files tell so far, updated file by file.

    Parameters
    ----------
    sources : sequence of path-like
        Run folders (watched for new ``positions_*.h5``, ``hits_*.h5`` and ``*.hits.h5``;
        hidden files, the temporaries of writes under way, are skipped) or such files
        themselves. A folder that does not exist yet (its parent does) is waited for, and
        followed in the temporary folder of a run writing it until it appears
        (:func:`run_temporaries`, the newest).
    extent : float
        Half side of the hit map's square (length; default 15 mm).
    bins : int
        Bins of the hit map per axis, 4 to 1000.
    rf_frequency : float or None
        RF frequency of the deflector (frequency) for the time differences; ``None`` takes
        ``setup.rf_frequency_MHz`` of the first positions file's ``config_json``.
    clock : callable
        Wall clock in seconds (``time.monotonic``) for the rates.

    Raises
    ------
    MonitorError
        If a source is neither a folder (existing, or to come in an existing folder) nor an
        existing run file, or ``extent``, ``bins`` or ``rf_frequency`` is out of range.

    Attributes
    ----------
    read : list of pathlib.Path
        The files read, in the order read (where they were read: a file read in a run's
        temporary folder is named there).
    following : dict of pathlib.Path to pathlib.Path or None
        Per folder source, the folder read at the last :meth:`poll`: the source itself, the
        temporary folder of a run writing it, or None while neither exists.
    """

    def __init__(
        self,
        sources: Sequence[PathLike],
        *,
        extent: float = 15 * mm,
        bins: int = 60,
        rf_frequency: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.sources = [Path(source) for source in sources]
        self.following: dict[Path, Path | None] = dict.fromkeys(folder_sources(self.sources))
        if not extent > 0:
            msg_0 = f"extent={extent / mm!r} mm must be > 0 mm"
            raise MonitorError(msg_0)
        if not 4 <= bins <= 1000:
            msg_0 = f"bins={bins!r} must be in [4, 1000]"
            raise MonitorError(msg_0)
        if rf_frequency is not None and not rf_frequency > 0:
            msg_0 = f"rf_frequency={rf_frequency / MHz!r} MHz must be > 0 MHz"
            raise MonitorError(msg_0)
        self.rf_frequency = rf_frequency
        self.species_order: dict[str, list[str]] = {}
        self.hitmap = hitmap_histogram(extent, bins)
        self.phases: dict[tuple[str, str], SpeciesPhases] = {}
        self.flags = bh.Histogram(bh.axis.Integer(0, _FLAG_BITS), storage=bh.storage.Int64())
        self.hits = 0
        self.hit_span = 0.0
        self.read: list[Path] = []
        self._done: set[tuple[Path, str]] = set()
        self._clock = clock
        self._start = clock()
        self._arrivals: list[tuple[float, int]] = []

    @staticmethod
    def folder_of(source: Path) -> Path | None:
        """The folder to read for the folder source ``source`` now: itself if it exists, else
        the newest temporary folder of a run writing it (:func:`run_temporaries`), else
        None."""
        if source.is_dir():
            return source
        temporaries = run_temporaries(source)
        return temporaries[0] if temporaries else None

    def _pending(self) -> list[tuple[tuple[Path, str], Path]]:
        """``(key, path)`` of the run files not read yet, in name order; the key is the
        source folder (a named file's own folder) and the file name."""
        found: dict[tuple[Path, str], Path] = {}
        for source in self.sources:
            if source not in self.following:
                found.setdefault((source.parent, source.name), source)
                continue
            folder = self.following[source] = self.folder_of(source)
            if folder is None:
                continue
            try:
                entries = [path for path in folder.iterdir() if _kind(path)]
            except OSError:  # the temporary was renamed or removed since it was found
                continue
            for path in entries:
                if path.is_file():
                    found.setdefault((source, path.name), path)
        return sorted(
            (item for item in found.items() if item[0] not in self._done),
            key=lambda item: (item[1].name, os.fspath(item[1])),
        )

    def pending(self) -> list[Path]:
        """Run files of the sources not read yet, in name order (where they are now: a
        folder still being written by a run is read in its temporary folder)."""
        return [path for _, path in self._pending()]

    def poll(self) -> list[Path]:
        """Read every run file that appeared since the last call.

        A file that cannot be read yet (written in place by another program, not complete)
        is left for the next call.

        Returns
        -------
        list of pathlib.Path
            The files read by this call.
        """
        new = []
        for key, path in self._pending():
            try:
                self._read(path)
            except DataFileError:
                continue
            self._done.add(key)
            self.read.append(path)
            new.append(path)
        return new

    def _read(self, path: Path) -> None:
        with open_input(path) as file:
            if _kind(path) == "positions":
                columns = read_table(file, "positions")
                config = json.loads(file.attrs.get("config_json", "null") or "null")
            else:
                columns = read_table(file, "hits")
        if _kind(path) == "positions":
            self._add_positions(path, columns, config)
        else:
            self._add_hits(columns)

    def _add_positions(self, path: Path, columns: dict[str, Any], config: Any) -> None:
        valid = columns["valid"].astype(bool)
        self.hitmap.fill(columns["x"][valid], columns["y"][valid])
        species = self.phases.setdefault(_tag(path, "positions"), SpeciesPhases())
        species.fill(np.asarray(columns["phase"][valid], dtype=np.float64))
        if not isinstance(config, dict):
            return
        frequency = config.get("setup", {}).get("rf_frequency_MHz")
        if self.rf_frequency is None and frequency:
            self.rf_frequency = float(frequency) * MHz
        for stage in ("triplet", "pair"):
            names = config.get(stage, {}).get("species")
            if names and stage not in self.species_order:
                self.species_order[stage] = [
                    file_tag(stage, name)[len(stage) + 1 :] for name in names
                ]

    def _add_hits(self, columns: dict[str, Any]) -> None:
        flags = np.asarray(columns["flags"], dtype=np.uint32)
        for bit in range(_FLAG_BITS):
            self.flags.view()[bit] += np.count_nonzero(flags & np.uint32(1 << bit))
        self.hits += int(flags.size)
        times = columns["time"]
        if times.size:
            self.hit_span += float(np.max(times) - np.min(times)) * ns
        self._arrivals.append((self._clock() - self._start, int(flags.size)))

    def delta_t(self) -> dict[str, dict[str, float]]:
        """Time difference modulo one RF period of every species to its stage's first, from
        the circular mean phases.

        The stage's first species is the first of the run configuration's (``config_json``
        of the positions files) that has rows, else the first in name order.

        Returns
        -------
        dict
            ``"<stage>/<species>-<reference>"`` -> ``{"value": ns, "error": ns}`` (time in
            ns; NaN while a species has too few rows or the RF frequency is unknown).
        """
        result = {}
        stages = sorted({stage for stage, _ in self.phases})
        period = 1.0 / self.rf_frequency if self.rf_frequency else math.nan
        for stage in stages:
            seen = sorted(species for st, species in self.phases if st == stage)
            order = self.species_order.get(stage, [])
            names = [name for name in order if name in seen]
            names += [name for name in seen if name not in names]
            ref_mean, ref_error = self.phases[(stage, names[0])].mean()
            for name in names[1:]:
                mean, error = self.phases[(stage, name)].mean()
                turns = (mean - ref_mean + 0.5) % 1.0 - 0.5
                result[f"{stage}/{name}-{names[0]}"] = {
                    "value": turns * period / ns,
                    "error": math.hypot(error, ref_error) * period / ns,
                }
        return result

    def snapshot(self) -> dict[str, Any]:
        """The state as plain numbers (JSON-ready) for a page.

        Returns
        -------
        dict
            ``files`` (names read), ``hitmap`` (``edges_mm``, ``counts`` rows over y),
            ``phases`` (``edges``, turns, and under ``species`` per ``"<stage>/<species>"``
            the counts),
            ``delta_t_ns`` (:meth:`delta_t`), ``hits``, ``flags`` (per flag name the flagged
            hits), ``hit_rate_per_s`` (hits per second of run time in the hit files),
            ``arrivals`` (wall-clock s since start, hits of the file), ``rf_frequency_MHz``
            and ``following`` (per folder source, the folder read, or None while waiting:
            the attribute ``following`` as text).
        """
        edges = self.hitmap.axes[0].edges
        flag_counts = self.flags.values()
        return {
            "files": [path.name for path in self.read],
            "hitmap": {"edges_mm": edges.tolist(), "counts": self.hitmap.values().T.tolist()},
            "phases": {
                "edges": phase_histogram().axes[0].edges.tolist(),
                "species": {
                    f"{stage}/{name}": species.histogram.values().tolist()
                    for (stage, name), species in sorted(self.phases.items())
                },
            },
            "delta_t_ns": self.delta_t(),
            "hits": self.hits,
            "flags": {
                name: int(flag_counts[bit.bit_length() - 1]) for name, bit in FLAG_NAMES.items()
            },
            "hit_rate_per_s": self.hits / (self.hit_span / s) if self.hit_span > 0 else 0.0,
            "arrivals": self._arrivals,
            "rf_frequency_MHz": self.rf_frequency / MHz if self.rf_frequency else None,
            "following": {
                str(source): None if folder is None else str(folder)
                for source, folder in self.following.items()
            },
        }

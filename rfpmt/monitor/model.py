"""The state of a run as its files appear: file watching and histograms filled incrementally.

The model knows no browser. :meth:`RunModel.poll` reads every run file that appeared since
the last call, once, and adds its rows to `boost-histogram`_ histograms; nothing is ever
recomputed from the files already read. :meth:`RunModel.snapshot` gives the state as plain
numbers for a page.

Two kinds of files are read, those of a :doc:`run folder </formats/run-folder>` and the hit
files of ``rfpmt process``:

- ``positions_<stage>_<species>.h5`` (table ``/positions``): the reconstructed ``x``, ``y``
  (mm) and ``phase`` (turns) of the valid rows fill the hit map on the scanning circle and
  the species' phase histogram, and the sums of the phase's first two trigonometric moments
  that give the circular mean phase of the species and its standard error; the valid
  phases themselves are kept for the run's current estimate (``RunModel.estimate``);
- ``hits_<stage>_<species>.h5`` and ``<stem>.hits.h5`` (table ``/hits``, :doc:`hit file
  </formats/hits>`; ``rfpmt process -o FOLDER`` writes the second): the pulses and their
  flag bits fill the hit and flag counts.

A file whose table lacks a column the monitor reads, or whose ``config_json`` is not a JSON
object, is skipped with a warning (``RunModel.skipped``) and read again only if it
changes; a file that does not open yet (incomplete) is tried again at every poll.

A folder source is read where its run is being written: the newest temporary of a run
writing it (``rfpmt run --out FOLDER`` writes ``.FOLDER.<pid>.part``, renamed to ``FOLDER``
when the run ends; :func:`rfpmt.io.hdf5.atomic_folder`) if there is one, a run with
``--force`` over a finished ``FOLDER`` too, else the folder itself, else nothing yet (it is
waited for). A file is known by its folder source and its name, so that the rename, which
keeps the folder (same device and inode), reads nothing twice. A folder read that is
another folder than the last one read (another inode, or another run's temporary) is a new
run that replaces the old one: the model is cleared and every source read again
(``RunModel.runs`` counts the runs seen).

.. _boost-histogram: https://boost-histogram.readthedocs.io
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import boost_histogram as bh
import numpy as np
from hepunits import MHz, mm, ns, ps, s

from rfpmt.chain.config import RunConfig, StageName, from_dict
from rfpmt.chain.photons import file_tag
from rfpmt.core.errors import ConfigError, DataFileError, RfpmtError
from rfpmt.core.typing import FloatArray, PathLike
from rfpmt.dsp.flags import NAMES as FLAG_NAMES
from rfpmt.io.hdf5 import live_temporaries_of, open_input, read_table
from rfpmt.monitor.errors import MonitorError
from rfpmt.monitor.estimate import current_estimates

__all__ = [
    "COLUMNS",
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

COLUMNS = {"positions": ("x", "y", "phase", "valid"), "hits": ("time", "flags")}
"""The columns the monitor reads, per kind of run file; a file without one is skipped."""

_FLAG_BITS = 32
_STAGES: tuple[StageName, ...] = ("triplet", "pair")

_log = logging.getLogger(__name__)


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
    """The phases of one species so far: histogram and trigonometric sums for the circular
    mean and its standard error.

    Attributes
    ----------
    histogram : boost_histogram.Histogram
        Phase histogram (turns).
    count : int
        Valid rows.
    cos_sum, sin_sum : float
        Sums of cos(2 pi phase) and sin(2 pi phase).
    cos2_sum, sin2_sum : float
        Sums of cos(4 pi phase) and sin(4 pi phase) (the second moment, for the error).
    """

    histogram: bh.Histogram[bh.storage.Int64] = field(default_factory=phase_histogram)
    count: int = 0
    cos_sum: float = 0.0
    sin_sum: float = 0.0
    cos2_sum: float = 0.0
    sin2_sum: float = 0.0

    def fill(self, phase: FloatArray) -> None:
        """Add the phases (turns) of one file."""
        self.histogram.fill(phase)
        angle = 2.0 * np.pi * phase
        self.count += int(phase.size)
        self.cos_sum += float(np.sum(np.cos(angle)))
        self.sin_sum += float(np.sum(np.sin(angle)))
        self.cos2_sum += float(np.sum(np.cos(2.0 * angle)))
        self.sin2_sum += float(np.sum(np.sin(2.0 * angle)))

    def mean(self) -> tuple[float, float]:
        """Circular mean phase and its standard error, turns (NaN below two rows or for a
        uniform spread).

        The error is the large-sample one of the mean direction for any distribution
        (Fisher, *Statistical Analysis of Circular Data*, 1993, eq. 4.21):
        :math:`\\sqrt{(1 - \\bar\\rho_2) / (2 n \\bar R^2)} / 2\\pi`, with :math:`\\bar R` the
        mean resultant length and :math:`\\bar\\rho_2` the mean of
        :math:`\\cos 2(\\theta - \\bar\\theta)`. The wrapped-normal spread over
        :math:`\\sqrt n` (:func:`rfpmt.calib.cycles.circular_spread`) equals it only for
        wrapped-normal phases: it is 17 % low for a 0.2-turn Gaussian and 40 % high for
        a 0.03-turn Gaussian with 30 % uniform background (the test suite's Monte Carlo).
        """
        if self.count < 2:
            return math.nan, math.nan
        resultant = math.hypot(self.cos_sum, self.sin_sum) / self.count
        if resultant <= 0.0:
            return math.nan, math.nan
        direction = math.atan2(self.sin_sum, self.cos_sum)
        rho2 = (
            self.cos2_sum * math.cos(2.0 * direction) + self.sin2_sum * math.sin(2.0 * direction)
        ) / self.count
        variance = max(1.0 - rho2, 0.0) / (2.0 * self.count * resultant**2)
        return direction / (2.0 * math.pi) % 1.0, math.sqrt(variance) / (2.0 * math.pi)


def run_temporaries(folder: Path) -> list[Path]:
    """The temporary folders of runs still writing ``folder``, newest first.

    They are the ``.<name>.<pid>.part`` folders of :func:`rfpmt.io.hdf5.atomic_folder` beside
    ``folder`` whose process still runs (:func:`rfpmt.io.hdf5.live_temporaries_of`); newest
    is by modification time (a folder's changes when a file is added to it).

    Parameters
    ----------
    folder : pathlib.Path
        The folder a run writes (``rfpmt run --out``).

    Returns
    -------
    list of pathlib.Path
        Existing folders, newest first (none if the parent does not exist).
    """
    found = []
    for candidate in live_temporaries_of(folder):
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


def _species_tag(stage: StageName, name: str) -> str:
    """The species part of a run file's name for the species ``name`` (``e+`` -> ``eplus``)."""
    return file_tag(stage, name)[len(stage) + 1 :]


def _section(config: dict[str, Any], name: str) -> dict[str, Any]:
    """A section of a file's configuration, empty if missing or not a mapping."""
    section = config.get(name)
    return section if isinstance(section, dict) else {}


def _signature(path: Path) -> tuple[int, int] | None:
    """Modification time (ns) and size of a file, None if it cannot be looked at."""
    try:
        status = path.stat()
    except OSError:
        return None
    return status.st_mtime_ns, status.st_size


def _columns(path: Path, kind: str, columns: dict[str, Any]) -> None:
    """Refuse a table without the columns the monitor reads (:data:`COLUMNS`)."""
    missing = [name for name in COLUMNS[kind] if name not in columns]
    if missing:
        msg = (
            f"{path}: the {kind} table has no column {', '.join(map(repr, missing))} "
            f"(the monitor reads {', '.join(COLUMNS[kind])})"
        )
        raise MonitorError(msg)


def _config_json(path: Path, text: Any) -> dict[str, Any] | None:
    """A positions file's ``config_json`` attribute as a mapping (None if it has none)."""
    if isinstance(text, bytes):
        text = text.decode(errors="replace")
    if text is None or text in ("", "null"):
        return None
    try:
        config = json.loads(text)
    except (TypeError, ValueError) as error:
        msg = f"{path}: config_json is not JSON ({error})"
        raise MonitorError(msg) from None
    if not isinstance(config, dict):
        msg = f"{path}: config_json is a JSON {type(config).__name__}, not an object"
        raise MonitorError(msg)
    return config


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
    skipped : dict of pathlib.Path to str
        The files refused (a column missing, a ``config_json`` that is not a JSON object) and
        why; each is warned about once and read again only when it changes.
    config : RunConfig or None
        The run configuration, from the first positions file whose ``config_json``
        ``rfpmt.chain.config.from_dict`` accepts.
    estimate : dict
        The run's current estimate (:func:`rfpmt.monitor.estimate.current_estimates` of
        ``config`` and the valid phases read, per species of the configuration),
        computed when a :meth:`poll` reads positions files; empty without a configuration.
    estimate_status : str or None
        Why there is no estimate (no configuration, or the configuration refused).
    runs : int
        The runs seen: 1, and one more each time a folder source is read in another folder
        than before (a rerun, ``--force`` over a finished folder, the run after a failed
        one), which clears the model and reads every source again: the state is that of
        the newest run only.
    revision : int
        Changes whenever what a snapshot shows may have (a file read, skipped or skipped
        for another reason, another folder followed, a new run): a page redraws on it.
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
        self._identity: dict[Path, tuple[Path, int, int]] = {}
        if not extent > 0:
            msg_0 = f"extent={extent / mm!r} mm must be > 0 mm"
            raise MonitorError(msg_0)
        if not 4 <= bins <= 1000:
            msg_0 = f"bins={bins!r} must be in [4, 1000]"
            raise MonitorError(msg_0)
        if rf_frequency is not None and not rf_frequency > 0:
            msg_0 = f"rf_frequency={rf_frequency / MHz!r} MHz must be > 0 MHz"
            raise MonitorError(msg_0)
        self._given_frequency = rf_frequency
        self._extent, self._bins = extent, bins
        self._clock = clock
        self._start = clock()
        self.runs = 1
        self.revision = 0
        self._clear()

    def _clear(self) -> None:
        """Forget every file read: the state of a model that has read nothing."""
        self.rf_frequency = self._given_frequency
        self.species_order: dict[str, list[str]] = {}
        self.hitmap = hitmap_histogram(self._extent, self._bins)
        self.phases: dict[tuple[str, str], SpeciesPhases] = {}
        self.flags = bh.Histogram(bh.axis.Integer(0, _FLAG_BITS), storage=bh.storage.Int64())
        self.hits = 0
        self.hit_span = 0.0
        self._spanned_hits = 0
        self._spanned_flags = np.zeros(_FLAG_BITS, dtype=np.int64)
        self.read: list[Path] = []
        self.skipped: dict[Path, str] = {}
        self.config: RunConfig | None = None
        self.estimate: dict[str, dict[str, Any]] = {}
        self.estimate_status: str | None = "no positions file read yet"
        self._rows: dict[tuple[str, str], list[FloatArray]] = {}
        self._config_problem: str | None = None
        self._done: set[tuple[Path, str]] = set()
        self._bad: dict[tuple[Path, str], tuple[tuple[int, int] | None, Path]] = {}
        self._arrivals: list[tuple[float, int]] = []

    @staticmethod
    def folder_of(source: Path) -> Path | None:
        """The folder to read for the folder source ``source`` now: the newest temporary
        folder of a run writing it (:func:`run_temporaries`) if ``source`` does not exist or
        changed last before it (a run with ``--force`` over a finished ``source``: the run
        being written now), else ``source`` if it exists, else None.

        A live temporary older than ``source`` is not followed: a run that finished into
        ``source`` after it started, or one whose process id a process of this host took
        again after it was killed.
        """
        temporaries = run_temporaries(source)
        try:
            changed = source.stat().st_mtime_ns if source.is_dir() else None
        except OSError:  # removed since
            changed = None
        if temporaries:
            try:
                newer = changed is None or temporaries[0].stat().st_mtime_ns > changed
            except OSError:  # renamed or removed since the listing
                newer = False
            if newer:
                return temporaries[0]
        return source if changed is not None else None

    def _new_run(self, source: Path, folder: Path) -> bool:
        """Whether ``folder``, read for ``source``, is another run than the folder read
        last: another device or inode (a rename keeps them), or another temporary (a
        removed one's inode may be given again)."""
        try:
            status = folder.stat()
        except OSError:  # renamed or removed since it was found
            return False
        identity = (folder, status.st_dev, status.st_ino)
        last = self._identity.get(source)
        self._identity[source] = identity
        if last is None:
            return False
        if last[1:] != identity[1:]:
            return True
        return source not in (last[0], folder) and last[0] != folder

    def _pending(self) -> list[tuple[tuple[Path, str], Path]]:
        """``(key, path)`` of the run files not read yet, in name order; the key is the
        source folder (a named file's own folder) and the file name. A new run of a folder
        source (:meth:`_new_run`) clears the model first."""
        found: dict[tuple[Path, str], Path] = {}
        for source in self.sources:
            if source not in self.following:
                found.setdefault((source.parent, source.name), source)
                continue
            folder = self.folder_of(source)
            if folder != self.following[source]:
                self.following[source] = folder
                self.revision += 1
            if folder is None:
                continue
            if self._new_run(source, folder):
                _log.info("%s: a new run, in %s; cleared, every source read again", source, folder)
                self._clear()
                self.runs += 1
                self.revision += 1
                return self._pending()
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
        is left for the next call. A file refused by the monitor (``skipped``) is warned
        about once and left until it changes; the other files are read. The estimate is
        computed again if positions files were read.

        Returns
        -------
        list of pathlib.Path
            The files read by this call.
        """
        new = []
        skipped = dict(self.skipped)
        for key, path in self._pending():
            signature = _signature(path)
            if key in self._bad and self._bad[key][0] == signature:
                continue
            try:
                self._read(path)
            except DataFileError:
                continue
            except MonitorError as problem:
                if key in self._bad:  # listed once, where it was last looked at
                    self.skipped.pop(self._bad[key][1], None)
                else:
                    _log.warning("skipped: %s", problem)
                self._bad[key] = (signature, path)
                self.skipped[path] = str(problem)
                continue
            if key in self._bad:
                self.skipped.pop(self._bad.pop(key)[1], None)
            self._done.add(key)
            self.read.append(path)
            new.append(path)
        if any(_kind(path) == "positions" for path in new):
            self._update_estimate()
        if new or self.skipped != skipped:
            self.revision += 1
        return new

    def _read(self, path: Path) -> None:
        """Read one run file, all checked before any of it is added."""
        kind = _kind(path)
        with open_input(path) as file:
            columns = read_table(file, kind)
            text = file.attrs.get("config_json") if kind == "positions" else None
        _columns(path, kind, columns)
        if kind == "positions":
            self._add_positions(path, columns, _config_json(path, text))
        else:
            self._add_hits(columns)

    def _add_positions(
        self, path: Path, columns: dict[str, Any], config: dict[str, Any] | None
    ) -> None:
        valid = columns["valid"].astype(bool)
        self.hitmap.fill(columns["x"][valid], columns["y"][valid])
        key = _tag(path, "positions")
        phase = np.asarray(columns["phase"][valid], dtype=np.float64)
        self.phases.setdefault(key, SpeciesPhases()).fill(phase)
        self._rows.setdefault(key, []).append(phase)
        if config is None:
            return
        frequency = _section(config, "setup").get("rf_frequency_MHz")
        if self.rf_frequency is None and isinstance(frequency, int | float) and frequency > 0:
            self.rf_frequency = float(frequency) * MHz
        for stage in _STAGES:
            names = _section(config, stage).get("species")
            if isinstance(names, list) and names and stage not in self.species_order:
                self.species_order[stage] = [_species_tag(stage, str(name)) for name in names]
        if self.config is None:
            try:
                self.config = from_dict(config)
            except ConfigError as error:
                self._config_problem = f"the configuration of {path.name}: {error}"

    def _update_estimate(self) -> None:
        """``estimate`` from every valid phase read, per species of ``config``."""
        if self.config is None:
            problem = self._config_problem or "no run configuration (config_json) read"
            self.estimate_status = f"no estimate: {problem}"
            return
        phases: dict[str, dict[str, FloatArray]] = {}
        for stage in _STAGES:
            for name in self.config.stage(stage).species:
                rows = self._rows.get((stage, _species_tag(stage, name)))
                if rows:
                    phases.setdefault(stage, {})[name] = np.concatenate(rows)
        try:
            self.estimate = current_estimates(self.config, phases)
        except RfpmtError as error:  # a solver's refusal beyond the cycle scan's
            self.estimate, self.estimate_status = {}, f"no estimate: {error}"
        else:
            self.estimate_status = None

    def _add_hits(self, columns: dict[str, Any]) -> None:
        flags = np.asarray(columns["flags"], dtype=np.uint32)
        counts = np.array(
            [np.count_nonzero(flags & np.uint32(1 << bit)) for bit in range(_FLAG_BITS)]
        )
        self.flags.view()[:] += counts
        self.hits += int(flags.size)
        times = columns["time"]
        span = float(np.max(times) - np.min(times)) * ns if times.size else 0.0
        if span > 0:  # a file of one hit (or of one instant) has no time span for a rate
            self.hit_span += span
            self._spanned_hits += int(flags.size)
            self._spanned_flags += counts
        self._arrivals.append((self._clock() - self._start, int(flags.size)))

    def delta_t(self) -> dict[str, dict[str, float]]:
        """Time difference modulo one RF period of every species to its stage's first, from
        the circular mean phases.

        The stage's first species (the reference) is the first of the run configuration's
        order (``config_json`` of the positions files, then the others in name order) that
        has a mean phase (two valid rows or more); if none has, the first in that order.

        Returns
        -------
        dict
            ``"<stage>/<species>-<reference>"`` -> ``{"value": ps, "error": ps}`` (time in
            ps, the unit of the estimate's time differences; NaN while a species has too few
            rows or the RF frequency is unknown).
        """
        result = {}
        stages = sorted({stage for stage, _ in self.phases})
        period = 1.0 / self.rf_frequency if self.rf_frequency else math.nan
        for stage in stages:
            seen = sorted(species for st, species in self.phases if st == stage)
            order = self.species_order.get(stage, [])
            names = [name for name in order if name in seen]
            names += [name for name in seen if name not in names]
            means = {name: self.phases[(stage, name)].mean() for name in names}
            reference = next((n for n in names if not math.isnan(means[n][0])), names[0])
            ref_mean, ref_error = means[reference]
            for name in names:
                if name == reference:
                    continue
                mean, error = means[name]
                turns = (mean - ref_mean + 0.5) % 1.0 - 0.5
                result[f"{stage}/{name}-{reference}"] = {
                    "value": turns * period / ps,
                    "error": math.hypot(error, ref_error) * period / ps,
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
            ``delta_t_ps`` (:meth:`delta_t`), ``estimate`` and ``estimate_status`` (the
            attributes), ``hits``, ``flags`` (per flag name the flagged hits),
            ``hit_rate_per_s`` (hits per second of run time: the hits of the hit files with
            a span of ``time``, over the sum of those spans; a file of one hit has none and
            counts in ``hits`` only), ``flag_rates_per_s`` (per flag name, the same for the
            flagged hits), ``arrivals`` (wall-clock s since start, hits of the file),
            ``rf_frequency_MHz``, ``following`` (per folder source, the folder read, or
            None while waiting: the attribute ``following`` as text) and ``skipped`` (file
            name -> why it is skipped).
        """
        edges = self.hitmap.axes[0].edges
        flag_counts = self.flags.values()
        flags = {name: int(flag_counts[bit.bit_length() - 1]) for name, bit in FLAG_NAMES.items()}
        spanned = {
            name: int(self._spanned_flags[bit.bit_length() - 1]) for name, bit in FLAG_NAMES.items()
        }
        span = self.hit_span / s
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
            "delta_t_ps": self.delta_t(),
            "estimate": self.estimate,
            "estimate_status": self.estimate_status,
            "hits": self.hits,
            "flags": flags,
            "hit_rate_per_s": self._spanned_hits / span if span > 0 else 0.0,
            "flag_rates_per_s": {
                name: count / span if span > 0 else 0.0 for name, count in spanned.items()
            },
            "arrivals": self._arrivals,
            "rf_frequency_MHz": self.rf_frequency / MHz if self.rf_frequency else None,
            "following": {
                str(source): None if folder is None else str(folder)
                for source, folder in self.following.items()
            },
            "skipped": {path.name: reason for path, reason in self.skipped.items()},
        }

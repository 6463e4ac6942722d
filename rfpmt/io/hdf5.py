"""HDF5 files of the toolkit: LH5-style tables, units, provenance and atomic writes.

Layout (see ``DESIGN.md``)
--------------------------
The LH5 layout exactly as legend-pydataobj writes it, so that ``lgdo.lh5.read`` reads every
table the toolkit writes. A *table* is an HDF5 group with ``datatype = "table{a,b,...}"`` (the
names sorted, as lgdo writes them) whose columns are datasets of equal length along axis 0 with
attributes ``units`` (a hepunits-style symbol such as ``"ns"`` or ``"mm"``; none on
dimensionless columns) and ``datatype``:
``"array<1>{real}"`` for 1-D numbers, ``{bool}`` for bools and ``{string}`` for strings (UTF-8
bytes), ``"array_of_equalsized_arrays<1,1>{real}"`` for 2-D ones such as waveform samples,
``"array<3>{real}"`` for 3-D ones; a
column may itself be a table (``table{dt,t0,values}``: the ``waveform`` table of LH5 raw files;
the fields of a structured array). The group holding tables
(the root) lists them in its ``datatype``, ``struct{...}``. The root of every file carries
provenance attributes (:func:`provenance`). Numbers in files are in the units their ``units``
attribute names; values stored are plain numbers in those units.

Writers go through :func:`atomic_output` (or :func:`create_output`, which also opens the HDF5
file): the file is written under a temporary name in the target folder and renamed over the
target only when complete, so an interrupted run (an exception, Ctrl-C, SIGTERM) leaves no
partial file; a temporary that a killed run left is found by :func:`temporaries_of`. A failed
write (disk full) ends in a :class:`WriteError` and leaves nothing. :func:`check_output` refuses
an output that is one of the inputs, or that exists unless it may be replaced.

Signals: the command line notes a signal that asks it to stop with :func:`note_signal` (one
store for the process); from then on no output is committed. While HDF5 calls an output file
(:func:`inside_output_write`), the signal's exception is not raised into HDF5 but at the next
:func:`check_written`.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import glob
import hashlib
import io
import json
import logging
import math
import os
import platform
import shutil
import tempfile
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from types import FrameType
from typing import Any

import h5py
import numpy as np
import numpy.typing as npt

import rfpmt
from rfpmt.core.errors import DataFileError, RfpmtError
from rfpmt.core.typing import PathLike
from rfpmt.core.validation import OutputExistsError

__all__ = [
    "CHUNK_BYTES",
    "COMPRESSIONS",
    "CONFIG_UNITS",
    "TableAppender",
    "WriteError",
    "atomic_folder",
    "atomic_output",
    "check_output",
    "check_written",
    "config_hash",
    "create_output",
    "create_table",
    "inside_output_write",
    "live_temporaries_of",
    "note_signal",
    "open_input",
    "provenance",
    "raise_if_signalled",
    "read_table",
    "rows_per_chunk",
    "table_length",
    "table_units",
    "temporaries_of",
    "write_provenance",
]

log = logging.getLogger(__name__)


def config_hash(config: Mapping[str, Any] | None) -> str:
    """SHA-256 (hex, first 16 characters) of a configuration's canonical JSON form.

    Examples
    --------
    >>> config_hash({"b": 1, "a": 2}) == config_hash({"a": 2, "b": 1})
    True
    >>> len(config_hash(None))
    16
    """
    text = json.dumps(config or {}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


CONFIG_UNITS = (
    "hepunits: numbers without a unit in their key or string are in mm, ns, MeV and e+ "
    "(frequency 1/ns = GHz, voltage MeV/e+ = MV, charge e+, current e+/ns)"
)
"""The unit system of the numbers of a configuration as stored (``config_units``)."""


def provenance(config: Mapping[str, Any] | None = None, seed: int | None = None) -> dict[str, Any]:
    """Provenance attributes recorded at the root of every file the toolkit writes.

    Parameters
    ----------
    config : mapping, optional
        The configuration that produced the data; stored as JSON and hashed.
    seed : int, optional
        The random seed of a simulation (``-1`` is stored when there is none).

    Returns
    -------
    dict
        ``rfpmt_version``, ``config_hash``, ``config_json``, ``config_units`` (the units of
        the bare numbers of ``config_json``: :data:`CONFIG_UNITS`), ``created_utc``,
        ``seed``, ``python_version``, ``numpy_version``, ``h5py_version``.
    """
    return {
        "rfpmt_version": rfpmt.__version__,
        "config_hash": config_hash(config),
        "config_json": json.dumps(config or {}, sort_keys=True, default=str),
        "config_units": CONFIG_UNITS,
        "created_utc": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "seed": -1 if seed is None else int(seed),
        "python_version": platform.python_version(),
        "numpy_version": np.__version__,
        "h5py_version": h5py.__version__,
    }


_TEMPORARY_SUFFIX = ".part"
"""Temporaries are ``.<output name>.<pid>.<random>.part`` beside the output."""


class WriteError(RfpmtError, OSError):
    """An output could not be written (disk full, a file-size limit, no permission)."""


def temporaries_of(path: PathLike) -> list[Path]:
    """Temporary files of ``path`` left by processes that no longer run (stale ones).

    A temporary whose process still runs (another run writing the same output) is not stale.
    """
    target = Path(path)
    if not target.parent.is_dir():
        return []
    stale = []
    for candidate in sorted(
        target.parent.glob(f".{glob.escape(target.name)}.*{_TEMPORARY_SUFFIX}")
    ):
        pid = candidate.name[len(target.name) + 2 :].split(".", 1)[0]
        if not (pid.isdigit() and _running(int(pid))):
            stale.append(candidate)
    return stale


def live_temporaries_of(path: PathLike) -> list[Path]:
    """The temporary folders of :func:`atomic_folder` for ``path`` whose process still runs.

    They are the ``.<name>.<pid>.part`` beside ``path``: what a run writing ``path`` has
    written so far. Not among them: the ``.<name>.<pid>.old.part`` of a finished folder
    moved aside, the ``.<name>.<pid>.<random>.part`` of :func:`atomic_output`, and the
    temporaries of processes that no longer run (:func:`temporaries_of`).

    Parameters
    ----------
    path : path-like
        The folder being written.

    Returns
    -------
    list of pathlib.Path
        In name order; none if the parent folder does not exist. They may be gone by the
        time the caller looks (renamed to ``path`` at the end of the run).
    """
    target = Path(path)
    if not target.parent.is_dir():
        return []
    prefix = f".{target.name}."
    live = []
    for candidate in sorted(target.parent.glob(f"{glob.escape(prefix)}*{_TEMPORARY_SUFFIX}")):
        pid = candidate.name[len(prefix) : -len(_TEMPORARY_SUFFIX)]
        if pid.isdigit() and _running(int(pid)):
            live.append(candidate)
    return live


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _same_path(a: PathLike, b: PathLike) -> bool:
    """Whether two paths name the same file (after links), whether or not they exist."""
    first, second = Path(a), Path(b)
    try:
        if first.exists() and second.exists():
            return os.path.samefile(first, second)
    except OSError:
        pass
    return first.resolve() == second.resolve()


def check_output(
    path: PathLike,
    *,
    inputs: Sequence[PathLike] = (),
    force: bool = False,
    folder: bool = False,
    option: str = "-o",
) -> None:
    """Refuse an output that would destroy something; report (or remove) its stale temporaries.

    Parameters
    ----------
    path : path-like
        The output file (or folder, with ``folder=True``).
    inputs : sequence of path-like
        Inputs of the run: an output that is one of them, or (a folder) holds one, is refused
        even with ``force``.
    force : bool
        Replace an existing output and remove stale temporaries.
    folder : bool
        The output is a folder.
    option : str
        Name of the option, for messages.

    Raises
    ------
    OutputExistsError
        If the output is an input, exists (without ``force``), or is a folder where a file is
        expected (or the other way round).
    """
    target = Path(path)
    _refuse(target, inputs, force=force, folder=folder, option=option)
    stale = temporaries_of(target)
    if stale and force:
        for temporary in stale:
            if temporary.is_dir():
                shutil.rmtree(temporary, ignore_errors=True)
            else:
                temporary.unlink(missing_ok=True)
        log.warning("removed %d stale temporary file(s) of %s: %s", len(stale), target, stale[0])
    elif stale:
        log.warning(
            "%d stale temporary file(s) of an interrupted run beside %s (%s); --force removes them",
            len(stale),
            target,
            stale[0].name,
        )


def _refuse(
    target: Path, inputs: Sequence[PathLike], *, force: bool, folder: bool, option: str
) -> None:
    """The refusals of :func:`check_output` (see there)."""
    for source in inputs:
        inside = folder and Path(source).resolve().is_relative_to(target.resolve())
        if _same_path(target, source) or inside:
            msg = (
                f"{option} {str(target)!r} would overwrite the input {str(source)!r}: "
                "refused (even with --force); choose another output"
            )
            raise OutputExistsError(msg)
    if target.is_dir() and not folder:
        msg = f"{option} {str(target)!r} is a folder; give the name of a file to write"
        raise OutputExistsError(msg)
    if target.exists() and folder and not target.is_dir():
        msg = f"{option} {str(target)!r} is a file; give the name of a folder to write into"
        raise OutputExistsError(msg)
    for parent in target.parents:
        if parent.exists():
            if not parent.is_dir():
                msg = f"{option} {str(target)!r}: {str(parent)!r} is a file, not a folder"
                raise OutputExistsError(msg)
            break
    if target.exists() and not force:
        msg = f"{option} {str(target)!r} exists; give --force to replace it"
        raise OutputExistsError(msg)


_SIGNALLED: list[BaseException] = []
"""The exception of a signal that asked the command to stop (set by the command line)."""


def note_signal(interrupt: BaseException | None) -> None:
    """Remember (or, with None, forget) that a signal asked the command to stop.

    Once noted, :func:`atomic_output` and :func:`atomic_folder` commit nothing and raise
    ``interrupt`` instead, even where the signal's own exception was lost (a handler that ran
    inside a destructor, whose exceptions Python only prints).
    """
    _SIGNALLED[:] = [] if interrupt is None else [interrupt]


def raise_if_signalled() -> None:
    """Raise the exception of a signal noted by :func:`note_signal`, if any."""
    if _SIGNALLED:
        raise _SIGNALLED[0].with_traceback(None)


@contextlib.contextmanager
def atomic_output(
    path: PathLike, *, inputs: Sequence[PathLike] = (), overwrite: bool = True
) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it to ``path`` only on success.

    On any exception (and on a signal turned into one) the temporary file is removed and
    ``path`` is left untouched. The temporary is named ``.<name>.<pid>.<random>.part`` so that
    :func:`temporaries_of` finds one that a killed run left.

    Parameters
    ----------
    path : path-like
        The output file.
    inputs : sequence of path-like
        Files the output must not replace, whatever ``overwrite`` says.
    overwrite : bool
        Replace an existing ``path`` (the default of the library); the command line refuses
        one before any work unless ``--force`` is given (:func:`check_output`).

    Raises
    ------
    OutputExistsError
        If ``path`` is one of ``inputs``, a folder, or exists and ``overwrite`` is false.
    """
    target = Path(path)
    _refuse(target, inputs, force=overwrite, folder=False, option="output")
    target.parent.mkdir(parents=True, exist_ok=True)
    handle, name = tempfile.mkstemp(
        prefix=f".{target.name}.{os.getpid()}.", suffix=_TEMPORARY_SUFFIX, dir=target.parent
    )
    temporary = Path(name)
    try:
        os.close(handle)
        umask = os.umask(0)
        os.umask(umask)
        temporary.chmod(0o666 & ~umask)  # mkstemp creates 0600; give the file the usual mode
        yield temporary
        raise_if_signalled()
        temporary.replace(target)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def atomic_folder(path: PathLike) -> Iterator[Path]:
    """Yield a new temporary folder beside ``path`` that becomes ``path`` only on success.

    A run that fails half-way leaves no folder that looks finished: on any exception the
    temporary folder (``.<name>.<pid>.part``) is removed. An existing ``path`` is replaced
    on success (the caller decides whether it may be, e.g. with :func:`check_output`): it is
    moved aside (``.<name>.<pid>.old.part``), and moved back if the new folder cannot take
    its place; a process killed while it removes the old folder leaves a temporary that
    :func:`temporaries_of` finds.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    temporary = target.parent / f".{target.name}.{os.getpid()}{_TEMPORARY_SUFFIX}"
    old = target.parent / f".{target.name}.{os.getpid()}.old{_TEMPORARY_SUFFIX}"
    temporary.mkdir()
    replaced = False
    try:
        yield temporary
        raise_if_signalled()
        if target.exists():
            target.rename(old)
            replaced = True
        temporary.rename(target)
    except BaseException:
        shutil.rmtree(temporary, ignore_errors=True)
        if replaced and not target.exists():
            old.rename(target)
        raise
    if replaced:
        shutil.rmtree(old)


class _GuardedFile(io.FileIO):
    """A file for h5py's ``fileobj`` driver that keeps the first failure of a write instead of
    passing it to HDF5.

    HDF5 2.0 crashes (SIGSEGV) when it closes a file after a failed write (disk full, a
    file-size limit): this file accepts and drops every write after the first failure (an
    ``OSError``, or any other exception raised while HDF5 called it), so that HDF5 closes
    cleanly, and :func:`check_written` (or :func:`create_output` at its end) raises it: a
    :class:`WriteError` for an ``OSError``, the exception itself otherwise.
    """

    failure: BaseException | None = None
    target: Path | None = None
    """The output that the temporary becomes, for messages."""

    def __repr__(self) -> str:  # h5py names the file by it (``File.filename``)
        return str(self.name)

    def _guarded(self, call: Any, *args: Any) -> Any:
        """``call(*args)`` unless a write failed; True if it was not made or it failed."""
        if self.failure is None:
            try:
                return call(*args)
            except BaseException as failure:  # noqa: BLE001 - HDF5 must not see it; re-raised
                self.failure = failure
        return True

    def write(self, data: Any) -> int:
        written = self._guarded(super().write, data)
        return memoryview(data).nbytes if written is True else int(written)

    def truncate(self, size: int | None = None) -> int:
        done = self._guarded(super().truncate, size)
        return (0 if size is None else size) if done is True else int(done)

    def flush(self) -> None:
        self._guarded(super().flush)


_OPEN_OUTPUTS: dict[str, _GuardedFile] = {}

_GUARDED_CODE = frozenset(
    method.__code__
    for method in (
        _GuardedFile._guarded,
        _GuardedFile.write,
        _GuardedFile.truncate,
        _GuardedFile.flush,
    )
)


def inside_output_write(frame: FrameType | None) -> bool:
    """Whether ``frame`` (or a caller of it) is a method of an output file that HDF5 calls.

    A signal handler that raises (Ctrl-C, SIGTERM) runs at the next Python instruction, which
    may be the first one of a method of an output file of :func:`create_output`: raised
    there, the exception would reach HDF5 as a failed write. The handler notes the signal
    (:func:`note_signal`) and raises only if this returns False; the writer then stops at its
    next :func:`check_written` (or when the output closes).

    Parameters
    ----------
    frame : types.FrameType or None
        The frame in which the handler runs (its second argument).
    """
    while frame is not None:
        if frame.f_code in _GUARDED_CODE and isinstance(frame.f_locals.get("self"), _GuardedFile):
            return True
        frame = frame.f_back
    return False


def check_written(file: h5py.File | h5py.Group) -> None:
    """Raise the exception of a signal noted by :func:`note_signal`, or a :class:`WriteError`
    (or other exception) of a failed write to an output of :func:`create_output`.

    A writer calls it between blocks (:class:`TableAppender` does): a signal whose own
    exception was lost stops the writer at its next block.
    """
    raise_if_signalled()
    guard = _OPEN_OUTPUTS.get(file.file.filename)
    if guard is not None:
        _raise_failure(guard)


def _raise_failure(guard: _GuardedFile) -> None:
    """Raise the failure that ``guard`` kept, if any (an ``OSError`` as a WriteError)."""
    failure = guard.failure
    if failure is None:
        return
    if not isinstance(failure, OSError):
        raise failure
    reason = os.strerror(failure.errno) if failure.errno else str(failure)
    msg = (
        f"cannot write {guard.target or guard.name}: {reason} (is the disk full?); nothing was left"
    )
    raise WriteError(msg)


@contextlib.contextmanager
def create_output(
    path: PathLike, *, inputs: Sequence[PathLike] = (), overwrite: bool = True
) -> Iterator[h5py.File]:
    """Create an HDF5 file through :func:`atomic_output` and yield it open for writing.

    A write that fails (disk full, a file-size limit) stops the writer at its next
    :func:`check_written` (every :class:`TableAppender` block) and ends in one
    :class:`WriteError`; the temporary is removed and ``path`` is untouched.

    Raises
    ------
    WriteError
        If any write failed.
    OutputExistsError
        As :func:`atomic_output`.
    """
    with atomic_output(path, inputs=inputs, overwrite=overwrite) as temporary:
        guard = _GuardedFile(temporary, "w+")
        guard.target = Path(path)
        _OPEN_OUTPUTS[str(temporary)] = guard
        try:
            with guard, h5py.File(guard, "w") as file:
                yield file
                check_written(file)
            _raise_failure(guard)
        finally:
            del _OPEN_OUTPUTS[str(temporary)]


CHUNK_BYTES = 1 << 18
"""Target bytes of one HDF5 chunk (256 KiB) where the caller gives no rows per chunk: well
inside HDF5's 1 MiB chunk cache (reading 32000 records of 1024 int16 samples in parts of 16384
records: 2.2 GB/s with chunks of 128 records, 0.6 GB/s with chunks of 1024 records, 2 MiB)."""

_MIN_CHUNK_ROWS = 1024
"""Fewest rows per chunk of a resizable table of default chunks (see :func:`create_table`)."""

COMPRESSIONS = (None, "lzf", "gzip")
"""Compression filters of :func:`create_table` (``None``: off, the default)."""


def rows_per_chunk(row_bytes: int) -> int:
    """Rows per chunk of a column whose rows have ``row_bytes`` bytes: :data:`CHUNK_BYTES`
    worth, at least 1."""
    return max(1, CHUNK_BYTES // max(int(row_bytes), 1))


def _datatype(obj: h5py.HLObject) -> str:
    value = obj.attrs.get("datatype", "")
    return value.decode() if isinstance(value, bytes) else str(value)


def _element_kind(dtype: np.dtype[Any]) -> str:
    """The LH5 element type of a dtype: ``bool``, ``string`` or ``real``."""
    if dtype == np.bool_:
        return "bool"
    if dtype.kind in "SUO":
        return "string"
    if dtype.kind in "biuf":
        return "real"
    if dtype.kind == "c":
        return "complex"
    msg = f"dtype {dtype} cannot be a table column (numbers, bools and strings can)"
    raise ValueError(msg)


def _column_datatype(array: npt.NDArray[Any]) -> str:
    """The ``datatype`` attribute legend-pydataobj gives a column of this shape and dtype."""
    kind = _element_kind(array.dtype)
    if array.ndim == 2:
        return f"array_of_equalsized_arrays<1,1>{{{kind}}}"
    return f"array<{array.ndim}>{{{kind}}}"  # lgdo reads no other array_of_equalsized_arrays


def _storable(array: npt.NDArray[Any]) -> npt.NDArray[Any]:
    """The array as HDF5 stores it: unicode strings as UTF-8 bytes (``string`` columns)."""
    if array.dtype.kind == "U":
        return np.char.encode(array, "utf-8")
    return array


def _flatten(
    columns: Mapping[str, Any], prefix: str = ""
) -> tuple[dict[str, npt.NDArray[Any]], dict[str, tuple[str, list[str]]]]:
    """Columns by path (``waveform/t0``) and the sub-tables by path: (kind, names in order).

    A mapping, and a structured array, is a nested table (``table{...}``: lgdo reads a
    ``struct{...}`` column as one row).
    """
    flat: dict[str, npt.NDArray[Any]] = {}
    groups: dict[str, tuple[str, list[str]]] = {}
    for key, value in columns.items():
        path = prefix + key
        if isinstance(value, Mapping):
            inner, sub = _flatten(value, path + "/")
            groups[path] = ("table", list(value))
        else:
            array = np.asarray(value)
            if array.dtype.names is None:
                flat[path] = _storable(array)
                continue
            fields = {name: array[name] for name in array.dtype.names}
            inner, sub = _flatten(fields, path + "/")
            groups[path] = ("table", list(fields))
        flat.update(inner)
        groups.update(sub)
    return flat, groups


def _register(parent: h5py.Group, name: str) -> None:
    """Add ``name`` to the ``struct{...}`` (or ``table{...}``) datatype of ``parent`` (a
    group without a datatype, the file's root for one, becomes a struct), as lgdo does."""
    current = _datatype(parent)
    if not current:
        parent.attrs["datatype"] = f"struct{{{name}}}"
        return
    for kind in ("struct", "table"):
        if current.startswith(kind + "{") and current.endswith("}"):
            inner = current[len(kind) + 1 : -1]
            names = inner.split(",") if inner else []
            if name not in names:
                parent.attrs["datatype"] = f"{kind}{{{','.join(sorted([*names, name]))}}}"
            return


def create_table(
    parent: h5py.Group,
    name: str,
    columns: Mapping[str, Any],
    units: Mapping[str, str],
    *,
    resizable: bool = False,
    chunk_rows: int | None = None,
    compression: str | None = None,
) -> h5py.Group:
    """Write a table group of equal-length columns in the LH5 layout of legend-pydataobj.

    Parameters
    ----------
    parent : h5py.Group
        Group (or open file) to create the table in; its ``datatype`` (``struct{...}``)
        names the table.
    name : str
        Name of the table group.
    columns : mapping of str to array_like or mapping
        Column name -> data, all of the same length along axis 0: numbers (``real``), bools
        (``bool``), strings (``string``: bytes, or unicode stored as UTF-8), 2-D and higher
        (``array_of_equalsized_arrays``, ``array<3>``); a mapping is a nested table (the
        ``waveform`` table of ``t0``, ``dt``, ``values``), and so is a structured array (a
        table of its fields).
    units : mapping of str to str
        Column path (``"time"``, ``"waveform/t0"``, ``"pulse/charge"``) -> unit symbol
        (``""`` for dimensionless); every column needs one. A dimensionless column gets no
        ``units`` attribute, as legend-pydataobj writes it (dspeed copies the unit of the
        samples to its buffer of the waveform table and then refuses the next chunk of a
        table without one).
    resizable : bool
        Make the columns extendable along axis 0 (for :class:`TableAppender`).
    chunk_rows : int, optional
        Rows per chunk of every column (default :func:`rows_per_chunk` of each column's row
        size, when resizable or compressed, else contiguous; a resizable column's chunks no
        longer than its first block rounded up to a power of two, at least 1024 rows, so that
        a short run stores little more than its rows).
    compression : {None, "lzf", "gzip"}
        Filter of every column (with the byte shuffle for multi-byte types); ``None``
        (default) is fastest to read.

    Returns
    -------
    h5py.Group
        The table group.

    Raises
    ------
    ValueError
        If the columns differ in length, a unit is missing, a dtype cannot be stored or
        ``compression`` is unknown.
    """
    if compression not in COMPRESSIONS:
        msg = f"compression={compression!r} is not known; use one of {COMPRESSIONS}"
        raise ValueError(msg)
    arrays, groups = _flatten(columns)
    lengths = {key: array.shape[0] if array.ndim else -1 for key, array in arrays.items()}
    if len(set(lengths.values())) > 1 or -1 in lengths.values():
        msg = f"columns of table {name!r} must be arrays of equal length; got lengths {lengths}"
        raise ValueError(msg)
    missing = set(arrays) - set(units)
    if missing:
        msg = f"units missing for columns {sorted(missing)} of table {name!r}"
        raise ValueError(msg)
    datatypes = {key: _column_datatype(array) for key, array in arrays.items()}
    group = parent.create_group(name)
    _register(parent, name)
    group.attrs["datatype"] = "table{" + ",".join(sorted(columns)) + "}"
    for path, (kind, names) in groups.items():
        group.create_group(path).attrs["datatype"] = f"{kind}{{{','.join(sorted(names))}}}"
    for key, array in arrays.items():
        options: dict[str, Any] = {}
        row_bytes = array.dtype.itemsize * math.prod(array.shape[1:])
        rows = chunk_rows or rows_per_chunk(row_bytes)
        if resizable and chunk_rows is None:  # a short run fills few of its chunks' rows
            rows = min(rows, max(_MIN_CHUNK_ROWS, 1 << max(array.shape[0] - 1, 0).bit_length()))
        if resizable:
            options["maxshape"] = (None, *array.shape[1:])
            options["chunks"] = (rows, *array.shape[1:])
        elif (chunk_rows is not None or compression is not None) and array.shape[0] > 0:
            options["chunks"] = (min(rows, array.shape[0]), *array.shape[1:])
        if compression is not None:
            options["compression"] = compression
            options["shuffle"] = array.dtype.itemsize > 1
        dataset = group.create_dataset(key, data=array, **options)
        dataset.attrs["datatype"] = datatypes[key]
        if units[key]:
            dataset.attrs["units"] = units[key]
    return group


def _column_paths(group: h5py.Group, prefix: str = "") -> list[str]:
    """Paths of the columns of a table (sub-tables and structs walked), in datatype order."""
    datatype = _datatype(group)
    kind = datatype.split("{", 1)[0]
    if kind not in ("table", "struct") or not datatype.endswith("}"):
        msg = f"{group.file.filename}: {group.name!r} is not a table (datatype={datatype!r})"
        raise DataFileError(msg)
    inner = datatype[len(kind) + 1 : -1]
    paths = []
    for key in inner.split(",") if inner else []:
        obj = group.get(key)
        if obj is None:
            msg = f"{group.file.filename}: table {group.name!r} lacks its column {key!r}"
            raise DataFileError(msg)
        if isinstance(obj, h5py.Group):
            paths += _column_paths(obj, f"{prefix}{key}/")
        else:
            paths.append(prefix + key)
    return paths


def _table(parent: h5py.Group, name: str) -> h5py.Group:
    if name not in parent or not isinstance(parent[name], h5py.Group):
        msg = f"{parent.file.filename}: no table {name!r} under {parent.name!r}"
        raise DataFileError(msg)
    group = parent[name]
    if not _datatype(group).startswith("table{"):
        msg = (
            f"{parent.file.filename}: {group.name!r} is not a table (datatype={_datatype(group)!r})"
        )
        raise DataFileError(msg)
    return group


def read_table(
    parent: h5py.Group, name: str, *, start: int = 0, stop: int | None = None
) -> dict[str, npt.NDArray[Any]]:
    """Read rows ``start:stop`` of every column of a table into a dict of arrays.

    Columns of sub-tables are named by their path (``"waveform/values"``); ``bool`` columns
    come back as bool (legend-pydataobj stores them as uint8).

    Raises
    ------
    DataFileError
        If ``name`` is not a table group of equal-length columns.
    """
    group = _table(parent, name)
    paths = _column_paths(group)
    try:
        columns = {key: group[key][start:stop] for key in paths}
    except (KeyError, OSError) as error:
        msg = f"{parent.file.filename}: table {group.name!r} is damaged: {error}"
        raise DataFileError(msg) from error
    for key in paths:
        if _datatype(group[key]).endswith("{bool}") and columns[key].dtype != np.bool_:
            columns[key] = columns[key].astype(np.bool_)
    return columns


def table_units(parent: h5py.Group, name: str) -> dict[str, str]:
    """Return the ``units`` attribute of every column of a table, by column path (``""``
    where a column has none)."""
    group = _table(parent, name)
    units = {}
    for key in _column_paths(group):
        unit = group[key].attrs.get("units", "")
        units[key] = unit.decode() if isinstance(unit, bytes) else str(unit)
    return units


def table_length(parent: h5py.Group, name: str) -> int:
    """Number of rows of a table (0 for a table without columns)."""
    group = _table(parent, name)
    paths = _column_paths(group)
    return int(group[paths[0]].shape[0]) if paths else 0


class TableAppender:
    """Append rows to a resizable table in blocks, so a run never sits in memory at once.

    Parameters
    ----------
    parent : h5py.Group
        Group to create the table in.
    name : str
        Table name.
    template : mapping of str to array_like or mapping
        One block of rows that fixes the columns, dtypes and trailing shapes (nested as in
        :func:`create_table`); it is written as the first block.
    units : mapping of str to str
        Unit symbol per column path.
    chunk_rows : int, optional
        Rows per HDF5 chunk (default: :func:`rows_per_chunk` of each column).
    compression : {None, "lzf", "gzip"}
        As :func:`create_table`.
    """

    def __init__(
        self,
        parent: h5py.Group,
        name: str,
        template: Mapping[str, Any],
        units: Mapping[str, str],
        *,
        chunk_rows: int | None = None,
        compression: str | None = None,
    ) -> None:
        self.group = create_table(
            parent,
            name,
            template,
            units,
            resizable=True,
            chunk_rows=chunk_rows,
            compression=compression,
        )
        self.columns = _column_paths(self.group)
        self.rows = table_length(parent, name)

    def append(self, block: Mapping[str, Any]) -> None:
        """Append a block of rows; it must have exactly the table's columns.

        Raises
        ------
        ValueError
            If the columns differ from the table's, their lengths differ, or a string is
            longer than its column holds.
        """
        arrays, _ = _flatten(block)
        if set(arrays) != set(self.columns):
            msg = f"block columns {sorted(arrays)} differ from table columns {sorted(self.columns)}"
            raise ValueError(msg)
        n = {arrays[key].shape[0] for key in self.columns}
        if len(n) != 1:
            msg = f"block columns must have equal length; got {n}"
            raise ValueError(msg)
        count = n.pop()
        for key in self.columns:
            stored = self.group[key].dtype
            if stored.kind == "S" and arrays[key].dtype.itemsize > stored.itemsize:
                msg = (
                    f"column {key!r} holds strings of {stored.itemsize} bytes; the block has "
                    f"{arrays[key].dtype.itemsize}"
                )
                raise ValueError(msg)
        check_written(self.group)
        for key in self.columns:
            dataset = self.group[key]
            dataset.resize(self.rows + count, axis=0)
            dataset[self.rows :] = arrays[key]
        self.rows += count


def write_provenance(file: h5py.File, config: Mapping[str, Any] | None, seed: int | None) -> None:
    """Write :func:`provenance` attributes to the root of an open file."""
    for key, value in provenance(config, seed).items():
        file.attrs[key] = value


def open_input(path: PathLike) -> h5py.File:
    """Open an input HDF5 file read-only, turning h5py's errors into :class:`DataFileError`."""
    try:
        return h5py.File(path, "r")
    except FileNotFoundError as error:
        msg = f"input file {os.fspath(path)!r} does not exist"
        raise DataFileError(msg) from error
    except OSError as error:
        msg = f"input file {os.fspath(path)!r} is not a readable HDF5 file: {error}"
        raise DataFileError(msg) from error

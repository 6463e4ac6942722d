"""HDF5 files of the toolkit: LH5-style tables, units, provenance and atomic writes.

Layout (see ``DESIGN.md``)
--------------------------
A *table* is an HDF5 group with ``datatype = "table{col1,col2,...}"``; each column is a dataset
of equal length along axis 0 with attributes ``units`` (a hepunits-style symbol such as
``"ns"``, ``"mm"`` or ``""``) and ``datatype`` (``"array<1>{real}"`` for 1-D columns,
``"array_of_equalsized_arrays<1,1>{real}"`` for 2-D ones such as waveform samples). The root of
every file carries provenance attributes (:func:`provenance`). Numbers in files are in the units
their ``units`` attribute names; values stored are plain numbers in those units.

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
    "note_signal",
    "open_input",
    "provenance",
    "raise_if_signalled",
    "read_table",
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
        ``rfpmt_version``, ``config_hash``, ``config_json``, ``created_utc``, ``seed``,
        ``python_version``, ``numpy_version``, ``h5py_version``.
    """
    return {
        "rfpmt_version": rfpmt.__version__,
        "config_hash": config_hash(config),
        "config_json": json.dumps(config or {}, sort_keys=True, default=str),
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


def _column_datatype(array: npt.NDArray[Any]) -> str:
    kind = "bool" if array.dtype == np.bool_ else "real"
    if array.ndim == 1:
        return f"array<1>{{{kind}}}"
    return f"array_of_equalsized_arrays<1,{array.ndim - 1}>{{{kind}}}"


def create_table(
    parent: h5py.Group,
    name: str,
    columns: Mapping[str, npt.ArrayLike],
    units: Mapping[str, str],
    *,
    resizable: bool = False,
    chunk_rows: int | None = None,
    compression: str | None = None,
) -> h5py.Group:
    """Write a table group of equal-length columns.

    Parameters
    ----------
    parent : h5py.Group
        Group (or open file) to create the table in.
    name : str
        Name of the table group.
    columns : mapping of str to array_like
        Column name -> data; all with the same length along axis 0.
    units : mapping of str to str
        Column name -> unit symbol (``""`` for dimensionless); every column needs one.
    resizable : bool
        Make the columns extendable along axis 0 (for :class:`TableAppender`).
    chunk_rows : int, optional
        Rows per chunk (default: h5py's choice, or 4096 when resizable).
    compression : str, optional
        ``None`` (default) or ``"lzf"``.

    Returns
    -------
    h5py.Group
        The table group.
    """
    arrays = {key: np.asarray(value) for key, value in columns.items()}
    lengths = {key: array.shape[0] if array.ndim else -1 for key, array in arrays.items()}
    if len(set(lengths.values())) > 1 or -1 in lengths.values():
        msg = f"columns of table {name!r} must be arrays of equal length; got lengths {lengths}"
        raise ValueError(msg)
    missing = set(arrays) - set(units)
    if missing:
        msg = f"units missing for columns {sorted(missing)} of table {name!r}"
        raise ValueError(msg)
    group = parent.create_group(name)
    group.attrs["datatype"] = "table{" + ",".join(arrays) + "}"
    for key, array in arrays.items():
        options: dict[str, Any] = {}
        if resizable:
            options["maxshape"] = (None, *array.shape[1:])
            options["chunks"] = (chunk_rows or 4096, *array.shape[1:])
        elif chunk_rows is not None and array.shape[0] > 0:
            options["chunks"] = (min(chunk_rows, array.shape[0]), *array.shape[1:])
        if compression is not None:
            options["compression"] = compression
        dataset = group.create_dataset(key, data=array, **options)
        dataset.attrs["units"] = units[key]
        dataset.attrs["datatype"] = _column_datatype(array)
    return group


def read_table(
    parent: h5py.Group, name: str, *, start: int = 0, stop: int | None = None
) -> dict[str, npt.NDArray[Any]]:
    """Read rows ``start:stop`` of every column of a table into a dict of arrays.

    Raises
    ------
    DataFileError
        If ``name`` is not a table group of equal-length columns.
    """
    if name not in parent or not isinstance(parent[name], h5py.Group):
        msg = f"{parent.file.filename}: no table {name!r} under {parent.name!r}"
        raise DataFileError(msg)
    group = parent[name]
    datatype = str(group.attrs.get("datatype", ""))
    if not datatype.startswith("table{"):
        msg = f"{parent.file.filename}: {group.name!r} is not a table (datatype={datatype!r})"
        raise DataFileError(msg)
    keys = datatype[len("table{") : -1].split(",") if datatype != "table{}" else []
    try:
        return {key: group[key][start:stop] for key in keys}
    except (KeyError, OSError) as error:
        msg = f"{parent.file.filename}: table {group.name!r} is damaged: {error}"
        raise DataFileError(msg) from error


def table_units(parent: h5py.Group, name: str) -> dict[str, str]:
    """Return the ``units`` attribute of every column of a table."""
    group = parent[name]
    return {key: str(group[key].attrs["units"]) for key in group}


def table_length(parent: h5py.Group, name: str) -> int:
    """Number of rows of a table (0 for a table without columns)."""
    group = parent[name]
    keys = list(group)
    return int(group[keys[0]].shape[0]) if keys else 0


class TableAppender:
    """Append rows to a resizable table in blocks, so a run never sits in memory at once.

    Parameters
    ----------
    parent : h5py.Group
        Group to create the table in.
    name : str
        Table name.
    template : mapping of str to array_like
        One block of rows that fixes the columns, dtypes and trailing shapes; it is written
        as the first block.
    units : mapping of str to str
        Unit symbol per column.
    chunk_rows : int
        Rows per HDF5 chunk.
    compression : str, optional
        ``None`` or ``"lzf"``.
    """

    def __init__(
        self,
        parent: h5py.Group,
        name: str,
        template: Mapping[str, npt.ArrayLike],
        units: Mapping[str, str],
        *,
        chunk_rows: int = 4096,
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
        self.columns = list(template)
        self.rows = table_length(parent, name)

    def append(self, block: Mapping[str, npt.ArrayLike]) -> None:
        """Append a block of rows; it must have exactly the table's columns."""
        if set(block) != set(self.columns):
            msg = f"block columns {sorted(block)} differ from table columns {sorted(self.columns)}"
            raise ValueError(msg)
        arrays = {key: np.asarray(block[key]) for key in self.columns}
        n = {arrays[key].shape[0] for key in self.columns}
        if len(n) != 1:
            msg = f"block columns must have equal length; got {n}"
            raise ValueError(msg)
        count = n.pop()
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

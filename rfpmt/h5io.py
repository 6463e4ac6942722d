"""HDF5 files of the toolkit: LH5-style tables, units, provenance and atomic writes.

Layout (see ``DESIGN.md``)
--------------------------
A *table* is an HDF5 group with ``datatype = "table{col1,col2,...}"``; each column is a dataset
of equal length along axis 0 with attributes ``units`` (a hepunits-style symbol such as
``"ns"``, ``"mm"`` or ``""``) and ``datatype`` (``"array<1>{real}"`` for 1-D columns,
``"array_of_equalsized_arrays<1,1>{real}"`` for 2-D ones such as waveform samples). The root of
every file carries provenance attributes (:func:`provenance`). Numbers in files are in the units
their ``units`` attribute names; values stored are plain numbers in those units.

Writers go through :func:`atomic_output`: the file is written under a temporary name in the
target folder and renamed over the target only when complete, so an interrupted run leaves no
partial file.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import hashlib
import json
import os
import platform
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import numpy.typing as npt

import rfpmt
from rfpmt.errors import DataFileError

PathLike = str | os.PathLike[str]


def config_hash(config: Mapping[str, Any] | None) -> str:
    """SHA-256 (hex, first 16 characters) of a configuration's canonical JSON form."""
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


@contextlib.contextmanager
def atomic_output(path: PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it to ``path`` only on success.

    On any exception the temporary file is removed and ``path`` is left untouched.
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    handle, name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent)
    os.close(handle)
    temporary = Path(name)
    umask = os.umask(0)
    os.umask(umask)
    temporary.chmod(0o666 & ~umask)  # mkstemp creates 0600; give the file the usual mode
    try:
        yield temporary
        temporary.replace(target)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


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

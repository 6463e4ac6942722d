"""Spread a per-file function over many files: serially, on a local Dask cluster or a remote one.

The unit of work is one pure function call per file, ``func(in_path, out_path, config)``
(e.g. :func:`rfpmt.chain.files.process_file`), that opens and closes its own files:
only paths, a picklable configuration and the plain result travel between processes, never an
h5py handle.
A file whose task raises is reported in its :class:`FileResult` (``error``) and the others still
complete. Results come back in the order of the inputs, so a Dask run returns exactly what the
serial run returns.

Schedulers: ``None`` runs serially in this process (default); ``workers=N`` starts a local
``dask.distributed`` cluster of ``N`` single-threaded worker processes for the call; an address
(``"tcp://host:8786"``) connects to an existing cluster.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from distributed import Client, LocalCluster, as_completed

from rfpmt.core.errors import ConfigError
from rfpmt.core.typing import PathLike

__all__ = ["FileResult", "FileTask", "map_files"]

FileTask = Callable[[PathLike, PathLike, Any], Any]


@dataclass(frozen=True)
class FileResult:
    """Outcome of one file.

    Attributes
    ----------
    in_path, out_path : Path
        The input and output files.
    result : object
        What the function returned (None on error).
    error : str or None
        ``"ExceptionType: message"`` if the function raised, else None.
    """

    in_path: Path
    out_path: Path
    result: Any
    error: str | None

    @property
    def ok(self) -> bool:
        """True if the file was processed."""
        return self.error is None


def _run_one(func: FileTask, in_path: PathLike, out_path: PathLike, config: Any) -> FileResult:
    """Call ``func`` on one file, turning an exception into a reported :class:`FileResult`."""
    try:
        result = func(in_path, out_path, config)
    except Exception as error:  # noqa: BLE001 - one bad file must not stop a batch
        return FileResult(Path(in_path), Path(out_path), None, f"{type(error).__name__}: {error}")
    return FileResult(Path(in_path), Path(out_path), result, None)


def map_files(
    func: FileTask,
    in_paths: Sequence[PathLike],
    out_paths: Sequence[PathLike],
    config: Any = None,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: Callable[[int], None] | None = None,
) -> list[FileResult]:
    """Run ``func(in_path, out_path, config)`` for every pair of paths.

    Parameters
    ----------
    func : callable
        Pure per-file function (importable at module level, so that Dask can pickle it).
    in_paths, out_paths : sequence of path-like
        Inputs and their outputs, equal lengths.
    config : object
        Configuration passed to every call (picklable).
    workers : int, optional
        Start a local Dask cluster of this many worker processes (>= 1).
    scheduler : str, optional
        Address of an existing ``dask.distributed`` scheduler. Not together with ``workers``.
    progress : callable, optional
        Called with 1 after each finished file.

    Returns
    -------
    list of FileResult
        In the order of ``in_paths``.

    Raises
    ------
    ConfigError
        For unequal path lists, ``workers < 1`` or both ``workers`` and ``scheduler``.

    Examples
    --------
    A file whose call raises is reported; the others are processed:

    >>> import tempfile
    >>> from pathlib import Path
    >>> def shout(in_path, out_path, config):
    ...     Path(out_path).write_text(Path(in_path).read_text().upper())
    ...     return config
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     source = Path(folder) / "a.txt"
    ...     _ = source.write_text("rf")
    ...     inputs = [source, Path(folder) / "missing.txt"]
    ...     outputs = [Path(folder) / "A.txt", Path(folder) / "B.txt"]
    ...     results = map_files(shout, inputs, outputs, "done")
    ...     shouted = outputs[0].read_text()
    >>> shouted, [(r.ok, r.result) for r in results]
    ('RF', [(True, 'done'), (False, None)])
    >>> results[1].error.split(":")[0]
    'FileNotFoundError'
    """
    if len(in_paths) != len(out_paths):
        msg = f"in_paths has {len(in_paths)} files but out_paths {len(out_paths)}"
        raise ConfigError(msg)
    if workers is not None and scheduler is not None:
        msg = f"give workers={workers} or scheduler={scheduler!r}, not both"
        raise ConfigError(msg)
    if workers is not None and workers < 1:
        msg = f"workers={workers} must be >= 1"
        raise ConfigError(msg)
    pairs = list(zip(in_paths, out_paths, strict=True))
    if workers is None and scheduler is None:
        results = []
        for in_path, out_path in pairs:
            results.append(_run_one(func, in_path, out_path, config))
            if progress is not None:
                progress(1)
        return results
    return _map_dask(func, pairs, config, workers, scheduler, progress)


def _map_dask(
    func: FileTask,
    pairs: list[tuple[PathLike, PathLike]],
    config: Any,
    workers: int | None,
    scheduler: str | None,
    progress: Callable[[int], None] | None,
) -> list[FileResult]:
    cluster = None
    if workers is not None:
        cluster = LocalCluster(  # type: ignore[no-untyped-call]
            n_workers=workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address="127.0.0.1:0",
        )
        client = Client(cluster)  # type: ignore[no-untyped-call]
    else:
        client = Client(scheduler)  # type: ignore[no-untyped-call]
    try:
        futures = [
            client.submit(_run_one, func, str(a), str(b), config, pure=False) for a, b in pairs
        ]
        for _ in as_completed(futures):  # type: ignore[no-untyped-call]
            if progress is not None:
                progress(1)
        return [future.result() for future in futures]
    finally:
        client.close()  # type: ignore[no-untyped-call]
        if cluster is not None:
            cluster.close()

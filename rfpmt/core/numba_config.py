"""One place that decides how numba kernels are compiled.

Every kernel in the toolkit is decorated with :func:`kernel` (``numba.njit`` with ``nogil`` and
an on-disk cache). Set ``RFPMT_NUMBA_CACHE=0`` to switch the cache off; ``NUMBA_DISABLE_JIT=1``
(numba's own switch) runs the pure-Python forms.

numba's cache notices a change of a kernel's own source file, not of the kernels it calls in
other modules: after an edit of :mod:`rfpmt.dsp.rf_removal`, say, a cached
``rfpmt.dsp._fused`` kernel would still run the old code. So the kernels of this package are
cached in a folder named after a digest of the sources of the rooms that can hold kernels or
what they call (:data:`KERNEL_ROOMS`; the rooms above them cannot be imported by them, which
``tests/test_layers.py`` checks), under ``NUMBA_CACHE_DIR`` or ``~/.cache/rfpmt/numba``
(:func:`cache_folder`): any change there compiles afresh, an unchanged install keeps its
cache. Folders unused for :data:`CACHE_KEEP_DAYS` are removed.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Final, TypeVar, cast

import numba
from numba.core import codegen

__all__ = [
    "CACHE",
    "CACHE_KEEP_DAYS",
    "KERNEL_ROOMS",
    "PACKAGE",
    "cache_folder",
    "kernel",
    "source_digest",
    "target_has",
]

_F = TypeVar("_F", bound=Callable[..., Any])

CACHE: bool = os.environ.get("RFPMT_NUMBA_CACHE", "1") not in {"0", "false", "no", "off"}

CACHE_KEEP_DAYS: Final = 30
"""Cache folders of other source digests unused for this many days are removed."""

PACKAGE: Final = Path(__file__).resolve().parent.parent
"""The ``rfpmt`` package folder."""

KERNEL_ROOMS: Final = ("core", "calib", "readout", "dsp", "firmware_models")
"""The subpackages whose sources can change a compiled kernel: those of the layers up to the
detector models (kernels live there, and import nothing above)."""


def source_digest(root: Path = PACKAGE, rooms: tuple[str, ...] | None = KERNEL_ROOMS) -> str:
    """Digest of the names and contents of the ``.py`` files of ``rooms`` under ``root``.

    Parameters
    ----------
    root : Path
        The package folder.
    rooms : tuple of str or None
        Subfolders of ``root`` to digest; None digests all of ``root``. Missing ones are
        skipped.

    Returns
    -------
    str
        16 hex digits. Subfolders may be symbolic links (a development checkout): they are
        followed.
    """
    digest = hashlib.blake2b(digest_size=8)
    tops = [root] if rooms is None else [root / room for room in rooms if (root / room).is_dir()]
    for folder, subfolders, files in (
        entry for top in tops for entry in os.walk(top, followlinks=True)
    ):
        subfolders[:] = sorted(name for name in subfolders if name != "__pycache__")
        for name in sorted(files):
            if name.endswith(".py"):
                path = Path(folder, name)
                digest.update(path.relative_to(root).as_posix().encode())
                digest.update(b"\0")
                digest.update(path.read_bytes())
    return digest.hexdigest()


def cache_folder(base: Path | None = None) -> Path:
    """The numba cache folder of this package's sources: ``base / "rfpmt-<digest>"``.

    ``base`` defaults to ``NUMBA_CACHE_DIR`` if set, else ``$XDG_CACHE_HOME/rfpmt/numba``
    (``~/.cache/rfpmt/numba``). Sibling folders of other digests whose last use lies more
    than :data:`CACHE_KEEP_DAYS` days back are removed.
    """
    if base is None:
        given = os.environ.get("NUMBA_CACHE_DIR")
        if given:
            base = Path(given)
        else:
            home = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
            base = Path(home) / "rfpmt" / "numba"
    folder = base / f"rfpmt-{source_digest()}"
    try:  # a read-only or shared base is fine: numba then falls back to its own places
        if folder.is_dir():
            os.utime(folder)  # the last use, for the clean-up by other versions
        limit = time.time() - CACHE_KEEP_DAYS * 86400.0
        for old in base.glob("rfpmt-*"):
            if old != folder and old.stat().st_mtime < limit:
                shutil.rmtree(old, ignore_errors=True)
    except OSError:
        pass
    return folder


def _package_folder() -> str:
    """:func:`cache_folder`, or ``""`` (numba's own places) when it cannot be found.

    Without a home folder (no ``HOME``, a user unknown to the system, as in some containers)
    or with unreadable sources, importing the package must still work.
    """
    try:
        return str(cache_folder())
    except (OSError, RuntimeError):
        return ""


_FOLDER: Final = _package_folder() if CACHE else ""


def target_has(feature: str) -> bool:
    """Whether the CPU that numba compiles for has ``feature`` (LLVM's name, ``"avx512f"``).

    That CPU's features are ``NUMBA_CPU_FEATURES`` where it is set, else the host's (as numba
    reads them, ``NUMBA_ENABLE_AVX`` included). numba's cache keys compiled code by them, so
    a choice made from them at import (the width of a kernel's vectors) matches the cached
    code.
    """
    features = numba.config.CPU_FEATURES  # type: ignore[attr-defined]
    if features is None:
        features = codegen.get_host_cpu_features()  # type: ignore[no-untyped-call]
    return f"+{feature}" in str(features).split(",")


def kernel(*signatures: Any, **options: Any) -> Callable[[_F], _F]:
    """Decorate a function as a numba kernel: ``njit(nogil=True, cache=CACHE)``.

    Parameters
    ----------
    *signatures
        Optional explicit numba signatures (eager compilation).
    **options
        Extra ``numba.njit`` options (``fastmath``, ``parallel``, ...); they override the
        defaults.

    Returns
    -------
    callable
        A decorator. The compiled function keeps its Python form as ``.py_func``.
    """
    settings: dict[str, Any] = {"nogil": True, "cache": CACHE}
    settings.update(options)

    def decorate(func: _F) -> _F:
        if numba.config.DISABLE_JIT:  # type: ignore[attr-defined]
            # numba then hands back the plain function: give it the ``py_func`` of a
            # dispatcher, so that code and tests comparing the two forms still run
            func.py_func = func  # type: ignore[attr-defined]
            return func
        jit = numba.njit(list(signatures), **settings) if signatures else numba.njit(**settings)
        # numba picks the cache location of a kernel when it is decorated, from its
        # global CACHE_DIR: point it at this package's folder for that moment only, so
        # that other numba users in the process keep theirs
        previous = numba.config.CACHE_DIR  # type: ignore[attr-defined]
        numba.config.CACHE_DIR = _FOLDER  # type: ignore[attr-defined]
        try:
            return cast(_F, jit(func))
        finally:
            numba.config.CACHE_DIR = previous  # type: ignore[attr-defined]

    return decorate

"""Free disk space and available memory, and the refusal of a run that cannot fit.

A command estimates, from its options alone, the bytes it will write and the peak memory it
will hold, and calls :func:`require` before it starts: a run that cannot fit is refused with
the numbers (``needs 3.1 TB of disk in /data, 120 GB free``) instead of filling the disk.
"""

from __future__ import annotations

import logging
import os
import resource
import shutil
from pathlib import Path

from rfpmt.core.errors import RfpmtError
from rfpmt.core.typing import PathLike

__all__ = [
    "InsufficientResourcesError",
    "available_memory",
    "format_bytes",
    "free_space",
    "require",
]

log = logging.getLogger(__name__)


class InsufficientResourcesError(RfpmtError, OSError):
    """A run needs more disk space or memory than the machine has free."""


def format_bytes(count: float) -> str:
    """``count`` bytes in decimal units: ``"512 B"``, ``"3.1 TB"``."""
    for unit in ("B", "kB", "MB", "GB", "TB", "PB"):
        if abs(count) < 1000 or unit == "PB":
            return f"{count:.0f} {unit}" if unit == "B" else f"{count:.3g} {unit}"
        count /= 1000
    raise AssertionError  # pragma: no cover - the loop returns


def free_space(folder: PathLike) -> int:
    """Bytes that one file in ``folder`` may still grow to: the free disk space of its file
    system, or this process's file-size limit (``RLIMIT_FSIZE``) if that is smaller.

    ``folder`` need not exist: its nearest existing parent is asked.
    """
    where = Path(folder).absolute()
    while not where.exists() and where != where.parent:
        where = where.parent
    free = shutil.disk_usage(where).free
    limit, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
    return free if limit == resource.RLIM_INFINITY else min(free, limit)


def available_memory() -> int:
    """Bytes of memory available to a new allocation (``MemAvailable`` of ``/proc/meminfo``,
    else free physical pages), bounded by this process's address-space limit."""
    try:
        with open("/proc/meminfo", encoding="ascii") as meminfo:
            fields = dict(line.split(":", 1) for line in meminfo if ":" in line)
        available = int(fields["MemAvailable"].split()[0]) * 1024
    except (OSError, KeyError, ValueError):
        available = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    limit, _ = resource.getrlimit(resource.RLIMIT_AS)
    return available if limit == resource.RLIM_INFINITY else min(available, limit)


def require(
    what: str,
    *,
    disk: float = 0.0,
    folder: PathLike = ".",
    memory: float = 0.0,
) -> None:
    """Refuse a run that needs more disk (in ``folder``) or memory than is free.

    Parameters
    ----------
    what : str
        The run, for the message (e.g. ``"sim waveforms --events 1e12"``).
    disk : float
        Estimated bytes written into ``folder``.
    folder : path-like
        Where the output goes.
    memory : float
        Estimated peak bytes of memory.

    Raises
    ------
    InsufficientResourcesError
        If either estimate exceeds what is free, with both numbers in the message.
    """
    if disk > 0:
        free = free_space(folder)
        log.info("%s: about %s of disk, %s free", what, format_bytes(disk), format_bytes(free))
        if disk > free:
            msg = (
                f"{what} needs {format_bytes(disk)} of disk in {str(Path(folder))!r}, "
                f"{format_bytes(free)} free: refused before starting"
            )
            raise InsufficientResourcesError(msg)
    if memory > 0:
        free = available_memory()
        log.info(
            "%s: about %s of memory, %s available", what, format_bytes(memory), format_bytes(free)
        )
        if memory > free:
            msg = (
                f"{what} needs {format_bytes(memory)} of memory, {format_bytes(free)} "
                "available: refused before starting"
            )
            raise InsufficientResourcesError(msg)

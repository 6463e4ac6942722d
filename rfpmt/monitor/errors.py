"""Exceptions of :mod:`rfpmt.monitor`."""

from rfpmt.core.errors import RfpmtError

__all__ = ["MonitorError"]


class MonitorError(RfpmtError, ValueError):
    """A monitor argument out of its valid range (a source that is neither a folder nor a
    run file, an address that is not an interface's)."""

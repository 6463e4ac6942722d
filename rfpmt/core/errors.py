"""Root of the exception hierarchy.

Every exception the toolkit raises derives from :class:`RfpmtError` and also from the builtin
that fits (``ValueError``, ``TypeError``, ``TimeoutError``, ``OSError``), so callers can catch
either. Each package area has its own ``errors`` module with the specific classes; soft problems
are warnings deriving from :class:`RfpmtWarning`.
"""

__all__ = ["ConfigError", "DataFileError", "RfpmtError", "RfpmtWarning", "UnitError"]


class RfpmtError(Exception):
    """Base class of every rfpmt exception."""


class RfpmtWarning(UserWarning):
    """Base class of every rfpmt warning."""


class ConfigError(RfpmtError, ValueError):
    """A configuration file or option is invalid (unknown key, wrong unit, impossible value)."""


class UnitError(ConfigError):
    """A quantity string has a missing, unknown or wrongly dimensioned unit."""


class DataFileError(RfpmtError, OSError):
    """An input data file is missing, truncated, corrupt or of the wrong layout."""

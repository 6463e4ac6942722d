"""Exceptions and warnings of :mod:`rfpmt.firmware_models`."""

from rfpmt.core.errors import DataFileError, RfpmtError, RfpmtWarning


class FirmwareModelError(RfpmtError):
    """Base class of firmware-model errors."""


class FirmwareValueError(FirmwareModelError, ValueError):
    """A model parameter (word width, depth, clock) is out of its valid range."""


class FixedPointOverflowError(FirmwareModelError, OverflowError):
    """A fixed-point value overflowed in a model configured to raise on overflow."""


class CorruptPacketError(DataFileError, FirmwareModelError):
    """A raw data stream is truncated or corrupt; the message gives the byte offset."""


class FirmwareWarning(RfpmtWarning):
    """A soft firmware-model problem (e.g. a FIFO overflow that drops data by design)."""

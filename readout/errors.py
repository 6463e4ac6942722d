"""Exceptions and warnings of :mod:`rfpmt.readout`."""

from rfpmt.core.errors import RfpmtError, RfpmtWarning


class ReadoutError(RfpmtError):
    """Base class of readout-model errors."""


class ReadoutValueError(ReadoutError, ValueError):
    """A detector parameter or input value is out of its valid range."""


class BelowThresholdError(ReadoutValueError):
    """A particle is below the Cherenkov threshold of the radiator."""


class AmbiguousPositionWarning(RfpmtWarning):
    """A reconstructed position has more than one solution (e.g. a closed resistive ring)."""


class SlowControlError(ReadoutError):
    """Base class of slow-control (CAN) host-side errors."""


class SafetyLimitError(SlowControlError, ValueError):
    """A set-point was refused on the host because it breaks a configured safety limit."""


class DeviceRefusedError(SlowControlError, ValueError):
    """The device answered a request with an SDO abort or an error state."""


class NodeTimeoutError(SlowControlError, TimeoutError):
    """A device did not answer in time, or its heartbeat stopped."""


class SlowControlProtocolError(SlowControlError, ConnectionError):
    """A peer broke the protocol: an SDO response that answers another request, a bad greeting."""


class TrappedLightError(ReadoutValueError):
    """No Cherenkov light leaves the radiator: it is totally internally reflected at the window."""


class TrappedLightWarning(RfpmtWarning):
    """A simulated radiator let no photon out (all trapped by total internal reflection)."""


class SlowControlValueError(SlowControlError, ValueError):
    """A slow-control argument out of its valid range (e.g. a log file of no known format)."""

"""Exceptions of :mod:`rfpmt.slow_control`, host and device side.

Every class derives from :class:`SlowControlError` and from the builtin that fits, so callers
can catch either (a refused set value is a ``ValueError``, a silent node a ``TimeoutError``).
"""

from rfpmt.core.errors import RfpmtError

__all__ = [
    "BusUnavailableError",
    "DeviceRefusedError",
    "DeviceStateError",
    "DeviceValueError",
    "NodeTimeoutError",
    "SafetyLimitError",
    "SetValueLimitError",
    "SlowControlError",
    "SlowControlProtocolError",
    "SlowControlValueError",
]


class SlowControlError(RfpmtError):
    """Base class of slow-control (CAN) errors."""


class SlowControlValueError(SlowControlError, ValueError):
    """A slow-control argument out of its valid range (e.g. a log file of no known format)."""


class SafetyLimitError(SlowControlError, ValueError):
    """A set-point was refused on the host because it breaks a configured safety limit."""


class DeviceRefusedError(SlowControlError, ValueError):
    """The device answered a request with an SDO abort or an error state."""


class NodeTimeoutError(SlowControlError, TimeoutError):
    """A device did not answer in time, or its heartbeat stopped."""


class SlowControlProtocolError(SlowControlError, ConnectionError):
    """A peer broke the protocol: an SDO response that answers another request, a bad greeting."""


class BusUnavailableError(SlowControlError, ConnectionError):
    """A CAN bus cannot be reached (no socketcand broker listening at the address)."""


class DeviceValueError(SlowControlError, ValueError):
    """A device-model or broker parameter is out of its valid range (a channel, a limit)."""


class DeviceStateError(SlowControlError, ValueError):
    """A device model refuses a request in its present state (e.g. HV on while interlocked)."""


class SetValueLimitError(DeviceValueError):
    """A value beyond a limit that the device holds (a detector rating), not the EDS range.

    Parameters
    ----------
    message : str
        What was refused, the value and the limit.
    too_high : bool
        True if the value is above its limit (CiA 301 abort 0x06090031), False if below
        (0x06090032).
    """

    def __init__(self, message: str, *, too_high: bool) -> None:
        super().__init__(message)
        self.too_high = too_high

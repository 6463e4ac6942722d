"""Opening a python-can bus for slow control: virtual, loopback socketcand, or SocketCAN.

Three back-ends are supported:

``virtual``
    python-can's in-process bus; every bus opened on the same ``channel`` name in one process
    sees the frames of the others. This is what the tests use.
``socketcand``
    a TCP connection speaking the socketcand raw-mode protocol, to the project's loopback broker
    (:class:`rfpmt.slow_control.broker.SocketcandBroker`, ``rfpmt sc simulate
    --interface socketcand``) so that several processes share one bus. Only loopback addresses
    are accepted: the toolkit never opens a network port to the outside.
``socketcan``
    Linux SocketCAN for real hardware, e.g. ``channel="can0"`` after
    ``ip link set can0 up type can bitrate 500000``. Not exercised by the tests (no hardware).
"""

from __future__ import annotations

import ipaddress
import logging
import socket
from typing import Final

import can

from rfpmt.core.errors import ConfigError
from rfpmt.slow_control.errors import BusUnavailableError

__all__ = [
    "DEFAULT_CHANNEL",
    "DEFAULT_HOST",
    "DEFAULT_PORT",
    "INTERFACES",
    "NOTIFIER_CYCLE",
    "check_loopback",
    "open_bus",
    "quiet_socketcand_parser",
]

INTERFACES: Final[tuple[str, ...]] = ("virtual", "socketcand", "socketcan")
DEFAULT_HOST: Final[str] = "127.0.0.1"
DEFAULT_PORT: Final[int] = 29536
DEFAULT_CHANNEL: Final[str] = "can0"
#: receive-loop period (s) of the python-can notifiers: bounds how long a shutdown waits
NOTIFIER_CYCLE: Final[float] = 0.05


def check_loopback(host: str) -> str:
    """Return ``host`` if it is a loopback address (or ``localhost``), else raise.

    Raises
    ------
    ConfigError
        If ``host`` is not a loopback address.

    Examples
    --------
    >>> check_loopback("::1")
    '::1'
    >>> check_loopback("192.0.2.7")
    Traceback (most recent call last):
    ...
    rfpmt.core.errors.ConfigError: host='192.0.2.7' is not a loopback address; ...
    """
    if host == "localhost":
        return host
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        address = None
    if address is None or not address.is_loopback:
        msg = (
            f"host={host!r} is not a loopback address; the socketcand bus is served on "
            f"127.0.0.1 only"
        )
        raise ConfigError(msg)
    return host


def open_bus(
    interface: str = "virtual",
    channel: str = DEFAULT_CHANNEL,
    *,
    host: str = DEFAULT_HOST,
    port: int = DEFAULT_PORT,
) -> can.BusABC:
    """Open a python-can bus.

    Parameters
    ----------
    interface : {"virtual", "socketcand", "socketcan"}
        Back-end (see the module docstring).
    channel : str
        Virtual bus name, socketcand bus name, or SocketCAN interface (``"can0"``).
    host, port : str, int
        Address of the socketcand broker (``socketcand`` only; loopback only).

    Returns
    -------
    can.BusABC
        The open bus; the caller shuts it down.

    Raises
    ------
    ConfigError
        For an unknown interface, a non-loopback host or a port outside 1-65535.
    BusUnavailableError
        If no socketcand broker listens at ``host:port`` (a ``ConnectionError``).
    """
    if interface == "virtual":
        return can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    if interface == "socketcand":
        check_loopback(host)
        if not 0 < port < 65536:
            msg = f"port={port} is not in 1..65535"
            raise ConfigError(msg)
        try:  # python-can retries a refused connection for 10 s: fail fast instead
            socket.create_connection((host, port), timeout=2.0).close()
        except OSError as error:
            msg = (
                f"no socketcand broker at {host}:{port} ({error}); start one with "
                f"'rfpmt sc simulate --interface socketcand --port {port}'"
            )
            raise BusUnavailableError(msg) from error
        return can.Bus(interface="socketcand", channel=channel, host=host, port=port)
    if interface == "socketcan":
        return can.Bus(interface="socketcan", channel=channel)
    msg = f"interface={interface!r} is not supported; use one of {INTERFACES}"
    raise ConfigError(msg)


class _DemoteToDebug(logging.Filter):
    """Turns python-can's "Got incomplete message" warnings into debug records.

    A frame split between two TCP reads is normal on a busy connection; python-can's
    socketcand bus logs each one as a warning while it waits for the rest.
    """

    def filter(self, record: logging.LogRecord) -> bool:
        if not record.getMessage().startswith("Got incomplete message"):
            return True
        record.levelno, record.levelname = logging.DEBUG, "DEBUG"
        return _SOCKETCAND_LOGGER.isEnabledFor(logging.DEBUG)  # as if logged at debug


_SOCKETCAND_LOGGER: Final = logging.getLogger("can.interfaces.socketcand.socketcand")


def quiet_socketcand_parser() -> None:
    """Log python-can's socketcand "incomplete message" warnings at debug level (idempotent)."""
    if not any(isinstance(f, _DemoteToDebug) for f in _SOCKETCAND_LOGGER.filters):
        _SOCKETCAND_LOGGER.addFilter(_DemoteToDebug())

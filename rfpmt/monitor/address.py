"""Where the monitor may listen: loopback unless asked otherwise, with a warning."""

from __future__ import annotations

import ipaddress
import logging

from rfpmt.monitor.errors import MonitorError

__all__ = ["check_address", "origin", "websocket_origins"]

_log = logging.getLogger(__name__)


def check_address(host: str, port: int, *, allow_remote: bool = False) -> None:
    """Refuse a non-loopback ``host`` unless ``allow_remote``, and warn when it is allowed.

    Parameters
    ----------
    host : str
        ``localhost`` or an IP address literal.
    port : int
        TCP port, 0 (any free one) to 65535.
    allow_remote : bool
        Whether a non-loopback interface is accepted (the page is then visible to the
        network: read-only, but without authentication).

    Raises
    ------
    MonitorError
        If ``host`` is no IP address and not ``localhost``, is not loopback without
        ``allow_remote``, or ``port`` is outside [0, 65535].
    """
    if not 0 <= port <= 65535:
        msg = f"port={port!r} must be in [0, 65535]"
        raise MonitorError(msg)
    if host == "localhost":
        return
    try:
        address = ipaddress.ip_address(host)
    except ValueError as error:
        msg = f"host={host!r} must be 'localhost' or an IP address (e.g. 127.0.0.1)"
        raise MonitorError(msg) from error
    if address.is_loopback:
        return
    if not allow_remote:
        msg = (
            f"host={host!r} is not a loopback address (127.0.0.0/8, ::1); serving the page "
            "to another interface needs allow_remote (rfpmt monitor --allow-remote)"
        )
        raise MonitorError(msg)
    _log.warning(
        "serving the run monitor on %s, a non-loopback interface: anyone who reaches it "
        "sees the run (the page is read-only and has no authentication)",
        host,
    )


def origin(host: str, port: int) -> str:
    """The ``host:port`` a browser sends as the page's origin (IPv6 in brackets)."""
    if host != "localhost" and ipaddress.ip_address(host).version == 6:
        return f"[{host}]:{port}"
    return f"{host}:{port}"


def websocket_origins(host: str, port: int) -> list[str]:
    """The page origins whose websockets the server accepts (Bokeh's check of the origin).

    On loopback, the names a browser on this host reaches it by: the address and
    ``localhost``; for ``localhost`` itself, which the server binds at every address it
    resolves to (``127.0.0.1`` and, with IPv6, ``::1``: tornado's ``bind_sockets``), the
    page may be opened as any of ``localhost``, ``127.0.0.1`` and ``[::1]``. On another
    interface (allowed by :func:`check_address`) any origin (``"*"``): the browser names the
    host by whatever name or address reaches it, and the page is open to that network anyway.

    Examples
    --------
    >>> websocket_origins("127.0.0.1", 8080)
    ['127.0.0.1:8080', 'localhost:8080']
    >>> websocket_origins("localhost", 8080)
    ['localhost:8080', '127.0.0.1:8080', '[::1]:8080']
    >>> websocket_origins("0.0.0.0", 8080)
    ['*']
    """
    if host == "localhost":
        return [f"localhost:{port}", f"127.0.0.1:{port}", f"[::1]:{port}"]
    if not ipaddress.ip_address(host).is_loopback:
        return ["*"]
    return [origin(host, port), f"localhost:{port}"]

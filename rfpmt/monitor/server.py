"""The monitor's web server: a Bokeh server whose sessions show one shared :class:`RunModel`.

Bokeh's server serves its own JavaScript (no network needed for the page) and pushes the
changed data sources to every open page over its websocket; the page has no widgets, so it
reads the run and changes nothing.
"""

from __future__ import annotations

import functools
import logging
from collections.abc import Callable

from bokeh.application import Application
from bokeh.application.handlers.function import FunctionHandler
from bokeh.server.server import BaseServer
from bokeh.server.tornado import BokehTornado
from tornado.httpserver import HTTPServer
from tornado.ioloop import IOLoop
from tornado.netutil import bind_sockets

from rfpmt.monitor.address import check_address, origin, websocket_origins
from rfpmt.monitor.crate import CrateReader
from rfpmt.monitor.model import RunModel
from rfpmt.monitor.view import add_run_view

__all__ = ["make_server", "serve"]

_log = logging.getLogger(__name__)


def make_server(
    model: RunModel,
    host: str,
    port: int,
    interval: float,
    *,
    allow_remote: bool = False,
    crate: CrateReader | None = None,
) -> BaseServer:
    """A Bokeh server of the run monitor at ``http://host:port/``, listening but not started.

    The sockets are bound first (tornado's ``bind_sockets``: every address ``host``
    resolves to, on one port), then the websocket origins are named with the port bound:
    ``port=0`` takes a free port with no window between finding it and listening on it.
    This is Bokeh's ``Server`` put together from its parts (``BaseServer``, ``BokehTornado``,
    tornado's ``HTTPServer``): ``Server`` names its origins before the port is known and
    refuses an IPv6 origin (``[::1]:PORT``).

    Parameters
    ----------
    model : RunModel
        The run's state, shared by the sessions.
    host : str
        ``localhost`` or an IP address; a non-loopback one only with ``allow_remote``
        (:func:`~rfpmt.monitor.address.check_address`).
    port : int
        TCP port; 0 takes a free one (the server's ``port`` says which).
    interval : float
        Time between two looks at the run folder (time).
    allow_remote : bool
        Accept a non-loopback ``host`` (with a warning).
    crate : CrateReader or None
        Slow-control readbacks to show (read by the caller's reader thread).

    Raises
    ------
    MonitorError
        If ``host`` or ``port`` is refused.
    OSError
        If the port cannot be bound (taken, or ``host`` is no address of this host).
    """
    check_address(host, port, allow_remote=allow_remote)
    sockets = bind_sockets(port, address=host)
    bound = sockets[0].getsockname()[1]
    handler = FunctionHandler(
        functools.partial(add_run_view, model=model, interval=interval, crate=crate)
    )
    try:
        application = BokehTornado(
            {"/": Application(handler)},
            extra_websocket_origins=websocket_origins(host, bound),
        )
        http_server = HTTPServer(application)
        http_server.add_sockets(sockets)
    except Exception:
        for listening in sockets:
            listening.close()
        raise
    return BaseServer(IOLoop.current(), application, http_server)


def serve(
    model: RunModel,
    host: str,
    port: int,
    interval: float,
    *,
    allow_remote: bool = False,
    crate: CrateReader | None = None,
    started: Callable[[str], None] | None = None,
) -> None:
    """Serve the monitor until interrupted (Ctrl-C, SIGTERM).

    ``started`` is called with the page's address once the server listens. Parameters and
    errors as :func:`make_server`.
    """
    server = make_server(model, host, port, interval, allow_remote=allow_remote, crate=crate)
    server.start()
    address = f"http://{origin(host, server.port or port)}/"
    _log.info("run monitor at %s", address)
    if started is not None:
        started(address)
    try:
        server.io_loop.start()
    finally:
        server.stop()

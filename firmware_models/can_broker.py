"""A loopback CAN bus over TCP speaking the socketcand raw-mode protocol.

socketcand (https://github.com/linux-can/socketcand) exposes SocketCAN buses over TCP with an
ASCII protocol; python-can's ``socketcand`` interface is its client. This broker implements the
part of the server that raw mode needs, so that several processes (a simulated crate, a
monitor, a CLI command) share one bus without any CAN hardware:

* on connect the server sends ``< hi >``; the client sends ``< open BUS >`` and then
  ``< rawmode >``, each answered ``< ok >``;
* a client sends a frame as ``< send ID LEN B0 B1 ... >`` (hex; ID of 3 digits for standard and 8
  for extended identifiers); every *other* client open on the same bus receives it as
  ``< frame ID SECONDS.MICROSECONDS DATAHEX >``, like a SocketCAN socket that does not receive its
  own frames.

Malformed commands are dropped (and counted in :attr:`SocketcandBroker.dropped`). The broker
binds to a loopback address only. Each client is served by a thread of its own (named
``socketcand-client-PORT`` after the client's port) that ends, and is forgotten, when the
client disconnects; the counters are updated under the broker's lock, so they are exact with
any number of concurrent clients.
"""

from __future__ import annotations

import contextlib
import logging
import re
import socket
import threading
import time
from collections.abc import Iterator
from types import TracebackType
from typing import Final, Self

from rfpmt.firmware_models.can_bus import DEFAULT_HOST, check_loopback

logger = logging.getLogger(__name__)

_SEND = re.compile(r"^< send ([0-9A-Fa-f]{1,8}) ([0-9A-Fa-f]) ((?:[0-9A-Fa-f]{1,2} )*) ?>$")
_OPEN = re.compile(r"^< open (\S+) >$")
#: a new client receives frames only after this hold-off (s), so that no frame can arrive glued
#: to the ``< ok >`` that python-can's handshake compares verbatim
HANDSHAKE_HOLD_OFF: Final[float] = 0.05
_MAX_COMMAND = 200


class _Client:
    def __init__(self, connection: socket.socket) -> None:
        self.connection = connection
        self.bus: str | None = None
        self.ready_at = float("inf")
        self.send_lock = threading.Lock()

    def send_text(self, text: str) -> bool:
        try:
            with self.send_lock:
                self.connection.sendall(text.encode("ascii"))
        except OSError:
            return False
        return True


class SocketcandBroker:
    """Threaded loopback socketcand server; use as a context manager or ``start``/``stop``.

    Parameters
    ----------
    host : str
        Loopback address to bind (default ``127.0.0.1``).
    port : int
        TCP port; 0 picks a free one (read it back from :attr:`port`).

    Attributes
    ----------
    frames : int
        Frames forwarded (each counted once, however many clients receive it).
    dropped : int
        Malformed commands dropped.
    """

    def __init__(self, host: str = DEFAULT_HOST, port: int = 0) -> None:
        self.host = check_loopback(host)
        self._server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._server.bind((host, port))
        self.port: int = self._server.getsockname()[1]
        self._clients: list[_Client] = []
        self._lock = threading.Lock()  # guards _clients, _serving and the counters
        self._accepting: threading.Thread | None = None
        self._serving: set[threading.Thread] = set()  # live client threads only
        self._stopping = threading.Event()
        self.frames = 0
        self.dropped = 0

    def start(self) -> SocketcandBroker:
        """Start accepting clients in a background thread."""
        self._server.listen()
        self._server.settimeout(0.1)
        self._accepting = threading.Thread(
            target=self._accept_loop, name="socketcand-broker", daemon=True
        )
        self._accepting.start()
        return self

    @property
    def connections(self) -> int:
        """Number of clients connected now (each has one serving thread)."""
        with self._lock:
            return len(self._serving)

    def stop(self) -> None:
        """Close every connection and the listening socket, and join the threads."""
        self._stopping.set()
        with self._lock:
            clients = list(self._clients)
        for client in clients:
            with contextlib.suppress(OSError):
                client.connection.shutdown(socket.SHUT_RDWR)
            client.connection.close()
        if self._accepting is not None:
            self._accepting.join(timeout=2.0)  # then no client thread is added any more
        with self._lock:
            serving = list(self._serving)
        for thread in serving:
            if thread.ident is not None:  # registered but not started if the join timed out
                thread.join(timeout=2.0)
        self._server.close()

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        value: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.stop()

    def _accept_loop(self) -> None:
        while not self._stopping.is_set():
            try:
                connection, address = self._server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            client = _Client(connection)
            thread = threading.Thread(
                target=self._serve,
                args=(client,),
                name=f"socketcand-client-{address[1]}",
                daemon=True,
            )
            with self._lock:
                self._clients.append(client)
                self._serving.add(thread)
            thread.start()

    def _serve(self, client: _Client) -> None:
        try:
            if client.send_text("< hi >"):
                for command in _commands(client.connection, self._stopping):
                    self._handle(client, command)
        finally:
            with self._lock:
                if client in self._clients:
                    self._clients.remove(client)
                self._serving.discard(threading.current_thread())
            client.connection.close()

    def _handle(self, client: _Client, command: str) -> None:
        if client.bus is None:
            match = _OPEN.match(command)
            if match is None:
                self._count_dropped()
                return
            client.bus = match.group(1)
            client.send_text("< ok >")
            return
        if command == "< rawmode >":
            client.send_text("< ok >")
            client.ready_at = time.monotonic() + HANDSHAKE_HOLD_OFF
            return
        frame = _parse_send(command)
        if frame is None:
            self._count_dropped()
            return
        self._broadcast(client, *frame)

    def _count_dropped(self) -> None:
        with self._lock:
            self.dropped += 1

    def _broadcast(self, sender: _Client, identifier: str, data: bytes) -> None:
        now = time.time()
        text = f"< frame {identifier} {int(now)}.{int(now % 1 * 1e6):06d} {data.hex().upper()} >"
        with self._lock:
            self.frames += 1
            receivers = [
                c
                for c in self._clients
                if c is not sender and c.bus == sender.bus and c.ready_at <= time.monotonic()
            ]
        for client in receivers:
            client.send_text(text)


def _parse_send(command: str) -> tuple[str, bytes] | None:
    """``< send ID LEN B... >`` -> (identifier as 3 or 8 hex digits, data), or None if bad."""
    match = _SEND.match(command)
    if match is None:
        return None
    identifier, length_text, data_text = match.groups()
    data = bytes(int(b, 16) for b in data_text.split())
    length = int(length_text, 16)
    value = int(identifier, 16)
    if length != len(data) or length > 8:
        return None
    if len(identifier) <= 3:  # standard (11-bit) identifier
        return (f"{value:03X}", data) if value <= 0x7FF else None
    return (f"{value:08X}", data) if value <= 0x1FFFFFFF else None


def _commands(connection: socket.socket, stopping: threading.Event) -> Iterator[str]:
    """Yield the ``< ... >`` commands received on a connection until it closes."""
    buffer = ""
    connection.settimeout(0.2)
    while not stopping.is_set():
        try:
            chunk = connection.recv(4096)
        except TimeoutError:
            continue
        except OSError:
            return
        if not chunk:
            return
        buffer += chunk.decode("ascii", errors="replace")
        while True:
            start = buffer.find("<")
            end = buffer.find(">", start + 1)
            if start < 0:
                buffer = ""
                break
            if end < 0:
                buffer = buffer[start:] if len(buffer) - start <= _MAX_COMMAND else ""
                break
            yield buffer[start : end + 1]
            buffer = buffer[end + 1 :]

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

Sharing: nothing one client does can stall the others. Each client has a bounded queue of
outgoing text and a writer thread of its own; forwarding a frame only appends it to the
queues. A client that stops reading fills its queue (or a send to it blocks for longer than
``send_timeout``) and is dropped, with a warning in the log (counted in ``slow_drops`` of
:class:`SocketcandBroker`). At most ``max_clients`` are connected at once; one more is told
``< error ... >`` and closed (counted in ``refused``). The broker binds to a loopback address only.

Frames for a client that has just entered raw mode are queued at once and sent after its
first command, or :data:`HANDSHAKE_HOLD_OFF` after the ``< ok >`` if it sends nothing: the
client has then read the ``< ok >``, which python-can's handshake compares verbatim, so no
frame arrives glued to it, and no frame is lost meanwhile.

Malformed commands are dropped (and counted in ``dropped``). Each client
is served by two threads (named ``socketcand-client-PORT`` and ``socketcand-writer-PORT`` after
the client's port) that end, and are forgotten, when the client disconnects; the counters are
updated under the broker's lock, so they are exact with any number of concurrent clients.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import re
import socket
import threading
import time
from collections.abc import Iterator
from types import TracebackType
from typing import Final, Self

from rfpmt.core.validation import check, integer, positive
from rfpmt.slow_control.bus import DEFAULT_HOST, check_loopback
from rfpmt.slow_control.errors import DeviceValueError

__all__ = ["HANDSHAKE_HOLD_OFF", "SocketcandBroker"]

logger = logging.getLogger(__name__)

_SEND = re.compile(r"^< send ([0-9A-Fa-f]{1,8}) ([0-9A-Fa-f]) ((?:[0-9A-Fa-f]{1,2} )*) ?>$")
_OPEN = re.compile(r"^< open (\S+) >$")
#: longest wait (s) after the raw-mode ``< ok >`` before frames go to a client that sends
#: nothing (one that sends has read the ``< ok >``, and gets its frames at once)
HANDSHAKE_HOLD_OFF: Final[float] = 0.05
_MAX_COMMAND = 200
_CLOSE: Final = object()  # end of a client's queue


class _Client:
    """One connection: its bus, raw-mode state and the bounded queue of its writer."""

    def __init__(self, connection: socket.socket, name: str, queue_size: int) -> None:
        self.connection = connection
        self.name = name
        self.bus: str | None = None
        self.raw = False  # in raw mode: receives frames
        self.spoke = threading.Event()  # sent a command after entering raw mode
        self.outgoing: queue.Queue[str | object] = queue.Queue(queue_size)

    def offer(self, text: str) -> bool:
        """Queue text for the writer; False if the queue is full."""
        try:
            self.outgoing.put_nowait(text)
        except queue.Full:
            return False
        return True

    def hang_up(self) -> None:
        """End both directions: the reader and the writer thread return."""
        with contextlib.suppress(OSError):
            self.connection.shutdown(socket.SHUT_RDWR)
        with contextlib.suppress(queue.Full):
            self.outgoing.put_nowait(_CLOSE)


class SocketcandBroker:
    """Threaded loopback socketcand server; use as a context manager or ``start``/``stop``.

    Parameters
    ----------
    host : str
        Loopback address to bind (default ``127.0.0.1``; any other address is refused).
    port : int
        TCP port; 0 picks a free one (read it back from the attribute ``port``).
    max_clients : int
        Most clients connected at once (>= 1).
    queue_size : int
        Most messages waiting to be sent to one client (>= 1); a client whose queue is full
        is dropped.
    send_timeout : float
        Longest time (s, > 0) one send to a client may block before the client is dropped.
    send_buffer : int
        Kernel send buffer of each connection (bytes, >= 4096), so that a client that stops
        reading is noticed after a bounded amount of traffic.

    Attributes
    ----------
    port : int
        The TCP port the broker listens on.
    frames : int
        Frames forwarded (each counted once, however many clients receive it).
    dropped : int
        Malformed commands dropped.
    slow_drops : int
        Clients dropped because they did not keep up.
    refused : int
        Connections refused because ``max_clients`` were connected.

    Raises
    ------
    ConfigError
        If ``host`` is not a loopback address.
    DeviceValueError
        For a limit outside its range.

    Examples
    --------
    Two python-can clients on one bus of a broker at a free loopback port:

    >>> import can
    >>> from rfpmt.slow_control.bus import open_bus
    >>> with SocketcandBroker() as broker:
    ...     sender = open_bus("socketcand", "can0", port=broker.port)
    ...     receiver = open_bus("socketcand", "can0", port=broker.port)
    ...     sender.send(can.Message(arbitration_id=0x123, data=b"hi", is_extended_id=False))
    ...     frame = receiver.recv(timeout=2.0)
    ...     sender.shutdown()
    ...     receiver.shutdown()
    >>> hex(frame.arbitration_id), bytes(frame.data)
    ('0x123', b'hi')
    """

    def __init__(
        self,
        host: str = DEFAULT_HOST,
        port: int = 0,
        *,
        max_clients: int = 64,
        queue_size: int = 4096,
        send_timeout: float = 1.0,
        send_buffer: int = 65536,
    ) -> None:
        self.host = check_loopback(host)
        for name, value, low in (
            ("max_clients", max_clients, 1),
            ("queue_size", queue_size, 1),
            ("send_buffer", send_buffer, 4096),
        ):
            check(value, name, integer(low), error=DeviceValueError)
        check(send_timeout, "send_timeout", positive(), error=DeviceValueError)
        self.max_clients = max_clients
        self.queue_size = queue_size
        self.send_timeout = send_timeout
        self.send_buffer = send_buffer
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._server = socket.socket(family, socket.SOCK_STREAM)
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
        self.slow_drops = 0
        self.refused = 0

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
        """Number of clients connected now."""
        with self._lock:
            return len(self._clients)

    def stop(self) -> None:
        """Close every connection and the listening socket, and join the threads."""
        self._stopping.set()
        with self._lock:
            clients = list(self._clients)
        for client in clients:
            client.hang_up()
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
            self._admit(connection, address[1])

    def _admit(self, connection: socket.socket, port: int) -> None:
        with self._lock:
            full = len(self._clients) >= self.max_clients
            if full:
                self.refused += 1
        if full:
            logger.warning(
                "socketcand broker: refused a client (port %d): %d clients connected",
                port,
                self.max_clients,
            )
            connection.settimeout(self.send_timeout)
            with contextlib.suppress(OSError):
                connection.sendall(f"< error {self.max_clients} clients connected >".encode())
            connection.close()
            return
        connection.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        connection.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, self.send_buffer)
        connection.settimeout(self.send_timeout)
        client = _Client(connection, f"port {port}", self.queue_size)
        threads = [
            threading.Thread(target=target, args=(client,), name=name, daemon=True)
            for target, name in (
                (self._serve, f"socketcand-client-{port}"),
                (self._write, f"socketcand-writer-{port}"),
            )
        ]
        with self._lock:
            self._clients.append(client)
            self._serving.update(threads)
        client.offer("< hi >")
        for thread in threads:
            thread.start()

    def _forget(self, client: _Client) -> None:
        with self._lock:
            if client in self._clients:
                self._clients.remove(client)
            self._serving.discard(threading.current_thread())

    def _serve(self, client: _Client) -> None:
        try:
            for command in _commands(client.connection, self._stopping):
                self._handle(client, command)
        finally:
            self._forget(client)
            client.hang_up()

    def _write(self, client: _Client) -> None:
        try:
            while (item := client.outgoing.get()) is not _CLOSE:
                text = str(item)
                if text.startswith("< frame") and not client.spoke.is_set():
                    client.spoke.wait(HANDSHAKE_HOLD_OFF)
                    client.spoke.set()
                try:
                    client.connection.sendall(text.encode("ascii"))
                except TimeoutError:
                    self._drop_slow(client, f"a send blocked for {self.send_timeout:g} s")
                    return
                except OSError:
                    return
        finally:
            self._forget(client)
            client.hang_up()
            client.connection.close()

    def _drop_slow(self, client: _Client, why: str) -> None:
        with self._lock:
            if client not in self._clients:
                return
            self._clients.remove(client)
            self.slow_drops += 1
        logger.warning("socketcand broker: dropped the client on %s: %s", client.name, why)
        client.hang_up()

    def _handle(self, client: _Client, command: str) -> None:
        if client.bus is None:
            match = _OPEN.match(command)
            if match is None:
                self._count_dropped()
                return
            client.bus = match.group(1)
            client.offer("< ok >")
            return
        if command == "< rawmode >":
            client.offer("< ok >")
            client.raw = True
            return
        if client.raw:
            client.spoke.set()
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
                c for c in self._clients if c is not sender and c.bus == sender.bus and c.raw
            ]
        for client in receivers:
            if not client.offer(text):
                self._drop_slow(client, f"it stopped reading ({self.queue_size} messages queued)")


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

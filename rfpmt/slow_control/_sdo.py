"""The master's CANopen plumbing: a strict SDO client, a node that uses it, a tapped network.

canopen's SDO client takes any frame on its response COB-ID as the answer; on a bus shared by
several clients that would hand one client another's result, so every response is checked
against the request it answers.
"""

from __future__ import annotations

import logging
import queue
import struct
import time
from typing import Final, cast

import can
import canopen
from canopen.sdo import constants as sdo
from canopen.sdo.client import SdoClient
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

from rfpmt.slow_control.errors import SlowControlProtocolError
from rfpmt.slow_control.object_dictionary import sdo_channel_cob_ids

__all__ = ["StrictRemoteNode", "StrictSdoClient", "TappedNetwork"]

logger = logging.getLogger(__name__)


_RESPONSE_NAMES: Final[dict[int, str]] = {
    sdo.RESPONSE_ABORTED: "abort",
    sdo.RESPONSE_UPLOAD: "upload response",
    sdo.RESPONSE_DOWNLOAD: "download response",
}


def _describe(frame: bytes) -> str:
    """An SDO response in words, for error messages."""
    command = frame[0] & 0xE0
    if command in (sdo.RESPONSE_SEGMENT_UPLOAD, sdo.RESPONSE_SEGMENT_DOWNLOAD):
        return f"segment response 0x{frame[0]:02X} (toggle {(frame[0] & sdo.TOGGLE_BIT) >> 4})"
    _, index, subindex = sdo.SDO_STRUCT.unpack_from(frame)
    kind = _RESPONSE_NAMES.get(command, f"response 0x{frame[0]:02X}")
    return f"{kind} for 0x{index:04X}:{subindex}"


class _Response(bytes):
    """An SDO response frame's data with the python-can timestamp of the frame (s, epoch)."""

    timestamp: float


class StrictSdoClient(SdoClient):
    """canopen's SDO client, accepting only the answer to its own request.

    canopen (2.4) takes any frame on the response COB-ID as the answer to the request in
    flight; it checks the multiplexer of an upload response only, not that of a download
    response nor of an abort, and not the toggle bit of a download segment. This client checks
    every response against the request it answers (CiA 301 §7.2.4.3): an abort or an initiate
    response must carry the multiplexer (index, sub-index) of the transfer, an upload response
    must answer an upload and a download response a download, a segment response must carry the
    toggle bit of the segment request. Anything else raises
    :class:`~rfpmt.slow_control.errors.SlowControlProtocolError` (without sending an abort, which
    would end the other client's transfer): a response that is not ours is never a result.

    ``upload_times`` keeps, per object (index, sub-index), the time of the last upload
    response that answered this client: the python-can timestamp of the CAN frame (seconds
    since the epoch: the kernel's reception time on socketcan, the daemon's on socketcand, the
    sending time on the virtual bus), or the time it reached this client where the interface
    leaves the timestamp at 0.

    Parameters
    ----------
    rx_cobid, tx_cobid : int
        CAN identifiers to the server and from it.
    od : canopen.ObjectDictionary
        The node's object dictionary.
    label : str
        The node and channel in words, for error messages.
    """

    def __init__(self, rx_cobid: int, tx_cobid: int, od: canopen.ObjectDictionary, label: str):
        super().__init__(rx_cobid, tx_cobid, od)  # type: ignore[no-untyped-call]
        self.label = label
        self._request = bytes(8)
        self._multiplexer = (0, 0)
        self.upload_times: dict[tuple[int, int], float] = {}

    def on_response(self, can_id: int, data: bytes | bytearray, timestamp: float) -> None:
        """Queue a response frame's data with its timestamp (canopen's network callback)."""
        del can_id
        response = _Response(data)
        response.timestamp = timestamp or time.time()
        self.responses.put(response)

    def request_response(self, sdo_request: bytes | bytearray) -> bytes:
        """Send a request and return its answer (see the class docstring for the checks)."""
        self._request = bytes(sdo_request)
        if self._request[0] & 0xE0 in (sdo.REQUEST_UPLOAD, sdo.REQUEST_DOWNLOAD):
            _, index, subindex = sdo.SDO_STRUCT.unpack_from(self._request)
            self._multiplexer = (index, subindex)
        return cast("bytes", super().request_response(sdo_request))  # type: ignore[no-untyped-call]

    def read_response(self) -> bytes:
        """Wait for the response, check that it answers the request; raise on an abort."""
        try:
            response: _Response = self.responses.get(block=True, timeout=self.RESPONSE_TIMEOUT)
        except queue.Empty:
            msg = "No SDO response received"
            raise SdoCommunicationError(msg) from None
        if not self._answers(response):
            index, subindex = self._multiplexer
            msg = (
                f"{self.label}: the {_describe(response)} does not answer our request "
                f"0x{self._request[0]:02X} for 0x{index:04X}:{subindex}: another client is using "
                f"the same SDO channel (give each client its own, --sdo-channel); the result of "
                f"the request is unknown"
            )
            raise SlowControlProtocolError(msg)
        if response[0] == sdo.RESPONSE_ABORTED:
            (code,) = struct.unpack_from("<L", response, 4)
            raise SdoAbortedError(code)
        if response[0] & 0xE0 in (sdo.RESPONSE_UPLOAD, sdo.RESPONSE_SEGMENT_UPLOAD):
            self.upload_times[self._multiplexer] = response.timestamp
        return response

    def _answers(self, response: bytes) -> bool:
        request = self._request[0]
        kind = response[0] & 0xE0
        multiplexer = sdo.SDO_STRUCT.unpack_from(response)[1:]
        if response[0] == sdo.RESPONSE_ABORTED:
            return multiplexer == self._multiplexer
        toggle = request & sdo.TOGGLE_BIT
        expected = {
            sdo.REQUEST_UPLOAD: (sdo.RESPONSE_UPLOAD, None),
            sdo.REQUEST_DOWNLOAD: (sdo.RESPONSE_DOWNLOAD, None),
            sdo.REQUEST_SEGMENT_UPLOAD: (sdo.RESPONSE_SEGMENT_UPLOAD, toggle),
            sdo.REQUEST_SEGMENT_DOWNLOAD: (sdo.RESPONSE_SEGMENT_DOWNLOAD, toggle),
        }.get(request & 0xE0)
        if expected is None:  # block transfers: this client never starts one
            return False
        answer, segment_toggle = expected
        if kind != answer:
            return False
        if segment_toggle is None:
            return multiplexer == self._multiplexer
        return response[0] & sdo.TOGGLE_BIT == segment_toggle

    def abort(self, abort_code: int = sdo.ABORT_GENERAL_ERROR) -> None:
        """Abort the transfer in flight, naming its multiplexer as CiA 301 requires."""
        request = bytearray(8)
        sdo.SDO_STRUCT.pack_into(request, 0, sdo.REQUEST_ABORTED, *self._multiplexer)
        struct.pack_into("<L", request, 4, abort_code)
        self.send_request(request)  # type: ignore[no-untyped-call]
        logger.info("%s: transfer aborted with code 0x%08X", self.label, abort_code)


class StrictRemoteNode(canopen.RemoteNode):
    """A remote node whose only SDO client is a strict one on the given server channel."""

    def __init__(
        self, node_id: int, od: canopen.ObjectDictionary, sdo_channel: int, label: str
    ) -> None:
        self._label = f"{label} (node {node_id}, SDO channel {sdo_channel})"
        super().__init__(node_id, od)
        # canopen made the default channel's client; a client left subscribed but never read
        # would queue every response on that channel for ever
        self.sdo_channels = []
        self.sdo = self.add_sdo(*sdo_channel_cob_ids(node_id, sdo_channel))

    def add_sdo(self, rx_cobid: int, tx_cobid: int) -> StrictSdoClient:
        """Add a (strict) SDO client channel."""
        client = StrictSdoClient(rx_cobid, tx_cobid, self.object_dictionary, self._label)
        self.sdo_channels.append(client)
        if self.has_network():
            self.network.subscribe(client.tx_cobid, client.on_response)
        return client


class TappedNetwork(canopen.Network):
    """canopen's network that also hands every frame it sends to :attr:`sent_listeners`.

    The frame goes to the listeners (``can.Listener``, e.g. a log writer) as it is handed to
    the bus, marked ``is_rx=False``, so that a log holds both directions in their order.
    """

    def __init__(self, bus: can.BusABC) -> None:
        super().__init__(bus)
        self.sent_listeners: list[can.Listener] = []

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        """Send one frame (canopen's hook for custom back-ends) and tell the listeners."""
        if not self.bus:
            msg = "Not connected to CAN bus"
            raise RuntimeError(msg)
        message = can.Message(
            timestamp=time.time(),
            arbitration_id=can_id,
            is_extended_id=can_id > 0x7FF,
            is_remote_frame=remote,
            is_rx=False,
            data=data,
        )
        for listener in list(self.sent_listeners):
            listener.on_message_received(message)
        with self.send_lock:
            self.bus.send(message)
        self.check()

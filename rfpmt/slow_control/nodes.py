"""CANopen (CiA 301) nodes for the simulated slow-control devices, and a crate that runs them.

Each device type has an EDS file shipped with the package
(:func:`~rfpmt.slow_control.object_dictionary.eds_path`): ``hv`` (node 10,
four-channel HV supply), ``rf`` (node 11, RF deflector driver) and ``env`` (node 12,
environment monitor and interlock chain). Manufacturer objects sit in 0x2000-0x5FFF, laid out
after the CiA 453 power-supply profile where it fits: one ARRAY object per quantity with
sub-index = output channel (command, status, set value, actual value, ...). Point any CANopen
master at the simulation with these EDS files, e.g. ``canopen.RemoteNode(10, eds_path("hv"))``.

A :class:`DeviceNode` is a :class:`canopen.LocalNode` whose behaviour follows CiA 301:

* NMT: boot-up message, then PRE-OPERATIONAL with heartbeat (object 0x1017). Start, stop,
  pre-operational, reset node (power-on values) and reset communication are obeyed. A STOPPED
  node answers no SDO and sends no PDO or EMCY; only OPERATIONAL nodes process PDOs.
* SDO: expedited, segmented and block-upload transfers (block download is refused with
  0x05040001), on the default channel and on
  :data:`~rfpmt.slow_control.object_dictionary.SDO_CHANNELS` additional server channels
  (objects 0x1201 ff., identifiers from
  :func:`~rfpmt.slow_control.object_dictionary.sdo_channel_cob_ids`), one per client program,
  each with its own transfer state. The detector's ratings (the model's
  ``configuration_indices``, e.g. HV 0x2030-0x2033) are accepted only in PRE-OPERATIONAL, the
  other set values (writable objects 0x2000-0x5FFF) only in OPERATIONAL (else abort
  0x08000022). Writes are checked against the EDS: read-only 0x06010002, unknown object
  0x06020000 / sub-index 0x06090011, wrong length 0x06070010, NaN 0x06090030, above
  ``HighLimit`` 0x06090031, below ``LowLimit`` 0x06090032; then against the limits the device
  holds (above a rating 0x06090031, a rating below the present value 0x06090032); and refused
  by the device in its present state 0x08000022 (e.g. HV on while interlocked). Frames that are
  not 8 bytes long are ignored.
* PDO: the mappings and COB-IDs are fixed by the EDS; the transmission type is writable. A TPDO
  of type n (1-240) goes out on every n-th SYNC. An RPDO of type 254/255 is applied at once, of
  type 0-240 at the next SYNC, through the same checks as an SDO write; a refused value applies
  nothing and sends EMCY 0x6320, a wrong length EMCY 0x8210.
* EMCY on device events (HV trip 0x2310, interlock 0x9000, MCP group held a channel 0xFF20, PLL
  unlock 0xFF10; 0x0000 when the error register 0x1001 clears). Every EMCY carries the error
  register, in which the node's own errors (0x8210, 0x6320) latch, and is entered in the
  pre-defined error field 0x1003 (newest first; write 0 to sub-index 0 to clear both).

:func:`simulated_crate` runs the three nodes on a bus; the environment's interlock chain is wired
to the HV supply's interlock input as a cable would be.
"""

# canopen's node, SDO-server and NMT classes are not annotated; subclassing them means calling them
# mypy: disable-error-code="no-untyped-call"
from __future__ import annotations

import contextlib
import functools
import logging
import math
import struct
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any, Final

import can
import canopen
from canopen.nmt import NmtSlave
from canopen.objectdictionary import ODArray, ODRecord, ODVariable
from canopen.sdo.constants import (
    BLOCK_SIZE_SPECIFIED,
    BLOCK_TRANSFER_RESPONSE,
    CRC_SUPPORTED,
    END_BLOCK_TRANSFER,
    EXPEDITED,
    INITIATE_BLOCK_TRANSFER,
    NO_MORE_BLOCKS,
    NO_MORE_DATA,
    RESPONSE_BLOCK_UPLOAD,
    SDO_STRUCT,
    SIZE_SPECIFIED,
    START_BLOCK_UPLOAD,
)
from canopen.sdo.exceptions import SdoAbortedError
from canopen.sdo.server import SdoServer
from hepunits import ms, s

from rfpmt.slow_control.bus import (
    DEFAULT_CHANNEL,
    DEFAULT_HOST,
    DEFAULT_PORT,
    NOTIFIER_CYCLE,
    open_bus,
)
from rfpmt.slow_control.devices import (
    EMCY_RESET,
    ERROR_GENERIC,
    Clock,
    DeviceModel,
    Environment,
    HvSupply,
    Number,
    RfDriver,
    SimulatedClock,
    WallClock,
)
from rfpmt.slow_control.errors import DeviceStateError, DeviceValueError, SetValueLimitError
from rfpmt.slow_control.object_dictionary import (
    DEVICE_NODE_IDS,
    MANUFACTURER_RANGE,
    SDO_CHANNELS,
    PdoMapping,
    device_defaults,
    is_count,
    load_object_dictionary,
    pdo_mappings,
    sdo_channel_cob_ids,
)

__all__ = [
    "ABORT_BLOCK_SIZE",
    "ABORT_COMMAND",
    "ABORT_LENGTH",
    "ABORT_NO_DATA",
    "ABORT_RANGE",
    "ABORT_READ_ONLY",
    "ABORT_SEQUENCE",
    "ABORT_STATE",
    "ABORT_SUBINDEX",
    "ABORT_TOO_HIGH",
    "ABORT_TOO_LOW",
    "EMCY_PARAMETER",
    "EMCY_PDO_LENGTH",
    "ERROR_COMMUNICATION",
    "ERROR_HISTORY",
    "SEGMENT",
    "SYNC_COB_ID",
    "DeviceNode",
    "SimulatedCrate",
    "simulated_crate",
]

logger = logging.getLogger(__name__)

SYNC_COB_ID: Final[int] = 0x80

ABORT_COMMAND: Final[int] = 0x05040001
ABORT_BLOCK_SIZE: Final[int] = 0x05040002
ABORT_SEQUENCE: Final[int] = 0x05040003
ABORT_READ_ONLY: Final[int] = 0x06010002
ABORT_LENGTH: Final[int] = 0x06070010
ABORT_SUBINDEX: Final[int] = 0x06090011
ABORT_RANGE: Final[int] = 0x06090030
ABORT_TOO_HIGH: Final[int] = 0x06090031
ABORT_TOO_LOW: Final[int] = 0x06090032
ABORT_STATE: Final[int] = 0x08000022
ABORT_NO_DATA: Final[int] = 0x08000024

EMCY_PDO_LENGTH: Final[int] = 0x8210
EMCY_PARAMETER: Final[int] = 0x6320
#: error register bit 4 (CiA 301): communication error
ERROR_COMMUNICATION: Final[int] = 0x10
#: length of the pre-defined error field 0x1003 (EMCY history, newest first)
ERROR_HISTORY: Final[int] = 8
#: segment payload of SDO block and segmented transfers (bytes)
SEGMENT: Final[int] = 7


_MODELS: Final[dict[str, type[DeviceModel]]] = {"hv": HvSupply, "rf": RfDriver, "env": Environment}


class _DeviceSdoServer(SdoServer):
    """canopen's SDO server, made strict (NMT gating, frame length, checks at initiate), with
    SDO block upload (CiA 301 7.2.4.3.13 ff.).

    Parameters
    ----------
    node : DeviceNode
        The node whose object dictionary it serves.
    node_id, channel : int
        Node ID and SDO channel (identifiers from
        :func:`~rfpmt.slow_control.object_dictionary.sdo_channel_cob_ids`).
    """

    def __init__(self, node: DeviceNode, node_id: int, channel: int) -> None:
        super().__init__(*sdo_channel_cob_ids(node_id, channel), node)
        self._index = 0
        self._subindex = 0
        self._block: _BlockUpload | None = None

    def on_request(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self._node.nmt.state == "STOPPED" or len(data) != 8:
            return
        super().on_request(can_id, data, timestamp)

    def init_download(self, request: bytearray) -> None:
        command, index, subindex = SDO_STRUCT.unpack_from(request)
        self._index, self._subindex = index, subindex
        self._buffer = None
        self._block = None  # a new transfer ends any block upload in progress
        obj = self._node._find_object(index, subindex)
        if not obj.writable:
            raise SdoAbortedError(ABORT_READ_ONLY)
        if command & SIZE_SPECIFIED and obj.fixed_size:
            if command & EXPEDITED:
                size = 4 - ((command >> 2) & 3)
            else:
                (size,) = struct.unpack_from("<L", request, 4)
            if size != len(obj) // 8:
                raise SdoAbortedError(ABORT_LENGTH)
        super().init_download(request)

    def segmented_download(self, command: int, request: bytearray) -> None:
        if self._buffer is None:
            raise SdoAbortedError(ABORT_COMMAND)
        try:
            super().segmented_download(command, request)
        finally:
            if command & NO_MORE_DATA:
                self._buffer = None

    def segmented_upload(self, command: int) -> None:
        if not self._buffer:
            raise SdoAbortedError(ABORT_COMMAND)
        super().segmented_upload(command)

    def abort(self, abort_code: int = 0x08000000) -> None:
        self._buffer = None
        self._block = None
        super().abort(abort_code)

    def request_aborted(self, data: bytearray) -> None:
        self._block = None
        super().request_aborted(data)

    def block_upload(self, data: bytearray) -> None:
        subcommand = data[0] & 0x03
        block = self._block
        if subcommand == INITIATE_BLOCK_TRANSFER:
            self._init_block_upload(data)
        elif block is None or subcommand != block.expected:
            raise SdoAbortedError(ABORT_COMMAND)
        elif subcommand == START_BLOCK_UPLOAD:
            self._send_block(block)
        elif subcommand == BLOCK_TRANSFER_RESPONSE:
            self._acknowledged(block, ackseq=data[1], blksize=data[2])
        else:  # END_BLOCK_TRANSFER from the client: done
            self._block = None

    def _init_block_upload(self, request: bytearray) -> None:
        command, index, subindex = SDO_STRUCT.unpack_from(request)
        self._index, self._subindex = index, subindex
        self._block = None
        blksize, threshold = request[4], request[5]
        if not 1 <= blksize <= 127:
            raise SdoAbortedError(ABORT_BLOCK_SIZE)
        payload = bytes(self._node.get_data(index, subindex, check_readable=True))
        if not payload:
            raise SdoAbortedError(ABORT_NO_DATA)
        if len(payload) <= threshold:  # protocol switch: the client accepts a plain upload
            self.init_upload(request)
            return
        crc = bool(command & CRC_SUPPORTED)
        self._block = _BlockUpload(payload, blksize, crc)
        response = bytearray(8)
        flags = RESPONSE_BLOCK_UPLOAD | BLOCK_SIZE_SPECIFIED | (CRC_SUPPORTED if crc else 0)
        SDO_STRUCT.pack_into(response, 0, flags, index, subindex)
        struct.pack_into("<L", response, 4, len(payload))
        self.send_response(response)

    def _send_block(self, block: _BlockUpload) -> None:
        block.sent = min(block.blksize, -(-(len(block.payload) - block.position) // SEGMENT))
        for seqno in range(1, block.sent + 1):
            start = block.position + (seqno - 1) * SEGMENT
            chunk = block.payload[start : start + SEGMENT]
            last = start + SEGMENT >= len(block.payload)
            self.send_response(
                bytes([seqno | (NO_MORE_BLOCKS if last else 0)]) + chunk.ljust(7, b"\0")
            )
        block.expected = BLOCK_TRANSFER_RESPONSE

    def _acknowledged(self, block: _BlockUpload, ackseq: int, blksize: int) -> None:
        if ackseq > block.sent:
            raise SdoAbortedError(ABORT_SEQUENCE)
        if not 1 <= blksize <= 127:
            raise SdoAbortedError(ABORT_BLOCK_SIZE)
        block.position = min(len(block.payload), block.position + ackseq * SEGMENT)
        block.blksize = blksize
        if block.position < len(block.payload):  # more to send, or segments to repeat
            self._send_block(block)
            return
        unused = -len(block.payload) % SEGMENT
        crc = 0
        if block.crc:
            calculator = self.crc_cls()
            calculator.process(block.payload)
            crc = calculator.final()
        response = bytearray(8)
        command = RESPONSE_BLOCK_UPLOAD | unused << 2 | END_BLOCK_TRANSFER
        struct.pack_into("<BH", response, 0, command, crc)
        self.send_response(response)
        block.expected = END_BLOCK_TRANSFER


@dataclass
class _BlockUpload:
    """State of one SDO block upload: the data, what the client acknowledged, what comes next."""

    payload: bytes
    blksize: int
    crc: bool
    position: int = 0  # bytes acknowledged by the client
    sent: int = 0  # segments sent in the present block
    expected: int = START_BLOCK_UPLOAD  # client subcommand expected next


class _DeviceNmt(NmtSlave):
    """NMT slave that validates frames and boots back to PRE-OPERATIONAL after a reset."""

    def on_command(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if len(data) != 2 or data[1] not in (0, self.id):
            return
        command = data[0]
        if command in (0x81, 0x82):
            self._local_node.reset(application=command == 0x81)
            self.send_command(command)  # INITIALISING: sends the boot-up message
            self.send_command(0x80)  # PRE-OPERATIONAL: starts the heartbeat
        elif command in (0x01, 0x02, 0x80):
            super().on_command(can_id, data, timestamp)


class DeviceNode(canopen.LocalNode):
    """A simulated device as a CANopen node (see the module docstring for the behaviour).

    Parameters
    ----------
    device : {"hv", "rf", "env"}
        Device type; selects the EDS and the model.
    clock : Clock
        Time source of the model.
    node_id : int, optional
        Node ID (default: :data:`~rfpmt.slow_control.object_dictionary.DEVICE_NODE_IDS`).
    """

    def __init__(self, device: str, clock: Clock, node_id: int | None = None) -> None:
        node_id = DEVICE_NODE_IDS[device] if node_id is None else node_id
        od = load_object_dictionary(device, node_id)
        super().__init__(node_id, od)
        self.device = device
        self.clock = clock
        self.model: DeviceModel = _MODELS[device](device_defaults(od))
        self.sdo = _DeviceSdoServer(self, node_id, 0)
        #: the additional SDO servers, channel k at index k - 1 (objects 0x1201 ff.)
        self.sdo_channels = [
            _DeviceSdoServer(self, node_id, channel) for channel in range(1, SDO_CHANNELS + 1)
        ]
        self._error_history: list[int] = []
        self._latched_errors = 0
        self.nmt = _DeviceNmt(node_id, self)
        self._write_callbacks = [self._on_write, self.nmt.on_write]
        self.add_read_callback(self._on_read)
        self.tpdos = pdo_mappings(od, transmit=True)
        self.rpdos = pdo_mappings(od, transmit=False)
        self._rpdo_callbacks = [functools.partial(self._on_rpdo, pdo) for pdo in self.rpdos]
        self._pending: list[tuple[PdoMapping, bytes]] = []
        self._pdo_lock = threading.Lock()
        self.sync_count = 0
        self.model.add_emcy_listener(self._on_emcy)

    # -- network -------------------------------------------------------------------------------

    def associate_network(self, network: canopen.Network) -> None:
        super().associate_network(network)
        for server in self.sdo_channels:
            server.network = network
            network.subscribe(server.rx_cobid, server.on_request)
        network.subscribe(SYNC_COB_ID, self._on_sync)
        for pdo, callback in zip(self.rpdos, self._rpdo_callbacks, strict=True):
            network.subscribe(pdo.cob_id, callback)

    def remove_network(self) -> None:
        if not self.has_network():
            return
        self.nmt.stop_heartbeat()
        self.network.unsubscribe(SYNC_COB_ID, self._on_sync)
        for server in self.sdo_channels:
            self.network.unsubscribe(server.rx_cobid, server.on_request)
            server.network = canopen.network._UNINITIALIZED_NETWORK
        for pdo, callback in zip(self.rpdos, self._rpdo_callbacks, strict=True):
            self.network.unsubscribe(pdo.cob_id, callback)
        super().remove_network()

    def boot(self, heartbeat_time: float | None = None) -> None:
        """Send the boot-up message and enter PRE-OPERATIONAL (heartbeat ``heartbeat_time`` ns)."""
        if heartbeat_time is not None:
            self.set_data(0x1017, 0, struct.pack("<H", round(heartbeat_time / ms)))
        self.nmt.send_command(0x81)
        self.nmt.send_command(0x80)

    def reset(self, application: bool) -> None:
        """NMT reset: node (``application=True``, power-on values) or communication only."""
        with self._pdo_lock:
            self._pending.clear()
            self.sync_count = 0
        if application:
            self.data_store.clear()
            self._error_history.clear()
            self._latched_errors = 0
            self.model.reset()
        else:
            for index in [i for i in self.data_store if i < 0x2000]:
                del self.data_store[index]

    # -- object access ----------------------------------------------------------------------------

    def _find_object(self, index: int, subindex: int) -> ODVariable:
        # canopen invents any sub-index 1-255 of an ARRAY; only those in the EDS exist here
        entry = self.object_dictionary.get(index, None)
        if isinstance(entry, ODArray | ODRecord) and subindex not in entry.subindices:
            raise SdoAbortedError(ABORT_SUBINDEX)
        return super()._find_object(index, subindex)  # type: ignore[no-any-return]

    @property
    def error_register(self) -> int:
        """Error register (object 0x1001): the model's bits and the node's latched ones."""
        return self.model.error_register | self._latched_errors

    def _on_read(self, index: int, subindex: int, od: ODVariable, **_: Any) -> Number | None:
        if index == 0x1001:
            return self.error_register
        if index == 0x1003:
            if subindex == 0:
                return len(self._error_history)
            if subindex > len(self._error_history):
                raise SdoAbortedError(ABORT_NO_DATA)
            return self._error_history[subindex - 1]
        if index in self.model.indices and not is_count(od):
            return self.model.read_at(self.clock.now(), index, subindex)
        return None

    def check_write(self, index: int, subindex: int, od: ODVariable, data: bytes) -> object:
        """Validate a write (EDS range, NMT state, the device's limits); return the value.

        Raises
        ------
        canopen.SdoAbortedError
            With the CiA 301 abort code of the first check that fails: the EDS range, then
            the NMT state (ratings in PRE-OPERATIONAL only, other set values in OPERATIONAL
            only), then the limits the device holds and its present state
            (:meth:`DeviceModel.check`: 0x06090031/0x06090032, 0x08000022).
        """
        value = od.decode_raw(data)
        code = None
        nan = isinstance(value, float) and math.isnan(value)
        if nan or (index == 0x1003 and value != 0):  # 0x1003: only 0 (clear the history)
            code = ABORT_RANGE
        elif isinstance(value, int | float) and od.max is not None and value > od.max:
            code = ABORT_TOO_HIGH
        elif isinstance(value, int | float) and od.min is not None and value < od.min:
            code = ABORT_TOO_LOW
        if code is not None:
            self.model.refuse_input(index, subindex)
            raise SdoAbortedError(code)
        if index in self.model.configuration_indices:
            if self.nmt.state != "PRE-OPERATIONAL":
                raise SdoAbortedError(ABORT_STATE)
        elif index in MANUFACTURER_RANGE and self.nmt.state != "OPERATIONAL":
            raise SdoAbortedError(ABORT_STATE)
        if isinstance(value, int | float):
            try:
                self.model.check(index, subindex, value)
            except SetValueLimitError as error:
                logger.info("node %d refused 0x%04X:%d: %s", self.id, index, subindex, error)
                self.model.refuse_input(index, subindex)
                raise SdoAbortedError(_limit_abort(error)) from error
            except DeviceStateError as error:
                logger.info("node %d refused 0x%04X:%d: %s", self.id, index, subindex, error)
                raise SdoAbortedError(ABORT_STATE) from error
        return value

    def _on_write(self, index: int, subindex: int, od: ODVariable, data: bytes, **_: Any) -> None:
        value = self.check_write(index, subindex, od, data)
        if index == 0x1003:
            self._clear_errors()
        if index in self.model.indices and isinstance(value, int | float):
            try:
                self.model.write_at(self.clock.now(), index, subindex, value)
            except DeviceStateError as error:
                logger.info("node %d refused 0x%04X:%d: %s", self.id, index, subindex, error)
                raise SdoAbortedError(ABORT_STATE) from error
            except SetValueLimitError as error:  # the model moved on since check_write
                logger.info("node %d refused 0x%04X:%d: %s", self.id, index, subindex, error)
                raise SdoAbortedError(_limit_abort(error)) from error

    # -- PDO, SYNC, EMCY ---------------------------------------------------------------------------

    def transmission_type(self, pdo: PdoMapping) -> int:
        """Present transmission type of a PDO (object 0x14xx/0x18xx sub-index 2)."""
        return int(self.get_data(pdo.parameter_index, 2)[0])

    def _on_sync(self, can_id: int, data: bytearray, timestamp: float) -> None:
        del can_id, timestamp
        if self.nmt.state != "OPERATIONAL" or len(data) > 1:
            return
        with self.model.lock:
            self.model.advance_to(self.clock.now())
            with self._pdo_lock:
                self.sync_count += 1
                pending, self._pending = self._pending, []
                count = self.sync_count
            for pdo, payload in pending:
                self._apply_rpdo(pdo, payload)
            for tpdo in self.tpdos:
                if count % max(1, self.transmission_type(tpdo)) == 0:
                    frame = b"".join(self.get_data(i, sub) for i, sub, _ in tpdo.entries)
                    self.network.send_message(tpdo.cob_id, frame)

    def _on_rpdo(self, pdo: PdoMapping, can_id: int, data: bytearray, timestamp: float) -> None:
        del can_id, timestamp
        if self.nmt.state != "OPERATIONAL":
            return
        if len(data) != pdo.size:
            self._on_emcy(EMCY_PDO_LENGTH, bytes([pdo.number]))
            return
        if self.transmission_type(pdo) >= 254:
            self._apply_rpdo(pdo, bytes(data))
        else:
            with self._pdo_lock:
                self._pending.append((pdo, bytes(data)))

    def _apply_rpdo(self, pdo: PdoMapping, data: bytes) -> None:
        pieces = pdo.split(data)
        try:
            for index, subindex, raw in pieces:
                self.check_write(index, subindex, self._find_object(index, subindex), raw)
            for index, subindex, raw in pieces:
                self.set_data(index, subindex, raw, check_writable=True)
        except SdoAbortedError as error:
            logger.info("node %d refused RPDO%d: %s", self.id, pdo.number, error)
            self._on_emcy(EMCY_PARAMETER, bytes([pdo.number]))

    def _on_emcy(self, code: int, data: bytes) -> None:
        """Send an EMCY with the present error register; note it in the error field 0x1003."""
        if code in (EMCY_PDO_LENGTH, EMCY_PARAMETER):  # the node's own errors latch
            self._latched_errors |= ERROR_GENERIC
            if code == EMCY_PDO_LENGTH:
                self._latched_errors |= ERROR_COMMUNICATION
        if code == EMCY_RESET:
            if self.error_register != 0:
                return  # the model's errors cleared, the node's latched ones not yet
        else:
            self._error_history.insert(0, code | (data[0] << 16 if data else 0))
            del self._error_history[ERROR_HISTORY:]
        if self.has_network() and self.nmt.state != "STOPPED":
            self.emcy.send(code, self.error_register, data)

    def _clear_errors(self) -> None:
        """Written 0 to 0x1003:0: forget the history and the latched errors."""
        self._error_history.clear()
        latched, self._latched_errors = self._latched_errors, 0
        if latched and self.error_register == 0:
            self._on_emcy(EMCY_RESET, b"")


def _limit_abort(error: SetValueLimitError) -> int:
    """CiA 301 abort code of a value beyond a limit the device holds."""
    return ABORT_TOO_HIGH if error.too_high else ABORT_TOO_LOW


class SimulatedCrate:
    """The three device nodes on one bus; returned by :func:`simulated_crate`.

    Attributes
    ----------
    nodes : dict of str to DeviceNode
        ``"hv"``, ``"rf"``, ``"env"``.
    clock : Clock
        Their common time source.
    network : canopen.Network
        The crate's side of the bus.
    """

    def __init__(self, network: canopen.Network, clock: Clock, nodes: dict[str, DeviceNode]):
        self.network = network
        self.clock = clock
        self.nodes = nodes

    @property
    def hv(self) -> HvSupply:
        """The HV supply model."""
        model = self.nodes["hv"].model
        assert isinstance(model, HvSupply)
        return model

    @property
    def rf(self) -> RfDriver:
        """The RF driver model."""
        model = self.nodes["rf"].model
        assert isinstance(model, RfDriver)
        return model

    @property
    def env(self) -> Environment:
        """The environment monitor model."""
        model = self.nodes["env"].model
        assert isinstance(model, Environment)
        return model

    def update(self) -> None:
        """Bring every model to the clock's present time (environment first: it drives HV)."""
        now = self.clock.now()
        for device in ("env", "hv", "rf"):
            self.nodes[device].model.advance_to(now)

    def advance(self, duration: float) -> None:
        """Advance a simulated clock by ``duration`` (ns) and update the models.

        Raises
        ------
        DeviceValueError
            If the crate runs on the wall clock.
        """
        if not isinstance(self.clock, SimulatedClock):
            msg = "advance() needs a crate on a SimulatedClock; this one runs on the wall clock"
            raise DeviceValueError(msg)
        self.clock.advance(duration)
        self.update()

    def disconnect(self, device: str) -> None:
        """Take one node off the bus (its heartbeat stops), as if its cable were pulled."""
        self.nodes[device].remove_network()


@contextlib.contextmanager
def simulated_crate(
    channel: str = DEFAULT_CHANNEL,
    interface: str = "virtual",
    *,
    clock: Clock | None = None,
    heartbeat_time: float = 100 * ms,
    host: str = DEFAULT_HOST,
    port: int = DEFAULT_PORT,
    tick: float = 10 * ms,
    bus: can.BusABC | None = None,
) -> Iterator[SimulatedCrate]:
    """Run the HV supply (node 10), RF driver (11) and environment monitor (12) on a bus.

    The nodes boot into PRE-OPERATIONAL with the given heartbeat; a master starts them with NMT.
    Everything stops when the context exits.

    Parameters
    ----------
    channel : str
        Bus channel (virtual bus name, socketcand bus, or SocketCAN interface).
    interface : {"virtual", "socketcand", "socketcan"}
        python-can back-end (see :func:`rfpmt.slow_control.bus.open_bus`).
    clock : Clock, optional
        :class:`SimulatedClock` for tests (advance with :meth:`SimulatedCrate.advance`);
        default a :class:`WallClock` with a thread updating the models every ``tick``.
    heartbeat_time : float
        Producer heartbeat period (ns) written to object 0x1017 before boot.
    host, port : str, int
        socketcand broker address (loopback only).
    tick : float
        Model update period (ns) on the wall clock.
    bus : can.BusABC, optional
        An already open bus to use instead of opening one (it is shut down on exit).

    Yields
    ------
    SimulatedCrate

    Examples
    --------
    >>> from hepunits import ms
    >>> with simulated_crate("crate-doc", clock=SimulatedClock(), heartbeat_time=20 * ms) as crate:
    ...     sorted(crate.nodes), crate.hv.channel_number("MCP-in")
    (['env', 'hv', 'rf'], 2)
    """
    bus = open_bus(interface, channel, host=host, port=port) if bus is None else bus
    network = canopen.Network(bus)
    network.NOTIFIER_CYCLE = NOTIFIER_CYCLE
    network.connect()
    clock = WallClock() if clock is None else clock
    stop = threading.Event()
    driver = None
    try:
        nodes = {device: DeviceNode(device, clock) for device in DEVICE_NODE_IDS}
        crate = SimulatedCrate(network, clock, nodes)
        nodes["env"].model.add_chain_listener(crate.hv.set_interlock)  # type: ignore[attr-defined]
        crate.update()
        for device, node in nodes.items():
            network[DEVICE_NODE_IDS[device]] = node
            node.boot(heartbeat_time)
        if isinstance(clock, WallClock):
            driver = threading.Thread(
                target=_drive, args=(crate, stop, tick), name="crate-clock", daemon=True
            )
            driver.start()
        yield crate
    finally:
        stop.set()
        if driver is not None:
            driver.join(timeout=2.0)
        for node in network.values():
            if isinstance(node, DeviceNode):
                node.nmt.stop_heartbeat()
        network.disconnect()


def _drive(crate: SimulatedCrate, stop: threading.Event, tick: float) -> None:
    while not stop.wait(tick / s):
        crate.update()

"""CANopen (CiA 301) nodes for the simulated slow-control devices, and a crate that runs them.

Each device type has an EDS file shipped with the package (:func:`eds_path`): ``hv`` (node 10,
four-channel HV supply), ``rf`` (node 11, RF deflector driver) and ``env`` (node 12,
environment monitor and interlock chain). Manufacturer objects sit in 0x2000-0x5FFF, laid out
after the CiA 453 power-supply profile where it fits: one ARRAY object per quantity with
sub-index = output channel (command, status, set value, actual value, ...). Point any CANopen
master at the simulation with these EDS files, e.g. ``canopen.RemoteNode(10, eds_path("hv"))``.

A :class:`DeviceNode` is a :class:`canopen.LocalNode` whose behaviour follows CiA 301:

* NMT: boot-up message, then PRE-OPERATIONAL with heartbeat (object 0x1017). Start, stop,
  pre-operational, reset node (power-on values) and reset communication are obeyed. A STOPPED
  node answers no SDO and sends no PDO or EMCY; only OPERATIONAL nodes process PDOs.
* SDO: expedited and segmented transfers. Set values (writable objects 0x2000-0x5FFF) are
  accepted only in OPERATIONAL (else abort 0x08000022). Writes are checked against the EDS:
  read-only 0x06010002, unknown object 0x06020000 / sub-index 0x06090011, wrong length
  0x06070010, NaN 0x06090030, above ``HighLimit`` 0x06090031, below ``LowLimit`` 0x06090032, and
  refused by the device in its present state 0x08000022 (e.g. HV on while interlocked). Frames
  that are not 8 bytes long are ignored.
* PDO: the mappings and COB-IDs are fixed by the EDS; the transmission type is writable. A TPDO
  of type n (1-240) goes out on every n-th SYNC. An RPDO of type 254/255 is applied at once, of
  type 0-240 at the next SYNC, through the same checks as an SDO write; a refused value applies
  nothing and sends EMCY 0x6320, a wrong length EMCY 0x8210.
* EMCY on device events (HV trip 0x2310, interlock 0x9000, PLL unlock 0xFF10; 0x0000 when the
  error register 0x1001 clears).

:func:`simulated_crate` runs the three nodes on a bus; the environment's interlock chain is wired
to the HV supply's interlock input as a cable would be.
"""

# canopen's node, SDO-server and NMT classes are not annotated; subclassing them means calling them
# mypy: disable-error-code="no-untyped-call"
from __future__ import annotations

import configparser
import contextlib
import functools
import importlib.resources
import logging
import math
import re
import struct
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import can
import canopen
from canopen.nmt import NmtSlave
from canopen.objectdictionary import ODArray, ODRecord, ODVariable, datatypes
from canopen.sdo.constants import EXPEDITED, NO_MORE_DATA, SDO_STRUCT, SIZE_SPECIFIED
from canopen.sdo.exceptions import SdoAbortedError
from canopen.sdo.server import SdoServer
from hepunits import ms, s

from rfpmt.firmware_models.can_bus import DEFAULT_CHANNEL, DEFAULT_HOST, DEFAULT_PORT, open_bus
from rfpmt.firmware_models.can_devices import (
    Clock,
    DeviceModel,
    Environment,
    HvSupply,
    Number,
    ObjectKey,
    RfDriver,
    SimulatedClock,
    WallClock,
)
from rfpmt.firmware_models.errors import DeviceStateError, FirmwareValueError

logger = logging.getLogger(__name__)

DEVICE_NODE_IDS: Final[dict[str, int]] = {"hv": 10, "rf": 11, "env": 12}
MANUFACTURER_RANGE: Final[range] = range(0x2000, 0x6000)
SYNC_COB_ID: Final[int] = 0x80
#: receive-loop period (s) of the python-can notifiers: bounds how long a shutdown waits
NOTIFIER_CYCLE: Final[float] = 0.05

ABORT_COMMAND: Final[int] = 0x05040001
ABORT_READ_ONLY: Final[int] = 0x06010002
ABORT_LENGTH: Final[int] = 0x06070010
ABORT_SUBINDEX: Final[int] = 0x06090011
ABORT_RANGE: Final[int] = 0x06090030
ABORT_TOO_HIGH: Final[int] = 0x06090031
ABORT_TOO_LOW: Final[int] = 0x06090032
ABORT_STATE: Final[int] = 0x08000022

EMCY_PDO_LENGTH: Final[int] = 0x8210
EMCY_PARAMETER: Final[int] = 0x6320

_MODELS: Final[dict[str, type[DeviceModel]]] = {"hv": HvSupply, "rf": RfDriver, "env": Environment}
_SECTION: Final = re.compile(r"^([0-9A-Fa-f]{4})(?:sub([0-9A-Fa-f]+))?$")


def eds_path(device: str) -> Path:
    """Path of the EDS file of ``device`` (``"hv"``, ``"rf"`` or ``"env"``).

    Raises
    ------
    FirmwareValueError
        For an unknown device.
    """
    if device not in DEVICE_NODE_IDS:
        msg = f"device={device!r} is not known; use one of {sorted(DEVICE_NODE_IDS)}"
        raise FirmwareValueError(msg)
    resource = importlib.resources.files("rfpmt.firmware_models").joinpath(f"eds/{device}.eds")
    return Path(str(resource))


@functools.cache
def eds_limits(device: str) -> dict[ObjectKey, tuple[Number | None, Number | None]]:
    """``LowLimit``/``HighLimit`` of every object of an EDS that has one, as numbers.

    canopen's EDS reader skips limits of REAL32/REAL64 objects; this reads them all.
    """
    parser = configparser.RawConfigParser(inline_comment_prefixes=(";",))
    parser.optionxform = str  # type: ignore[assignment,method-assign]
    parser.read(eds_path(device))
    limits: dict[ObjectKey, tuple[Number | None, Number | None]] = {}
    for section in parser.sections():
        match = _SECTION.match(section)
        if match is None:
            continue
        low = parser.get(section, "LowLimit", fallback=None)
        high = parser.get(section, "HighLimit", fallback=None)
        if low is None and high is None:
            continue
        key = (int(match.group(1), 16), int(match.group(2) or "0", 16))
        limits[key] = (_number(low), _number(high))
    return limits


def _number(text: str | None) -> Number | None:
    if text is None:
        return None
    try:
        return int(text, 0)
    except ValueError:
        return float(text)


def load_object_dictionary(device: str, node_id: int | None = None) -> canopen.ObjectDictionary:
    """Import a device's EDS for ``node_id`` (default: its crate node ID) with all limits set."""
    node_id = DEVICE_NODE_IDS[device] if node_id is None else node_id
    od = canopen.import_od(str(eds_path(device)), node_id)
    for (index, subindex), (low, high) in eds_limits(device).items():
        var = _variable(od, index, subindex)
        if var.data_type in datatypes.FLOAT_TYPES:
            # compare in the object's own precision: 1e-3 as REAL32 is 1.0000000475e-3
            var.min, var.max = (_as_stored(var, limit) for limit in (low, high))  # type: ignore[assignment]
    return od


def _as_stored(var: ODVariable, value: Number | None) -> Number | None:
    """``value`` rounded to the precision of ``var``'s data type."""
    return None if value is None else var.decode_raw(var.encode_raw(value))  # type: ignore[return-value]


def _variable(od: canopen.ObjectDictionary, index: int, subindex: int) -> ODVariable:
    entry = od[index]
    return entry if isinstance(entry, ODVariable) else entry[subindex]


def iter_variables(od: canopen.ObjectDictionary) -> Iterator[ODVariable]:
    """Every variable of an object dictionary, sub-indices of arrays and records included."""
    for index in sorted(od.indices):
        entry = od[index]
        if isinstance(entry, ODRecord | ODArray):
            yield from (entry[sub] for sub in sorted(entry.subindices))
        else:
            yield entry


@dataclass(frozen=True)
class PdoMapping:
    """One PDO as the EDS fixes it.

    Attributes
    ----------
    number : int
        PDO number (1 for TPDO1/RPDO1).
    parameter_index : int
        Index of its communication parameter record (0x14xx or 0x18xx).
    cob_id : int
        CAN identifier.
    entries : tuple of (index, subindex, bits)
        Mapped objects in frame order.
    """

    number: int
    parameter_index: int
    cob_id: int
    entries: tuple[tuple[int, int, int], ...]

    @property
    def size(self) -> int:
        """Frame length in bytes."""
        return sum(bits for _, _, bits in self.entries) // 8

    def split(self, data: bytes) -> list[tuple[int, int, bytes]]:
        """Cut a frame into ``(index, subindex, raw bytes)`` per mapped object."""
        pieces, offset = [], 0
        for index, subindex, bits in self.entries:
            pieces.append((index, subindex, bytes(data[offset : offset + bits // 8])))
            offset += bits // 8
        return pieces


def pdo_mappings(od: canopen.ObjectDictionary, transmit: bool) -> list[PdoMapping]:
    """The TPDOs (``transmit=True``) or RPDOs of an object dictionary, from its defaults."""
    parameter_base, mapping_base = (0x1800, 0x1A00) if transmit else (0x1400, 0x1600)
    mappings = []
    for number in range(512):
        if parameter_base + number not in od:
            break
        mapping = _record(od, mapping_base + number)
        entries = []
        for sub in range(1, int(mapping[0].default or 0) + 1):
            value = int(mapping[sub].default or 0)
            entries.append((value >> 16, (value >> 8) & 0xFF, value & 0xFF))
        cob_id = int(_record(od, parameter_base + number)[1].default or 0) & 0x1FFFFFFF
        mappings.append(PdoMapping(number + 1, parameter_base + number, cob_id, tuple(entries)))
    return mappings


def _record(od: canopen.ObjectDictionary, index: int) -> ODRecord | ODArray:
    entry = od[index]
    if not isinstance(entry, ODRecord | ODArray):
        msg = f"object 0x{index:04X} of the EDS is not a record"
        raise FirmwareValueError(msg)
    return entry


def device_defaults(od: canopen.ObjectDictionary) -> dict[ObjectKey, Number]:
    """``DefaultValue`` of every manufacturer object (the devices' power-on values)."""
    return {
        (var.index, var.subindex): var.default
        for var in iter_variables(od)
        if var.index in MANUFACTURER_RANGE and var.default is not None and not _is_count(var)
    }


class _DeviceSdoServer(SdoServer):
    """canopen's SDO server, made strict: NMT gating, frame length, checks at initiate."""

    def __init__(self, node: DeviceNode, node_id: int) -> None:
        super().__init__(0x600 + node_id, 0x580 + node_id, node)
        self._index = 0
        self._subindex = 0

    def on_request(self, can_id: int, data: bytearray, timestamp: float) -> None:
        if self._node.nmt.state == "STOPPED" or len(data) != 8:
            return
        super().on_request(can_id, data, timestamp)

    def init_download(self, request: bytearray) -> None:
        command, index, subindex = SDO_STRUCT.unpack_from(request)
        self._index, self._subindex = index, subindex
        self._buffer = None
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
        super().abort(abort_code)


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
        Node ID (default: :data:`DEVICE_NODE_IDS`).
    """

    def __init__(self, device: str, clock: Clock, node_id: int | None = None) -> None:
        node_id = DEVICE_NODE_IDS[device] if node_id is None else node_id
        od = load_object_dictionary(device, node_id)
        super().__init__(node_id, od)
        self.device = device
        self.clock = clock
        self.model: DeviceModel = _MODELS[device](device_defaults(od))
        self.sdo = _DeviceSdoServer(self, node_id)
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
        network.subscribe(SYNC_COB_ID, self._on_sync)
        for pdo, callback in zip(self.rpdos, self._rpdo_callbacks, strict=True):
            network.subscribe(pdo.cob_id, callback)

    def remove_network(self) -> None:
        if not self.has_network():
            return
        self.nmt.stop_heartbeat()
        self.network.unsubscribe(SYNC_COB_ID, self._on_sync)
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

    def _on_read(self, index: int, subindex: int, od: ODVariable, **_: Any) -> Number | None:
        if index == 0x1001:
            return self.model.error_register
        if index in self.model.indices and not _is_count(od):
            return self.model.read_at(self.clock.now(), index, subindex)
        return None

    def check_write(self, index: int, subindex: int, od: ODVariable, data: bytes) -> object:
        """Validate a write against the EDS and the NMT state; return the decoded value.

        Raises
        ------
        canopen.SdoAbortedError
            With the CiA 301 abort code of the first check that fails.
        """
        value = od.decode_raw(data)
        code = None
        if isinstance(value, float) and math.isnan(value):
            code = ABORT_RANGE
        elif isinstance(value, int | float) and od.max is not None and value > od.max:
            code = ABORT_TOO_HIGH
        elif isinstance(value, int | float) and od.min is not None and value < od.min:
            code = ABORT_TOO_LOW
        if code is not None:
            self.model.refuse_input(index, subindex)
            raise SdoAbortedError(code)
        if index in MANUFACTURER_RANGE and self.nmt.state != "OPERATIONAL":
            raise SdoAbortedError(ABORT_STATE)
        return value

    def _on_write(self, index: int, subindex: int, od: ODVariable, data: bytes, **_: Any) -> None:
        value = self.check_write(index, subindex, od, data)
        if index in self.model.indices and isinstance(value, int | float):
            try:
                self.model.write_at(self.clock.now(), index, subindex, value)
            except DeviceStateError as error:
                logger.info("node %d refused 0x%04X:%d: %s", self.id, index, subindex, error)
                raise SdoAbortedError(ABORT_STATE) from error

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
        if self.has_network() and self.nmt.state != "STOPPED":
            self.emcy.send(code, self.model.error_register, data)


def _is_count(od: ODVariable) -> bool:
    """True for sub-index 0 (number of entries) of an array or record."""
    return od.subindex == 0 and isinstance(od.parent, ODArray | ODRecord)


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
        FirmwareValueError
            If the crate runs on the wall clock.
        """
        if not isinstance(self.clock, SimulatedClock):
            msg = "advance() needs a crate on a SimulatedClock; this one runs on the wall clock"
            raise FirmwareValueError(msg)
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
        python-can back-end (see :func:`rfpmt.firmware_models.can_bus.open_bus`).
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

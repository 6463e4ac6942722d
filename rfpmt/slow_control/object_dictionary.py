"""The object dictionaries of the slow-control devices: their EDS files, limits, PDOs, SDO channels.

Each device type has an EDS file shipped with the package (:func:`eds_path`); both sides use
them: the simulated nodes (:mod:`rfpmt.slow_control.nodes`) and the master's clients.
"""

from __future__ import annotations

import configparser
import functools
import importlib.resources
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Final

import canopen
from canopen.objectdictionary import ODArray, ODRecord, ODVariable, datatypes

from rfpmt.core.validation import check, integer
from rfpmt.slow_control.devices import Number, ObjectKey
from rfpmt.slow_control.errors import DeviceValueError

__all__ = [
    "COB_ID_EXTENDED",
    "DEVICE_NODE_IDS",
    "MANUFACTURER_RANGE",
    "SDO_CHANNELS",
    "SDO_CHANNEL_SHIFT",
    "PdoMapping",
    "device_defaults",
    "eds_limits",
    "eds_path",
    "is_count",
    "iter_variables",
    "load_object_dictionary",
    "pdo_mappings",
    "sdo_channel_cob_ids",
]

DEVICE_NODE_IDS: Final[dict[str, int]] = {"hv": 10, "rf": 11, "env": 12}
"""Node ID of each device in the crate."""
MANUFACTURER_RANGE: Final[range] = range(0x2000, 0x6000)
#: additional SDO server channels of every node (CiA 301 objects 0x1201 to 0x1200 + SDO_CHANNELS)
SDO_CHANNELS: Final[int] = 16
#: bit position of the channel number in the 29-bit CAN identifiers of the additional channels
SDO_CHANNEL_SHIFT: Final[int] = 16
#: COB-ID object bit 29 (CiA 301): the CAN identifier is a 29-bit (extended) one
COB_ID_EXTENDED: Final[int] = 0x20000000

_SECTION: Final = re.compile(r"^([0-9A-Fa-f]{4})(?:sub([0-9A-Fa-f]+))?$")


def sdo_channel_cob_ids(node_id: int, channel: int) -> tuple[int, int]:
    """CAN identifiers of SDO server channel ``channel`` of node ``node_id``.

    Channel 0 is the default SDO of the predefined connection set (0x600 + node ID from the
    client, 0x580 + node ID from the server, 11-bit identifiers). Channel ``k`` = 1 to
    :data:`SDO_CHANNELS` is the additional SDO server of object 0x1200 + k; CiA 301 gives those
    no predefined identifiers, and this project allocates 29-bit (extended) identifiers that
    clash with nothing of the predefined set: the default pair with ``k`` in bits 16-22,
    ``(k << 16) | (0x600 + node ID)`` and ``(k << 16) | (0x580 + node ID)`` (channel 3 of node
    10: 0x3060A and 0x3058A). The EDS objects 0x1201 ff. hold the same values as COB-IDs (with
    the 29-bit frame flag, bit 29).

    Parameters
    ----------
    node_id : int
        CANopen node ID, 1-127.
    channel : int
        SDO channel, 0 to :data:`SDO_CHANNELS`.

    Returns
    -------
    tuple of int
        ``(client_to_server, server_to_client)`` CAN identifiers, as python-can's
        ``arbitration_id`` and ``canopen.RemoteNode.add_sdo(rx_cobid, tx_cobid)`` take them
        (an identifier above 0x7FF goes out as an extended frame).

    Raises
    ------
    DeviceValueError
        For a node ID outside 1-127 or a channel outside 0 to :data:`SDO_CHANNELS`.

    Examples
    --------
    >>> [hex(cob_id) for cob_id in sdo_channel_cob_ids(10, 0)]
    ['0x60a', '0x58a']
    >>> [hex(cob_id) for cob_id in sdo_channel_cob_ids(10, 3)]
    ['0x3060a', '0x3058a']
    """
    check(node_id, "node_id", integer(1, 127), error=DeviceValueError)
    check(channel, "channel", integer(0, SDO_CHANNELS), error=DeviceValueError)
    base = channel << SDO_CHANNEL_SHIFT
    return base | (0x600 + node_id), base | (0x580 + node_id)


def eds_path(device: str) -> Path:
    """Path of the EDS file of ``device`` (``"hv"``, ``"rf"`` or ``"env"``).

    Raises
    ------
    DeviceValueError
        For an unknown device.

    Examples
    --------
    >>> eds_path("hv").name
    'hv.eds'
    """
    if device not in DEVICE_NODE_IDS:
        msg = f"device={device!r} is not known; use one of {sorted(DEVICE_NODE_IDS)}"
        raise DeviceValueError(msg)
    resource = importlib.resources.files("rfpmt.slow_control").joinpath(f"eds/{device}.eds")
    return Path(str(resource))


@functools.cache
def eds_limits(device: str) -> dict[ObjectKey, tuple[Number | None, Number | None]]:
    """``LowLimit``/``HighLimit`` of every object of an EDS that has one, as numbers.

    canopen's EDS reader takes a limit only if ``int(text, 0)`` reads it, so it skips the
    fractional limits of REAL32/REAL64 objects (0.1, 1e-09); this reads them all.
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
        limits[key] = (_eds_number(low), _eds_number(high))
    return limits


def _eds_number(text: str | None) -> Number | None:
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
        raise DeviceValueError(msg)
    return entry


def device_defaults(od: canopen.ObjectDictionary) -> dict[ObjectKey, Number]:
    """``DefaultValue`` of every manufacturer object (the devices' power-on values)."""
    return {
        (var.index, var.subindex): var.default
        for var in iter_variables(od)
        if var.index in MANUFACTURER_RANGE and var.default is not None and not is_count(var)
    }


def is_count(od: ODVariable) -> bool:
    """True for sub-index 0 (number of entries) of an array or record."""
    return od.subindex == 0 and isinstance(od.parent, ODArray | ODRecord)

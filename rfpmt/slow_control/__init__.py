"""Slow control over CAN: bus and broker, device models, the master, recording.

The layout follows python-can's own: :mod:`~rfpmt.slow_control.bus` opens a bus (virtual,
loopback socketcand, SocketCAN) and :mod:`~rfpmt.slow_control.broker` serves the socketcand
protocol on loopback; :mod:`~rfpmt.slow_control.devices` (dynamics) and
:mod:`~rfpmt.slow_control.nodes` (CANopen nodes, the simulated crate) are the firmware models
of the devices, whose EDS files both sides read through
:mod:`~rfpmt.slow_control.object_dictionary`; :mod:`~rfpmt.slow_control.master` with its clients
(:mod:`~rfpmt.slow_control.clients`, :mod:`~rfpmt.slow_control.hv_client`), limits and status
records is the host side; :mod:`~rfpmt.slow_control.recording` writes the traffic log and the
HDF5 table; :mod:`~rfpmt.slow_control.errors` holds the exceptions.

Importing the package is cheap (the CLI imports its errors at start-up): a name is imported
from its module when it is first used.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from rfpmt.core.exports import lazy_exports

if TYPE_CHECKING:
    from rfpmt.slow_control.broker import SocketcandBroker
    from rfpmt.slow_control.bus import (
        DEFAULT_CHANNEL,
        DEFAULT_HOST,
        DEFAULT_PORT,
        INTERFACES,
        NOTIFIER_CYCLE,
        check_loopback,
        open_bus,
        quiet_socketcand_parser,
    )
    from rfpmt.slow_control.clients import EnvironmentClient, NodeClient, RfDriverClient
    from rfpmt.slow_control.devices import (
        ENV_SENSORS,
        HV_CHANNELS,
        HV_STATUS_BITS,
        DeviceModel,
        Environment,
        HvLoad,
        HvSupply,
        RfDriver,
        SimulatedClock,
        WallClock,
    )
    from rfpmt.slow_control.errors import (
        BusUnavailableError,
        DeviceRefusedError,
        DeviceStateError,
        DeviceValueError,
        NodeTimeoutError,
        SafetyLimitError,
        SetValueLimitError,
        SlowControlError,
        SlowControlProtocolError,
        SlowControlValueError,
    )
    from rfpmt.slow_control.hv_client import HvSupplyClient
    from rfpmt.slow_control.limits import (
        GAP_TOLERANCE,
        MCP_CHANNELS,
        ChannelPath,
        SafetyLimits,
        gap_range,
    )
    from rfpmt.slow_control.master import SlowControl
    from rfpmt.slow_control.nodes import DeviceNode, SimulatedCrate, simulated_crate
    from rfpmt.slow_control.object_dictionary import (
        DEVICE_NODE_IDS,
        SDO_CHANNELS,
        eds_path,
        load_object_dictionary,
        sdo_channel_cob_ids,
    )
    from rfpmt.slow_control.recording import SlowControlRecorder, TrafficLog, iter_samples
    from rfpmt.slow_control.status import HvChannelStatus, InterlockStatus, LockStatus

__all__ = [
    "DEFAULT_CHANNEL",
    "DEFAULT_HOST",
    "DEFAULT_PORT",
    "DEVICE_NODE_IDS",
    "ENV_SENSORS",
    "GAP_TOLERANCE",
    "HV_CHANNELS",
    "HV_STATUS_BITS",
    "INTERFACES",
    "MCP_CHANNELS",
    "NOTIFIER_CYCLE",
    "SDO_CHANNELS",
    "BusUnavailableError",
    "ChannelPath",
    "DeviceModel",
    "DeviceNode",
    "DeviceRefusedError",
    "DeviceStateError",
    "DeviceValueError",
    "Environment",
    "EnvironmentClient",
    "HvChannelStatus",
    "HvLoad",
    "HvSupply",
    "HvSupplyClient",
    "InterlockStatus",
    "LockStatus",
    "NodeClient",
    "NodeTimeoutError",
    "RfDriver",
    "RfDriverClient",
    "SafetyLimitError",
    "SafetyLimits",
    "SetValueLimitError",
    "SimulatedClock",
    "SimulatedCrate",
    "SlowControl",
    "SlowControlError",
    "SlowControlProtocolError",
    "SlowControlRecorder",
    "SlowControlValueError",
    "SocketcandBroker",
    "TrafficLog",
    "WallClock",
    "check_loopback",
    "eds_path",
    "gap_range",
    "iter_samples",
    "load_object_dictionary",
    "open_bus",
    "quiet_socketcand_parser",
    "sdo_channel_cob_ids",
    "simulated_crate",
]

_HOMES = {
    "SocketcandBroker": "broker",
    "DEFAULT_CHANNEL": "bus",
    "DEFAULT_HOST": "bus",
    "DEFAULT_PORT": "bus",
    "INTERFACES": "bus",
    "NOTIFIER_CYCLE": "bus",
    "check_loopback": "bus",
    "open_bus": "bus",
    "quiet_socketcand_parser": "bus",
    "EnvironmentClient": "clients",
    "NodeClient": "clients",
    "RfDriverClient": "clients",
    "DeviceModel": "devices",
    "ENV_SENSORS": "devices",
    "Environment": "devices",
    "HV_CHANNELS": "devices",
    "HV_STATUS_BITS": "devices",
    "HvLoad": "devices",
    "HvSupply": "devices",
    "RfDriver": "devices",
    "SimulatedClock": "devices",
    "WallClock": "devices",
    "BusUnavailableError": "errors",
    "DeviceRefusedError": "errors",
    "DeviceStateError": "errors",
    "DeviceValueError": "errors",
    "NodeTimeoutError": "errors",
    "SafetyLimitError": "errors",
    "SetValueLimitError": "errors",
    "SlowControlError": "errors",
    "SlowControlProtocolError": "errors",
    "SlowControlValueError": "errors",
    "HvSupplyClient": "hv_client",
    "ChannelPath": "limits",
    "GAP_TOLERANCE": "limits",
    "MCP_CHANNELS": "limits",
    "SafetyLimits": "limits",
    "gap_range": "limits",
    "SlowControl": "master",
    "DeviceNode": "nodes",
    "SimulatedCrate": "nodes",
    "simulated_crate": "nodes",
    "DEVICE_NODE_IDS": "object_dictionary",
    "SDO_CHANNELS": "object_dictionary",
    "eds_path": "object_dictionary",
    "load_object_dictionary": "object_dictionary",
    "sdo_channel_cob_ids": "object_dictionary",
    "SlowControlRecorder": "recording",
    "TrafficLog": "recording",
    "iter_samples": "recording",
    "HvChannelStatus": "status",
    "InterlockStatus": "status",
    "LockStatus": "status",
}
"""The module of each public name."""

__getattr__ = lazy_exports(__name__, _HOMES)


def __dir__() -> list[str]:
    return sorted(__all__)

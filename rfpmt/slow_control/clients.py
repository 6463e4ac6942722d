"""Typed clients of one node each: the base (SDO transfers, errors, heartbeat), RF, environment.

The HV supply's client, with its ramps and path checks, is in :mod:`rfpmt.slow_control.hv_client`.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import can
import canopen
from canopen.objectdictionary import ODVariable
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError
from hepunits import degree, hertz, kelvin, millibar, s, volt

import rfpmt.slow_control.devices as dev
from rfpmt.slow_control._sdo import StrictRemoteNode
from rfpmt.slow_control.devices import ENV_SENSORS
from rfpmt.slow_control.errors import (
    DeviceRefusedError,
    NodeTimeoutError,
    SafetyLimitError,
    SlowControlProtocolError,
)
from rfpmt.slow_control.limits import SafetyLimits
from rfpmt.slow_control.object_dictionary import load_object_dictionary
from rfpmt.slow_control.status import INTERLOCK_INPUTS, InterlockStatus, LockStatus

__all__ = ["EnvironmentClient", "GuardedClient", "NodeClient", "RfDriverClient"]


class NodeClient:
    """One remote node: serialised SDO transfers, typed errors, heartbeat bookkeeping.

    Parameters
    ----------
    network : canopen.Network
        The master's network.
    device : {"hv", "rf", "env"}
        Device type (selects the EDS).
    node_id : int
        CANopen node ID.
    timeout : float
        SDO response timeout (ns).
    sdo_channel : int
        SDO server channel (0 to ``SDO_CHANNELS``).
    """

    label = "node"

    def __init__(
        self,
        network: canopen.Network,
        device: str,
        node_id: int,
        timeout: float,
        sdo_channel: int = 0,
    ):
        self.device = device
        od = load_object_dictionary(device, node_id)
        self.node = network.add_node(StrictRemoteNode(node_id, od, sdo_channel, self.label))
        self.node.sdo.RESPONSE_TIMEOUT = timeout / s
        self.lock = threading.RLock()
        self.last_heartbeat: float | None = None
        #: NMT state the node's last heartbeat carried (CiA 301: 0 boot-up, 4 STOPPED,
        #: 5 OPERATIONAL, 127 PRE-OPERATIONAL; None before the first)
        self.heartbeat_state: int | None = None
        #: boot-up messages received (heartbeat state 0): a (re)boot, unlike an NMT command
        self.boot_ups = 0
        self.lost = False
        self.node.nmt.add_heartbeat_callback(self._on_heartbeat)

    def _on_heartbeat(self, state: int) -> None:
        self.heartbeat_state = state
        if state == 0:
            self.boot_ups += 1
        self.last_heartbeat = time.monotonic()
        self.lost = False

    def _check_alive(self, what: str) -> None:
        if self.lost:
            msg = f"{self.label} (node {self.node.id}): heartbeat lost; cannot {what}"
            raise NodeTimeoutError(msg)

    def read(self, index: int, subindex: int = 0) -> Any:
        """Read one object by SDO: the raw value in the EDS's engineering units.

        Raises
        ------
        NodeTimeoutError
            If the node's heartbeat is lost or it does not answer within the timeout.
        DeviceRefusedError
            If the node answers with an SDO abort (the code in its ``code`` attribute).
        SlowControlProtocolError
            If the response answers another request (another client on this SDO channel).
        """
        what = f"read 0x{index:04X}:{subindex}"
        with self.lock:
            self._check_alive(what)
            try:
                return self._variable(index, subindex).raw
            except SlowControlProtocolError:
                raise  # an OSError too, but not a silent node
            except SdoAbortedError as error:
                raise self._refused(what, error) from error
            except (SdoCommunicationError, can.CanError, OSError) as error:
                msg = f"{self.label} (node {self.node.id}) did not answer: {what} ({error})"
                raise NodeTimeoutError(msg) from error

    def write(self, index: int, subindex: int, value: Any, what: str) -> None:
        """Write one object by SDO (EDS engineering units); ``what`` names it in messages.

        Raises the errors of :meth:`read`, for the same reasons.
        """
        with self.lock:
            self._check_alive(f"set {what}")
            try:
                self._variable(index, subindex).raw = value
            except SlowControlProtocolError:
                raise  # an OSError too, but not a silent node
            except SdoAbortedError as error:
                msg = f"set {what} = {value}"
                raise self._refused(msg, error) from error
            except (SdoCommunicationError, can.CanError, OSError) as error:
                msg = f"{self.label} (node {self.node.id}) did not answer: set {what} ({error})"
                raise NodeTimeoutError(msg) from error

    def _variable(self, index: int, subindex: int) -> Any:
        entry = self.node.sdo[index]
        return (
            entry if isinstance(self.node.object_dictionary[index], ODVariable) else entry[subindex]
        )

    def _refused(self, what: str, error: SdoAbortedError) -> DeviceRefusedError:
        reason = SdoAbortedError.CODES.get(error.code, "unknown abort code")
        msg = f"{self.label} (node {self.node.id}) refused to {what}: 0x{error.code:08X} {reason}"
        refused = DeviceRefusedError(msg)
        refused.code = error.code  # type: ignore[attr-defined]
        return refused

    def nmt(self, state: str) -> None:
        """Send an NMT command (``"OPERATIONAL"``, ``"PRE-OPERATIONAL"``, ``"STOPPED"``, ...)."""
        self.node.nmt.state = state


class GuardedClient(NodeClient):
    """A node client whose set values the host checks against :class:`SafetyLimits`."""

    kind = ""  # the device type, "hv" or "rf"

    def __init__(
        self,
        network: canopen.Network,
        node_id: int,
        timeout: float,
        limits: SafetyLimits,
        sdo_channel: int = 0,
    ):
        super().__init__(network, self.kind, node_id, timeout, sdo_channel)
        self.limits = limits


class RfDriverClient(GuardedClient):
    """RF driver (node 11): output = 2449 MHz master / divider."""

    label = "RF driver"
    kind = "rf"

    def set_divider(self, divider: int) -> None:
        """Set the divider of the master frequency (the output must be off)."""
        self.write(dev.RF_DIVIDER, 0, int(divider), "divider")

    def frequency(self) -> float:
        """Output frequency (hepunits)."""
        return float(self.read(dev.RF_FREQUENCY)) * hertz

    def set_amplitude(self, amplitude: float) -> None:
        """Set the peak-to-peak amplitude (hepunits)."""
        if not 0.0 <= amplitude <= self.limits.max_rf_amplitude:
            msg = (
                f"RF amplitude {amplitude / volt:g} V refused: the safety limit allows 0 to "
                f"{self.limits.max_rf_amplitude / volt:g} V"
            )
            raise SafetyLimitError(msg)
        self.write(dev.RF_AMPLITUDE_SET, 0, amplitude / volt, "amplitude")

    def set_phase(self, phase: float) -> None:
        """Set the phase offset (hepunits angle, e.g. ``10 * degree``)."""
        self.write(dev.RF_PHASE, 0, phase / degree, "phase offset")

    def switch(self, on: bool) -> None:
        """Switch the RF output on or off."""
        self.write(dev.RF_COMMAND, 0, int(on), "RF output on/off")

    def lock_status(self) -> LockStatus:
        """PLL lock, reference presence and the count of lock losses."""
        with self.lock:
            return LockStatus(
                locked=bool(self.read(dev.RF_LOCK)),
                reference=bool(self.read(dev.RF_REFERENCE)),
                losses=int(self.read(dev.RF_LOCK_LOSSES)),
            )

    def status(self) -> dict[str, Any]:
        """Divider, frequency, amplitudes (hepunits), phase, output and lock state."""
        with self.lock:
            return {
                "divider": int(self.read(dev.RF_DIVIDER)),
                "frequency": self.frequency(),
                "amplitude_set": float(self.read(dev.RF_AMPLITUDE_SET)) * volt,
                "amplitude": float(self.read(dev.RF_AMPLITUDE)) * volt,
                "phase": float(self.read(dev.RF_PHASE)) * degree,
                "on": bool(self.read(dev.RF_COMMAND)),
                "lock": self.lock_status(),
            }


class EnvironmentClient(NodeClient):
    """Environment monitor (node 12): temperatures, vacuum, interlock chain."""

    label = "environment monitor"

    def temperatures(self) -> dict[str, float]:
        """Temperature per sensor (hepunits, kelvin)."""
        with self.lock:
            return {
                name: float(self.read(dev.ENV_TEMPERATURE, n)) * kelvin + dev.CELSIUS_ZERO
                for n, name in enumerate(ENV_SENSORS, start=1)
            }

    def pressure(self) -> float:
        """Vacuum pressure (hepunits)."""
        return float(self.read(dev.ENV_PRESSURE)) * millibar

    def interlock(self) -> InterlockStatus:
        """Chain state and the inputs that are not ok."""
        with self.lock:
            inputs = int(self.read(dev.ENV_INPUTS))
            closed = bool(self.read(dev.ENV_CHAIN))
        return InterlockStatus(
            closed, frozenset(n for n, bit in INTERLOCK_INPUTS.items() if not inputs & bit)
        )

    def reset_interlock(self) -> None:
        """Close a latched chain (refused by the device while an input is not ok)."""
        self.write(dev.ENV_RESET, 0, 1, "interlock reset")

    def set_pressure_threshold(self, pressure: float) -> None:
        """Pressure above which the chain opens (hepunits)."""
        self.write(dev.ENV_PRESSURE_LIMIT, 0, pressure / millibar, "pressure threshold")

    def set_temperature_threshold(self, temperature: float) -> None:
        """Temperature (hepunits, kelvin) above which the chain opens."""
        celsius = (temperature - dev.CELSIUS_ZERO) / kelvin
        self.write(dev.ENV_TEMPERATURE_LIMIT, 0, celsius, "temperature threshold")

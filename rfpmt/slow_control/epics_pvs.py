"""The process variables of the EPICS bridge: names, EDS origins, units, limits, alarms.

A pure table (no Channel Access here): :func:`pv_table` lists every PV that
:mod:`rfpmt.slow_control.epics_server` serves, with the object (index, sub-index) of the EDS it
comes from, its engineering unit (``EGU``, the EDS unit), display limits (``HOPR/LOPR``, the EDS
range), drive limits (``DRVH/DRVL``, the EDS range narrowed by the configured
:class:`~rfpmt.slow_control.limits.SafetyLimits`), alarm limits and severities. The drive limits
are what a panel shows; what is refused is decided by the master's clients alone: a write is
passed to the same method that ``rfpmt sc set`` calls (``put``).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Final

from canopen.objectdictionary import ODVariable
from hepunits import degree, hertz, kelvin, microampere, millibar, s, volt

import rfpmt.slow_control.devices as dev
from rfpmt.slow_control.devices import ENV_SENSORS, HV_CHANNELS
from rfpmt.slow_control.errors import SlowControlValueError
from rfpmt.slow_control.limits import GAP_TOLERANCE, MCP_CHANNELS, SafetyLimits
from rfpmt.slow_control.object_dictionary import load_object_dictionary
from rfpmt.slow_control.status import INTERLOCK_INPUTS

__all__ = [
    "HV_TAGS",
    "NMT_STATES",
    "SEVERITIES",
    "Alarm",
    "Pv",
    "alarm_of",
    "eds_thresholds",
    "pv_table",
]

#: PV name part of each HV channel (EPICS names carry no spaces)
HV_TAGS: Final[dict[str, str]] = {
    "photocathode": "PC",
    "MCP-in": "MCPIn",
    "MCP-out": "MCPOut",
    "anode gap": "Gap",
}
ENV_TAGS: Final[dict[str, str]] = {
    "photocathode": "PC",
    "MCP": "MCP",
    "RF driver": "RF",
    "rack": "Rack",
}
#: EPICS alarm severities by name (the values of ``epicsAlarmSeverity``)
SEVERITIES: Final[dict[str, int]] = {"NO_ALARM": 0, "MINOR": 1, "MAJOR": 2, "INVALID": 3}
#: the states of ``...:Status`` (mbbi), worst last, with their severities
HV_STATES: Final[tuple[tuple[str, str], ...]] = (
    ("Off", "NO_ALARM"),
    ("On", "NO_ALARM"),
    ("Ramping", "NO_ALARM"),
    ("Held", "MINOR"),
    ("Limit", "MINOR"),
    ("InputError", "MAJOR"),
    ("Interlock", "MAJOR"),
    ("Trip", "MAJOR"),
)
#: the states of ``...:NMT`` (mbbi): the NMT state of the node's last heartbeat; a node not
#: OPERATIONAL refuses every set value (SDO abort 0x08000022), hence MINOR
NMT_STATES: Final[tuple[tuple[str, str], ...]] = (
    ("INITIALISING", "MINOR"),
    ("STOPPED", "MINOR"),
    ("OPERATIONAL", "NO_ALARM"),
    ("PRE-OPERATIONAL", "MINOR"),
    ("UNKNOWN", "MAJOR"),
)
#: CiA 301 heartbeat state codes -> index in :data:`NMT_STATES` (any other: UNKNOWN)
_NMT_CODES: Final[dict[int, int]] = {0: 0, 4: 1, 5: 2, 127: 3}
_HV_STATE_FLAGS: Final[dict[str, str]] = {
    "Ramping": "ramping",
    "Held": "held",
    "Limit": "limit",
    "InputError": "input_error",
    "Interlock": "interlock",
    "Trip": "trip",
}


@dataclass(frozen=True)
class Alarm:
    """Alarm limits of an analogue PV (EGU; None = not set) and their severities.

    ``HIHI/LOLO`` raise ``HHSV/LLSV`` = MAJOR, ``HIGH/LOW`` raise ``HSV/LSV`` = MINOR.
    """

    hihi: float | None = None
    high: float | None = None
    low: float | None = None
    lolo: float | None = None


@dataclass(frozen=True)
class Pv:
    """One process variable.

    Parameters
    ----------
    name : str
        Name after the prefix, e.g. ``"HV:MCPIn:VSet"``.
    device : {"hv", "rf", "env", "ioc"}
        The node it is read from (``"ioc"``: the bridge itself).
    record : str
        Record type an EPICS user would expect: ``ai``, ``ao``, ``bi``, ``bo``, ``mbbi``,
        ``mbbo``, ``longin``, ``longout``, ``waveform`` (a long string: FTVL CHAR).
    origin : tuple of int, optional
        EDS object (index, sub-index) it reads or writes.
    description : str
        ``DESC``.
    get : callable
        Device reading -> PV value (EGU; an enum index for bi/mbbi).
    put : callable, optional
        ``put(master, value)`` for a writable PV: the master's client method.
    egu, prec : str, int
        ``EGU`` and ``PREC``.
    display, drive : tuple of float, optional
        ``(LOPR, HOPR)`` and ``(DRVL, DRVH)`` (EGU).
    alarm : Alarm
        Alarm limits.
    states : tuple of (str, str)
        For bi/mbbi/bo/mbbo: the state strings and each state's severity.
    armed : callable, optional
        Device reading -> bool: the states' severities apply only while it is true (RF:Lock
        alarms only while the RF output is on); otherwise the PV is NO_ALARM.
    alarm_from : callable, optional
        Device reading -> :class:`Alarm`: limits the device holds (the environment's
        interlock thresholds), taken afresh from each reading; ``alarm`` is then their value
        when the table was made (what ``--list`` shows).
    heartbeat : bool
        Read from the node's heartbeat message (COB-ID 0x700 + node ID), not from an EDS
        object (``origin`` is then None): ``...:Conn`` and ``...:NMT``.
    """

    name: str
    device: str
    record: str
    origin: tuple[int, int] | None
    description: str
    get: Callable[[Any], Any]
    put: Callable[[Any, Any], None] | None = None
    egu: str = ""
    prec: int = 0
    display: tuple[float, float] | None = None
    drive: tuple[float, float] | None = None
    alarm: Alarm = Alarm()
    states: tuple[tuple[str, str], ...] = ()
    armed: Callable[[Any], bool] | None = None
    alarm_from: Callable[[Any], Alarm] | None = None
    heartbeat: bool = False

    def alarm_at(self, reading: Any) -> Alarm:
        """The alarm limits that hold for ``reading`` (None: the table's)."""
        if self.alarm_from is None or reading is None:
            return self.alarm
        return self.alarm_from(reading)

    @property
    def writable(self) -> bool:
        """True for an output record (a put goes to the master)."""
        return self.put is not None


def alarm_of(pv: Pv, value: Any, reading: Any = None) -> tuple[str, str]:
    """The alarm status and severity of ``value``: names of ``epicsAlarmCondition`` and
    ``epicsAlarmSeverity`` (``"HIHI"``, ``"MAJOR"``; ``"STATE"`` for a state of bi/mbbi).

    ``reading`` is the device reading ``value`` comes from: it decides ``pv.armed`` and
    ``pv.alarm_from``; without it (None) the PV is armed and has the table's limits.

    Examples
    --------
    >>> pv = Pv("T", "env", "ai", None, "t", get=float, alarm=Alarm(hihi=40.0, high=35.0))
    >>> alarm_of(pv, 36.0), alarm_of(pv, 41.0), alarm_of(pv, 20.0)
    (('HIGH', 'MINOR'), ('HIHI', 'MAJOR'), ('NO_ALARM', 'NO_ALARM'))
    """
    if pv.states:
        severity = pv.states[int(value)][1]
        if pv.armed is not None and reading is not None and not pv.armed(reading):
            severity = "NO_ALARM"
        return ("NO_ALARM" if severity == "NO_ALARM" else "STATE"), severity
    alarm = pv.alarm_at(reading)
    for status, limit, above, severity in (
        ("HIHI", alarm.hihi, True, "MAJOR"),
        ("LOLO", alarm.lolo, False, "MAJOR"),
        ("HIGH", alarm.high, True, "MINOR"),
        ("LOW", alarm.low, False, "MINOR"),
    ):
        if limit is not None and (value >= limit if above else value <= limit):
            return status, severity
    return "NO_ALARM", "NO_ALARM"


def _hv_state(flags: frozenset[str]) -> int:
    """Index in :data:`HV_STATES` of the worst state that ``flags`` show."""
    for index in range(len(HV_STATES) - 1, 1, -1):
        if _HV_STATE_FLAGS[HV_STATES[index][0]] in flags:
            return index
    return 1 if "on" in flags else 0


class _Ranges:
    """EDS ranges (``LowLimit``/``HighLimit``) of one device's objects, in EDS units."""

    def __init__(self, device: str) -> None:
        self.od = load_object_dictionary(device)

    def __call__(self, index: int, subindex: int = 0) -> tuple[float, float]:
        entry: Any = self.od[index]
        var = entry if isinstance(entry, ODVariable) else entry[subindex]
        if var.min is None or var.max is None:
            msg = f"object 0x{index:04X}:{subindex} has no EDS range"
            raise SlowControlValueError(msg)
        return float(var.min), float(var.max)

    def optional(self, index: int, subindex: int = 0) -> tuple[float, float] | None:
        """The range, or None for a read-only measurement that has none."""
        try:
            return self(index, subindex)
        except SlowControlValueError:
            return None


def _narrow(eds: tuple[float, float], high: float) -> tuple[float, float]:
    """The EDS range with its top lowered to a safety limit (EGU)."""
    return eds[0], min(eds[1], high)


def _bool_states(off: str, on: str, *, bad: str | None = None) -> tuple[tuple[str, str], ...]:
    """Two states; ``bad`` (``off`` or ``on``) is MAJOR."""
    return tuple((name, "MAJOR" if name == bad else "NO_ALARM") for name in (off, on))


def _hv_value(field: str, scale: float, channel: str, reading: Mapping[str, Any]) -> float:
    """One field of a channel's status, in EGU (``scale``: the EGU in hepunits)."""
    return float(getattr(reading["channels"][channel], field)) / scale


def _hv_flag(flag: str, channel: str, reading: Mapping[str, Any]) -> int:
    """1 if ``flag`` is in a channel's status flags."""
    return int(flag in reading["channels"][channel].flags)


def _hv_state_of(channel: str, reading: Mapping[str, Any]) -> int:
    return _hv_state(reading["channels"][channel].flags)


def _mcp_differential(reading: Mapping[str, Any]) -> float:
    """Measured V(MCP-out) - V(MCP-in) (V): the two voltages are read back to back."""
    channels = reading["channels"]
    mcp_in, mcp_out = (float(channels[channel].voltage) for channel in MCP_CHANNELS)
    return (mcp_out - mcp_in) / volt


def _put_voltage(channel: str, master: Any, value: Any) -> None:
    master.hv.set_voltage(channel, float(value) * volt)


def _put_rate(channel: str, master: Any, value: Any) -> None:
    master.hv.set_ramp_rate(channel, float(value) * volt / s)


def _put_on(channel: str, master: Any, value: Any) -> None:
    master.hv.switch(channel, bool(int(value)))


def _hv_pvs(limits: SafetyLimits) -> list[Pv]:
    ranges = _Ranges("hv")
    pvs: list[Pv] = []
    for number, channel in enumerate(HV_CHANNELS, start=1):
        tag = f"HV:{HV_TAGS[channel]}"
        vmax = limits.max_voltage[channel] / volt
        volts = ranges(dev.HV_VOLTAGE_SET, number)
        rates = ranges(dev.HV_RAMP_RATE, number)
        pvs += [
            Pv(
                f"{tag}:VSet", "hv", "ao", (dev.HV_VOLTAGE_SET, number),
                f"{channel} voltage set point",
                get=functools.partial(_hv_value, "voltage_set", volt, channel),
                put=functools.partial(_put_voltage, channel),
                egu="V", prec=1, display=volts, drive=_narrow(volts, vmax),
            ),
            Pv(
                f"{tag}:VMon", "hv", "ai", (dev.HV_VOLTAGE, number), f"{channel} voltage",
                get=functools.partial(_hv_value, "voltage", volt, channel),
                egu="V", prec=1, display=volts,
                # above the limit by more than the master's slack for REAL32 rounding: a set
                # point at the limit, reached, is no alarm
                alarm=Alarm(hihi=vmax + GAP_TOLERANCE / volt),
            ),
            Pv(
                f"{tag}:IMon", "hv", "ai", (dev.HV_CURRENT, number), f"{channel} current",
                get=functools.partial(_hv_value, "current", microampere, channel),
                egu="uA", prec=3, display=ranges(dev.HV_TRIP_CURRENT, number),
            ),
            Pv(
                f"{tag}:RampRate", "hv", "ao", (dev.HV_RAMP_RATE, number),
                f"{channel} ramp rate",
                get=functools.partial(_hv_value, "ramp_rate", volt / s, channel),
                put=functools.partial(_put_rate, channel),
                egu="V/s", prec=1, display=rates,
                drive=_narrow(rates, limits.max_ramp_rate / (volt / s)),
            ),
            Pv(
                f"{tag}:On", "hv", "bo", (dev.HV_COMMAND, number), f"{channel} output on/off",
                get=functools.partial(_hv_flag, "on", channel),
                put=functools.partial(_put_on, channel),
                states=_bool_states("Off", "On"),
            ),
            Pv(
                f"{tag}:Status", "hv", "mbbi", (dev.HV_STATUS, number), f"{channel} state",
                get=functools.partial(_hv_state_of, channel), states=HV_STATES,
            ),
            Pv(
                f"{tag}:Trip", "hv", "bi", (dev.HV_STATUS, number), f"{channel} tripped",
                get=functools.partial(_hv_flag, "trip", channel),
                states=_bool_states("OK", "Tripped", bad="Tripped"),
            ),
        ]  # fmt: skip
    low, high = limits.mcp_differential
    pvs.append(
        Pv(
            "HV:MCP:VDiff",
            "hv",
            "ai",
            (dev.HV_VOLTAGE, dev.MCP_OUT),
            "MCP differential V(MCP-out) - V(MCP-in)",
            get=_mcp_differential,
            egu="V",
            prec=1,
            display=(low / volt, high / volt),
            # the safety limit's range, with the master's slack for REAL32 rounding: below
            # it the chevron is reverse biased, above it over-volted
            alarm=Alarm(hihi=(high + GAP_TOLERANCE) / volt, lolo=(low - GAP_TOLERANCE) / volt),
        )
    )
    return pvs


def _rf_pvs(limits: SafetyLimits) -> list[Pv]:
    ranges = _Ranges("rf")
    amplitude = ranges(dev.RF_AMPLITUDE_SET)
    return [
        Pv(
            "RF:Freq",
            "rf",
            "ai",
            (dev.RF_FREQUENCY, 0),
            "RF output frequency",
            get=lambda r: r["frequency"] / hertz,
            egu="Hz",
            prec=0,
        ),
        Pv(
            "RF:Divider",
            "rf",
            "longout",
            (dev.RF_DIVIDER, 0),
            "divider of the master clock",
            get=lambda r: r["divider"],
            put=lambda m, v: m.rf.set_divider(int(v)),
            display=ranges(dev.RF_DIVIDER),
            drive=ranges(dev.RF_DIVIDER),
        ),
        Pv(
            "RF:AmplSet",
            "rf",
            "ao",
            (dev.RF_AMPLITUDE_SET, 0),
            "RF amplitude set (pp)",
            get=lambda r: r["amplitude_set"] / volt,
            put=lambda m, v: m.rf.set_amplitude(float(v) * volt),
            egu="V",
            prec=2,
            display=amplitude,
            drive=_narrow(amplitude, limits.max_rf_amplitude / volt),
        ),
        Pv(
            "RF:AmplMon",
            "rf",
            "ai",
            (dev.RF_AMPLITUDE, 0),
            "RF amplitude (pp)",
            get=lambda r: r["amplitude"] / volt,
            egu="V",
            prec=2,
            display=amplitude,
        ),
        Pv(
            "RF:Phase",
            "rf",
            "ao",
            (dev.RF_PHASE, 0),
            "RF phase offset",
            get=lambda r: r["phase"] / degree,
            put=lambda m, v: m.rf.set_phase(float(v) * degree),
            egu="deg",
            prec=2,
            display=ranges(dev.RF_PHASE),
            drive=ranges(dev.RF_PHASE),
        ),
        Pv(
            "RF:On",
            "rf",
            "bo",
            (dev.RF_COMMAND, 0),
            "RF output on/off",
            get=lambda r: int(r["on"]),
            put=lambda m, v: m.rf.switch(bool(int(v))),
            states=_bool_states("Off", "On"),
        ),
        Pv(
            "RF:Lock",
            "rf",
            "bi",
            (dev.RF_LOCK, 0),
            "PLL lock",
            get=lambda r: int(r["lock"].locked),
            states=_bool_states("Unlocked", "Locked", bad="Unlocked"),
            armed=lambda r: bool(r["on"]),  # the PLL of an RF output that is off: no alarm
        ),
    ]


def _celsius(sensor: str, reading: Mapping[str, Any]) -> float:
    return float(reading["temperatures"][sensor] - dev.CELSIUS_ZERO) / kelvin


def _input_ok(name: str, reading: Mapping[str, Any]) -> int:
    return int(name not in reading["interlock"].failed)


def _connected(reading: object) -> int:
    """A node whose heartbeat the master receives is connected (the bridge posts a node whose
    heartbeat is lost as ``Lost``)."""
    del reading
    return 1


def _nmt_state(reading: Mapping[str, Any]) -> int:
    """Index in :data:`NMT_STATES` of the state of the node's last heartbeat."""
    return _NMT_CODES.get(reading["nmt"], len(NMT_STATES) - 1)


def _temperature_alarm(thresholds: Mapping[str, float]) -> Alarm:
    """HIHI at the temperature interlock threshold, HIGH 5 degC below it."""
    return Alarm(hihi=thresholds["temperature"], high=thresholds["temperature"] - 5.0)


def _pressure_alarm(thresholds: Mapping[str, float]) -> Alarm:
    """HIHI at the pressure interlock threshold, HIGH at half of it."""
    return Alarm(hihi=thresholds["pressure"], high=thresholds["pressure"] / 2)


def _present_alarm(alarm: Callable[[Mapping[str, float]], Alarm], reading: Any) -> Alarm:
    """The alarm for the thresholds the environment node holds now (in its reading)."""
    return alarm(reading["thresholds"])


def _env_pvs(thresholds: Mapping[str, float]) -> list[Pv]:
    ranges = _Ranges("env")
    pvs = [
        Pv(
            f"ENV:T{ENV_TAGS[sensor]}",
            "env",
            "ai",
            (dev.ENV_TEMPERATURE, number),
            f"{sensor} temperature",
            get=functools.partial(_celsius, sensor),
            egu="degC",
            prec=2,
            display=ranges.optional(dev.ENV_TEMPERATURE, number),
            alarm=_temperature_alarm(thresholds),
            alarm_from=functools.partial(_present_alarm, _temperature_alarm),
        )
        for number, sensor in enumerate(ENV_SENSORS, start=1)
    ]
    pvs.append(
        Pv(
            "ENV:Pressure",
            "env",
            "ai",
            (dev.ENV_PRESSURE, 0),
            "vacuum pressure",
            get=lambda r: r["pressure"] / millibar,
            egu="mbar",
            prec=3,
            display=ranges.optional(dev.ENV_PRESSURE),
            alarm=_pressure_alarm(thresholds),
            alarm_from=functools.partial(_present_alarm, _pressure_alarm),
        )
    )
    pvs.append(
        Pv(
            "ENV:Interlock",
            "env",
            "bi",
            (dev.ENV_CHAIN, 0),
            "interlock chain",
            get=lambda r: int(r["interlock"].closed),
            states=_bool_states("Open", "Closed", bad="Open"),
        )
    )
    pvs += [
        Pv(
            f"ENV:Interlock:{name}",
            "env",
            "bi",
            (dev.ENV_INPUTS, 0),
            f"interlock input {name}",
            get=functools.partial(_input_ok, name),
            states=_bool_states("Fail", "OK", bad="Fail"),
        )
        for name in INTERLOCK_INPUTS
    ]
    return pvs


def _ioc_pvs() -> list[Pv]:
    pvs = [
        Pv("Heartbeat", "ioc", "longin", None, "poll cycles of the bridge", get=int),
        Pv(
            "LastError",
            "ioc",
            "waveform",
            None,
            "the last refused write or failed reading, and why",
            get=str,
        ),
    ]
    pvs += [
        Pv(
            f"{device.upper()}:Conn",
            device,
            "bi",
            None,
            f"{device} node heartbeat",
            get=_connected,
            states=_bool_states("Lost", "OK", bad="Lost"),
            heartbeat=True,
        )
        for device in ("hv", "rf", "env")
    ]
    pvs += [
        Pv(
            f"{device.upper()}:NMT",
            device,
            "mbbi",
            None,
            f"{device} node NMT state (its heartbeat)",
            get=_nmt_state,
            states=NMT_STATES,
            heartbeat=True,
        )
        for device in ("hv", "rf", "env")
    ]
    return pvs


def eds_thresholds() -> dict[str, float]:
    """The environment's power-on interlock thresholds (EDS ``DefaultValue``; degC, mbar).

    What ``rfpmt sc ioc --list`` shows without a crate; a running bridge takes the device's
    present thresholds (objects 0x2023 and 0x2022) from each reading.

    Examples
    --------
    >>> sorted(eds_thresholds())
    ['pressure', 'temperature']
    """
    od = load_object_dictionary("env")
    limits: dict[str, Any] = {
        "temperature": od[dev.ENV_TEMPERATURE_LIMIT],
        "pressure": od[dev.ENV_PRESSURE_LIMIT],
    }
    return {name: float(entry.default) for name, entry in limits.items()}


def pv_table(limits: SafetyLimits, thresholds: Mapping[str, float]) -> list[Pv]:
    """Every PV of the bridge, in a fixed order.

    Parameters
    ----------
    limits : SafetyLimits
        The master's safety limits (they narrow the drive limits).
    thresholds : mapping
        ``{"temperature": degC, "pressure": mbar}``: the environment's interlock thresholds,
        the ``HIHI`` of the temperatures and of the pressure until the first reading (the
        bridge then takes the device's present ones from each reading).

    Examples
    --------
    >>> table = pv_table(SafetyLimits(), {"temperature": 45.0, "pressure": 1e-4})
    >>> pv = next(p for p in table if p.name == "HV:MCPIn:VSet")
    >>> pv.drive, hex(pv.origin[0]), pv.egu
    ((0.0, 1500.0), '0x2010', 'V')
    """
    return [*_ioc_pvs(), *_hv_pvs(limits), *_rf_pvs(limits), *_env_pvs(thresholds)]

"""The HV supply model: four channels with ramps, trips, interlock input, ratings, MCP group."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Final

from hepunits import microampere, ms, ohm, s, volt

from rfpmt.slow_control.devices.model import (
    EMCY_EXTERNAL,
    EMCY_GROUP_HELD,
    EMCY_OVER_CURRENT,
    ERROR_CURRENT,
    ERROR_GENERIC,
    ERROR_MANUFACTURER,
    ERROR_VOLTAGE,
    DeviceModel,
    Number,
    ObjectKey,
    relax,
)
from rfpmt.slow_control.errors import DeviceStateError, DeviceValueError, SetValueLimitError

HV_CHANNELS: Final[tuple[str, ...]] = ("photocathode", "MCP-in", "MCP-out", "anode gap")
#: sub-indices of the two channels of the MCP group
MCP_IN, MCP_OUT = 2, 3

HV_ON: Final[int] = 0x01
HV_RAMPING: Final[int] = 0x02
HV_TRIP: Final[int] = 0x04
HV_INTERLOCK: Final[int] = 0x08
HV_LIMIT: Final[int] = 0x10
HV_INPUT_ERROR: Final[int] = 0x20
HV_HELD: Final[int] = 0x40
HV_STATUS_BITS: Final[dict[str, int]] = {
    "on": HV_ON,
    "ramping": HV_RAMPING,
    "trip": HV_TRIP,
    "interlock": HV_INTERLOCK,
    "limit": HV_LIMIT,
    "input_error": HV_INPUT_ERROR,
    "held": HV_HELD,
}

#: EMCY vendor byte 1 of :data:`EMCY_GROUP_HELD`: the move would reverse-bias the MCPs
HELD_REVERSE: Final[int] = 1
#: EMCY vendor byte 1 of :data:`EMCY_GROUP_HELD`: the move would exceed the allowed differential
HELD_DIFFERENTIAL: Final[int] = 2

HV_COMMAND, HV_STATUS, HV_EVENTS = 0x2000, 0x2001, 0x2002
HV_VOLTAGE_SET, HV_VOLTAGE, HV_CURRENT = 0x2010, 0x2011, 0x2012
HV_RAMP_RATE, HV_TRIP_CURRENT, HV_TRIP_TIME = 0x2013, 0x2014, 0x2015
HV_INTERLOCK_INPUT = 0x2020
HV_VOLTAGE_LIMIT, HV_CURRENT_LIMIT, HV_RAMP_LIMIT = 0x2030, 0x2031, 0x2032
HV_MCP_DIFFERENTIAL = 0x2033
HV_SET_POINTS: Final[frozenset[int]] = frozenset(
    {HV_COMMAND, HV_VOLTAGE_SET, HV_RAMP_RATE, HV_TRIP_CURRENT, HV_TRIP_TIME}
)
#: the detector's ratings: writable in NMT PRE-OPERATIONAL only
HV_CONFIGURATION: Final[frozenset[int]] = frozenset(
    {HV_VOLTAGE_LIMIT, HV_CURRENT_LIMIT, HV_RAMP_LIMIT, HV_MCP_DIFFERENTIAL}
)

#: a move cut short by more than this (hepunits) counts as held back by the MCP group
_HELD_TOLERANCE: Final[float] = 1e-6 * volt


@dataclass(frozen=True)
class HvLoad:
    """Electrical load seen by one HV channel.

    Parameters
    ----------
    resistance : float
        Load resistance (hepunits, e.g. ``200e6 * ohm``); the measured current is V / R.
    discharge_time : float
        Time constant (ns) of the exponential discharge after a trip or an interlock.
    """

    resistance: float
    discharge_time: float


#: photocathode gap (10 GOhm), MCP-in (1 GOhm), MCP-out (chevron strip current, 200 MOhm), anode
DEFAULT_HV_LOADS: Final[tuple[HvLoad, ...]] = (
    HvLoad(10e9 * ohm, 50 * ms),
    HvLoad(1e9 * ohm, 50 * ms),
    HvLoad(200e6 * ohm, 50 * ms),
    HvLoad(1e9 * ohm, 50 * ms),
)


class _HvChannel:
    """Mutable state of one HV channel (hepunits)."""

    def __init__(self, load: HvLoad) -> None:
        self.load = load
        self.leakage = math.inf  # parallel fault resistance
        self.voltage_set = 0.0
        self.voltage = 0.0
        self.on = False
        self.ramp_rate = 0.0
        self.trip_current = 0.0
        self.trip_time = 0.0
        self.voltage_limit = math.inf
        self.current_limit = math.inf
        self.ramp_limit = math.inf
        self.over_time = 0.0
        self.tripped = False
        self.input_error = False
        self.held = False  # the MCP group cut this channel's last move short
        self.stuck = False  # ... and it could not move at all
        self.events = 0
        self.status = 0

    @property
    def current(self) -> float:
        return self.voltage / self.load.resistance + self.voltage / self.leakage

    def target(self, interlock_closed: bool) -> float | None:
        """Voltage the channel ramps to, or None while it discharges."""
        if self.tripped or not interlock_closed:
            return None
        return self.voltage_set if self.on else 0.0

    def ramped(self, target: float, duration: float) -> float:
        """Voltage after ramping towards ``target`` for ``duration`` at the ramp rate."""
        change = self.ramp_rate * duration
        if abs(target - self.voltage) <= change:
            return target
        return self.voltage + math.copysign(change, target - self.voltage)


def _fraction(gap: float, slope: float, high: float) -> float:
    """Largest f in [0, 1] with 0 <= gap + f * slope <= high (for 0 <= gap <= high).

    A gap already outside the range is never moved further out (f = 0 in that direction).
    """
    if slope > 0.0 and gap + slope > high:
        return max(0.0, (high - gap) / slope)
    if slope < 0.0 and gap + slope < 0.0:
        return max(0.0, gap / -slope)
    return 1.0


def group_move(
    start: tuple[float, float], wanted: tuple[float, float], differential: float
) -> tuple[float, float]:
    """Move the MCP pair (V(in), V(out)) towards ``wanted`` keeping 0 <= V(out) - V(in) <= max.

    Both channels first move together by the largest common fraction of their wanted moves
    that keeps the gap in range; then MCP-out and MCP-in in turn take as much of the rest of
    their own moves as the range allows (three rounds at most: a move of one can make room for
    the other). Each channel ends between its start and its wanted value, so a channel that
    would leave the range waits (or moves only part of the way).

    Parameters
    ----------
    start, wanted : tuple of float
        ``(V(in), V(out))`` now and after the unconstrained step (hepunits).
    differential : float
        Largest allowed V(out) - V(in) (hepunits).

    Returns
    -------
    tuple of float
        ``(V(in), V(out))`` after the step.
    """
    (a, b), (a_wanted, b_wanted) = start, wanted
    da, db = a_wanted - a, b_wanted - b
    common = _fraction(b - a, db - da, differential)
    a, b = a + common * da, b + common * db
    for _ in range(3):  # one channel's move can make room for the other's: a few rounds
        b_step = _fraction(b - a, b_wanted - b, differential) * (b_wanted - b)
        b += b_step
        a_step = _fraction(b - a, a - a_wanted, differential) * (a_wanted - a)
        a += a_step
        if b_step == 0.0 and a_step == 0.0:
            break
    return a, b


class HvSupply(DeviceModel):
    """Four-channel HV supply: ramps, trips, interlock input, detector ratings, MCP group.

    Channels 1-4 are :data:`HV_CHANNELS`. Voltages are magnitudes (the photocathode and MCP
    polarity is fixed by the hardware). Semantics of the objects (see ``hv.eds``):

    * a channel that is on ramps its voltage linearly towards the set voltage at the ramp rate;
      switched off, it ramps down to 0 at the same rate;
    * while the current exceeds the trip limit the *limit* bit is set; after the trip time the
      channel *trips*: it switches off, discharges exponentially, latches the trip and sends
      EMCY 0x2310 (vendor byte 0 = channel). A current above the channel's current limit trips
      it at once. It cannot be switched on again (:class:`DeviceStateError`) until the trip
      event bit is cleared by writing 1 to it;
    * an open interlock input switches every channel off and discharges it (EMCY 0x9000);
      switching on while the interlock is open is refused;
    * the event register latches every rising edge of a status bit until written 1;
    * a refused set value sets the *input error* bit until the next accepted write.

    Protection, as the firmware of an HV module for MCP detectors holds it:

    * the detector's ratings (objects 0x2030-0x2033, power-on values in the EDS): a voltage
      limit, a current limit and a ramp-rate limit per channel, and the largest MCP
      differential V(MCP-out) - V(MCP-in). A set voltage, trip current or ramp rate above its
      limit is refused (:class:`SetValueLimitError`). Lowering a limit clamps the set value to
      it; a voltage limit below the channel's present voltage, or a differential below the
      present one, is refused. The node lets these objects change in PRE-OPERATIONAL only.
      No channel voltage ever exceeds its voltage limit;
    * the MCP group (MCP-in, MCP-out): at every integration step the measured voltages keep
      0 <= V(out) - V(in) <= differential, whatever is commanded and in whatever order
      (:func:`group_move`). A channel whose move would leave the range waits: its *held*
      status bit is set, the error register shows a voltage error (bits 0 and 2), and the
      rising edge sends EMCY 0xFF20 (vendor bytes: channel, :data:`HELD_REVERSE` or
      :data:`HELD_DIFFERENTIAL`). MCP-in switched on while MCP-out is off stays held at
      V(out). Switching MCP-out off switches MCP-in off too: both ramp down, the faster one
      held to the slower. A trip of either channel switches the other off, and while either
      is tripped or the interlock is open both discharge with one time constant (the longer
      of the two loads'), so the ratio of their voltages, hence the range, is kept; switching
      a group channel on while its partner's trip is latched is refused.

    Parameters
    ----------
    defaults : mapping
        Power-on values ``{(index, subindex): value}`` in EDS units.
    loads : sequence of HvLoad
        Load of each channel.

    Examples
    --------
    The ratings of a supply powered on with the EDS defaults (V; V(MCP-out) - V(MCP-in)):

    >>> from rfpmt.slow_control.nodes import device_defaults, load_object_dictionary
    >>> hv = HvSupply(device_defaults(load_object_dictionary("hv")))
    >>> [round(hv.read(HV_VOLTAGE_LIMIT, n)) for n in range(1, 5)]
    [3000, 1500, 3500, 500]
    >>> round(hv.read(HV_MCP_DIFFERENTIAL, 0))
    2000
    """

    indices = frozenset(
        {
            HV_COMMAND,
            HV_STATUS,
            HV_EVENTS,
            HV_VOLTAGE_SET,
            HV_VOLTAGE,
            HV_CURRENT,
            HV_RAMP_RATE,
            HV_TRIP_CURRENT,
            HV_TRIP_TIME,
            HV_INTERLOCK_INPUT,
        }
        | HV_CONFIGURATION
    )
    configuration_indices = HV_CONFIGURATION

    #: integration step (ns) while anything moves; trip times resolve to this step
    step: Final[float] = 1 * ms

    def __init__(
        self,
        defaults: Mapping[ObjectKey, Number],
        loads: tuple[HvLoad, ...] = DEFAULT_HV_LOADS,
    ) -> None:
        if len(loads) != len(HV_CHANNELS):
            msg = f"loads must have {len(HV_CHANNELS)} entries (one per channel); got {len(loads)}"
            raise DeviceValueError(msg)
        self._loads = loads
        super().__init__(defaults)

    def _reset(self) -> None:
        self.interlock_closed = True
        self.channels = [_HvChannel(load) for load in self._loads]
        self.mcp_differential = math.inf
        # the ratings first: the power-on set values are checked against them
        for (index, subindex), value in sorted(
            self._defaults.items(), key=lambda item: item[0][0] not in HV_CONFIGURATION
        ):
            if index in HV_SET_POINTS | HV_CONFIGURATION:
                self._write(index, subindex, value)
        self._update_status()

    def channel_number(self, channel: str | int) -> int:
        """Sub-index (1-4) of a channel given by name or number."""
        if isinstance(channel, int) and 1 <= channel <= len(HV_CHANNELS):
            return channel
        if channel in HV_CHANNELS:
            return HV_CHANNELS.index(str(channel)) + 1
        msg = f"channel={channel!r} is not an HV channel; use 1-4 or one of {HV_CHANNELS}"
        raise DeviceValueError(msg)

    def _channel(self, subindex: int) -> _HvChannel:
        if not 1 <= subindex <= len(self.channels):
            msg = f"HV channel sub-index {subindex} is not in 1..{len(self.channels)}"
            raise DeviceValueError(msg)
        return self.channels[subindex - 1]

    @property
    def mcp_pair(self) -> tuple[_HvChannel, _HvChannel]:
        """The MCP-in and MCP-out channels."""
        return self.channels[MCP_IN - 1], self.channels[MCP_OUT - 1]

    @property
    def error_register(self) -> int:
        register = 0
        if any(ch.tripped for ch in self.channels):
            register |= ERROR_GENERIC | ERROR_CURRENT
        if any(ch.held for ch in self.channels):
            register |= ERROR_GENERIC | ERROR_VOLTAGE
        if not self.interlock_closed:
            register |= ERROR_GENERIC | ERROR_MANUFACTURER
        return register

    def read(self, index: int, subindex: int) -> Number:
        if index == HV_INTERLOCK_INPUT:
            return int(self.interlock_closed)
        if index == HV_MCP_DIFFERENTIAL:
            return self.mcp_differential / volt
        ch = self._channel(subindex)
        values: dict[int, Callable[[], Number]] = {
            HV_COMMAND: lambda: int(ch.on),
            HV_STATUS: lambda: ch.status,
            HV_EVENTS: lambda: ch.events,
            HV_VOLTAGE_SET: lambda: ch.voltage_set / volt,
            HV_VOLTAGE: lambda: ch.voltage / volt,
            HV_CURRENT: lambda: ch.current / microampere,
            HV_RAMP_RATE: lambda: ch.ramp_rate / (volt / s),
            HV_TRIP_CURRENT: lambda: ch.trip_current / microampere,
            HV_TRIP_TIME: lambda: round(ch.trip_time / ms),
            HV_VOLTAGE_LIMIT: lambda: ch.voltage_limit / volt,
            HV_CURRENT_LIMIT: lambda: ch.current_limit / microampere,
            HV_RAMP_LIMIT: lambda: ch.ramp_limit / (volt / s),
        }
        return values[index]()

    def _write(self, index: int, subindex: int, value: Number) -> None:
        for channel in self.channels:
            channel.stuck = False  # anything written may let a held channel move again
        if index == HV_MCP_DIFFERENTIAL:
            self.mcp_differential = float(value) * volt
            return
        ch = self._channel(subindex)
        if index == HV_COMMAND:
            self._write_command(subindex, bool(value))
        elif index == HV_EVENTS:
            ch.events &= ~int(value)
            if int(value) & HV_TRIP:
                ch.tripped = False
            if int(value) & HV_INPUT_ERROR:
                ch.input_error = False
        elif index == HV_VOLTAGE_SET:
            ch.voltage_set = float(value) * volt
        elif index == HV_RAMP_RATE:
            ch.ramp_rate = float(value) * volt / s
        elif index == HV_TRIP_CURRENT:
            ch.trip_current = float(value) * microampere
        elif index == HV_TRIP_TIME:
            ch.trip_time = float(value) * ms
        elif index in HV_CONFIGURATION:
            self._write_rating(ch, index, float(value))
        else:
            msg = f"HV object 0x{index:04X} is not writable"
            raise DeviceValueError(msg)
        if index in HV_SET_POINTS:
            ch.input_error = False
        self._update_status()

    def check(self, index: int, subindex: int, value: Number) -> None:
        with self.lock:
            if index == HV_COMMAND and value:
                self._refuse_switch_on(subindex)
                return
            mcp_in, mcp_out = self.mcp_pair
            if index == HV_MCP_DIFFERENTIAL:
                gap = mcp_out.voltage - mcp_in.voltage
                if float(value) * volt < gap:
                    msg = (
                        f"MCP differential limit {float(value):g} V is below the present "
                        f"V(MCP-out) - V(MCP-in) = {gap / volt:g} V"
                    )
                    raise SetValueLimitError(msg, too_high=False)
                return
            if index not in _RATED or not 1 <= subindex <= len(self.channels):
                return
            ch, name = self.channels[subindex - 1], HV_CHANNELS[subindex - 1]
            attribute, unit = _RATED[index]
            scale = _UNITS[unit]
            if index == HV_VOLTAGE_LIMIT:
                if float(value) * volt < ch.voltage:
                    msg = (
                        f"HV channel {name}: voltage limit {float(value):g} V is below the "
                        f"present {ch.voltage / volt:g} V; ramp down first"
                    )
                    raise SetValueLimitError(msg, too_high=False)
            elif float(value) * scale > (limit := getattr(ch, attribute)):
                msg = (
                    f"HV channel {name}: {float(value):g} {unit} is above the channel's limit "
                    f"{limit / scale:g} {unit}"
                )
                raise SetValueLimitError(msg, too_high=True)

    def _refuse_switch_on(self, subindex: int) -> None:
        """Raise :class:`DeviceStateError` if channel ``subindex`` cannot be switched on now."""
        ch = self._channel(subindex)
        name = HV_CHANNELS[subindex - 1]
        if not self.interlock_closed:
            msg = f"HV channel {name}: cannot switch on while the interlock input is open"
            raise DeviceStateError(msg)
        if ch.tripped:
            msg = f"HV channel {name}: trip latched; clear the trip event bit before switching on"
            raise DeviceStateError(msg)
        if subindex in (MCP_IN, MCP_OUT):
            partner = MCP_OUT if subindex == MCP_IN else MCP_IN
            if self.channels[partner - 1].tripped:
                msg = (
                    f"HV channel {name}: the trip of {HV_CHANNELS[partner - 1]} (MCP group) "
                    f"is latched; clear it before switching on"
                )
                raise DeviceStateError(msg)

    def _write_command(self, subindex: int, on: bool) -> None:
        """Switch a channel (checked by :meth:`check`); MCP-out off takes MCP-in with it."""
        if subindex == MCP_OUT and not on:
            self.channels[MCP_IN - 1].on = False  # the group ramps down together
        self.channels[subindex - 1].on = on

    def _write_rating(self, ch: _HvChannel, index: int, value: float) -> None:
        if index == HV_VOLTAGE_LIMIT:
            ch.voltage_limit = value * volt
            ch.voltage_set = min(ch.voltage_set, ch.voltage_limit)
        elif index == HV_CURRENT_LIMIT:
            ch.current_limit = value * microampere
            ch.trip_current = min(ch.trip_current, ch.current_limit)
        else:
            ch.ramp_limit = value * volt / s
            ch.ramp_rate = min(ch.ramp_rate, ch.ramp_limit)

    def refuse_input(self, index: int, subindex: int) -> None:
        """Set the input-error bit of the channel whose set value was refused."""
        with self.lock:
            if index in HV_SET_POINTS and 1 <= subindex <= len(self.channels):
                self.channels[subindex - 1].input_error = True
                self._update_status()

    def _update_status(self) -> None:
        for ch in self.channels:
            target = ch.target(self.interlock_closed)
            status = 0
            if ch.on:
                status |= HV_ON
            if target is not None and ch.voltage != target and not ch.stuck:
                status |= HV_RAMPING
            if ch.tripped:
                status |= HV_TRIP
            if not self.interlock_closed:
                status |= HV_INTERLOCK
            if ch.over_time > 0.0:
                status |= HV_LIMIT
            if ch.input_error:
                status |= HV_INPUT_ERROR
            if ch.held:
                status |= HV_HELD
            ch.events |= status & ~ch.status
            ch.status = status

    def _group_discharges(self) -> bool:
        """True while the MCP group discharges (a trip latched in it, or the interlock open)."""
        return any(ch.target(self.interlock_closed) is None for ch in self.mcp_pair)

    def _max_step(self) -> float:
        for ch in self.channels:
            target = ch.target(self.interlock_closed)
            if target is None or (self._group_discharges() and ch in self.mcp_pair):
                target = 0.0
            moving = ch.voltage != target and not ch.stuck
            if moving or (ch.on and ch.current > ch.trip_current):  # ramps, trip timers
                return self.step
        return math.inf

    def _step(self, duration: float) -> float:
        wanted = []
        group_time = max(ch.load.discharge_time for ch in self.mcp_pair)
        for ch in self.channels:
            target = ch.target(self.interlock_closed)
            in_group = ch in self.mcp_pair
            if target is None or (in_group and self._group_discharges()):
                tau = group_time if in_group else ch.load.discharge_time
                voltage = relax(ch.voltage, 0.0, duration, tau)
                wanted.append(0.0 if voltage < 1e-6 * volt else voltage)
            else:
                wanted.append(ch.ramped(target, duration))
        mcp_in, mcp_out = self.mcp_pair
        start = (mcp_in.voltage, mcp_out.voltage)
        wish = (wanted[MCP_IN - 1], wanted[MCP_OUT - 1])
        moved = wish if self._group_discharges() else group_move(start, wish, self.mcp_differential)
        wanted[MCP_IN - 1], wanted[MCP_OUT - 1] = moved
        newly_held = []
        for number, (ch, before) in enumerate(zip(self.mcp_pair, start, strict=True), MCP_IN):
            held = not self._group_discharges() and (
                abs(wish[number - MCP_IN] - moved[number - MCP_IN]) > _HELD_TOLERANCE
            )
            if held and not ch.held:
                newly_held.append(number)
            ch.held = held
            ch.stuck = held and abs(wanted[number - 1] - before) <= _HELD_TOLERANCE
        for ch, voltage in zip(self.channels, wanted, strict=True):
            ch.voltage = voltage
        self._check_currents(duration)
        self._update_status()
        gap = mcp_out.voltage - mcp_in.voltage  # held at the nearer of the two bounds
        reason = HELD_REVERSE if gap <= self.mcp_differential - gap else HELD_DIFFERENTIAL
        for number in newly_held:
            self._emcy(EMCY_GROUP_HELD, bytes([number, reason]))
        self._error_changed()
        return duration

    def _check_currents(self, duration: float) -> None:
        """Trips: current above the trip limit for the trip time, or above the current limit."""
        for number, ch in enumerate(self.channels, start=1):
            if ch.on and ch.current > ch.trip_current:
                ch.over_time += duration
                if ch.over_time >= ch.trip_time or ch.current > ch.current_limit:
                    ch.tripped, ch.on, ch.over_time = True, False, 0.0
                    if ch in self.mcp_pair:
                        for partner in self.mcp_pair:
                            partner.on = False
                    self._update_status()
                    self._emcy(EMCY_OVER_CURRENT, bytes([number]))
            else:
                ch.over_time = 0.0

    # -- hooks for the simulation (not reachable over CAN) ---------------------------------------

    def set_interlock(self, closed: bool, t: float) -> None:
        """Drive the hard-wired interlock input at time ``t`` (ns)."""
        with self.lock:
            self.advance_to(t)
            if closed == self.interlock_closed:
                return
            self.interlock_closed = closed
            for ch in self.channels:
                ch.stuck = False
                if not closed:
                    ch.on = False
                    ch.over_time = 0.0
            self._update_status()
            if not closed:
                self._emcy(EMCY_EXTERNAL)
            self._error_changed()

    def set_leakage(self, channel: str | int, resistance: float, t: float) -> None:
        """Put a fault resistance (hepunits; ``math.inf`` removes it) in parallel with a load."""
        if not resistance > 0:
            msg = f"resistance={resistance / ohm} ohm must be > 0"
            raise DeviceValueError(msg)
        with self.lock:
            self.advance_to(t)
            self.channels[self.channel_number(channel) - 1].leakage = resistance


_UNITS: Final[dict[str, float]] = {"V": volt, "V/s": volt / s, "uA": microampere}
#: set value (or voltage limit) -> the channel attribute that bounds it, and its EDS unit
_RATED: Final[dict[int, tuple[str, str]]] = {
    HV_VOLTAGE_SET: ("voltage_limit", "V"),
    HV_RAMP_RATE: ("ramp_limit", "V/s"),
    HV_TRIP_CURRENT: ("current_limit", "uA"),
    HV_VOLTAGE_LIMIT: ("voltage", "V"),
}

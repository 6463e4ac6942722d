"""What the host checks before it sends a set value: safety limits and the paths of the MCP pair.

The MCP differential V(MCP-out) - V(MCP-in) is checked along the whole path the two voltages
take after a command (:class:`ChannelPath`, :func:`gap_range`), not only at its end.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Final

from hepunits import kilovolt, s, volt

from rfpmt.slow_control.devices import HV_CHANNELS
from rfpmt.slow_control.errors import SlowControlValueError

__all__ = ["GAP_TOLERANCE", "MCP_CHANNELS", "ChannelPath", "SafetyLimits", "gap_range"]

MCP_CHANNELS: Final[tuple[str, str]] = ("MCP-in", "MCP-out")
#: slack of the trajectory checks for the REAL32 rounding of set points and rates (hepunits)
GAP_TOLERANCE: Final[float] = 0.1 * volt


@dataclass(frozen=True)
class SafetyLimits:
    """Limits the host enforces before it sends a set value.

    Parameters
    ----------
    max_voltage : mapping of str to float
        Highest set voltage per HV channel (hepunits).
    max_ramp_rate : float
        Highest HV ramp rate (hepunits, volt / s).
    mcp_differential : tuple of float
        Allowed range of V(MCP-out) - V(MCP-in) between the set voltages (hepunits): the
        chevron must never be reverse biased nor over-volted.
    max_rf_amplitude : float
        Highest RF amplitude, peak to peak (hepunits).

    Raises
    ------
    SlowControlValueError
        If ``max_voltage`` does not name exactly the channels of ``HV_CHANNELS``.

    Examples
    --------
    >>> from hepunits import kilovolt
    >>> SafetyLimits().max_voltage["MCP-in"] / kilovolt
    1.5
    """

    max_voltage: Mapping[str, float] = field(
        default_factory=lambda: {
            "photocathode": 3 * kilovolt,
            "MCP-in": 1.5 * kilovolt,
            "MCP-out": 3.5 * kilovolt,
            "anode gap": 0.5 * kilovolt,
        }
    )
    max_ramp_rate: float = 100 * volt / s
    mcp_differential: tuple[float, float] = (0.0, 2 * kilovolt)
    max_rf_amplitude: float = 30 * volt

    def __post_init__(self) -> None:
        unknown = set(self.max_voltage) ^ set(HV_CHANNELS)
        if unknown:
            msg = f"max_voltage must name exactly the channels {HV_CHANNELS}; differs in {unknown}"
            raise SlowControlValueError(msg)


@dataclass(frozen=True)
class ChannelPath:
    """A straight ramp of one HV channel: from ``start`` to ``target`` at ``rate``.

    Parameters
    ----------
    start, target : float
        Voltages (hepunits).
    rate : float
        Ramp rate (hepunits, volt / s; > 0, ``math.inf`` for a jump).

    Raises
    ------
    SlowControlValueError
        If ``rate`` is not > 0.

    Examples
    --------
    >>> from hepunits import s, volt
    >>> path = ChannelPath(100 * volt, 300 * volt, 50 * volt / s)
    >>> path.arrival / s
    4.0
    >>> path.at(1 * s) / volt
    150.0
    """

    start: float
    target: float
    rate: float

    def __post_init__(self) -> None:
        if not self.rate > 0:
            msg = f"rate={self.rate / (volt / s):g} V/s must be > 0"
            raise SlowControlValueError(msg)

    @property
    def arrival(self) -> float:
        """Time (ns) at which the channel reaches its target (0 for a jump)."""
        return abs(self.target - self.start) / self.rate

    def at(self, t: float) -> float:
        """Voltage (hepunits) at time ``t`` (ns, >= 0) after the start."""
        if t >= self.arrival:
            return self.target
        return self.start + math.copysign(self.rate * t, self.target - self.start)


def gap_range(mcp_in: ChannelPath, mcp_out: ChannelPath) -> tuple[float, float]:
    """Lowest and highest V(MCP-out) - V(MCP-in) along two paths that start together.

    Exact: the difference of two straight ramps is piecewise linear with corners only where a
    channel arrives, so its extremes are among the start, the arrivals and the end.

    Returns
    -------
    tuple of float
        ``(lowest, highest)`` (hepunits).

    Examples
    --------
    MCP-in ramps up faster than MCP-out: the differential dips on the way, though both ends
    are at 200 V.

    >>> from hepunits import s, volt
    >>> mcp_in = ChannelPath(0 * volt, 800 * volt, 100 * volt / s)
    >>> mcp_out = ChannelPath(200 * volt, 1000 * volt, 50 * volt / s)
    >>> [round(gap / volt, 3) for gap in gap_range(mcp_in, mcp_out)]
    [-200.0, 200.0]
    """
    gaps = [mcp_out.start - mcp_in.start]
    gaps += [mcp_out.at(t) - mcp_in.at(t) for t in (mcp_in.arrival, mcp_out.arrival)]
    return min(gaps), max(gaps)

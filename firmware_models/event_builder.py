r"""Event builder of the readout board: front-end dead time, FIFO, readout link, backpressure.

Everything runs on the board clock, in integer ticks, so the model says exactly at which hit
the FIFO overflows.

Stages, per hit (hit times in ticks, sorted)
--------------------------------------------
1. *Front-end dead time* of ``dead_time_ticks``. Non-paralyzable: a hit is accepted only if
   it comes at least ``dead_time_ticks`` after the last *accepted* hit. Paralyzable: only if
   it comes at least that long after the previous hit of any kind (every hit restarts the dead
   time). A lost hit has status :data:`DEAD`.
2. *Backpressure* (optional): the FIFO asserts busy when its occupancy reaches
   ``high_watermark`` words and releases it when the occupancy has fallen to
   ``low_watermark``; a hit arriving while busy is refused at the input (:data:`BUSY`), so the
   loss is a clean dead time rather than data lost inside the stream.
3. *FIFO* of ``fifo_depth`` words: an accepted hit writes ``words_per_hit`` words at its tick.
   If fewer places are free, the whole hit is dropped (:data:`OVERFLOW`, never a partial
   event).
4. *Link*: a serializer moves ``link_bits_per_tick`` bits per tick, i.e. one word of
   ``word_bits`` bits takes ``word_bits / link_bits_per_tick`` ticks. Time is counted exactly
   in integer *bit slots* (``link_bits_per_tick`` slots per tick). A word leaves the FIFO when
   its transmission starts; transmissions follow one another back to back while the FIFO
   holds words, so the words still waiting at slot :math:`T` are
   :math:`\lceil (s_{last} - T)/w \rceil` with :math:`s_{last}` the start slot of the newest
   word and :math:`w` = ``word_bits``: an O(1) update per hit, no per-tick loop.

Overflow onset: with words written at :math:`r_{in}` words per tick and drained at
:math:`r_{out}` = ``link_bits_per_tick / word_bits``, a FIFO that starts empty overflows after
about ``fifo_depth`` / :math:`(r_{in} - r_{out})` ticks (:func:`overflow_onset`).

Units: ticks of the board clock (int64); ``clock_frequency`` of :class:`EventBuilderConfig` in 1/ns
(hepunits) converts to and from ns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt
from hepunits import MHz

from rfpmt.core.numba_config import kernel
from rfpmt.core.typing import IntArray
from rfpmt.core.validation import check, integer, quantity
from rfpmt.firmware_models.errors import FirmwareValueError

ACCEPTED: Final = 0
"""Status of a hit written to the FIFO."""
DEAD: Final = 1
"""Status of a hit lost in the front-end dead time."""
BUSY: Final = 2
"""Status of a hit refused while backpressure (busy) was asserted."""
OVERFLOW: Final = 3
"""Status of a hit dropped because the FIFO had too few free places."""

STATUS_NAMES: Final = ("accepted", "dead", "busy", "overflow")

DEAD_TIME_MODELS: Final = ("nonparalyzable", "paralyzable")


@dataclass(frozen=True)
class EventBuilderConfig:
    """Parameters of the event builder (see the module notes).

    Parameters
    ----------
    clock_frequency : float
        Board clock in 1/ns (hepunits; default 250 MHz, 4 ns ticks).
    word_bits : int
        Bits per FIFO word, 1 to 1024.
    words_per_hit : int
        Words written per accepted hit, 1 to ``fifo_depth``.
    fifo_depth : int
        FIFO places, words, 1 to 2**30.
    link_bits_per_tick : int
        Link bandwidth in bits per clock tick, 1 to 2**20 (default 40: 10 Gbit/s at 250 MHz).
    dead_time_ticks : int
        Front-end dead time, ticks, >= 0.
    dead_time_model : str
        ``"nonparalyzable"`` or ``"paralyzable"``.
    backpressure : bool
        Refuse hits while busy instead of letting the FIFO overflow.
    high_watermark, low_watermark : int
        Busy asserted at occupancy >= high, released at occupancy <= low (words);
        ``0 <= low < high <= fifo_depth``. Default high:
        ``fifo_depth - words_per_hit + 1`` (the next hit would not fit, so the FIFO never
        overflows), low: half the depth.
    """

    clock_frequency: float = 250 * MHz
    word_bits: int = 64
    words_per_hit: int = 1
    fifo_depth: int = 4096
    link_bits_per_tick: int = 40
    dead_time_ticks: int = 0
    dead_time_model: str = "nonparalyzable"
    backpressure: bool = False
    high_watermark: int | None = None
    low_watermark: int | None = None

    def __post_init__(self) -> None:
        clock = quantity("frequency", 1e-3 * MHz, unit="MHz")
        check(self.clock_frequency, "clock_frequency", clock, error=FirmwareValueError)
        for name, given in (
            ("word_bits", integer(1, 1024)),
            ("fifo_depth", integer(1, 1 << 30)),
            ("words_per_hit", None),  # at most one FIFO: checked once fifo_depth is
            ("link_bits_per_tick", integer(1, 1 << 20)),
            ("dead_time_ticks", integer(0, 1 << 40)),
        ):
            rule = given or integer(1, self.fifo_depth)
            value = check(getattr(self, name), name, rule, error=FirmwareValueError)
            object.__setattr__(self, name, value)  # a numpy integer is stored as int
        if self.dead_time_model not in DEAD_TIME_MODELS:
            msg = f"dead_time_model={self.dead_time_model!r}; valid: {', '.join(DEAD_TIME_MODELS)}"
            raise FirmwareValueError(msg)
        high, low = self.watermarks
        if not 0 <= low < high <= self.fifo_depth:
            msg = (
                f"watermarks low={low}, high={high} must satisfy "
                f"0 <= low < high <= fifo_depth={self.fifo_depth}"
            )
            raise FirmwareValueError(msg)

    @property
    def tick(self) -> float:
        """Clock period in ns."""
        return 1.0 / self.clock_frequency

    @property
    def watermarks(self) -> tuple[int, int]:
        """(high, low) backpressure watermarks in words, defaults filled in."""
        high = self.high_watermark
        if high is None:
            high = self.fifo_depth - self.words_per_hit + 1
        low = self.low_watermark
        if low is None:
            low = min(self.fifo_depth // 2, high - 1)
        return high, low

    @property
    def drain_rate(self) -> float:
        """Link drain rate, words per ns."""
        return self.link_bits_per_tick / self.word_bits * self.clock_frequency

    @property
    def max_hit_rate(self) -> float:
        """Largest hit rate (1/ns) the link sustains: drain rate / ``words_per_hit``."""
        return self.drain_rate / self.words_per_hit


@dataclass(frozen=True)
class EventBuilderResult:
    """Result of :func:`build_events`.

    Attributes
    ----------
    status : ndarray of int8, shape (n,)
        :data:`ACCEPTED`, :data:`DEAD`, :data:`BUSY` or :data:`OVERFLOW` per hit.
    occupancy : ndarray of int64, shape (n,)
        FIFO words waiting just after the hit was handled.
    departure : ndarray of int64, shape (n,)
        Tick at which the last word of an accepted hit has left on the link (-1 otherwise).
    first_overflow : int
        Index of the first :data:`OVERFLOW` hit, -1 if none.
    """

    status: npt.NDArray[np.int8]
    occupancy: IntArray
    departure: IntArray
    first_overflow: int

    def counts(self) -> dict[str, int]:
        """Number of hits of each status, by name."""
        found = np.bincount(self.status, minlength=len(STATUS_NAMES))
        return {name: int(found[i]) for i, name in enumerate(STATUS_NAMES)}


@kernel()
def _event_builder_kernel(
    ticks: IntArray,
    dead_ticks: int,
    paralyzable: bool,
    depth: int,
    words_per_hit: int,
    word_bits: int,
    bits_per_tick: int,
    backpressure: bool,
    high: int,
    low: int,
    status: npt.NDArray[np.int8],
    occupancy: IntArray,
    departure: IntArray,
) -> int:
    """Run the event builder over hits at ``ticks`` (sorted, int64); returns first overflow.

    Times inside are bit slots: ``slot = tick * bits_per_tick``. ``last_start`` is the slot at
    which the newest word starts its transmission; the link is free from ``last_start +
    word_bits`` on.
    """
    last_start = np.int64(-(1 << 62))
    dead_until = np.int64(-(1 << 62))
    busy = False
    first_overflow = -1
    for i in range(ticks.shape[0]):
        tick = ticks[i]
        slot = tick * bits_per_tick
        waiting = np.int64(0)
        if last_start > slot:
            waiting = (last_start - slot + word_bits - 1) // word_bits
        departure[i] = -1
        if busy and waiting <= low:
            busy = False
        if tick < dead_until:
            status[i] = 1
            if paralyzable:
                dead_until = tick + dead_ticks
        elif busy:
            status[i] = 2
        elif waiting + words_per_hit > depth:
            status[i] = 3
            if first_overflow < 0:
                first_overflow = i
            dead_until = tick + dead_ticks
        else:
            status[i] = 0
            dead_until = tick + dead_ticks
            start = max(slot, last_start + word_bits)
            last_start = start + (words_per_hit - 1) * word_bits
            waiting = (last_start - slot + word_bits - 1) // word_bits
            end = last_start + word_bits
            departure[i] = (end + bits_per_tick - 1) // bits_per_tick
            if backpressure and waiting >= high:
                busy = True
        occupancy[i] = waiting
    return first_overflow


def ticks_from_times(times: npt.ArrayLike, config: EventBuilderConfig) -> IntArray:
    """Clock ticks (int64, floor) of hit times in ns (>= 0)."""
    t = np.asarray(times, dtype=np.float64)
    if t.size and (not np.all(np.isfinite(t)) or np.min(t) < 0):
        msg = "times must be finite and >= 0 ns"
        raise FirmwareValueError(msg)
    return np.floor(t * config.clock_frequency).astype(np.int64)


def build_events(ticks: npt.ArrayLike, config: EventBuilderConfig) -> EventBuilderResult:
    """Push hits through dead time, FIFO and link.

    Parameters
    ----------
    ticks : array_like of int, shape (n,)
        Hit times in board-clock ticks, sorted (see :func:`ticks_from_times`).
    config : EventBuilderConfig
        Depths, bandwidth, dead time, backpressure.

    Returns
    -------
    EventBuilderResult

    Raises
    ------
    FirmwareValueError
        If ``ticks`` is not 1-D, not integer or not sorted.
    """
    values = np.asarray(ticks)
    if values.ndim != 1 or not (values.size == 0 or np.issubdtype(values.dtype, np.integer)):
        msg = f"ticks must be a 1-D integer array; got dtype {values.dtype}, shape {values.shape}"
        raise FirmwareValueError(msg)
    values = np.ascontiguousarray(values, dtype=np.int64)
    if values.size > 1 and np.any(np.diff(values) < 0):
        index = int(np.argmax(np.diff(values) < 0))
        msg = f"ticks must be sorted; ticks[{index + 1}]={values[index + 1]} < ticks[{index}]"
        raise FirmwareValueError(msg)
    n = values.size
    status = np.zeros(n, dtype=np.int8)
    occupancy = np.zeros(n, dtype=np.int64)
    departure = np.zeros(n, dtype=np.int64)
    high, low = config.watermarks
    first = _event_builder_kernel(
        values,
        config.dead_time_ticks,
        config.dead_time_model == "paralyzable",
        config.fifo_depth,
        config.words_per_hit,
        config.word_bits,
        config.link_bits_per_tick,
        config.backpressure,
        high,
        low,
        status,
        occupancy,
        departure,
    )
    return EventBuilderResult(status, occupancy, departure, int(first))


def overflow_onset(hit_rate: float, config: EventBuilderConfig) -> float:
    """Time (ns) after which a FIFO fed at constant ``hit_rate`` (1/ns) from empty overflows.

    :math:`D/(r\\,k - r_{out})` with :math:`D` the depth, :math:`k` words per hit and
    :math:`r_{out}` the drain rate (words/ns); ``inf`` when the link keeps up. Dead time and
    backpressure are not included (a constant-rate input above the dead-time limit is not
    meaningful).
    """
    if not (math.isfinite(hit_rate) and hit_rate >= 0):
        msg = f"hit_rate={hit_rate!r} must be finite and >= 0 (1/ns)"
        raise FirmwareValueError(msg)
    excess = hit_rate * config.words_per_hit - config.drain_rate
    if excess <= 0:
        return math.inf
    return config.fifo_depth / excess


def link_bandwidth(config: EventBuilderConfig) -> float:
    """Link bandwidth in bits per ns (``link_bits_per_tick`` x clock)."""
    return config.link_bits_per_tick * config.clock_frequency


__all__ = [
    "ACCEPTED",
    "BUSY",
    "DEAD",
    "OVERFLOW",
    "STATUS_NAMES",
    "EventBuilderConfig",
    "EventBuilderResult",
    "build_events",
    "link_bandwidth",
    "overflow_onset",
    "ticks_from_times",
]

"""Timepix3 raw data: the 64-bit packet format, Serval ``.tpx3`` chunks, encoder and decoder.

Stream layout
-------------
A raw stream is a sequence of little-endian 64-bit words. Serval files group them in *chunks*:
an 8-byte header ``b"TPX3"``, the chip index (1 byte), a mode byte and the chunk size in bytes
(uint16, a multiple of 8), followed by that many bytes of packets of that chip. A *bare* stream
(``framed=False``) has no headers; all its packets belong to one chip given by the caller.
:class:`Decoder` detects the layout from the first four bytes when ``framed`` is ``None``.

Packets (bits, 63 = most significant; the top nibble is the packet type)
------------------------------------------------------------------------
``0xB`` pixel hit (data-driven ToA/ToT mode)
    ``59..44`` pixel address: ``dcol = (addr >> 8) & 0xFE``, ``spix = (addr >> 1) & 0xFC``,
    ``pix = addr & 7``; column ``dcol + (pix >> 2)``, row ``spix + (pix & 3)``.
    ``43..30`` ToA (14 bits, 25 ns), ``29..20`` ToT (10 bits, 25 ns), ``19..16`` FToA (4 bits,
    1.5625 ns, *subtracted*), ``15..0`` SPIDR time (16 bits, units of 2^14 x 25 ns = 409.6 us).
    The coarse time ``spidr << 14 | toa`` has 30 bits and rolls over every 2^30 x 25 ns =
    26.84 s; the hit time is ``25 ns * coarse - 1.5625 ns * ftoa``.
``0x6`` TDC (external trigger input of the readout board)
    ``59..56`` sub-type (``0xF`` TDC1 rising, ``0xA`` TDC1 falling, ``0xE`` TDC2 rising,
    ``0xB`` TDC2 falling), ``55..44`` trigger counter (12 bits), ``43..9`` coarse time
    (35 bits, 3.125 ns, rolls over every 107.37 s), ``8..5`` fine stamp (1..12 in steps of
    3.125 ns / 12 = 260.4 ps; the value 0, seen once among the 13,291 words of the real test
    file, is read as 1), ``4..0`` reserved (zero). Time ``3.125 ns * coarse +
    260.4 ps * (stamp - 1)``.
``0x4`` global time
    sub-type ``0x4`` (word ``0x44``): ``47..16`` the low 32 bits of the 48-bit global clock
    (25 ns); sub-type ``0x5`` (``0x45``): ``31..16`` its high 16 bits; ``15..0`` the SPIDR time
    of the readout in both.
``0x5``, ``0x7`` control words
    SPIDR packet ids, end of readout, shutter: kept raw.

Any other type (including ``0xA``, the frame-mode count packet, not produced in data-driven
mode) is corrupt input and raises :class:`~rfpmt.firmware_models.errors.CorruptPacketError`
with the byte offset, as do a missing chunk header, a chunk size that is not a multiple of 8,
a bad TDC or global-time sub-type, a TDC stamp above 12, and a truncated stream.

Rollover extension
------------------
Pixel and TDC times are extended to int64 on one shared time base, each relative to the
previous timed word of the stream (pixel or TDC): a pixel coarse time is placed in the 2^30-tick
epoch that puts it within +-2^29 x 25 ns = +-13.4 s of the previous word's time, a TDC time
within +-2^34 x 3.125 ns = +-53.7 s. Between pixel hits this is a prefix sum of signed 30-bit
steps (one add in the decoder's dependency chain). Hits read out slightly out of time order on
either side of a rollover therefore keep their order (the test file ``rollover_test_data.tpx3``
checks it), and sparse hits are carried by the TDC words between them. The heuristic fails only
for a gap of more than 13.4 s without any timed word. The first timed word of a stream starts
in epoch 0; pixel and TDC times share the epoch whenever a TDC word comes before the first hit
or the acquisition starts within 26.84 s of the clock reset (a TDC word carries two more bits of
the clock than a pixel word). The 14-bit ToA rollover (409.6 us) is no separate issue: the
SPIDR word extends the ToA.

Functions
---------
:func:`decode_file` (pixel hits of a file), :func:`decode_records` (all record kinds of a
file), :func:`decode_bytes`, :func:`iter_decode` (blocks of bounded size, for files bigger
than memory), the stateful :class:`Decoder`, and the encoders :func:`encode_hits`,
:func:`encode_tdc`, :func:`encode_global_time`, :func:`frame_runs`, :func:`frame_chunks`.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
import numpy.typing as npt
from hepunits import ns
from numba import types
from numba.core.typing.templates import Signature
from numba.extending import intrinsic, overload

from rfpmt.core.numba_config import kernel
from rfpmt.core.typing import PathLike
from rfpmt.firmware_models.errors import CorruptPacketError, FirmwareValueError

__all__ = [
    "COARSE_PERIOD",
    "CONTROL_DTYPE",
    "FTOA_STEP",
    "GTIME_DTYPE",
    "GTIME_HIGH",
    "GTIME_LOW",
    "HEADER_MAGIC",
    "HIT_DTYPE",
    "MAX_CHUNK_BYTES",
    "PIXEL_ROLLOVER",
    "TDC_DTYPE",
    "TDC_FINE_STEP",
    "TDC_KINDS",
    "TDC_PERIOD",
    "TDC_ROLLOVER",
    "Decoder",
    "Tpx3Data",
    "decode_bytes",
    "decode_file",
    "decode_records",
    "decode_words_into",
    "encode_global_time",
    "encode_hits",
    "encode_tdc",
    "frame_chunks",
    "frame_runs",
    "iter_decode",
]

_U64Array = npt.NDArray[np.uint64]

COARSE_PERIOD: Final = 25.0 * ns
"""ToA / ToT clock period (40 MHz)."""
FTOA_STEP: Final = COARSE_PERIOD / 16
"""Fine ToA step: 1.5625 ns (640 MHz)."""
TDC_PERIOD: Final = 3.125 * ns
"""TDC coarse step (320 MHz)."""
TDC_FINE_STEP: Final = TDC_PERIOD / 12
"""TDC fine stamp step: 260.4 ps."""
PIXEL_ROLLOVER: Final = 2**30 * COARSE_PERIOD
"""Period of the 30-bit pixel coarse time: 26.84 s."""
TDC_ROLLOVER: Final = 2**35 * TDC_PERIOD
"""Period of the 35-bit TDC coarse time: 107.37 s."""

HEADER_MAGIC: Final = 0x33585054
"""The bytes ``b"TPX3"`` read as a little-endian uint32."""
MAX_CHUNK_BYTES: Final = 0xFFF8
"""Largest chunk payload a uint16 size can describe (a multiple of 8)."""

TDC_KINDS: Final = {"tdc1_rise": 0xF, "tdc1_fall": 0xA, "tdc2_rise": 0xE, "tdc2_fall": 0xB}
"""TDC sub-type nibbles by name."""
GTIME_LOW: Final = 0x4
GTIME_HIGH: Final = 0x5

HIT_DTYPE: Final = np.dtype(
    {
        "names": ["chip", "ftoa", "col", "row", "toa", "tot", "spidr", "time"],
        "formats": ["u1", "u1", "<u2", "<u2", "<u2", "<u2", "<u2", "<f8"],
        "offsets": [0, 1, 2, 4, 6, 8, 10, 16],
        "itemsize": 24,
    }
)
"""Pixel hits (24-byte records): raw counters and ``time`` (float64 ns, rollover-extended,
``1.5625 ns * (16 * coarse - ftoa)``; ``time / FTOA_STEP`` is the exact integer count of
fine steps). The layout packs the small fields into two little-endian 64-bit words (bytes
12..15 are zero padding) so that the decoder writes three words per hit."""

TDC_DTYPE: Final = np.dtype(
    [
        ("chip", np.uint8),
        ("kind", np.uint8),
        ("trigger", np.uint16),
        ("coarse", np.uint64),
        ("stamp", np.uint8),
        ("ticks", np.int64),
        ("time", np.float64),
    ]
)
"""TDC words: sub-type nibble ``kind``, raw ``coarse`` (35 bits) and ``stamp``, ``ticks``
(extended coarse time, 3.125 ns) and ``time`` (float64 ns, with the fine stamp)."""

GTIME_DTYPE: Final = np.dtype(
    [("chip", np.uint8), ("kind", np.uint8), ("value", np.uint32), ("spidr", np.uint16)]
)
"""Global-time words: ``kind`` 4 (low 32 bits in ``value``) or 5 (high 16 bits)."""

CONTROL_DTYPE: Final = np.dtype([("chip", np.uint8), ("word", np.uint64)])
"""Control words (types 0x5 and 0x7), raw."""

_M30: Final = (1 << 30) - 1
_M35: Final = (1 << 35) - 1

# kernel status codes -> message templates (index into the word array is reported separately)
_OK = 0
_NO_HEADER = 1
_BAD_SIZE = 2
_BAD_TYPE = 3
_BAD_TDC_KIND = 4
_BAD_TDC_STAMP = 5
_BAD_GTIME_KIND = 6
_MESSAGES: Final = {
    _NO_HEADER: "expected a chunk header b'TPX3'",
    _BAD_SIZE: "chunk size is not a multiple of 8 bytes",
    _BAD_TYPE: "unknown packet type",
    _BAD_TDC_KIND: "TDC sub-type is not one of 0xF, 0xA, 0xE, 0xB",
    _BAD_TDC_STAMP: "TDC fine stamp is above 12",
    _BAD_GTIME_KIND: "global-time sub-type is not 0x4 or 0x5",
}

# decoder state vector layout
_S_REMAINING = 0  # words left in the current chunk (framed streams)
_S_CHIP = 1  # chip of the current chunk
_S_PIXEL = 2  # extended coarse time of the last pixel hit (25 ns)
_S_TDC = 3  # extended coarse time of the last TDC word (3.125 ns)
_S_LAST = 4  # kind of the last timed word: 0 none, 1 pixel, 2 TDC
_S_INDEX = 5  # word index where the kernel stopped (the error, if any)
_S_LEN = 6


@dataclass(frozen=True)
class Tpx3Data:
    """Records decoded from a stream, each kind in stream order.

    Attributes
    ----------
    hits : numpy.ndarray of :data:`HIT_DTYPE`
    tdc : numpy.ndarray of :data:`TDC_DTYPE`
    gtime : numpy.ndarray of :data:`GTIME_DTYPE`
    control : numpy.ndarray of :data:`CONTROL_DTYPE`
    """

    hits: npt.NDArray[np.void]
    tdc: npt.NDArray[np.void]
    gtime: npt.NDArray[np.void]
    control: npt.NDArray[np.void]

    @property
    def n_packets(self) -> int:
        """Number of packets (chunk headers not counted)."""
        return len(self.hits) + len(self.tdc) + len(self.gtime) + len(self.control)

    @staticmethod
    def concatenate(parts: Sequence[Tpx3Data]) -> Tpx3Data:
        """Join decoded blocks in order."""
        return Tpx3Data(
            *(
                np.concatenate([getattr(p, name) for p in parts]) if parts else np.empty(0, dtype)
                for name, dtype in _KINDS
            )
        )


_KINDS: Final = (
    ("hits", HIT_DTYPE),
    ("tdc", TDC_DTYPE),
    ("gtime", GTIME_DTYPE),
    ("control", CONTROL_DTYPE),
)


def _float_bits(value: float) -> np.int64:
    """The IEEE-754 bits of a float64 as an int64 (in kernels: one register move), so that
    a float field is stored through the int64 view of a record."""
    return np.float64(value).view(np.int64)


@intrinsic
def _bitcast_float(_typingctx: Any, value: types.Type) -> tuple[Signature, Any] | None:
    """numba intrinsic: reinterpret a float64 as an int64."""
    if value != types.float64:
        return None

    def codegen(context: Any, builder: Any, _signature: Signature, args: list[Any]) -> Any:
        return builder.bitcast(args[0], context.get_value_type(types.int64))

    return types.int64(types.float64), codegen


@overload(_float_bits)
def _float_bits_in_kernels(value: Any) -> Any:  # numba: the same parameters as ``bits``
    if not isinstance(value, types.Float):
        return None

    def bits(value: Any) -> np.int64:
        # numba supplies the typing context argument of the intrinsic
        return _bitcast_float(np.float64(value))  # type: ignore[call-arg]

    return bits


@kernel()
def _decode_hits(
    words: npt.NDArray[np.int64],
    start: int,
    end: int,
    chip: int,
    ext25: int,
    prev30: int,
    h_int: npt.NDArray[np.int64],
    nh: np.uint64,
) -> tuple[np.int64, int, int, np.uint64]:
    """Decode the run of hits from ``words[start]`` (a hit) to ``end`` or the next word of
    another kind, into records ``nh``, ``nh + 1``, ... of the :data:`HIT_DTYPE` view
    ``h_int`` (see :func:`_decode_kernel`).

    A function of its own, so that the compiled loop keeps its few values in registers
    (one output array: the time goes in as its bits).
    ``ext25`` and ``prev30`` are the extended and raw coarse time (25 ns) of the previous
    hit. Returns the index of the first word not decoded, the new ``ext25`` and ``prev30``
    and the next output row.
    """
    # unsigned indices: numba then skips its negative-index wraparound on each access
    j = np.uint64(start)
    stop = np.uint64(end)
    one = np.uint64(1)
    two = np.uint64(2)
    three = np.uint64(3)
    at = three * nh  # the first of the three words of the next output record
    w = words[j]
    while True:
        spidr = w & 0xFFFF
        toa = (w >> 30) & 0x3FFF
        ftoa = (w >> 16) & 0xF
        coarse = (spidr << 14) | toa
        # nearest epoch to the previous timed word: a prefix sum of signed 30-bit steps
        ext25 += ((coarse - prev30) << 34) >> 34
        prev30 = coarse
        addr = (w >> 44) & 0xFFFF
        col = ((addr >> 8) & 0xFE) + ((addr >> 2) & 1)
        row = ((addr >> 1) & 0xFC) + (addr & 3)
        # the record layout of HIT_DTYPE, as three 64-bit words
        h_int[at] = chip | (ftoa << 8) | (col << 16) | (row << 32) | (toa << 48)
        h_int[at + one] = ((w >> 20) & 0x3FF) | (spidr << 16)
        h_int[at + two] = _float_bits(((ext25 << 4) - ftoa) * 1.5625)
        at += three
        j += one
        if j == stop:
            break
        w = words[j]
        if (w >> 60) & 0xF != 0xB:
            break
    return np.int64(j), ext25, prev30, at // three


@kernel()
def _decode_kernel(
    words: npt.NDArray[np.int64],
    framed: bool,
    state: npt.NDArray[np.int64],
    h_int: npt.NDArray[np.int64],
    t_chip: npt.NDArray[np.uint8],
    t_kind: npt.NDArray[np.uint8],
    t_trigger: npt.NDArray[np.uint16],
    t_coarse: npt.NDArray[np.uint64],
    t_stamp: npt.NDArray[np.uint8],
    t_ticks: npt.NDArray[np.int64],
    t_time: npt.NDArray[np.float64],
    g_chip: npt.NDArray[np.uint8],
    g_kind: npt.NDArray[np.uint8],
    g_value: npt.NDArray[np.uint32],
    g_spidr: npt.NDArray[np.uint16],
    c_chip: npt.NDArray[np.uint8],
    c_word: npt.NDArray[np.uint64],
    counts: npt.NDArray[np.int64],
) -> int:
    """Decode ``words`` (the stream as int64) into the output columns; return a status code.

    ``h_int`` is the int64 view, shape (3 n,), of the :data:`HIT_DTYPE` output; runs of
    hits go to :func:`_decode_hits`. ``state`` (int64, length 6, layout ``_S_*``) carries
    the chunk position, chip and the rollover references between calls and receives the
    word index where decoding stopped. ``counts`` (int64, length 4) receives the number of
    hits, TDC, global-time and control records written. Times: TDC ``ticks`` in 3.125 ns,
    ``time`` columns in ns. Status 0 is success; the others index ``_MESSAGES``.
    """
    remaining = state[0]
    chip = state[1]
    ext25 = state[2]  # extended coarse time of the last pixel hit, 25 ns
    tdc_ext = state[3]  # extended coarse time of the last TDC word, 3.125 ns
    last_kind = state[4]  # kind of the last timed word: 0 none, 1 pixel, 2 TDC
    prev30 = ext25 & 0x3FFFFFFF
    prev35 = tdc_ext & 0x7FFFFFFFF
    # unsigned output indices: numba then skips its negative-index wraparound on each store
    nh = np.uint64(0)
    nt = np.uint64(0)
    ng = np.uint64(0)
    nc = np.uint64(0)
    one = np.uint64(1)
    status = 0
    n = words.shape[0]
    i = 0
    while i < n and status == 0:
        if framed:
            if remaining == 0:
                header = words[i]
                if (header & 0xFFFFFFFF) != 0x33585054:
                    status = 1
                    break
                size = (header >> 48) & 0xFFFF
                if size & 7:
                    status = 2
                    break
                chip = (header >> 32) & 0xFF
                remaining = size >> 3
                i += 1
                continue
            end = min(n, i + remaining)
        else:
            end = n
        j = i
        while j < end:
            w = words[j]
            kind = (w >> 60) & 0xF
            if kind == 0xB:
                if last_kind != 1:
                    coarse = ((w & 0xFFFF) << 14) | ((w >> 30) & 0x3FFF)
                    ext25 = tdc_ext >> 3 if last_kind == 2 else coarse
                    prev30 = ext25 & 0x3FFFFFFF
                    last_kind = 1
                stop, ext25, prev30, nh = _decode_hits(
                    words, j, end, chip, ext25, prev30, h_int, nh
                )
                j = int(stop)
                continue
            if kind == 0x6:
                sub = (w >> 56) & 0xF
                stamp = (w >> 5) & 0xF
                if sub not in (0xF, 0xA, 0xE, 0xB):
                    status = 4
                    break
                if stamp > 12:
                    status = 5
                    break
                coarse35 = (w >> 9) & 0x7FFFFFFFF
                if last_kind != 2:
                    tdc_ext = ext25 << 3 if last_kind == 1 else coarse35
                    prev35 = tdc_ext & 0x7FFFFFFFF
                    last_kind = 2
                tdc_ext += ((coarse35 - prev35) << 29) >> 29  # signed 35-bit step
                prev35 = coarse35
                t_chip[nt] = chip
                t_kind[nt] = sub
                t_trigger[nt] = (w >> 44) & 0xFFF
                t_coarse[nt] = coarse35
                t_stamp[nt] = stamp
                t_ticks[nt] = tdc_ext
                t_time[nt] = tdc_ext * 3.125 + (max(stamp, 1) - 1) * (3.125 / 12.0)
                nt += one
            elif kind == 0x4:
                sub = (w >> 56) & 0xF
                if sub == 0x4:
                    g_value[ng] = (w >> 16) & 0xFFFFFFFF
                elif sub == 0x5:
                    g_value[ng] = (w >> 16) & 0xFFFF
                else:
                    status = 6
                    break
                g_chip[ng] = chip
                g_kind[ng] = sub
                g_spidr[ng] = w & 0xFFFF
                ng += one
            elif kind in (0x7, 0x5):
                c_chip[nc] = chip
                c_word[nc] = w
                nc += one
            else:
                status = 3
                break
            j += 1
        if framed:
            remaining -= j - i
        i = j
    state[0] = remaining
    state[1] = chip
    state[2] = ext25
    state[3] = tdc_ext
    state[4] = last_kind
    state[5] = i
    counts[0] = nh
    counts[1] = nt
    counts[2] = ng
    counts[3] = nc
    return status


def _trimmed(array: npt.NDArray[np.void], count: int) -> npt.NDArray[np.void]:
    """The first ``count`` rows; a copy when they fill little of the (lazily paged) buffer."""
    return array[:count].copy() if 4 * count < len(array) else array[:count]


class Decoder:
    """Incremental decoder of a raw Timepix3 stream, fed in blocks of any size.

    The state that crosses block boundaries is real: the position inside a chunk, its chip, the
    rollover reference and up to 7 bytes of an incomplete word. :meth:`feed` decodes a block;
    :meth:`finish` checks that the stream did not end inside a word or a chunk.

    Parameters
    ----------
    framed : bool, optional
        ``True`` for Serval chunks, ``False`` for a bare word stream, ``None`` (default) to
        decide from the first four bytes (``b"TPX3"`` means framed).
    chip : int
        Chip index of a bare stream (0..255); ignored for framed streams.
    reuse_buffers : bool
        Decode every block into the same output arrays (grown when a block needs more), so
        the output memory is paged in once instead of per block. The records returned by
        :meth:`feed` are then views that the next call overwrites: copy what you keep.
    """

    def __init__(
        self, *, framed: bool | None = None, chip: int = 0, reuse_buffers: bool = False
    ) -> None:
        if not 0 <= chip <= 255:
            msg = f"chip must be in 0..255; got {chip}"
            raise FirmwareValueError(msg)
        self.framed = framed
        self._state = np.zeros(_S_LEN, dtype=np.int64)
        self._state[_S_CHIP] = chip
        self._pending = b""
        self._buffers = [np.empty(0, dtype) for _, dtype in _KINDS] if reuse_buffers else None
        self.offset = 0
        """Bytes of the stream consumed so far (complete words)."""

    def feed(self, block: bytes | bytearray | memoryview | npt.NDArray[np.uint8]) -> Tpx3Data:
        """Decode the next block of the stream.

        Raises
        ------
        CorruptPacketError
            On a corrupt packet or chunk header; the message gives its byte offset.
        """
        data = np.frombuffer(block, dtype=np.uint8)
        if self._pending:
            data = np.concatenate([np.frombuffer(self._pending, dtype=np.uint8), data])
        if self.framed is None and len(data) >= 4:
            self.framed = data[:4].tobytes() == b"TPX3"
        usable = len(data) - len(data) % 8
        self._pending = data[usable:].tobytes()
        words = np.ascontiguousarray(data[:usable]).view("<u8")
        result = decode_words_into(
            words, bool(self.framed), self._state, self.offset, buffers=self._buffers
        )
        self.offset += usable
        return result

    def finish(self) -> None:
        """Check that the stream ended on a packet and chunk boundary.

        Raises
        ------
        CorruptPacketError
            If bytes of an incomplete word are left, or the last chunk is shorter than its
            header says.
        """
        if self._pending:
            msg = (
                f"stream truncated at byte offset {self.offset}: {len(self._pending)} bytes "
                "of an incomplete 8-byte packet"
            )
            raise CorruptPacketError(msg)
        if self._state[_S_REMAINING]:
            msg = (
                f"stream truncated at byte offset {self.offset}: the last chunk misses "
                f"{8 * int(self._state[_S_REMAINING])} bytes its header announced"
            )
            raise CorruptPacketError(msg)


def decode_words_into(
    words: _U64Array,
    framed: bool,
    state: npt.NDArray[np.int64],
    offset: int,
    *,
    buffers: list[npt.NDArray[np.void]] | None = None,
) -> Tpx3Data:
    """Decode an array of words with an explicit decoder state (see :class:`Decoder`).

    Parameters
    ----------
    words : numpy.ndarray of uint64, shape (n,)
        Packets (and chunk headers when ``framed``).
    framed : bool
        Whether chunk headers are expected.
    state : numpy.ndarray of int64, shape (6,)
        Decoder state, updated in place.
    offset : int
        Byte offset of ``words[0]`` in the stream, for error messages.
    buffers : list of numpy.ndarray, optional
        Output arrays of the four record kinds (:data:`HIT_DTYPE`, :data:`TDC_DTYPE`,
        :data:`GTIME_DTYPE`, :data:`CONTROL_DTYPE`) to decode into; one shorter than
        ``words`` is replaced in the list by one of that length. The records returned are
        then views of them. Without it, new arrays (the pages they do not use are never
        touched; small results are copied out).
    """
    n = len(words)
    if buffers is None:
        outputs = [np.empty(n, dtype) for _, dtype in _KINDS]
    else:
        for k, (_, dtype) in enumerate(_KINDS):
            if len(buffers[k]) < n:
                buffers[k] = np.empty(n, dtype)
        outputs = buffers
    hits, tdc, gtime, control = outputs
    counts = np.zeros(4, dtype=np.int64)
    status = _decode_kernel(
        words.view(np.int64),
        framed,
        state,
        hits.view(np.int64),
        tdc["chip"],
        tdc["kind"],
        tdc["trigger"],
        tdc["coarse"],
        tdc["stamp"],
        tdc["ticks"],
        tdc["time"],
        gtime["chip"],
        gtime["kind"],
        gtime["value"],
        gtime["spidr"],
        control["chip"],
        control["word"],
        counts,
    )
    if status != _OK:
        index = int(state[_S_INDEX])
        value = int(words[index])
        msg = (
            f"corrupt Timepix3 stream at byte offset {offset + 8 * index}: "
            f"{_MESSAGES[int(status)]} (word 0x{value:016x}, packet type 0x{value >> 60:x})"
        )
        raise CorruptPacketError(msg)
    sizes = [int(count) for count in counts]
    if buffers is None:
        return Tpx3Data(*(_trimmed(out, size) for out, size in zip(outputs, sizes, strict=True)))
    return Tpx3Data(*(out[:size] for out, size in zip(outputs, sizes, strict=True)))


def decode_bytes(
    data: bytes | bytearray | memoryview | npt.NDArray[np.uint8],
    *,
    framed: bool | None = None,
    chip: int = 0,
) -> Tpx3Data:
    """Decode a complete stream held in memory.

    Parameters
    ----------
    data : bytes-like
        The raw stream.
    framed, chip
        See :class:`Decoder`.

    Returns
    -------
    Tpx3Data
        The records of every kind (hits, TDC, global time, control), in stream order.

    Raises
    ------
    CorruptPacketError
        On corrupt or truncated input; the message gives the byte offset.

    Examples
    --------
    Two pixel hits, framed as one Serval chunk of chip 0, decoded back:

    >>> import numpy as np
    >>> words = encode_hits(col=[10, 11], row=[20, 20], toa=[40, 41], tot=[5, 7], ftoa=[3, 0],
    ...                     spidr=[0, 0])
    >>> data = decode_bytes(frame_runs(words, np.zeros(2, dtype=np.int64)))
    >>> data.hits[["col", "row", "tot"]].tolist()
    [(10, 20, 5), (11, 20, 7)]
    >>> data.hits["time"].tolist()  # ns: 25 ns * toa - 1.5625 ns * ftoa
    [995.3125, 1025.0]
    """
    decoder = Decoder(framed=framed, chip=chip)
    result = decoder.feed(data)
    decoder.finish()
    return result


def iter_decode(
    path: PathLike,
    *,
    block_bytes: int = 1 << 26,
    framed: bool | None = None,
    chip: int = 0,
    reuse_buffers: bool = False,
) -> Iterator[Tpx3Data]:
    """Decode a file block by block with bounded memory.

    Parameters
    ----------
    path : path-like
        A ``.tpx3`` file or a bare word stream.
    block_bytes : int
        Bytes read per block (>= 8; default 64 MiB). Memory use is a small multiple of it.
    framed, chip, reuse_buffers
        See :class:`Decoder`. With ``reuse_buffers`` each block's records are overwritten by
        the next block: consume (e.g. write) them before asking for the next.

    Yields
    ------
    Tpx3Data
        The records of each block, in stream order; the rollover extension is continuous
        across blocks, so concatenating the blocks equals a one-shot decode.
    """
    if block_bytes < 8:
        msg = f"block_bytes must be >= 8; got {block_bytes}"
        raise FirmwareValueError(msg)
    decoder = Decoder(framed=framed, chip=chip, reuse_buffers=reuse_buffers)
    buffer = bytearray(block_bytes)
    view = memoryview(buffer)
    with Path(path).open("rb") as file:
        while True:
            size = file.readinto(buffer)
            if not size:
                break
            yield decoder.feed(view[:size])
    decoder.finish()


def decode_records(path: PathLike, *, framed: bool | None = None, chip: int = 0) -> Tpx3Data:
    """Decode every record kind of a file at once (hits, TDC, global time, control)."""
    return decode_bytes(np.fromfile(path, dtype=np.uint8), framed=framed, chip=chip)


def decode_file(
    path: PathLike, *, framed: bool | None = None, chip: int = 0
) -> npt.NDArray[np.void]:
    """Decode the pixel hits of a file, in file order.

    Parameters
    ----------
    path : path-like
        A Serval ``.tpx3`` file (or a bare word stream).
    framed, chip
        See :class:`Decoder`.

    Returns
    -------
    numpy.ndarray of :data:`HIT_DTYPE`, shape (n_hits,)
        Fields ``chip, col, row, toa, tot, ftoa, spidr`` (raw counters) and ``time``
        (float64 ns, rollover-extended).
    """
    return decode_records(path, framed=framed, chip=chip).hits


def _field(values: npt.ArrayLike, name: str, bits: int, n: int) -> npt.NDArray[np.uint64]:
    array = np.broadcast_to(np.asarray(values), (n,))
    if array.size and (np.min(array) < 0 or np.max(array) >= 1 << bits):
        msg = (
            f"{name} must be in 0..{(1 << bits) - 1}; got values in "
            f"{np.min(array)}..{np.max(array)}"
        )
        raise FirmwareValueError(msg)
    return array.astype(np.uint64)


def encode_hits(
    col: npt.ArrayLike,
    row: npt.ArrayLike,
    toa: npt.ArrayLike,
    tot: npt.ArrayLike,
    ftoa: npt.ArrayLike,
    spidr: npt.ArrayLike,
) -> _U64Array:
    """Encode pixel hits as type-0xB packets.

    Parameters
    ----------
    col, row : array_like of int
        Pixel column and row, 0..255.
    toa : array_like of int
        ToA, 0..16383 (25 ns).
    tot : array_like of int
        ToT, 0..1023 (25 ns).
    ftoa : array_like of int
        Fine ToA, 0..15 (1.5625 ns, subtracted from the coarse time).
    spidr : array_like of int
        SPIDR time, 0..65535 (409.6 us).

    Returns
    -------
    numpy.ndarray of uint64, shape (n,)
    """
    n = int(np.broadcast(col, row, toa, tot, ftoa, spidr).size)
    c = _field(col, "col", 8, n)
    r = _field(row, "row", 8, n)
    pix = ((c & np.uint64(1)) << np.uint64(2)) | (r & np.uint64(3))
    addr = ((c & np.uint64(0xFE)) << np.uint64(8)) | ((r & np.uint64(0xFC)) << np.uint64(1)) | pix
    words: _U64Array = (
        (np.uint64(0xB) << np.uint64(60))
        | (addr << np.uint64(44))
        | (_field(toa, "toa", 14, n) << np.uint64(30))
        | (_field(tot, "tot", 10, n) << np.uint64(20))
        | (_field(ftoa, "ftoa", 4, n) << np.uint64(16))
        | _field(spidr, "spidr", 16, n)
    )
    return words


def encode_tdc(
    coarse: npt.ArrayLike,
    stamp: npt.ArrayLike,
    trigger: npt.ArrayLike,
    kind: str = "tdc1_rise",
) -> _U64Array:
    """Encode TDC packets (type 0x6).

    Parameters
    ----------
    coarse : array_like of int
        Coarse time, 0..2^35-1 (3.125 ns).
    stamp : array_like of int
        Fine stamp, 1..12 (260.4 ps steps).
    trigger : array_like of int
        Trigger counter, 0..4095.
    kind : str
        One of :data:`TDC_KINDS`.
    """
    if kind not in TDC_KINDS:
        msg = f"kind must be one of {sorted(TDC_KINDS)}; got {kind!r}"
        raise FirmwareValueError(msg)
    n = int(np.broadcast(coarse, stamp, trigger).size)
    s = _field(stamp, "stamp", 4, n)
    if n and (np.min(s) < 1 or np.max(s) > 12):
        msg = f"stamp must be in 1..12; got values in {np.min(s)}..{np.max(s)}"
        raise FirmwareValueError(msg)
    words: _U64Array = (
        (np.uint64(0x60 | TDC_KINDS[kind]) << np.uint64(56))
        | (_field(trigger, "trigger", 12, n) << np.uint64(44))
        | (_field(coarse, "coarse", 35, n) << np.uint64(9))
        | (s << np.uint64(5))
    )
    return words


def encode_global_time(clock: npt.ArrayLike, spidr: npt.ArrayLike) -> _U64Array:
    """Encode 48-bit global clock values (25 ns) as pairs of words ``0x44`` (low), ``0x45``.

    Returns
    -------
    numpy.ndarray of uint64, shape (2 n,)
        Low and high word of each value, interleaved.
    """
    n = int(np.broadcast(clock, spidr).size)
    value = _field(clock, "clock", 48, n)
    s = _field(spidr, "spidr", 16, n)
    low = (np.uint64(0x44) << np.uint64(56)) | ((value & np.uint64(0xFFFFFFFF)) << np.uint64(16))
    high = (np.uint64(0x45) << np.uint64(56)) | ((value >> np.uint64(32)) << np.uint64(16))
    out = np.empty(2 * n, dtype=np.uint64)
    out[0::2] = low | s
    out[1::2] = high | s
    return out


def frame_runs(
    words: npt.ArrayLike,
    chips: npt.ArrayLike,
    *,
    mode: int = 0,
    chunk_bytes: int = MAX_CHUNK_BYTES,
) -> bytes:
    """Wrap packets in Serval chunks (header ``TPX3``, chip, mode, size), one per run of chip.

    Parameters
    ----------
    words : array_like of uint64, shape (n,)
        Packets in stream order.
    chips : array_like of int, shape (n,) or scalar
        Chip index (0..255) of each packet; a new chunk starts where it changes and when a
        chunk is full.
    mode : int
        Mode byte, 0..255.
    chunk_bytes : int
        Most payload bytes per chunk: a multiple of 8 in 8..65528.

    Returns
    -------
    bytes
        The framed stream.
    """
    if not (8 <= chunk_bytes <= MAX_CHUNK_BYTES and chunk_bytes % 8 == 0):
        msg = f"chunk_bytes must be a multiple of 8 in 8..{MAX_CHUNK_BYTES}; got {chunk_bytes}"
        raise FirmwareValueError(msg)
    if not 0 <= mode <= 255:
        msg = f"mode must be in 0..255; got {mode}"
        raise FirmwareValueError(msg)
    packets = np.ascontiguousarray(words, dtype="<u8").reshape(-1)
    n = len(packets)
    chip = _field(chips, "chip", 8, n).astype(np.int64)
    per_chunk = chunk_bytes // 8
    run_start = np.ones(n, dtype=bool)
    run_start[1:] = chip[1:] != chip[:-1]
    first = np.flatnonzero(run_start)
    position = np.arange(n) - np.repeat(first, np.diff(np.append(first, n)))
    starts = np.flatnonzero(position % per_chunk == 0)  # first packet of each chunk
    sizes = np.diff(np.append(starts, n)).astype(np.uint64)
    headers = (
        np.uint64(HEADER_MAGIC)
        | (chip[starts].astype(np.uint64) << np.uint64(32))
        | (np.uint64(mode) << np.uint64(40))
        | ((sizes * np.uint64(8)) << np.uint64(48))
    )
    out = np.empty(n + len(starts), dtype="<u8")
    header_at = starts + np.arange(len(starts))
    out[header_at] = headers
    mask = np.ones(len(out), dtype=bool)
    mask[header_at] = False
    out[mask] = packets
    return out.tobytes()


def frame_chunks(
    words: npt.ArrayLike, chip: int = 0, *, mode: int = 0, chunk_bytes: int = MAX_CHUNK_BYTES
) -> bytes:
    """Wrap packets of one chip in Serval chunks (see :func:`frame_runs`)."""
    if not 0 <= chip <= 255:
        msg = f"chip must be in 0..255; got {chip}"
        raise FirmwareValueError(msg)
    return frame_runs(words, chip, mode=mode, chunk_bytes=chunk_bytes)

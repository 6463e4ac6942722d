"""Hit finding with hysteresis on a shaped waveform.

A hit *arms* when the shaped signal reaches ``arm`` and *disarms* at the first sample below
``disarm`` (``disarm <= arm``), so noise riding on the threshold cannot split one pulse. A
re-arm less than ``min_gap`` samples after a disarm continues the previous hit (a noisy tail is
one hit, not three). Inside a hit, a dip of at least ``prominence`` below a maximum followed by
a rise of at least ``prominence`` is a second pulse: the hit is flagged ``PILEUP``. Hits whose
starts lie less than ``resolution`` samples after the previous stop (their integration windows
overlap: the pulses are closer than the pulse-pair resolution) are both flagged ``PILEUP``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from rfpmt.dsp.flags import PILEUP, TRUNCATED
from rfpmt.numba_config import kernel


@kernel()
def find_hits(
    y: npt.NDArray[Any],
    tile_max: npt.NDArray[Any],
    tile: int,
    arm: float,
    disarm: float,
    min_gap: int,
    prominence: float,
    resolution: int,
    starts: npt.NDArray[np.int64],
    stops: npt.NDArray[np.int64],
    flags: npt.NDArray[np.uint32],
) -> tuple[int, bool]:
    """Find the hit intervals of one shaped waveform.

    Parameters
    ----------
    y : ndarray, shape (n_samples,)
        Shaped, baseline-subtracted waveform with positive pulses (may be a strided view).
    tile_max : ndarray, shape (ceil(n_samples / tile),)
        Upper bounds of ``y`` over tiles of ``tile`` samples: while disarmed, a tile whose
        bound is below ``arm`` is skipped without reading it. ``[inf]`` with
        ``tile = n_samples`` scans every sample.
    tile : int
        Tile length in samples, >= 1.
    arm, disarm : float
        Thresholds in the units of ``y``, ``disarm <= arm``.
    min_gap : int
        A re-arm fewer than this many samples after a disarm continues the previous hit.
    prominence : float
        Dip-and-rise inside a hit that counts as a second pulse (units of ``y``).
    resolution : int
        Pulse-pair resolution in samples: neighbouring hits closer than this are pile-up.
    starts, stops : ndarray of int64, shape (max_hits,)
        Output: first sample at or above ``arm`` and first sample below ``disarm`` after it
        (exclusive end; ``n_samples`` when the record ends inside the hit).
    flags : ndarray of uint32, shape (max_hits,)
        Output: ``PILEUP`` and ``TRUNCATED`` bits per hit.

    Returns
    -------
    n_hits : int
        Number of hits written.
    overflow : bool
        True when the waveform had more hits than ``len(starts)``; the later ones are dropped.
    """
    capacity = starts.shape[0]
    n_samples = y.shape[0]
    n_tiles = tile_max.shape[0]
    n = 0
    armed = False
    start = 0
    flag = np.uint32(0)
    peak = 0.0
    valley = 0.0
    overflow = False
    t = 0
    j = 0  # tile of sample t, followed without divisions (integer division is slow)
    tile_end = tile
    while t < n_samples and not overflow:  # no break: numba then drops its refcounting
        if t == tile_end:  # t moves by one sample or to the end of its tile
            j += 1
            tile_end += tile
        if not armed and tile_max[j] < arm:  # skip this and the next quiet tiles
            j += 1
            while j < n_tiles and tile_max[j] < arm:
                j += 1
            t = j * tile
            tile_end = t + tile
            continue
        v = float(y[t])
        t += 1
        if not armed:
            if v < arm:
                continue
            if n > 0 and t - 1 - stops[n - 1] < min_gap:
                n -= 1
                start = starts[n]
                flag = flags[n]
            elif n == capacity:
                overflow = True
                continue
            else:
                start = t - 1
                flag = np.uint32(0)
                peak = v
                valley = v
            armed = True
        valley = min(valley, v)
        if peak - valley >= prominence and v - valley >= prominence:
            flag |= PILEUP
            peak = v
            valley = v
        elif v > peak:
            peak = v
            valley = v
        if v < disarm:
            armed = False
            starts[n] = start
            stops[n] = t - 1
            flags[n] = flag
            n += 1
    if armed:
        starts[n] = start
        stops[n] = n_samples
        flags[n] = flag | TRUNCATED
        n += 1
    for k in range(1, n):
        if starts[k] - stops[k - 1] < resolution:
            flags[k - 1] |= PILEUP
            flags[k] |= PILEUP
    return n, overflow

"""Flag bits of the pulse table and of the per-waveform status table.

Flags are bit sets in an unsigned integer column (``flags``); a pulse row carries its own bits
and the bits of the waveform it came from, so a cut on the hit table alone is enough. Values
are never NaN-filled: a quantity that could not be measured keeps a defined fallback value and
raises its flag.

========================  =====  ===================================================================
name                      bit    meaning
========================  =====  ===================================================================
``SATURATED``             0x01   a raw sample in the integration window is at the ADC limit
``PILEUP``                0x02   a second pulse inside the hit, or integration windows overlap
                                 with a neighbouring hit (closer than the pulse-pair resolution)
``TIMING_FAILED``         0x04   no threshold crossing before the peak; ``time`` is the hit start
``TRUNCATED``             0x08   the integration window is cut by the record edge
``NO_PULSE``              0x10   waveform status: no hit in the record
``RF_FIT_FAILED``         0x20   waveform status: too few pulse-free samples for the RF fit; no
                                 pickup was subtracted
``TOO_MANY_HITS``         0x40   waveform status: more hits than ``hits.max_hits``; the rest
                                 are dropped
``NOISE_ZERO``            0x80   waveform status: the pre-trigger noise RMS is zero; thresholds
                                 fall back to ``hits.min_threshold``
========================  =====  ===================================================================
"""

from __future__ import annotations

from typing import Final

import numpy as np
import numpy.typing as npt

SATURATED: Final = 0x01
PILEUP: Final = 0x02
TIMING_FAILED: Final = 0x04
TRUNCATED: Final = 0x08
NO_PULSE: Final = 0x10
RF_FIT_FAILED: Final = 0x20
TOO_MANY_HITS: Final = 0x40
NOISE_ZERO: Final = 0x80

NAMES: Final[dict[str, int]] = {
    "saturated": SATURATED,
    "pileup": PILEUP,
    "timing_failed": TIMING_FAILED,
    "truncated": TRUNCATED,
    "no_pulse": NO_PULSE,
    "rf_fit_failed": RF_FIT_FAILED,
    "too_many_hits": TOO_MANY_HITS,
    "noise_zero": NOISE_ZERO,
}
"""Flag name -> bit, for summaries and documentation."""


def count_flags(flags: npt.ArrayLike) -> dict[str, int]:
    """Count how many entries of an integer flag array have each bit set.

    Parameters
    ----------
    flags : array_like of unsigned int
        Flag words.

    Returns
    -------
    dict
        Flag name -> number of entries with that bit.
    """
    words = np.asarray(flags, dtype=np.uint32)
    return {name: int(np.count_nonzero(words & bit)) for name, bit in NAMES.items()}

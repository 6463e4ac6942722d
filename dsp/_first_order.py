"""Shaping by a cascade of first-order stages, the states in registers, a strip of lanes at a time.

CR-RC^n shapers and pole-zero corrections are cascades of first-order stages
``y[t] = b0 x[t] + b1 x[t-1] - a1 y[t-1]`` (:func:`rfpmt.dsp.shaping.crrc_stages`,
:func:`rfpmt.dsp.chain.first_order_stages`). :func:`shape_strips` runs such a cascade of up to
:data:`MAX_STAGES` stages on a sample-major block, a strip of neighbouring lanes (one register
of float32, :data:`STRIP`) at a time down all the rows, in direct form I:

* the input of stage ``k`` is the output of stage ``k - 1``, so its one-sample history is that
  stage's state: ``m`` stages keep ``m + 1`` vectors from one sample to the next, all in
  registers (the row-by-row sections of :func:`rfpmt.dsp._fused.shape_block` load and store
  every state at every row, and the stores bound them);
* the gains are folded into the first stage: with ``g = prod(b0)``, ``c = b1 / b0`` and
  ``d = -a1``, stage 0 computes ``u_0[t] = g x[t] + g c_0 x[t-1] + d_0 u_0[t-1]`` and stage
  ``k > 0`` ``u_k[t] = u_{k-1}[t] + c_k u_{k-1}[t-1] + d_k u_k[t-1]``: two multiply-adds per
  stage and sample (three for the first), and the last ``u`` is the cascade's output
  (:func:`fold_stages`; equal to the sections in exact arithmetic, to rounding in floating
  point);
* the input of sample ``t + 1`` (the raw sample less the baseline and the RF pickup) is
  computed while the stages run on sample ``t``: it does not depend on them, and it shortens
  the chain of dependent operations of one sample enough for the out-of-order core to overlap
  consecutive samples. The block and the basis therefore hold one row beyond the record
  (:func:`rfpmt.dsp._fused.transpose_buffers`), read and not used.

The same pass takes the maximum of every lane over each tile of rows (for the hit finder's
skipping of quiet tiles) and the sums of the output and its square over the pre-trigger rows
(the shaped noise RMS).

Faster than the sections row by row (:func:`rfpmt.dsp._fused.shape_block`); the measurements,
and the variants tried and not kept, are in ``docs/performance.md``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from rfpmt.core.numba_config import kernel, target_has
from rfpmt.dsp._lanes import convert, load, maximum, splat, store
from rfpmt.dsp.errors import DspValueError

STRIP = 16 if target_has("avx512f") else 8
"""Lanes per strip of :func:`shape_strips`: one register of float32, 512 bits where numba
compiles for AVX-512 (32 registers), else 256 bits (AVX2's 16 registers, which 16 lanes would
overflow). Chosen at import from the CPU features numba compiles for
(:func:`rfpmt.core.numba_config.target_has`), by which numba's cache also keys the compiled code;
a compile-time constant of the kernels (the pure-Python forms read it when they run)."""

MAX_STAGES = 4
"""Most stages of a cascade :func:`shape_strips` runs (one compiled loop per count)."""


@kernel()
def runs_in_strips(stages: npt.NDArray[np.float64]) -> bool:
    """True when :func:`shape_strips` can run the cascade ``stages``: 1 to :data:`MAX_STAGES`
    stages, every ``b0`` nonzero (the gains are folded into the input).

    Parameters
    ----------
    stages : ndarray of float64, shape (n_stages, 3)
        Rows ``[b0, b1, a1]``.
    """
    return 0 < stages.shape[0] <= MAX_STAGES and bool(np.all(stages[:, 0] != 0.0))


@kernel()
def fold_stages(stages: npt.NDArray[np.float64]) -> tuple[float, npt.NDArray[np.float64]]:
    """The gain and the folded coefficients of a cascade of first-order stages.

    Parameters
    ----------
    stages : ndarray of float64, shape (n_stages, 3)
        Rows ``[b0, b1, a1]``, ``b0`` nonzero.

    Returns
    -------
    gain : float
        ``prod(b0)``.
    folded : ndarray of float64, shape (2, MAX_STAGES)
        Rows ``c = b1 / b0`` and ``d = -a1`` of every stage, zero beyond ``n_stages``.
    """
    gain = 1.0
    folded = np.zeros((2, MAX_STAGES))
    for k in range(stages.shape[0]):
        gain *= stages[k, 0]
        folded[0, k] = stages[k, 1] / stages[k, 0]
        folded[1, k] = -stages[k, 2]
    return gain, folded


@kernel(inline="always", fastmath={"contract"})
def _cascade(
    sample_major: npt.NDArray[Any],
    yt: npt.NDArray[np.floating[Any]],
    width: int,
    sign: float,
    pickup: npt.NDArray[np.floating[Any]],
    cos_w: npt.NDArray[np.floating[Any]],
    sin_w: npt.NDArray[np.floating[Any]],
    gain: float,
    folded: npt.NDArray[np.float64],
    tile: int,
    pre_start: int,
    pre_stop: int,
    sums: npt.NDArray[np.float64],
    tile_max: npt.NDArray[np.floating[Any]],
    m: int,
) -> None:
    """:func:`shape_strips` for a cascade of ``m`` stages (a constant where it is inlined)."""
    work = yt.dtype.type
    f64 = np.float64
    n = yt.shape[0]
    sign_w = work(sign)
    # the input is x = raw - sign (level + ca cos + cb sin), the polarity times the corrected
    # sample (exact: the sign is +-1), and the sign and the gain enter with the first stage,
    # u_0 = g sign x + (g sign c_0 x[t-1] + d_0 u_0[t-1]): scaled before the subtraction, a
    # raw sample at a baseline of 2000 would be rounded to ~1e-4 counts afresh at every
    # sample (a flat noiseless record would have shaped noise)
    g0 = work(gain * sign)
    c0 = work(gain * sign * folded[0, 0])
    c1, c2, c3 = work(folded[0, 1]), work(folded[0, 2]), work(folded[0, 3])
    d0, d1, d2, d3 = work(folded[1, 0]), work(folded[1, 1]), work(folded[1, 2]), work(folded[1, 3])
    zero = splat(0.0, work, STRIP)
    lowest = splat(-np.inf, work, STRIP)
    for w0 in range(0, width, STRIP):
        level = load(pickup, 0, w0, work, STRIP) * sign_w
        ca = load(pickup, 1, w0, work, STRIP) * sign_w
        cb = load(pickup, 2, w0, work, STRIP) * sign_w
        x = load(sample_major, 0, w0, work, STRIP) - (level + ca * cos_w[0] + cb * sin_w[0])
        x1 = zero  # the input one sample back, then each stage's output one sample back
        u0 = zero
        u1 = zero
        u2 = zero
        u3 = zero
        v1 = zero
        v2 = zero
        v3 = zero
        top = lowest
        total = zero
        square = zero
        row = 0  # the tile's first row
        j = 0  # the tile
        for t in range(n):
            # the next input; past the record, the row and basis values beyond it (unused):
            # a choice of index here costs a tenth of the pass
            following = load(sample_major, t + 1, w0, work, STRIP) - (
                level + ca * cos_w[t + 1] + cb * sin_w[t + 1]
            )
            # each stage adds its input last: one addition per stage from the input to the
            # output of a sample (its states' terms are ready earlier), the short chain that
            # lets the out-of-order core overlap samples; ``(x + c x1) + d u`` (the
            # recursion last) costs a tenth more
            v0 = g0 * x + (c0 * x1 + d0 * u0)
            out = v0
            if m > 1:
                v1 = v0 + (c1 * u0 + d1 * u1)
                out = v1
            if m > 2:
                v2 = v1 + (c2 * u1 + d2 * u2)
                out = v2
            if m > 3:
                v3 = v2 + (c3 * u2 + d3 * u3)
                out = v3
            store(yt, t, w0, out)
            top = maximum(top, out)
            if pre_start <= t < pre_stop:
                total = total + out
                square = square + out * out
            if t - row == tile - 1 or t == n - 1:  # a tile (or a ragged last one) ends
                store(tile_max, j, w0, top)
                top = lowest
                if row < pre_stop and t >= pre_start:  # the tile's pre-trigger rows
                    store(sums, 0, w0, load(sums, 0, w0, f64, STRIP) + convert(total, f64))
                    store(sums, 1, w0, load(sums, 1, w0, f64, STRIP) + convert(square, f64))
                    total = zero
                    square = zero
                row = t + 1
                j += 1
            x1 = x
            x = following
            u0 = v0
            u1 = v1
            u2 = v2
            u3 = v3


@kernel(fastmath={"contract"})
def shape_strips(
    sample_major: npt.NDArray[Any],
    yt: npt.NDArray[np.floating[Any]],
    width: int,
    sign: float,
    pickup: npt.NDArray[np.floating[Any]],
    cos_w: npt.NDArray[np.floating[Any]],
    sin_w: npt.NDArray[np.floating[Any]],
    stages: npt.NDArray[np.float64],
    tile: int,
    pre_start: int,
    pre_stop: int,
    sums: npt.NDArray[np.float64],
    tile_max: npt.NDArray[np.floating[Any]],
) -> None:
    """Subtract the baseline and RF pickup from a transposed raw block and shape it with a
    cascade of first-order stages, strip by strip (the module's description).

    Writes ``yt[t] = H(sign * sample_major - (level + ca cos + cb sin))[t]`` for every lane,
    ``H`` the cascade from a zero state, in the working precision (the dtype of ``yt``), with
    the maximum of every lane over each tile of ``tile`` rows (the last one ragged) and the
    sums of ``yt`` and ``yt^2`` over rows ``pre_start:pre_stop`` (per tile in the working
    precision, then in float64). The strips cover ``width`` rounded up to :data:`STRIP`
    lanes: every array needs those columns, and the lanes beyond ``width`` are computed too,
    from whatever the arrays hold there.

    Parameters
    ----------
    sample_major : ndarray, shape (>= n_samples + 1, >= width up to STRIP)
        Raw samples, one waveform per column (C order), and at least one row beyond them.
    yt : ndarray of float32 or float64, shape (n_samples, >= width up to STRIP)
        Output: the shaped block.
    width : int
        Lanes in use.
    sign : float
        Polarity factor.
    pickup : ndarray, shape (3, >= width up to STRIP)
        ``level, ca, cb`` of every lane: baseline plus fitted offset, fitted cosine and sine
        amplitudes (input units, after the sign flip).
    cos_w, sin_w : ndarray, shape (>= n_samples + 1,)
        RF basis in the working precision, and at least one value beyond the record.
    stages : ndarray of float64, shape (n_stages, 3)
        Rows ``[b0, b1, a1]`` (:func:`runs_in_strips`).
    tile : int
        Rows per tile of ``tile_max`` (>= 1).
    pre_start, pre_stop : int
        Pre-trigger rows of the sums.
    sums : ndarray of float64, shape (2, >= width up to STRIP)
        Output: the sums of ``yt`` and of ``yt^2`` over the pre-trigger rows.
    tile_max : ndarray, shape (ceil(n_samples / tile), >= width up to STRIP)
        Output: the maximum of every lane over each tile.

    Raises
    ------
    DspValueError
        More stages than :data:`MAX_STAGES`, none, a zero ``b0``, ``tile < 1``, an array
        with too few columns, or ``sample_major`` or the basis without a row beyond the
        record.
    """
    padded = -(-width // STRIP) * STRIP
    columns = min(
        sample_major.shape[1], yt.shape[1], pickup.shape[1], sums.shape[1], tile_max.shape[1]
    )
    if columns < padded:
        msg = "shape_strips: every array needs width rounded up to STRIP columns"
        raise DspValueError(msg)
    if min(sample_major.shape[0], cos_w.shape[0], sin_w.shape[0]) <= yt.shape[0]:
        msg = "shape_strips: sample_major and the basis need a row beyond the record"
        raise DspValueError(msg)
    if not runs_in_strips(stages):
        msg = "shape_strips: the cascade needs 1 to MAX_STAGES stages, each a nonzero b0"
        raise DspValueError(msg)
    m = stages.shape[0]
    if tile < 1:
        msg = "shape_strips: tile must be at least 1"
        raise DspValueError(msg)
    gain, folded = fold_stages(stages)
    sums[:, :padded] = 0.0
    if m == 1:
        _cascade(
            sample_major, yt, padded, sign, pickup, cos_w, sin_w, gain, folded, tile,
            pre_start, pre_stop, sums, tile_max, 1,
        )  # fmt: skip
    elif m == 2:
        _cascade(
            sample_major, yt, padded, sign, pickup, cos_w, sin_w, gain, folded, tile,
            pre_start, pre_stop, sums, tile_max, 2,
        )  # fmt: skip
    elif m == 3:
        _cascade(
            sample_major, yt, padded, sign, pickup, cos_w, sin_w, gain, folded, tile,
            pre_start, pre_stop, sums, tile_max, 3,
        )  # fmt: skip
    else:
        _cascade(
            sample_major, yt, padded, sign, pickup, cos_w, sin_w, gain, folded, tile,
            pre_start, pre_stop, sums, tile_max, 4,
        )  # fmt: skip

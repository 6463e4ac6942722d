"""Cascades of first-order stages in strips (:mod:`rfpmt.dsp._first_order`) against scipy."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import signal

from rfpmt.dsp import _first_order as first_order
from rfpmt.dsp import _fused as fused
from rfpmt.dsp import shaping
from rfpmt.dsp.chain import first_order_stages, load_chain, resolve
from rfpmt.dsp.errors import DspValueError

DT = 0.2

CASCADES = {
    "cr-rc": shaping.crrc_stages(20.0, 0.4, 1, DT),
    "cr-rc2 (default)": shaping.crrc_stages(200.0, 0.2, 2, DT),
    "rc3": shaping.crrc_stages(math.inf, 0.3, 3, DT),
    "pole-zero, cr-rc3": np.vstack(
        [shaping.pole_zero_sos(50.0, DT)[:, [0, 1, 4]], shaping.crrc_stages(30.0, 0.5, 2, DT)]
    ),
}


def _block(rng: np.random.Generator, n: int, lanes: int, columns: int) -> np.ndarray:
    """Sample-major int16 records at a baseline of 2000 with pulses and noise, one spare row."""
    block = np.zeros((n + 1, columns), np.int16)
    t = np.arange(n)[:, None]
    start = rng.uniform(10, n - 30, lanes)
    pulse = -rng.uniform(20, 2000, lanes) * np.exp(-0.5 * ((t - start) / 3.0) ** 2)
    block[:n, :lanes] = np.round(2000 + pulse + rng.normal(0, 3, (n, lanes)))
    block[:n, lanes:] = 1234  # lanes beyond width: computed, not checked
    return block


@pytest.mark.parametrize("name", CASCADES)
@pytest.mark.parametrize("work", [np.float32, np.float64])
@pytest.mark.parametrize(("lanes", "n", "tile"), [(5, 100, 16), (8, 64, 16), (19, 77, 7)])
def test_strips_equal_scipy_compiled_and_python(
    name: str, work: type, lanes: int, n: int, tile: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    stages = CASCADES[name]
    rng = np.random.default_rng(11)
    columns = -(-lanes // 16) * 16  # whole strips of 8 and of 16 lanes
    sample_major = _block(rng, n, lanes, columns)
    pickup = np.zeros((3, columns), work)
    pickup[0] = -2000 + rng.normal(0, 1, columns)  # the baseline after the sign flip
    pickup[1] = rng.normal(0, 20, columns)
    pickup[2] = rng.normal(0, 20, columns)
    phase = 2 * math.pi * 0.61225 * DT * np.arange(n + 1)
    cos_w, sin_w = np.cos(phase).astype(work), np.sin(phase).astype(work)
    pre = (3, 40)
    # the reference: float64 sections (the stages paired), scipy's filter
    x = -sample_major[:n, :lanes].T.astype(float) - (
        pickup[0, :lanes, None].astype(float)
        + pickup[1, :lanes, None].astype(float) * cos_w[:n].astype(float)
        + pickup[2, :lanes, None].astype(float) * sin_w[:n].astype(float)
    )
    expected = signal.sosfilt(shaping.pair_stages(stages), x).T
    scale = np.abs(expected).max()
    # a rounding of the largest value per operation, a few per stage and sample, that add up
    # at random over the memory of the slowest pole (1000 samples, its square root ~32):
    # 64 eps; seen 3.7e-7 (float32) and 6.2e-15 (float64) of the largest value
    tolerance = 64 * np.finfo(work).eps * scale
    # compiled, in strips of the STRIP of this CPU; in Python (the loops too, the vectors in
    # numpy), in strips of 8 and 16 lanes (256- and 512-bit registers of float32)
    runs = [(first_order.shape_strips, first_order.STRIP)]
    runs += [(first_order.shape_strips.py_func, strip) for strip in (8, 16)]
    python_cascade = first_order._cascade.py_func
    for function, strip in runs:
        if function is not first_order.shape_strips:
            monkeypatch.setattr(first_order, "_cascade", python_cascade)
            monkeypatch.setattr(first_order, "STRIP", strip)
        yt = np.full((n, columns), np.nan, work)
        sums = np.full((2, columns), np.nan)
        n_tiles = -(-n // tile)
        tile_max = np.full((n_tiles, columns), np.nan, work)
        function(
            sample_major, yt, lanes, -1.0, pickup, cos_w, sin_w, stages, tile, *pre, sums, tile_max
        )
        np.testing.assert_allclose(yt[:, :lanes], expected, rtol=0, atol=tolerance)
        # tile maxima and pre-trigger sums of the output itself
        for j in range(n_tiles):
            np.testing.assert_array_equal(
                tile_max[j, :lanes], yt[j * tile : (j + 1) * tile, :lanes].max(axis=0)
            )
        window = yt[pre[0] : pre[1], :lanes].astype(float)
        sum_tolerance = 4 * np.finfo(work).eps * (pre[1] - pre[0]) * scale
        np.testing.assert_allclose(sums[0, :lanes], window.sum(axis=0), atol=sum_tolerance)
        np.testing.assert_allclose(
            sums[1, :lanes], (window**2).sum(axis=0), rtol=8 * tile * np.finfo(work).eps
        )


def test_fold_stages_keeps_the_transfer_function() -> None:
    stages = CASCADES["pole-zero, cr-rc3"]
    gain, folded = first_order.fold_stages(stages)
    assert folded.shape == (2, first_order.MAX_STAGES)
    assert gain == pytest.approx(np.prod(stages[:, 0]), rel=1e-15)
    # the folded stages u = x + c x[t-1] + d u[t-1], times the gain: the stages' impulse response
    impulse = np.zeros(200)
    impulse[0] = 1.0
    y = impulse
    for b0, b1, a1 in stages:
        y = signal.lfilter([b0, b1], [1.0, a1], y)
    u = gain * impulse
    for c, d in folded.T[: len(stages)]:
        u = signal.lfilter([1.0, c], [1.0, -d], u)
    np.testing.assert_allclose(u, y, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(folded[:, len(stages) :], 0.0)


def test_which_cascades_run_in_strips() -> None:
    assert first_order.runs_in_strips(CASCADES["cr-rc2 (default)"])
    assert not first_order.runs_in_strips(np.zeros((0, 3)))  # no shaping
    assert not first_order.runs_in_strips(shaping.crrc_stages(20.0, 0.4, 4, DT))  # 5 stages
    assert not first_order.runs_in_strips(np.array([[0.0, 1.0, -0.5]]))  # a pure delay: b0 = 0


def test_shape_strips_rejects_what_it_cannot_run() -> None:
    n, columns = 32, first_order.STRIP
    sample_major = np.zeros((n + 1, columns), np.int16)
    yt = np.zeros((n, columns), np.float32)
    pickup = np.zeros((3, columns), np.float32)
    basis = np.zeros(n + 1, np.float32)
    sums = np.zeros((2, columns))
    tile_max = np.zeros((2, columns), np.float32)
    stages = CASCADES["cr-rc"]

    def run(**change: object) -> None:
        args = {
            "sample_major": sample_major,
            "yt": yt,
            "width": columns,
            "stages": stages,
            "tile": 16,
            "cos_w": basis,
        }
        args.update(change)
        first_order.shape_strips(
            args["sample_major"], args["yt"], args["width"], -1.0, pickup, args["cos_w"],
            basis, args["stages"], args["tile"], 0, 8, sums, tile_max,
        )  # fmt: skip

    run()
    with pytest.raises(DspValueError, match="STRIP columns"):
        run(width=columns + 1)
    with pytest.raises(DspValueError, match="1 to MAX_STAGES"):
        run(stages=shaping.crrc_stages(20.0, 0.4, 4, DT))
    with pytest.raises(DspValueError, match="nonzero b0"):
        run(stages=np.array([[0.0, 1.0, -0.5]]))
    with pytest.raises(DspValueError, match="tile"):
        run(tile=0)
    with pytest.raises(DspValueError, match="row beyond"):
        run(sample_major=sample_major[:n])
    with pytest.raises(DspValueError, match="row beyond"):
        run(cos_w=basis[:n])


def test_chain_stages_multiply_out_to_its_sections() -> None:
    chain = load_chain(
        {
            "shaping": [
                {"type": "pole_zero", "tau": "40 ns"},
                {"type": "crrc", "tau_diff": "30 ns", "tau_int": "0.5 ns", "order": 2},
                {"type": "sos", "sos": [[0.5, 0.1, 0.0, 1.0, -0.3, 0.0]]},
            ]
        }
    )
    resolved = resolve(chain, DT, 256, (0.0, 4095.0))
    impulse = np.zeros(300)
    impulse[0] = 1.0
    y = impulse
    for b0, b1, a1 in resolved.shaping_stages:
        y = signal.lfilter([b0, b1], [1.0, a1], y)
    np.testing.assert_allclose(y, signal.sosfilt(resolved.shaping_sos, impulse), atol=1e-15)
    assert resolved.shaping_stages.shape == (5, 3)
    # a second-order section: no first-order stages for the chain
    biquad = {"type": "sos", "sos": [[0.5, 0.1, 0.2, 1.0, -0.3, 0.1]]}
    assert first_order_stages(load_chain({"shaping": [biquad]}).shaping[0], DT) is None
    resolved = resolve(load_chain({"shaping": [biquad]}), DT, 256, (0.0, 4095.0))
    assert resolved.shaping_stages.shape == (0, 3)


@pytest.mark.parametrize(
    ("config", "precision", "in_strips"),
    [
        ({}, "float32", True),  # the default chain
        ({}, "float64", False),  # two registers per state: row by row
        ({"rf": {"method": "notch"}}, "float32", False),  # the notched samples give charges
        ({"rf": {"method": "none"}}, "float32", True),
    ],
)
def test_fused_kernel_runs_first_order_cascades_in_strips(
    config: dict, precision: str, in_strips: bool
) -> None:
    chain = load_chain(config)
    resolved = resolve(chain, DT, 256, (0.0, 4095.0))
    assert (fused.strips_of(resolved, precision).shape[0] > 0) == in_strips
    # the default block: small where the strips run (they need no long rows), long else
    assert chain.block == 0
    expected = fused.STRIP_BLOCK if in_strips else fused.ROW_BLOCK
    stages = fused.strips_of(resolved, precision)
    assert fused.block_lanes(stages, chain.block) == expected
    assert fused.block_lanes(stages, 16) == 16


def test_fused_kernel_refuses_strips_with_a_notch() -> None:
    from rfpmt.dsp.analysis import allocate

    # with a notch the charges come from the notched, unshaped samples, which strips never make
    resolved = resolve(load_chain({"rf": {"method": "notch"}}), DT, 256, (0.0, 4095.0))
    raw = np.full((3, 256), 2000, np.int16)
    slots, status = allocate(3, resolved.max_hits)
    sections = (resolved.rf_sos.astype(np.float32), resolved.shaping_sos.astype(np.float32))
    work = fused.block_work(raw, 8, resolved.cos_t, resolved.sin_t, *sections)
    q = fused.block_params(resolved)
    with pytest.raises(DspValueError, match="no notch"):
        fused.fused_chain(
            raw, q, *sections, resolved.shaping_stages, resolved.analysis, work, slots, status, 0, 3
        )

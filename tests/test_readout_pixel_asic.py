"""Timepix3-like pixel anode: charge sharing, digitisation, dead time, bandwidth, stream."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hepunits import mm, ns

from rfpmt.firmware_models import tpx3
from rfpmt.io.tpx3_files import write_tpx3
from rfpmt.readout import pixel_asic as pa
from rfpmt.readout.errors import ReadoutValueError

CENTRE = (-7.0 * mm, -7.0 * mm)  # middle of chip 0 of the default quad


def test_quad_layout_tiles_the_plane() -> None:
    corners = pa.quad_layout(gap=0.11 * mm)
    assert corners.shape == (4, 2)
    np.testing.assert_allclose(corners[1] - corners[0], [pa.CHIP_SIDE + 0.11 * mm, 0.0])
    np.testing.assert_allclose(corners[2] - corners[0], [0.0, pa.CHIP_SIDE + 0.11 * mm])
    np.testing.assert_allclose(corners.mean(axis=0) + 0.5 * pa.CHIP_SIDE, [0.0, 0.0])
    assert pytest.approx(14.08 * mm) == pa.CHIP_SIDE


def test_charge_is_conserved_by_sharing() -> None:
    """Away from chip edges the pixels collect the whole cloud (the +-5 sigma window
    misses 1 - erf(5/sqrt 2)^2 = 1.1e-6 of it)."""
    cfg = pa.PixelAsicConfig()
    rng = np.random.default_rng(3)
    x = CENTRE[0] + rng.uniform(-2, 2, 50)
    y = CENTRE[1] + rng.uniform(-2, 2, 50)
    charge = rng.uniform(1e4, 1e6, 50)
    pe, chip, _, _, q = pa.spread_charge(x, y, charge, cfg, q_min=0.0)
    collected = np.bincount(pe, weights=q, minlength=50)
    np.testing.assert_allclose(collected, charge, rtol=2e-6)
    assert np.all(chip == 0)


def test_spread_kernel_matches_python_form() -> None:
    cfg = pa.PixelAsicConfig()
    x = np.array([CENTRE[0], 0.01 * mm])  # the second sits on the corner of all four chips
    y = np.array([CENTRE[1], -0.02 * mm])
    q = np.array([5e4, 8e4])
    half = math.ceil(5 * cfg.cloud_sigma / pa.PITCH)
    room = 2 * (2 * half + 1) ** 2 * 4
    results = []
    for function in (pa._spread_kernel, pa._spread_kernel.py_func):
        out = [np.zeros(room, dtype=np.int64) for _ in range(4)] + [np.zeros(room)]
        count = function(x, y, q, cfg.chips, cfg.cloud_sigma, pa.PITCH, 100.0, *out)
        results.append((count, out))
    assert results[0][0] == results[1][0] > 0
    for a, b in zip(results[0][1], results[1][1], strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12)
    chips = set(results[0][1][1][: results[0][0]].tolist())
    assert chips == {0, 1, 2, 3}


def test_below_threshold_gives_no_hits() -> None:
    cfg = pa.PixelAsicConfig(threshold_rms=0.0)
    out = pa.simulate([CENTRE[0]], [CENTRE[1]], [100.0], [0.9 * cfg.threshold], cfg, rng=1)
    assert len(out.hits) == 0
    out = pa.simulate([CENTRE[0]], [CENTRE[1]], [100.0], [1e5], cfg, rng=1)
    assert len(out.hits) > 10
    assert np.all(out.hits["charge"] > cfg.threshold)


def test_toa_digitisation_is_the_next_fine_edge() -> None:
    t = np.random.default_rng(4).uniform(0, 1e7, 10_000)
    coarse, ftoa = pa._digitise_toa(t)
    stamp = 25.0 * coarse - 1.5625 * ftoa
    assert np.all((ftoa >= 0) & (ftoa <= 15))
    assert np.all(stamp >= t)
    assert np.all(stamp - t < 1.5625)


def test_walk_and_tot_models() -> None:
    cfg = pa.PixelAsicConfig()
    assert cfg.time_walk(2 * 600.0, 600.0) == pytest.approx(cfg.walk_amplitude)
    assert cfg.time_walk(600.0 + 1e-6, 600.0) == pytest.approx(cfg.walk_max)
    tot = cfg.tot_counts([1e3, 5e3, 2e4, 1e7], 600.0)
    assert list(tot) == sorted(tot)
    assert tot[-1] == 1023
    assert cfg.dcol_delay(255) == pytest.approx(cfg.dcol_skew)


def test_pixel_dead_time() -> None:
    """A second photoelectron on the same spot is lost while the pixels are busy."""
    cfg = pa.PixelAsicConfig()
    x, y = [CENTRE[0]] * 2, [CENTRE[1]] * 2
    close = pa.simulate(x, y, [100.0, 300.0], [1e5, 1e5], cfg, rng=2)
    far = pa.simulate(x, y, [100.0, 100.0 + 100_000.0], [1e5, 1e5], cfg, rng=2)
    n_first = int(np.sum(far.hits["pe"] == 0))
    assert np.sum(far.hits["pe"] == 1) == n_first  # same charge, same pixels
    assert np.sum(close.hits["pe"] == 1) == 0
    assert close.losses["dead_time"] == n_first


def test_fifo_kernel_limits_the_rate() -> None:
    """Arrivals at twice the service rate: after the FIFO fills, every second one is lost,
    and the departures are spaced by the service time."""
    rate, depth, n = 0.08, 16, 4000  # 80 Mhit/s
    arrival = np.arange(n) * (0.5 / rate)
    results = [
        f(arrival, np.zeros(n, dtype=np.int64), 1, rate, depth)
        for f in (pa._fifo_kernel, pa._fifo_kernel.py_func)
    ]
    keep, departure = results[0]
    np.testing.assert_array_equal(keep, results[1][0])
    np.testing.assert_allclose(departure, results[1][1])
    assert abs(int(keep.sum()) - n // 2) <= depth
    assert np.all(np.diff(departure[keep]) >= 1.0 / rate - 1e-9)
    slow = pa._fifo_kernel(arrival * 4, np.zeros(n, dtype=np.int64), 1, rate, depth)[0]
    assert slow.all()


def test_dead_time_kernel_matches_python_form() -> None:
    rng = np.random.default_rng(8)
    pixel = rng.integers(0, 5, 200)
    start = np.sort(rng.uniform(0, 1000, 200))
    busy = rng.uniform(10, 100, 200)
    a = pa._dead_time_kernel(pixel, start, busy, 5)
    b = pa._dead_time_kernel.py_func(pixel, start, busy, 5)
    np.testing.assert_array_equal(a, b)
    assert 0 < a.sum() < 200


def test_chip_bandwidth_loses_hits_of_a_burst() -> None:
    """A burst far above 80 Mhit/s over a small FIFO loses hits at the chip level."""
    cfg = pa.PixelAsicConfig(chip_fifo=16)
    rng = np.random.default_rng(6)
    n = 400
    x = CENTRE[0] + rng.uniform(-6, 6, n)
    y = CENTRE[1] + rng.uniform(-6, 6, n)
    out = pa.simulate(x, y, rng.uniform(0, 50, n), np.full(n, 1e5), cfg, rng=6)
    assert out.losses["chip_fifo"] > 0
    assert np.all(np.diff(out.hits["t_readout"]) >= 1.0 / cfg.chip_rate - 1e-9)


def test_stream_round_trip_and_tdc(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    n = 300
    t = np.sort(rng.uniform(1e3, 2e6, n))
    angle = rng.uniform(0, 2 * np.pi, n)
    out = pa.simulate(10 * np.cos(angle), 10 * np.sin(angle), t, np.full(n, 1e5), rng=7)
    path = write_tpx3(tmp_path / "sim.tpx3", out)
    data = tpx3.decode_records(path)
    keys = ("chip", "col", "row", "toa", "tot", "ftoa", "spidr")
    decoded = np.sort(np.rec.fromarrays([data.hits[k].astype(np.int64) for k in keys]))
    truth = np.sort(np.rec.fromarrays([out.hits[k].astype(np.int64) for k in keys]))
    np.testing.assert_array_equal(decoded, truth)
    np.testing.assert_allclose(np.sort(data.hits["time"]), np.sort(out.hits["time"]))
    # TDC edges: one per photoelectron (none closer than the 10 ns dead time here)
    assert len(data.tdc) == n - out.losses["tdc_dead_time"]
    error = data.tdc["time"] - t[out.tdc["pe"]]
    assert np.all(np.abs(error) < 5 * 0.05 + 0.261)  # 5 sigma jitter + one fine step


def test_tdc_dead_time() -> None:
    cfg = pa.PixelAsicConfig(tdc_jitter=0.0)
    tdc, lost = pa.pickoff_tdc([100.0, 105.0, 200.0], cfg, np.random.default_rng(0))
    assert lost == 1
    assert list(tdc["pe"]) == [0, 2]
    assert np.all((tdc["stamp"] >= 1) & (tdc["stamp"] <= 12))


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"cloud_sigma": 0.0}, r"cloud_sigma=0 mm is out of range: allowed > 0 mm"),
        ({"chips": np.zeros((2, 3))}, r"chips must have shape \(n_chips, 2\)"),
        ({"dcol_fifo": 0}, r"dcol_fifo=0 is out of range: allowed integers 1 to 1048576"),
        ({"jitter": -1.0}, r"jitter=-1 ns is out of range: allowed >= 0 ns"),
    ],
)
def test_config_validation(options: dict[str, object], message: str) -> None:
    with pytest.raises(ReadoutValueError, match=message):
        pa.PixelAsicConfig(**options)  # type: ignore[arg-type]


def test_simulate_rejects_bad_input() -> None:
    with pytest.raises(ReadoutValueError, match=r"equal sizes"):
        pa.simulate([0.0, 1.0], [0.0], [0.0], [1.0])
    with pytest.raises(ReadoutValueError, match=r"t must be >= 0 ns"):
        pa.simulate([0.0], [0.0], [-5.0 * ns], [1e5])
    with pytest.raises(ReadoutValueError, match=r"charge must be >= 0"):
        pa.simulate([0.0], [0.0], [5.0], [-1.0])

"""Pixel clustering, centroids, time walk and phases from simulated photoelectrons."""

from __future__ import annotations

from collections import deque

import numpy as np
import numpy.typing as npt
import pytest
from hepunits import mm, ns
from hypothesis import given
from hypothesis import strategies as st

from rfpmt.calib.circle import fit_ellipse
from rfpmt.firmware_models import tpx3
from rfpmt.readout import pixel_asic as pa
from rfpmt.readout import pixel_clustering as pc
from rfpmt.readout.deflector import Deflector, deflect
from rfpmt.readout.errors import ReadoutValueError

PIXEL = pa.PITCH


def _hits(chip: list[int], col: list[int], row: list[int], time: list[float]) -> np.ndarray:
    hits = np.zeros(len(chip), dtype=tpx3.HIT_DTYPE)
    hits["chip"], hits["col"], hits["row"], hits["time"] = chip, col, row, time
    hits["tot"] = 5
    return hits


def _brute_force(
    hits: npt.NDArray[np.void], window: float, radius: int, config: pa.PixelAsicConfig
) -> npt.NDArray[np.int64]:
    """Connected components by BFS over all pairs of hits, numbered by first hit."""
    col_offset, row_offset, _, _ = pc.grid_offsets(config)
    gc = hits["col"].astype(int) + col_offset[hits["chip"]]
    gr = hits["row"].astype(int) + row_offset[hits["chip"]]
    t = hits["time"]
    n = len(hits)
    adjacent = (
        (np.abs(gc[:, None] - gc[None, :]) <= radius)
        & (np.abs(gr[:, None] - gr[None, :]) <= radius)
        & (np.abs(t[:, None] - t[None, :]) <= window)
    )
    labels = np.full(n, -1)
    count = 0
    for start in range(n):
        if labels[start] >= 0:
            continue
        labels[start] = count
        queue = deque([start])
        while queue:
            i = queue.popleft()
            for j in np.flatnonzero(adjacent[i] & (labels < 0)):
                labels[j] = count
                queue.append(j)
        count += 1
    return labels


@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 120),
    radius=st.integers(1, 2),
    window=st.sampled_from([5.0, 50.0, 400.0]),
)
def test_labels_match_brute_force(seed: int, n: int, radius: int, window: float) -> None:
    """Random hits near the corner where the four chips of the quad meet."""
    rng = np.random.default_rng(seed)
    chip = rng.integers(0, 4, n)
    col = np.where(chip % 2 == 0, rng.integers(248, 256, n), rng.integers(0, 8, n))
    row = np.where(chip < 2, rng.integers(248, 256, n), rng.integers(0, 8, n))
    time = np.sort(rng.uniform(0, 2000, n).round(1))  # ties included
    hits = _hits(list(chip), list(col), list(row), list(time))
    config = pa.PixelAsicConfig()
    labels = pc.label_clusters(hits, window=window, radius=radius, config=config)
    np.testing.assert_array_equal(labels, _brute_force(hits, window, radius, config))


def test_label_kernel_matches_python_form() -> None:
    rng = np.random.default_rng(2)
    n = 300
    chip = rng.integers(0, 2, n)
    col, row = rng.integers(240, 256, n), rng.integers(0, 30, n)
    time = np.sort(rng.uniform(0, 3000, n))
    offsets = (np.array([0, 256]), np.array([0, 0]), 512, 256)
    args = (chip, col, row, time, offsets[0], offsets[1], 100.0, 1, 512, 256)
    status_a, a = pc._label_kernel(*args)
    status_b, b = pc._label_kernel.py_func(*args)
    assert status_a == status_b == 0
    np.testing.assert_array_equal(a, b)
    assert 1 < a.max() < n - 1
    tot = rng.integers(1, 50, n)
    gcol, grow = col + 256.0 * chip, row.astype(np.float64)
    sums = pc._sum_kernel(a, int(a.max()) + 1, gcol, grow, tot, time)
    reference = pc._sum_kernel.py_func(a, int(a.max()) + 1, gcol, grow, tot, time)
    for x, y in zip(sums, reference, strict=True):
        np.testing.assert_allclose(x, y)


def test_centroid_of_a_symmetric_cluster() -> None:
    """Equal ToT on a 3 x 3 block: the centroid is the centre of the middle pixel."""
    hits = _hits([0] * 9, [10, 11, 12] * 3, [20] * 3 + [21] * 3 + [22] * 3, [0.0] * 9)
    labels = pc.label_clusters(hits)
    clusters = pc.clusters_from_hits(hits, labels)
    assert len(clusters) == 1
    assert clusters["col"][0] == pytest.approx(11.5)
    assert clusters["row"][0] == pytest.approx(21.5)
    corner = pa.quad_layout()[0]
    assert clusters["x"][0] == pytest.approx(corner[0] + 11.5 * PIXEL)
    assert clusters["n_hits"][0] == 9
    assert clusters["tot_sum"][0] == 45


def test_centroid_of_a_cluster_across_two_chips() -> None:
    """A cluster over the edge between chips 0 and 1 averages the pixels' detector positions."""
    hits = _hits([0, 0, 1, 1], [254, 255, 0, 1], [20] * 4, [0.0] * 4)
    hits["tot"] = [1, 3, 3, 1]
    clusters = pc.clusters_from_hits(hits, pc.label_clusters(hits))
    assert len(clusters) == 1
    corners = pa.quad_layout()
    x = [
        corners[c][0] + (col + 0.5) * PIXEL
        for c, col in zip(hits["chip"], hits["col"], strict=True)
    ]
    expected = float(np.average(x, weights=hits["tot"]))
    assert clusters["x"][0] == pytest.approx(expected, abs=1e-9 * mm)
    assert clusters["y"][0] == pytest.approx(corners[0][1] + 20.5 * PIXEL, abs=1e-9 * mm)
    # local pixel coordinates refer to the brightest pixel's chip
    chip = clusters["chip"][0]
    assert corners[chip][0] + clusters["col"][0] * PIXEL == pytest.approx(expected)


@pytest.fixture(scope="module")
def ring() -> dict[str, object]:
    """Photoelectrons at 1 MHz swept on the 10 mm circle, through the ASIC model."""
    rng = np.random.default_rng(1)
    n = 3000
    t = np.sort(rng.uniform(0, 3e6, n))
    deflector = Deflector()
    spots = deflect(t, deflector, rng=rng)
    charge = rng.gamma(10, 1e5 / 10, n)
    out = pa.simulate(spots.x, spots.y, spots.t, charge, rng=rng)
    hits = out.hits[pc.time_order(out.hits)]
    labels = pc.label_clusters(hits)
    return {"t": t, "spots": spots, "deflector": deflector, "out": out, "hits": hits,
            "labels": labels}  # fmt: skip


def test_centroids_are_sub_pixel(ring: dict[str, object]) -> None:
    hits, labels, spots = ring["hits"], ring["labels"], ring["spots"]
    assert isinstance(hits, np.ndarray)
    assert isinstance(labels, np.ndarray)
    _, first = np.unique(labels, return_index=True)
    pe = hits["pe"][first]
    clusters = pc.clusters_from_hits(hits, labels)
    error = np.hypot(clusters["x"] - spots.x[pe], clusters["y"] - spots.y[pe]) / PIXEL
    # 90 % of the photoelectrons within 0.2 pixel; the rest are pairs merged in time and space
    # (1 MHz on a 63 mm circle) or clusters with lost pixels
    assert np.percentile(error, 90) < 0.2
    assert abs(len(clusters) - 3000) < 60


def test_time_walk_calibration_sharpens_the_times(ring: dict[str, object]) -> None:
    hits, labels = ring["hits"], ring["labels"]
    assert isinstance(hits, np.ndarray)
    calibration = pc.calibrate_time_walk(hits, labels)
    walk = calibration.by_tot
    assert np.all(np.diff(walk[2:20]) <= 0.05)  # walk falls with ToT (noise of a few 10 ps)
    assert walk[3] > 2.0 > walk[30]  # ns
    before = hits["time"] - hits["t_true"]
    after = calibration.correct(hits) - hits["t_true"]
    core = np.abs(before - np.median(before)) < 25 * ns

    def spread(x: npt.NDArray[np.float64]) -> float:
        return float(np.subtract(*np.percentile(x, [84, 16])) / 2)

    assert spread(after[core]) < 0.5 * spread(before[core])
    # cluster time = earliest corrected pixel: within a few ns of the truth for 98 %
    clusters = pc.clusters_from_hits(hits, labels, calibration=calibration)
    _, first = np.unique(labels, return_index=True)
    offset = clusters["time"] - hits["t_true"][first]
    assert spread(offset) < 1.5 * ns
    assert np.mean(np.abs(offset - np.median(offset)) < 5 * ns) > 0.98


def test_phase_and_cycle_recovery_end_to_end(ring: dict[str, object]) -> None:
    """Simulated stream -> decode -> clusters -> ellipse fit -> phase + TDC cycle -> time."""
    out, t, deflector = ring["out"], ring["t"], ring["deflector"]
    assert isinstance(out, pa.AsicOutput)
    assert isinstance(deflector, Deflector)
    assert isinstance(t, np.ndarray)
    data = tpx3.decode_bytes(pa.to_stream(out))
    hits = data.hits[pc.time_order(data.hits)]
    labels = pc.label_clusters(hits)
    calibration = pc.calibrate_time_walk(hits, labels)
    clusters = pc.clusters_from_hits(hits, labels, calibration=calibration)
    ellipse = fit_ellipse(clusters["x"], clusters["y"])
    assert ellipse.mean_radius == pytest.approx(10 * mm, abs=0.02 * mm)
    phase = pc.cluster_phases(clusters, ellipse, deflector.phase_ref)
    tdc_time = data.tdc["time"]
    rough = pc.match_tdc(clusters["time"], tdc_time, window=100 * ns)
    offset = np.median(clusters["time"][rough >= 0] - tdc_time[rough[rough >= 0]])
    match = pc.match_tdc(clusters["time"] - offset, tdc_time, window=10 * ns)
    assert np.mean(match >= 0) > 0.99
    ok = match >= 0
    times = pc.absolute_times(phase[ok], tdc_time[match[ok]], deflector.period)
    nearest = np.clip(np.searchsorted(t, times), 1, len(t) - 1)
    nearest = np.where(np.abs(t[nearest] - times) < np.abs(t[nearest - 1] - times), nearest,
                       nearest - 1)  # fmt: skip
    error = times - t[nearest]
    # spot 50 um on a 10 mm circle = 0.8 ps per 1.3 ps/um ... the phase error is ~1 ps rms:
    # 90 % within 5 ps, and the RF cycle (1.63 ns) is right for 98 % of the clusters
    assert np.percentile(np.abs(error), 90) < 5e-3 * ns
    assert np.mean(np.abs(error) < 0.25 * deflector.period) > 0.98


def test_match_tdc_window() -> None:
    tdc = np.array([10.0, 20.0, 30.0])
    np.testing.assert_array_equal(pc.match_tdc([9.0, 14.0, 17.5, 45.0], tdc, 3.0), [0, -1, 1, -1])
    np.testing.assert_array_equal(pc.match_tdc([1.0], np.array([]), 3.0), [-1])


def test_absolute_time_of_known_phase() -> None:
    period = 1.0 / 0.61225
    true = 1234.5678
    phase = (true / period) % 1.0
    for jitter in (-0.3, 0.0, 0.3):  # TDC jitter well inside half a period
        assert pc.absolute_times([phase], [true + jitter], period)[0] == pytest.approx(true)


def test_bad_inputs() -> None:
    hits = _hits([0, 0], [1, 2], [1, 1], [5.0, 1.0])
    with pytest.raises(ReadoutValueError, match=r"sorted by time"):
        pc.label_clusters(hits)
    with pytest.raises(ReadoutValueError, match=r"window=0.0 ns must be > 0"):
        pc.label_clusters(hits[::-1], window=0.0)
    with pytest.raises(ReadoutValueError, match=r"chip index 7 but the layout has 4"):
        pc.label_clusters(_hits([7], [0], [0], [0.0]))
    with pytest.raises(ReadoutValueError, match=r"missing \['tot'\]"):
        pc.label_clusters(np.zeros(2, dtype=[("chip", "u1"), ("col", "u2"), ("row", "u2"),
                                             ("time", "f8")]))  # fmt: skip
    with pytest.raises(ReadoutValueError, match=r"too little data"):
        pc.calibrate_time_walk(hits, [0, 0])


@pytest.mark.parametrize(
    ("chip", "time", "status"),
    [
        ([0, 1, 0], [1.0, 2.0, 2.0], 0),
        ([0, 1, 0], [1.0, 3.0, 2.0], 1),  # unsorted
        ([0, 1, 0], [1.0, np.nan, 2.0], 1),  # NaN fails the order test
        ([0, 2, 0], [1.0, 2.0, 3.0], 2),  # chip without offsets
        ([0, 2, 0], [1.0, 2.0, 0.0], 2),  # the first bad hit decides
    ],
)
def test_label_kernel_checks_its_input(chip: list[int], time: list[float], status: int) -> None:
    args = (
        np.array(chip),
        np.array([3, 4, 5]),
        np.array([3, 3, 3]),
        np.array(time),
        np.array([0, 256]),
        np.array([0, 0]),
        10.0,
        1,
        512,
        256,
    )
    assert pc._label_kernel(*args)[0] == pc._label_kernel.py_func(*args)[0] == status


def test_bad_input_messages_keep_their_order() -> None:
    """Unsorted times are reported before a bad chip, wherever each is."""
    with pytest.raises(ReadoutValueError, match=r"sorted by time"):
        pc.label_clusters(_hits([7, 0, 0], [0, 0, 0], [0, 0, 0], [0.0, 2.0, 1.0]))
    with pytest.raises(ReadoutValueError, match=r"chip index 9 but the layout has 4"):
        pc.label_clusters(_hits([0, 9, 5], [0, 0, 0], [0, 0, 0], [0.0, 1.0, 2.0]))


@given(seed=st.integers(0, 2**32 - 1), n=st.integers(0, 60))
def test_sort_by_time_equals_indexing(seed: int, n: int) -> None:
    """Records gathered as byte blocks equal the fancy-indexed records (ties keep their
    order), for the decoder's padded dtype and a strided input."""
    rng = np.random.default_rng(seed)
    hits = np.zeros(2 * n, dtype=tpx3.HIT_DTYPE)[::2]
    hits["time"] = rng.integers(0, 5, n) * 1.5625  # many ties
    hits["col"] = np.arange(n)
    hits["tot"] = rng.integers(0, 1024, n)
    sorted_hits = pc.sort_by_time(hits)
    expected = hits[pc.time_order(hits)]
    assert sorted_hits.dtype == tpx3.HIT_DTYPE
    for name in tpx3.HIT_DTYPE.names or ():
        np.testing.assert_array_equal(sorted_hits[name], expected[name])
    assert np.all(np.diff(sorted_hits["time"]) >= 0)


def test_find_matches_python_form() -> None:
    parent = np.array([0, 0, 1, 2, 3, 5])
    copy = parent.copy()
    assert pc._find(parent, 4) == pc._find.py_func(copy, 4) == 0
    np.testing.assert_array_equal(parent, copy)  # the same path halving
    assert pc._find(parent, 5) == 5


_GRID_TIMES = st.one_of(
    st.integers(-(2**40), 2**40).map(lambda k: k * tpx3.FTOA_STEP),  # on the grid: radix
    st.integers(0, 7).map(lambda k: k * tpx3.FTOA_STEP),  # many ties
    st.sampled_from([0.0, -0.0, 1.0, 0.1, np.nan, np.inf, -np.inf, 2.0**60]),  # fallback
)


@given(times=st.lists(_GRID_TIMES, max_size=80), start=st.integers(0, 2**44))
def test_time_order_equals_stable_argsort(times: list[float], start: int) -> None:
    """Radix order and numpy fallback both equal the stable argsort, for any times."""
    for time in (np.array(times), start * tpx3.FTOA_STEP + np.array(times)):
        hits = np.zeros(len(time), dtype=tpx3.HIT_DTYPE)
        hits["time"] = time
        np.testing.assert_array_equal(pc.time_order(hits), np.argsort(time, kind="stable"))


@pytest.mark.parametrize(
    "ticks",
    [
        np.arange(5000)[::-1],  # reversed
        np.zeros(3000, dtype=np.int64),  # all equal
        np.repeat(np.arange(40), 50)[np.random.default_rng(5).permutation(2000)],
        np.random.default_rng(6).integers(0, 1 << 11, 3001),  # one pass of 11 bits
        np.random.default_rng(7).integers(0, 1 << 30, 3001),  # three passes of 10 bits
        np.random.default_rng(8).integers(-(1 << 46), 1 << 46, 3001),  # four passes, < 0
    ],
)
def test_radix_time_order_kernel(ticks: npt.NDArray[np.int64]) -> None:
    """The radix kernel takes grid times and equals its Python form and the stable argsort;
    off the grid it declines (status 1)."""
    time = ticks * tpx3.FTOA_STEP
    status, order = pc._time_order_kernel(time, tpx3.FTOA_STEP)
    py_status, py_order = pc._time_order_kernel.py_func(time, tpx3.FTOA_STEP)
    assert status == py_status == 0
    np.testing.assert_array_equal(order, py_order)
    np.testing.assert_array_equal(order, np.argsort(time, kind="stable"))
    off_grid = time.copy()
    off_grid[len(time) // 2] += 0.5 * tpx3.FTOA_STEP
    assert pc._time_order_kernel(off_grid, tpx3.FTOA_STEP)[0] == 1


def test_radix_time_order_declines_spans_too_long_to_pack() -> None:
    """Key and index share one int64: a span of 2^52 steps with 2^12 hits does not fit."""
    time = np.random.default_rng(10).integers(0, 1 << 20, 3000) * tpx3.FTOA_STEP
    time[7] = 2.0**52 * tpx3.FTOA_STEP
    assert pc._time_order_kernel(time, tpx3.FTOA_STEP)[0] == 1
    hits = np.zeros(len(time), dtype=tpx3.HIT_DTYPE)
    hits["time"] = time
    np.testing.assert_array_equal(pc.time_order(hits), np.argsort(time, kind="stable"))


@pytest.mark.parametrize("n", [1, 2, 499, 500])
def test_counting_pass_matches_python_form(n: int) -> None:
    """Digit counts per half and one counting pass move the packed values stably by their
    digit, compiled and in Python."""
    rng = np.random.default_rng(9)
    packed = rng.integers(0, 1 << 20, n)
    digit = (packed >> 4) & 0xFF
    counts = pc._count_digits(packed, 4, 0xFF)
    np.testing.assert_array_equal(counts, pc._count_digits.py_func(packed, 4, 0xFF))
    half = n // 2
    np.testing.assert_array_equal(counts[0], np.bincount(digit[:half], minlength=256))
    np.testing.assert_array_equal(counts[1], np.bincount(digit[half:], minlength=256))
    total = counts.sum(axis=0)
    results = []
    for function in (pc._scatter, pc._scatter.py_func):
        starts = np.stack([np.cumsum(total) - total, np.cumsum(total) - total + counts[0]])
        out = np.empty(n, dtype=np.int64)
        function(packed, 4, 0xFF, starts, out, 0xFFF)
        results.append(out)
    np.testing.assert_array_equal(results[0], results[1])
    np.testing.assert_array_equal(results[0], packed[np.argsort(digit, kind="stable")] & 0xFFF)


def test_label_clusters_rejects_too_many_hits(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(pc, "MAX_LABEL_HITS", 2)
    with pytest.raises(ReadoutValueError, match=r"at most 2 hits per call; got 3"):
        pc.label_clusters(_hits([0, 0, 0], [0, 0, 0], [0, 0, 0], [0.0, 1.0, 2.0]))


@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 80), radius=st.integers(0, 3))
def test_labels_at_the_outer_edges_match_brute_force(seed: int, n: int, radius: int) -> None:
    """Hits on the outer edges of the layout: the map covers their bounding box (the two
    opposite corners here, so nearly the whole grid), padded, without joins across edges."""
    rng = np.random.default_rng(seed)
    chip = rng.choice([0, 3], n)
    col = np.where(chip == 0, rng.integers(0, 4, n), rng.integers(252, 256, n))
    row = np.where(chip == 0, rng.integers(0, 4, n), rng.integers(252, 256, n))
    time = np.sort(rng.uniform(0, 500, n).round(1))
    hits = _hits(list(chip), list(col), list(row), list(time))
    config = pa.PixelAsicConfig()
    labels = pc.label_clusters(hits, window=100.0, radius=radius, config=config)
    np.testing.assert_array_equal(labels, _brute_force(hits, 100.0, radius, config))

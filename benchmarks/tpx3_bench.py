"""Timepix3 decode rate (packets/s) and clustering rate (hits/s), against scikit-learn DBSCAN.

Run: ``python3 benchmarks/tpx3_bench.py [--packets N] [--photoelectrons N] [--dbscan-hits N]``
(``--quick`` for a small run). Needs ``scikit-learn`` (benchmark only; the package does not
import it). Every timing is the best of ``--repeat`` calls in this process, one thread, in
CPU time of the process (user + system, so page faults count; see :func:`best_of`); DBSCAN
runs three times (it is slow) and its best counts too. On a shared machine the rates move
by 10-20 % between runs: compare rows of one run.

Decoding, on the real file of ``../shared/data/tpx3`` (when present; 22,216 packets in 20,214
chunks, most of one packet) and on a simulated framed file of ``--packets`` pixel packets.
Each row says what it includes:

- ``file``: :func:`~rfpmt.firmware_models.tpx3.decode_records` (read the file + decode).
- ``memory, new outputs``: :func:`~rfpmt.firmware_models.tpx3.decode_bytes` on bytes in
  memory; the output arrays (24 bytes per hit) are allocated per call and paged in by the
  decoder's writes, as a user gets them (when the allocator hands out fresh pages, which
  the kernel zeroes first: for big outputs that costs about as much as the decoding).
- ``memory, reused outputs``: :func:`~rfpmt.firmware_models.tpx3.decode_words_into` with
  ``buffers`` (what ``iter_decode(..., reuse_buffers=True)`` does per block): outputs
  already paged in.
- ``kernel alone``: the numba kernel on outputs paged in, no Python around it.
- ``memory floor``: filling new memory of 24 bytes per packet (``np.full``), the least the
  ``new outputs`` row can cost on this machine (for the simulated file, all hits).

Target: >= 200 M packets/s.

Clustering: hits of ``--photoelectrons`` simulated photoelectrons on the scanning circle
(1 MHz), as the decoder gives them (24-byte :data:`~rfpmt.firmware_models.tpx3.HIT_DTYPE`
records; the simulation's truth fields dropped), through :func:`rfpmt.readout.
pixel_clustering.label_clusters` on time-sorted hits (``label``), and from readout order
(``sort + label``: :func:`~rfpmt.readout.pixel_clustering.sort_by_time`, i.e. the stable
time sort, a radix sort on the 1.5625 ns grid shown alone as ``time_order`` next to numpy's
stable argsort, and the gather of the records, then the labelling; the gather is also shown
as the plain ``hits[order]``, several times slower). Against DBSCAN on ``--dbscan-hits`` of
the same hits, in readout order (DBSCAN needs no order), with the same neighbour definition
(``min_samples=1``, Chebyshev metric on (global column, global row, time x radius /
window), eps = radius), which makes its clusters the same connected components: the
benchmark checks that the partitions agree. DBSCAN's time excludes building its feature
array; ours includes the sort in the ``sort+label`` ratio (the fair comparison, as DBSCAN
needs no order). Targets: >= 10 M hits/s and >= 50 x DBSCAN.
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from rfpmt.firmware_models import tpx3
from rfpmt.readout import pixel_asic as pa
from rfpmt.readout import pixel_clustering as pc
from rfpmt.readout.deflector import deflect

SHARED = Path(os.environ.get("RFPMT_SHARED", Path(__file__).resolve().parents[2] / "shared"))
REAL_FILE = SHARED / "data" / "tpx3" / "greg_220ms_TDC_GDC_enabled_20230214_3.tpx3"
WINDOW = 250.0  # ns
RADIUS = 1


def best_of(func: Callable[[], object], repeat: int) -> float:
    """Best time of ``repeat`` calls, s (after one warm-up call).

    The time is this process's CPU time (``time.process_time``): on a shared machine the
    wall time also counts the slices other processes get. Everything here is one thread.
    """
    func()
    times = []
    for _ in range(repeat):
        start = time.process_time()
        func()
        times.append(time.process_time() - start)
    return min(times)


def timed(func: Callable[[], object]) -> float:
    """CPU time of one call, s (no warm-up: for the slow DBSCAN)."""
    start = time.process_time()
    func()
    return time.process_time() - start


def simulated_stream(n: int, seed: int = 1) -> bytes:
    """A framed stream of ``n`` pixel packets with times crossing several rollovers."""
    rng = np.random.default_rng(seed)
    coarse = np.cumsum(rng.integers(0, 1 << 10, n))
    words = tpx3.encode_hits(
        rng.integers(0, 256, n),
        rng.integers(0, 256, n),
        coarse & 0x3FFF,
        rng.integers(1, 200, n),
        rng.integers(0, 16, n),
        (coarse >> 14) & 0xFFFF,
    )
    chips = (np.arange(n) // 1000) % 4
    return tpx3.frame_runs(words, chips)


def simulated_hits(n_pe: int, seed: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Hits of photoelectrons at 1 MHz on the 10 mm circle, in readout order, as the decoder
    gives them (:data:`~rfpmt.firmware_models.tpx3.HIT_DTYPE` records, without the
    simulation's truth fields), and their stable time order."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0.0, n_pe * 1e3, n_pe))
    spots = deflect(t, rng=rng)
    out = pa.simulate(spots.x, spots.y, spots.t, rng.gamma(10, 1e4, n_pe), rng=rng)
    hits = np.zeros(len(out.hits), dtype=tpx3.HIT_DTYPE)
    for name in tpx3.HIT_DTYPE.names or ():
        hits[name] = out.hits[name]
    return hits, pc.time_order(hits)


def rate(count: int, seconds: float, digits: int = 1) -> str:
    """``count / seconds`` in millions, formatted."""
    return f"{count / seconds / 1e6:8.{digits}f}"


def label_unsorted(hits: np.ndarray) -> np.ndarray:
    """Labels of hits in readout order, as a user gets them: sort (records gathered in time
    order) and label; the labels are those of the sorted hits."""
    return pc.label_clusters(pc.sort_by_time(hits), window=WINDOW, radius=RADIUS)


def decode_rows(name: str, raw: bytes, repeat: int) -> list[tuple[str, str]]:
    """Decode rates of one stream, by what they include (see the module docstring)."""
    packets = tpx3.decode_bytes(raw).n_packets
    words = np.frombuffer(raw, dtype="<u8")
    n = len(words)
    buffers = [np.zeros(n, dtype) for _, dtype in tpx3._KINDS]  # paged in once, here
    hits, tdc, gtime, control = buffers

    def kernel_only() -> None:
        tpx3._decode_kernel(
            words.view(np.int64),
            True,
            np.zeros(tpx3._S_LEN, dtype=np.int64),
            hits.view(np.int64),
            *(tdc[field] for field in tpx3.TDC_DTYPE.names or ()),
            *(gtime[field] for field in tpx3.GTIME_DTYPE.names or ()),
            *(control[field] for field in tpx3.CONTROL_DTYPE.names or ()),
            np.zeros(4, dtype=np.int64),
        )

    def reused() -> None:
        tpx3.decode_words_into(
            words, True, np.zeros(tpx3._S_LEN, dtype=np.int64), 0, buffers=buffers
        )

    timings = {
        "memory, new outputs": best_of(lambda: tpx3.decode_bytes(raw), repeat),
        "memory, reused outputs": best_of(reused, repeat),
        "kernel alone": best_of(kernel_only, repeat),
        "memory floor": best_of(lambda: np.full(3 * packets, 1, dtype=np.int64), repeat),
    }
    if name == "real file":
        timings = {"file": best_of(lambda: tpx3.decode_records(REAL_FILE), repeat), **timings}
    return [
        (f"decode {name}: {what}", f"{rate(packets, seconds)} M packets/s")
        for what, seconds in timings.items()
    ]


def same_partition(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two labelings define the same clusters."""
    pairs = np.unique(np.stack([a, b]), axis=1)
    return pairs.shape[1] == len(np.unique(a)) == len(np.unique(b))


def main() -> None:
    """Print decode and clustering rates and the ratio to DBSCAN."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--packets", type=int, default=20_000_000, help="simulated packets")
    parser.add_argument("--photoelectrons", type=int, default=40_000, help="for clustering")
    parser.add_argument("--dbscan-hits", type=int, default=100_000, help="DBSCAN subset")
    parser.add_argument("--repeat", type=int, default=5, help="repeats per timing")
    parser.add_argument("--quick", action="store_true", help="small sizes (~10 s)")
    args = parser.parse_args()
    if args.quick:
        args.packets, args.photoelectrons, args.dbscan_hits = 2_000_000, 5_000, 30_000
    from sklearn.cluster import DBSCAN  # benchmark-only dependency

    rows: list[tuple[str, str]] = []
    sources = [("real file", REAL_FILE.read_bytes())] if REAL_FILE.is_file() else []
    if not sources:
        rows.append(("decode real file", f"skipped: {REAL_FILE} absent"))
    sources.append(("simulated", simulated_stream(args.packets)))
    for name, raw in sources:
        rows.extend(decode_rows(name, raw, args.repeat * (20 if name == "real file" else 1)))

    raw_hits, order = simulated_hits(args.photoelectrons)
    hits = raw_hits[order]
    n = len(hits)
    label = best_of(lambda: pc.label_clusters(hits, window=WINDOW, radius=RADIUS), args.repeat)
    rows.append(("cluster: label (sorted)", f"{rate(n, label)} M hits/s on {n} hits"))
    sort_label = best_of(lambda: label_unsorted(raw_hits), args.repeat)
    rows.append(("cluster: sort + label", f"{rate(n, sort_label)} M hits/s"))
    order_only = best_of(lambda: pc.time_order(raw_hits), args.repeat)
    rows.append(("  of which time_order", f"{rate(n, order_only)} M hits/s"))
    argsort = best_of(lambda: np.argsort(raw_hits["time"], kind="stable"), args.repeat)
    rows.append(("  (np.argsort stable)", f"{rate(n, argsort)} M hits/s"))
    gather = best_of(lambda: pc.sort_by_time(raw_hits), args.repeat) - order_only
    rows.append(("  of which record gather", f"{rate(n, gather)} M hits/s"))
    plain = best_of(lambda: raw_hits[pc.time_order(raw_hits)], args.repeat) - order_only
    rows.append(("  (gather as hits[order])", f"{rate(n, plain)} M hits/s"))
    labels = pc.label_clusters(hits, window=WINDOW, radius=RADIUS)
    centroids = best_of(lambda: pc.clusters_from_hits(hits, labels), args.repeat)
    rows.append(("cluster: centroids", f"{rate(n, centroids)} M hits/s"))

    # the same hits for both: the first --dbscan-hits in time, presented in readout order
    subset = raw_hits[np.sort(order[: args.dbscan_hits])]
    ours_sorted = subset[pc.time_order(subset)]
    ours = best_of(
        lambda: pc.label_clusters(ours_sorted, window=WINDOW, radius=RADIUS), args.repeat * 4
    )
    ours_full = best_of(lambda: label_unsorted(subset), args.repeat * 4)
    offsets = pc.grid_offsets(pa.PixelAsicConfig())
    features = np.column_stack(
        [
            subset["col"] + offsets[0][subset["chip"]],
            subset["row"] + offsets[1][subset["chip"]],
            subset["time"] * (RADIUS / WINDOW),
        ]
    ).astype(np.float64)
    model = DBSCAN(eps=RADIUS, min_samples=1, metric="chebyshev")
    dbscan = min(timed(lambda: model.fit_predict(features)) for _ in range(3))
    reference = model.fit_predict(features)
    agree = same_partition(label_unsorted(subset), reference[pc.time_order(subset)])
    m = len(subset)
    rows.append(("DBSCAN (readout order)", f"{rate(m, dbscan, 3)} M hits/s on {m} hits"))
    rows.append(("ours label / DBSCAN", f"{dbscan / ours:8.1f} x (same clusters: {agree})"))
    rows.append(("ours sort+label / DBSCAN", f"{dbscan / ours_full:8.1f} x"))
    width = max(len(name) for name, _ in rows)
    for name, value in rows:
        print(f"{name:<{width}}  {value}")


if __name__ == "__main__":
    main()

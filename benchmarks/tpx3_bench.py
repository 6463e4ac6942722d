"""Timepix3 decode rate (packets/s) and clustering rate (hits/s), against scikit-learn DBSCAN.

Run: ``python3 benchmarks/tpx3_bench.py [--packets N] [--photoelectrons N] [--dbscan-hits N]``
(``--quick`` for a small run). Needs ``scikit-learn`` (benchmark only; the package does not
import it). Every timing is the best of ``--repeat`` calls in this process, one thread, in
CPU time of the process (see :func:`best_of`); DBSCAN runs once (it is slow).

Decoding: the real file of ``../shared/data/tpx3`` (when present) and a simulated framed file
of ``--packets`` pixel packets, both in memory, through :func:`rfpmt.firmware_models.tpx3.
decode_bytes` (output records allocated per call, as a user gets them). Targets: >= 200 M
packets/s.

Clustering: hits of ``--photoelectrons`` simulated photoelectrons on the scanning circle
(1 MHz), time-sorted, through :func:`rfpmt.readout.pixel_clustering.label_clusters`, against
DBSCAN on the first ``--dbscan-hits`` hits with the same neighbour definition
(``min_samples=1``, Chebyshev metric on (column, row, time x radius / window)), which makes
its clusters the same connected components: the benchmark checks that the partitions agree.
Targets: >= 10 M hits/s and >= 50 x DBSCAN.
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


def simulated_hits(n_pe: int, seed: int = 2) -> np.ndarray:
    """Time-sorted hits of photoelectrons at 1 MHz on the 10 mm circle."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0.0, n_pe * 1e3, n_pe))
    spots = deflect(t, rng=rng)
    out = pa.simulate(spots.x, spots.y, spots.t, rng.gamma(10, 1e4, n_pe), rng=rng)
    return out.hits[pc.time_order(out.hits)]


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
    if REAL_FILE.is_file():
        raw = REAL_FILE.read_bytes()
        packets = tpx3.decode_bytes(raw).n_packets
        seconds = best_of(lambda: tpx3.decode_bytes(raw), args.repeat * 20)
        rows.append(("decode real file", f"{packets / seconds / 1e6:8.1f} M packets/s"))
    else:
        rows.append(("decode real file", f"skipped: {REAL_FILE} absent"))
    stream = simulated_stream(args.packets)
    seconds = best_of(lambda: tpx3.decode_bytes(stream), args.repeat)
    rows.append(("decode simulated", f"{args.packets / seconds / 1e6:8.1f} M packets/s"))

    hits = simulated_hits(args.photoelectrons)
    seconds = best_of(lambda: pc.label_clusters(hits, window=WINDOW, radius=RADIUS), args.repeat)
    rate = len(hits) / seconds
    rows.append(("cluster (label)", f"{rate / 1e6:8.1f} M hits/s on {len(hits)} hits"))
    labels = pc.label_clusters(hits, window=WINDOW, radius=RADIUS)
    full = best_of(lambda: pc.clusters_from_hits(hits[pc.time_order(hits)], labels), args.repeat)
    rows.append(("sort + centroids", f"{len(hits) / full / 1e6:8.1f} M hits/s"))

    subset = hits[: args.dbscan_hits]
    ours = best_of(lambda: pc.label_clusters(subset, window=WINDOW, radius=RADIUS), args.repeat)
    offsets = pc.grid_offsets(pa.PixelAsicConfig())
    features = np.column_stack(
        [
            subset["col"] + offsets[0][subset["chip"]],
            subset["row"] + offsets[1][subset["chip"]],
            subset["time"] * (RADIUS / WINDOW),
        ]
    ).astype(np.float64)
    model = DBSCAN(eps=RADIUS, min_samples=1, metric="chebyshev")
    start = time.process_time()
    reference = model.fit_predict(features)
    dbscan = time.process_time() - start
    agree = same_partition(pc.label_clusters(subset, window=WINDOW, radius=RADIUS), reference)
    rows.append(("DBSCAN", f"{len(subset) / dbscan / 1e6:8.3f} M hits/s on {len(subset)} hits"))
    rows.append(("ours / DBSCAN", f"{dbscan / ours:8.1f} x (same clusters: {agree})"))
    width = max(len(name) for name, _ in rows)
    for name, value in rows:
        print(f"{name:<{width}}  {value}")


if __name__ == "__main__":
    main()

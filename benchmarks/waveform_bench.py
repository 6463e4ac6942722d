"""Waveform generation throughput against the memory bandwidth of writing the same int16 array.

Ours: :class:`rfpmt.readout.waveform_sim.WaveformSimulator` producing digitized records (hits,
MCP, anode templates, shaped noise, RF pickup, ADC) in memory, in samples per second. Baseline:
the same number of int16 samples written by ``np.copyto`` (read + write) and by ``ndarray.fill``
(write only), in one process on the same machine, both at the same size (which may sit in
cache) and for a 128 MB array (DRAM bandwidth), scaled to the same number of samples. The ratio says how far the simulation is
from being limited by memory bandwidth. ``--file`` also times a full run written to HDF5.

Usage: ``python benchmarks/waveform_bench.py [--quick] [--events N] [--anode delay-line] [--file]``
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np


def _best(func, repeats: int) -> float:  # type: ignore[no-untyped-def]
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        func()
        best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--events", type=int, default=2000, help="records per timed block")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--anode", choices=("resistive", "delay-line"), default="resistive")
    parser.add_argument("--quick", action="store_true", help="500 records, 2 repeats")
    parser.add_argument("--file", action="store_true", help="also time a run written to HDF5")
    args = parser.parse_args()
    events = 500 if args.quick else args.events
    repeats = 2 if args.quick else args.repeats

    from rfpmt.chain.waveform_run import simulate_run
    from rfpmt.readout.delay_line import DelayLineRing
    from rfpmt.readout.resistive_anode import ResistiveRing
    from rfpmt.readout.waveform_sim import WaveformSimConfig, WaveformSimulator

    anode = ResistiveRing() if args.anode == "resistive" else DelayLineRing()
    config = WaveformSimConfig(anode=anode)
    simulator = WaveformSimulator(config, seed=1)
    simulator.next_block(50)  # compile the kernels
    n_samples = events * anode.n_channels * config.n_samples

    ours = _best(lambda: simulator.next_block(events), repeats)
    source = np.ones(n_samples, dtype=np.int16)
    target = np.empty(n_samples, dtype=np.int16)
    copy = _best(lambda: np.copyto(target, source), max(repeats, 5))
    fill = _best(lambda: target.fill(7), max(repeats, 5))

    big = max(n_samples, 64 * 2**20)  # 128 MB: beyond any cache, the DRAM bandwidth
    big_source = np.ones(big, dtype=np.int16)
    big_target = np.empty(big, dtype=np.int16)
    big_copy = _best(lambda: np.copyto(big_target, big_source), 3) * n_samples / big

    rate = n_samples / ours
    print(
        f"records: {events} x {anode.n_channels} channels x {config.n_samples} samples "
        f"= {n_samples:.3g} int16 samples ({args.anode} anode)"
    )
    print(f"{'what':<34}{'time (s)':>12}{'samples/s':>14}{'GB/s':>10}")
    for name, seconds, factor in (
        ("simulate (WaveformSimulator)", ours, 2),
        ("np.copyto int16 (read+write)", copy, 4),
        ("ndarray.fill int16 (write)", fill, 2),
        ("np.copyto 128 MB, scaled to size", big_copy, 4),
    ):
        print(
            f"{name:<34}{seconds:>12.4f}{n_samples / seconds:>14.3g}"
            f"{factor * n_samples / seconds / 1e9:>10.2f}"
        )
    print(f"ratio simulate / copyto: {rate / (n_samples / copy):.4f}")
    print(f"ratio simulate / fill:   {rate / (n_samples / fill):.4f}")
    print(f"ratio simulate / copyto out of cache: {rate / (n_samples / big_copy):.4f}")
    if args.file:
        with tempfile.TemporaryDirectory() as folder:
            start = time.perf_counter()
            simulate_run(Path(folder) / "run.h5", config, events, seed=2)
            seconds = time.perf_counter() - start
        print(
            f"simulate_run to HDF5: {seconds:.3f} s, {n_samples / seconds:.3g} samples/s "
            "(includes template building and writing)"
        )


if __name__ == "__main__":
    main()

"""Simulated seconds of detector time per wall-clock second at 1 MHz, for each readout.

Run: ``python3 benchmarks/rates_bench.py [--hits N] [--events N] [--repeat R] [--quick]``.

Ours: the event-level rate models of :mod:`rfpmt.readout.rate_models` (resistive anode,
quantar-type encoder, delay line, pixel ASIC), a Poisson train of N hits at 1 MHz through each
readout's loss mechanism; the detector time is the span of the hit train. Baseline, in the same
process: the waveform-level chain for the resistive anode, :mod:`rfpmt.readout.waveform_sim`
(triggered 1024-sample records at 5 GS/s) followed by :func:`rfpmt.dsp.find_pulses`, whose
detector time is the span of its trigger times. Every timing is the best of R repeats after a
warm-up call (numba compilation excluded).
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
from hepunits import MHz, s

from rfpmt.dsp import find_pulses
from rfpmt.readout import rate_models
from rfpmt.readout.waveform_sim import WaveformSimConfig, WaveformSimulator
from rfpmt.studies.rates import readout_config


def best_of(func: Callable[[], float], repeat: int) -> tuple[float, float]:
    """Best wall time (s) of ``repeat`` calls after a warm-up, and the detector time (ns)."""
    func()
    best, detector = np.inf, 0.0
    for _ in range(repeat):
        start = time.perf_counter()
        detector = func()
        best = min(best, time.perf_counter() - start)
    return best, detector


def main() -> None:
    """Print detector seconds per wall second for each readout and the waveform baseline."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--hits", type=int, default=50_000, help="hits per event-level run")
    parser.add_argument("--events", type=int, default=2000, help="waveform records (baseline)")
    parser.add_argument("--repeat", type=int, default=3, help="repeats per timing")
    parser.add_argument("--quick", action="store_true", help="20000 hits, 300 records")
    args = parser.parse_args()
    hits, events = (20_000, 300) if args.quick else (args.hits, args.events)
    rate = 1 * MHz

    def baseline() -> float:
        config = WaveformSimConfig(rate=rate)
        block = WaveformSimulator(config, 1).next_block(events)
        values = block.waveforms["values"]
        find_pulses(values, config.digitizer.dt)
        trigger = block.waveforms["trigger_time"]
        return float(trigger.max() - trigger.min())

    wall, detector = best_of(baseline, args.repeat)
    base_speed = detector / s / wall
    print(f"rate 1 MHz; {hits} hits per event-level run, {events} records for the baseline")
    print(
        f"{'model':<34} {'detector s':>11} {'wall s':>9} {'det s / wall s':>15} {'x baseline':>11}"
    )
    print(
        f"{'waveform_sim + dsp (resistive)':<34} {detector / s:>11.4g} {wall:>9.4g} "
        f"{base_speed:>15.4g} {1.0:>11.3g}"
    )
    simulators = {
        "resistive": rate_models.simulate_resistive,
        "quantar": rate_models.simulate_resistive,
        "delay-line": rate_models.simulate_delay_line,
        "pixel": rate_models.simulate_pixel,
    }
    for name, simulate in simulators.items():
        config = readout_config(name)

        def run(
            simulate: Callable[..., rate_models.RatePoint] = simulate,
            config: rate_models.ResistiveRateConfig
            | rate_models.DelayLineRateConfig
            | rate_models.PixelRateConfig = config,
        ) -> float:
            simulate(rate, hits, config, np.random.default_rng(2))
            return hits / rate  # mean span of the Poisson train

        wall, detector = best_of(run, args.repeat)
        speed = detector / s / wall
        print(
            f"{'event-level ' + name:<34} {detector / s:>11.4g} {wall:>9.4g} "
            f"{speed:>15.4g} {speed / base_speed:>11.3g}"
        )


if __name__ == "__main__":
    main()

"""Samples per second through the streaming fixed-point CFD model against numpy float CFDs.

Ours: :class:`rfpmt.firmware_models.trigger.TriggerStream` (numba, sample by sample with state
registers, bit-exact int64 datapath), fed in blocks as a DAQ would. Baselines on the same
samples, in the same process: a plain vectorised numpy float CFD (delay, attenuate, subtract,
zero crossings above threshold, linear interpolation; no state machine) and
:func:`rfpmt.firmware_models.trigger.trigger_float` (the same algorithm as the firmware in
float64, numpy plus one Python step per hit). Prints samples/s of each and the ratios.

Usage: ``python benchmarks/fw_cfd_bench.py [--quick] [--pulses N] [--block N] [--mode cfd]``
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
import numpy.typing as npt


def _best(func: Callable[[], object], repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        func()
        best = min(best, time.perf_counter() - start)
    return best


def numpy_cfd(
    x: npt.NDArray[np.float64], delay: int, fraction: float, threshold: float
) -> npt.NDArray[np.float64]:
    """Plain vectorised float CFD: zero crossings of f x[n] - x[n-D] where x >= threshold."""
    delayed = np.concatenate((np.zeros(delay), x[:-delay]))
    c = fraction * x - delayed
    n = np.flatnonzero((c[:-1] > 0.0) & (c[1:] <= 0.0) & (x[1:] >= threshold))
    return np.asarray(n + c[n] / (c[n] - c[n + 1]), dtype=np.float64)


def main() -> None:
    from rfpmt.firmware_models.fixed_point import FixedFormat, Rounding, quantize
    from rfpmt.firmware_models.synthetic_pulses import pulse_train
    from rfpmt.firmware_models.trigger import TriggerConfig, TriggerStream, trigger_float

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pulses", type=int, default=40_000, help="pulses (48 samples each)")
    parser.add_argument("--block", type=int, default=65536, help="samples per streamed block")
    parser.add_argument("--mode", choices=("cfd", "fraction", "le"), default="cfd")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="10000 pulses, 2 repeats")
    args = parser.parse_args()
    pulses = 10_000 if args.quick else args.pulses
    repeats = 2 if args.quick else args.repeats
    bits = 12
    rng = np.random.default_rng(1)
    train = pulse_train(
        pulses,
        sample_period=1.0,
        shaping=1.5,
        amplitude=rng.uniform(0.1, 0.8, pulses),
        noise=0.002,
        spacing=48,
        seed=2,
    )
    codes, _ = quantize(train.samples, FixedFormat(bits, bits - 1, rounding=Rounding.HALF_EVEN))
    x = train.samples * 2.0 ** (bits - 1)
    config = TriggerConfig(
        threshold=102, hysteresis=41, mode=args.mode, delay=3, fraction=0.3, fine_bits=10
    )
    blocks = [codes[i : i + args.block] for i in range(0, codes.size, args.block)]

    def fixed() -> int:
        stream = TriggerStream(config)
        return sum(stream.process(block).size for block in blocks)

    n_fixed = fixed()  # compiles
    n_float = trigger_float(x, config).times.size
    n_numpy = numpy_cfd(x, config.delay, config.fraction, config.threshold).size
    t_fixed = _best(fixed, repeats)
    t_float = _best(lambda: trigger_float(x, config), repeats)
    t_numpy = _best(lambda: numpy_cfd(x, config.delay, config.fraction, config.threshold), repeats)
    n = codes.size
    print(f"{n} samples, {pulses} pulses, mode {args.mode}, blocks of {args.block} samples")
    print(f"fixed-point stream (numba)  : {n / t_fixed:12.4g} samples/s  ({n_fixed} hits)")
    print(f"numpy float CFD, vectorised : {n / t_numpy:12.4g} samples/s  ({n_numpy} crossings)")
    print(f"float reference, same logic : {n / t_float:12.4g} samples/s  ({n_float} hits)")
    print(f"ratio fixed / numpy vectorised : {t_numpy / t_fixed:.2f}")
    print(f"ratio fixed / float reference  : {t_float / t_fixed:.2f}")


if __name__ == "__main__":
    main()

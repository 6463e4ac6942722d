"""Throughput of the TOF solvers and the calibration Monte Carlo against a plain np.sqrt.

Run: ``python3 benchmarks/calib_bench.py [--events N] [--repeat R]``. Every timing is the best
of R repeats in one process on the same arrays; the baseline is ``np.sqrt`` over an array of
the same size (allocating its output, as the solvers do). The issue's target: solves within 3x
of that baseline; a 1e5-event MC well under 0.1 s.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np
from hepunits import MeV, cm, ps

from rfpmt.calib.montecarlo import simulate_run
from rfpmt.calib.particles import mass
from rfpmt.calib.tof import flight_time, solve_pair, solve_times, solve_triplet


def best_of(func: Callable[[], object], repeat: int) -> float:
    """Best wall time of ``repeat`` calls, s (after one warm-up call)."""
    func()
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        func()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    """Print events/s and the ratio to np.sqrt for each solver, and the MC throughput."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--events", type=int, default=1_000_000, help="array size")
    parser.add_argument("--repeat", type=int, default=15, help="repeats per timing")
    args = parser.parse_args()
    n, repeat = args.events, args.repeat
    rng = np.random.default_rng(1)
    m_e, m_pi, m_p, m_d = mass("e"), mass("pi"), mass("p"), mass("d")
    length = 853 * cm
    p = rng.normal(133.0, 0.1, n)
    t_e = np.asarray(flight_time(m_e, p, length))
    t_pi = np.asarray(flight_time(m_pi, p, length))
    dt = t_pi - t_e
    p8 = rng.normal(800.0, 0.1, n)
    t_ref = np.asarray(flight_time(m_e, p8, length))
    d1 = np.asarray(flight_time(m_p, p8, length)) - t_ref
    d2 = np.asarray(flight_time(m_d, p8, length)) - t_ref

    baseline = best_of(lambda: np.sqrt(dt), repeat)
    cases: list[tuple[str, Callable[[], object]]] = [
        ("flight_time (array p, scalar L)", lambda: flight_time(m_pi, p, length)),
        ("solve_pair (array dt, scalar L)", lambda: solve_pair(dt, length, m_e, m_pi)),
        ("solve_times (two arrays)", lambda: solve_times(t_e, t_pi, m_e, m_pi)),
        ("solve_triplet (two arrays)", lambda: solve_triplet(d1, d2, m_e, m_p, m_d)),
    ]
    print(f"{n} events, best of {repeat}")
    print(f"{'np.sqrt baseline':34s} {baseline * 1e3:8.3f} ms  {n / baseline:10.3e} events/s")
    for name, func in cases:
        elapsed = best_of(func, repeat)
        print(
            f"{name:34s} {elapsed * 1e3:8.3f} ms  {n / elapsed:10.3e} events/s"
            f"  {elapsed / baseline:5.2f} x np.sqrt"
        )

    def mc(species: list[str]) -> object:
        return simulate_run(
            species,
            133 * MeV,
            length,
            sigma_p=0.1 * MeV,
            sigma_length=1 * cm,
            sigma_t=10 * ps,
            events=100_000,
            rng=2,
        )

    for species in (["e"], ["e", "pi"], ["e+", "p", "d"]):
        elapsed = best_of(lambda s=species: mc(s), max(3, repeat // 3))  # type: ignore[misc]
        total = 100_000 * len(species)
        print(
            f"MC 1e5 events x {len(species)} species{'':12s} {elapsed * 1e3:8.3f} ms  "
            f"{total / elapsed:10.3e} events/s"
        )


if __name__ == "__main__":
    main()

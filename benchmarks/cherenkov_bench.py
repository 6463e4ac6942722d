"""Cherenkov photons simulated per second: the numba kernel against a plain numpy version.

Both simulate the same model (Frank-Tamm spectrum, truncated Gaussian index spread with the
sin^2 weight by rejection, uniform emission along the track, uniform azimuth, straight paths,
total internal reflection at the window) for the same radiator, in one process, one core.
The numpy version is written the straightforward vectorised way (whole arrays per step,
rejection by redrawing the rejected entries). Target: >= 20 M photons/s for the kernel.

Usage: ``python3 benchmarks/cherenkov_bench.py [--photons N] [--repeat R] [--quick]``
"""

from __future__ import annotations

import argparse
import functools
import math
import os
import time
from collections.abc import Callable

os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import numpy as np
from hepunits import MeV, c_light

from rfpmt.readout import radiator as rad


def numpy_photons(
    b: float, radiator: rad.Radiator, n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Straightforward numpy version of the photon simulation (constant-index materials)."""
    material = radiator.material
    assert material.index is not None
    n_max = material.index + rad.TRUNCATION * material.sigma_n
    bound = 1.0 - 1.0 / (n_max * b) ** 2
    inv_lo, inv_hi = 1.0 / radiator.band[1], 1.0 / radiator.band[0]
    inv_lam = np.empty(n)
    index = np.empty(n)
    todo = np.arange(n)
    while todo.size:
        inv_lam[todo] = rng.uniform(inv_lo, inv_hi, todo.size)
        z = rng.standard_normal(todo.size)
        while np.any(bad := np.abs(z) > rad.TRUNCATION):
            z[bad] = rng.standard_normal(int(np.count_nonzero(bad)))
        index[todo] = material.index + material.sigma_n * z
        sin2 = 1.0 - 1.0 / (index[todo] * b) ** 2
        accepted = (sin2 > 0.0) & (rng.random(todo.size) * bound < sin2)
        todo = todo[~accepted]
    cos_c = 1.0 / (index * b)
    track = radiator.thickness / math.cos(radiator.incidence)
    s = track * rng.random(n)
    if radiator.incidence == 0.0:
        cos_z = cos_c
    else:
        phi = 2.0 * np.pi * rng.random(n)
        sin_c = np.sqrt(1.0 - cos_c**2)
        cos_z = math.cos(radiator.incidence) * cos_c - math.sin(
            radiator.incidence
        ) * sin_c * np.cos(phi)
    escapes = (cos_z > 0.0) & (index**2 * (1.0 - cos_z**2) < radiator.window_index**2)
    s, cos_z, index, inv_lam = s[escapes], cos_z[escapes], index[escapes], inv_lam[escapes]
    times = (
        s / (b * c_light)
        + (radiator.thickness - s * math.cos(radiator.incidence)) / (cos_z * c_light) * index
    )
    return times, 1.0 / inv_lam


def best_rate(function: Callable[[], object], n: int, repeat: int) -> float:
    """Photons per CPU second of the fastest of ``repeat`` calls.

    CPU time of this process (``time.process_time``), not wall time, so that other load on a
    shared machine does not count; both versions run single-threaded.
    """
    best = math.inf
    for _ in range(repeat):
        start = time.process_time()
        function()
        best = min(best, time.process_time() - start)
    return n / best


def main() -> None:
    """Run both versions for the paper's radiator and a tilted one; print rates and ratios."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--photons", type=int, default=5_000_000, help="photons per call")
    parser.add_argument("--repeat", type=int, default=5, help="calls; the fastest counts")
    parser.add_argument("--quick", action="store_true", help="1 M photons, 3 calls")
    args = parser.parse_args()
    n = 1_000_000 if args.quick else args.photons
    repeat = 3 if args.quick else args.repeat
    p = 133.0 * MeV
    b = float(rad.beta("e", p))
    cases = {
        "PbF2 2 mm, normal, sigma_n 0.008 (paper)": rad.DEFAULT_RADIATOR,
        "PbF2 2 mm, 30 deg incidence": rad.Radiator(incidence=math.radians(30.0)),
        "PbF2 2 mm, sharp index": rad.Radiator(material=rad.Material("PbF2", index=1.82)),
    }
    print(f"{n:,} photons per call, best of {repeat} (CPU time), e at 133 MeV/c, one core")
    print(f"{'case':44s} {'numba M/s':>10s} {'numpy M/s':>10s} {'ratio':>7s}")
    for label, radiator in cases.items():
        times = np.empty(n)
        wavelengths = np.empty(n)
        arguments = rad.kernel_arguments(b, radiator, n, np.random.default_rng(1))
        rad._photon_kernel(*arguments, times, wavelengths)  # compile / load from cache
        kernel_rate = best_rate(
            functools.partial(rad._photon_kernel, *arguments, times, wavelengths), n, repeat
        )
        end_to_end = best_rate(
            functools.partial(rad.simulate_photons, "e", p, n, radiator, 2), n, repeat
        )
        generator = np.random.default_rng(3)
        numpy_rate = best_rate(
            functools.partial(numpy_photons, b, radiator, n, generator), n, repeat
        )
        reference, _ = numpy_photons(b, radiator, n, generator)
        ours = rad.simulate_photons("e", p, n, radiator, 4).times
        print(
            f"{label:44s} {kernel_rate / 1e6:10.1f} {numpy_rate / 1e6:10.1f} "
            f"{kernel_rate / numpy_rate:7.1f}   (simulate_photons {end_to_end / 1e6:.1f} M/s; "
            f"mean t {np.mean(ours) * 1e3:.4f} vs numpy {np.mean(reference) * 1e3:.4f} ps)"
        )


if __name__ == "__main__":
    main()

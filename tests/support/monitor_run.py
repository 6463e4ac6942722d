"""Test-only run folder that grows: the ``positions_`` and ``hits_`` files of five species,
written one species at a time, as a run being processed writes them; and the histograms of a
finished folder computed offline, in one pass with numpy, to compare the monitor's with."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from hepunits import mm

from rfpmt.dsp.flags import count_flags
from rfpmt.io.hdf5 import create_output, create_table, open_input, read_table, write_provenance
from rfpmt.monitor.model import PHASE_BINS

__all__ = ["CONFIG", "RUN", "offline", "write_species"]

RUN = [  # (stage, species tag, mean phase in turns) in the order the files appear
    ("triplet", "eplus", 0.10),
    ("triplet", "p", 0.45),
    ("triplet", "d", 0.80),
    ("pair", "e", 0.95),
    ("pair", "pi", 0.15),
]
CONFIG = {
    "setup": {"rf_frequency_MHz": 500.0},
    "triplet": {"species": ["e+", "p", "d"]},
    "pair": {"species": ["e", "pi"]},
}


def write_species(folder: Path, index: int, rows: int = 4000) -> None:
    """``positions_`` and ``hits_`` files of the ``index``-th species of :data:`RUN`."""
    stage, species, phase = RUN[index]
    rng = np.random.default_rng(index)
    theta = rng.uniform(0.0, 2.0 * np.pi, rows)
    radius = 10.0 + rng.normal(0.0, 0.4, rows)
    positions = {
        "x": radius * np.cos(theta),
        "y": radius * np.sin(theta),
        "phase": np.mod(rng.normal(phase, 0.03, rows), 1.0),
        "valid": rng.random(rows) > 0.05,
    }
    hits = {
        "time": np.sort(rng.uniform(0.0, 1.0e6, 2 * rows)),
        "flags": rng.choice(np.array([0, 1, 2, 3, 8, 0x12], dtype=np.uint32), 2 * rows),
    }
    for kind, columns in (("positions", positions), ("hits", hits)):
        with create_output(folder / f"{kind}_{stage}_{species}.h5") as file:
            write_provenance(file, CONFIG, index)
            create_table(file, kind, columns, dict.fromkeys(columns, ""))


def offline(folder: Path, extent: float, bins: int) -> dict[str, Any]:
    """Histograms and counts of every ``positions_*.h5`` and hit file (``hits_*.h5``,
    ``*.hits.h5``) of ``folder`` in one pass, with numpy: ``hitmap`` (counts, rows over y, of
    the ``bins`` x ``bins`` square of half side ``extent``), ``phases`` (per
    ``"<stage>/<species>"`` the counts of :data:`~rfpmt.monitor.model.PHASE_BINS` bins over a
    turn), ``phase_values``, ``flags`` (per flag name) and ``hits``."""
    xs, ys, phases = [np.zeros(0)], [np.zeros(0)], {}
    flags = [np.zeros(0, dtype=np.uint32)]
    for path in sorted(folder.glob("positions_*.h5")):
        with open_input(path) as file:
            table = read_table(file, "positions")
        valid = table["valid"]
        xs.append(table["x"][valid])
        ys.append(table["y"][valid])
        phases[path.stem.removeprefix("positions_").replace("_", "/", 1)] = table["phase"][valid]
    for path in sorted({*folder.glob("hits_*.h5"), *folder.glob("*.hits.h5")}):
        with open_input(path) as file:
            flags.append(read_table(file, "hits")["flags"])
    edges = np.linspace(-extent / mm, extent / mm, bins + 1)
    hitmap, _, _ = np.histogram2d(np.concatenate(xs), np.concatenate(ys), bins=(edges, edges))
    every_flag = np.concatenate(flags)
    return {
        "hitmap": hitmap.T.astype(int).tolist(),
        "phases": {
            name: np.histogram(values, bins=PHASE_BINS, range=(0.0, 1.0))[0].tolist()
            for name, values in sorted(phases.items())
        },
        "flags": count_flags(every_flag),
        "hits": int(every_flag.size),
        "phase_values": phases,
    }

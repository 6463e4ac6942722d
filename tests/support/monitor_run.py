"""Test-only run folder that grows: the ``positions_`` and ``hits_`` files of five species,
written one species at a time, as a run being processed writes them."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rfpmt.io.hdf5 import create_output, create_table, write_provenance

__all__ = ["CONFIG", "RUN", "write_species"]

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

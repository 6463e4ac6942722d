"""Raw ``.tpx3`` files of simulated pixel data, written atomically.

The packets are those of :func:`rfpmt.readout.pixel_asic.to_stream` (Serval framing); the
readers are in :mod:`rfpmt.firmware_models.tpx3`.
"""

from __future__ import annotations

from pathlib import Path

from rfpmt.core.typing import PathLike
from rfpmt.io.hdf5 import atomic_output
from rfpmt.readout.pixel_asic import AsicOutput, to_stream

__all__ = ["write_tpx3"]


def write_tpx3(path: PathLike, output: AsicOutput) -> Path:
    """Write simulated hits and TDC edges as a ``.tpx3`` file.

    Parameters
    ----------
    path : path-like
        The output; it appears only once complete (:func:`rfpmt.io.hdf5.atomic_output`).
    output : AsicOutput
        The output of :func:`rfpmt.readout.pixel_asic.simulate`.

    Returns
    -------
    Path
        ``path``.
    """
    with atomic_output(path) as temporary:
        temporary.write_bytes(to_stream(output))
    return Path(path)

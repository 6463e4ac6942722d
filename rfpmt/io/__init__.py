"""I/O room: HDF5 helpers, the waveform run files and the raw Timepix3 files rfpmt writes.

Its modules are imported by name (``from rfpmt.io import hdf5``).
"""

__all__ = ["hdf5", "tpx3_files", "waveform_files"]

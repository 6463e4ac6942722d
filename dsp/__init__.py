"""Digital signal processing of digitized anode waveforms (numba kernels).

:func:`find_pulses` turns a batch of waveforms in memory into a pulse table
(:func:`rfpmt.chain.process_file.process_file` streams an HDF5 waveform run through it). The chain is configured in TOML
(:mod:`rfpmt.dsp.chain`, defaults in :file:`default_chain.toml`); flag bits are documented in
:mod:`rfpmt.dsp.flags`.
"""

from rfpmt.dsp.pulses import find_pulses, process_waveforms

__all__ = ["find_pulses", "process_waveforms"]

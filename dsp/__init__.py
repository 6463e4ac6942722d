"""Digital signal processing of digitized anode waveforms (numba kernels)."""

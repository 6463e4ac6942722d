"""I/O room: HDF5 helpers and the waveform files rfpmt reads and writes."""

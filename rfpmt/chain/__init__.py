"""The chain: photon stages, anode back ends, DSP on files, estimation, orchestration."""

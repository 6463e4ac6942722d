"""Studies: Cherenkov light yield, readout rate limits, calibration Monte Carlo."""

"""Bit-accurate models of readout logic, raw data formats and CAN slow-control nodes."""

"""Slow control over CAN: bus and broker, device models, the master, recording."""

"""Ground room: errors, units, validation, numba settings, typing aliases, machine resources.

Imports nothing of the project outside this package."""

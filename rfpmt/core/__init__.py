"""Ground room: errors, units, validation, numba settings, typing aliases, machine resources.

Imports nothing of the project outside this package. Its modules are imported by name
(``from rfpmt.core.validation import check``); the package itself binds none, so that importing
one module does not import numba.
"""

__all__ = ["errors", "exports", "numba_config", "resources", "typing", "units", "validation"]

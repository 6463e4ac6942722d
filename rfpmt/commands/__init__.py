"""Subcommands of the ``rfpmt`` command line, one module each (see :mod:`rfpmt.cli`)."""

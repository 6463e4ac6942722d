"""Entry point for ``python -m rfpmt``."""

from rfpmt.cli import main

raise SystemExit(main())

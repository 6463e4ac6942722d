"""Entry point for ``python -m rfpmt``."""

from rfpmt.cli import main

if __name__ == "__main__":  # importing the module (documentation tools do) runs nothing
    raise SystemExit(main())

#!/usr/bin/env -S uv run --script
# /// script
# dependencies = ["nox"]
# ///
"""Task runner: ``nox -s tests``, ``nox -s lint``, ``nox -s docs``, ``nox -s bench``."""

from __future__ import annotations

from pathlib import Path

import nox

nox.needs_version = ">=2025.2.9"  # nox.project.dependency_groups
nox.options.default_venv_backend = "uv|virtualenv"

PYPROJECT = nox.project.load_toml("pyproject.toml")


def _group(name: str) -> tuple[str, ...]:
    """The requirements of one dependency group of ``pyproject.toml``."""
    return nox.project.dependency_groups(PYPROJECT, name)


@nox.session(default=True)
def lint(session: nox.Session) -> None:
    """Ruff and mypy."""
    session.install(".", *_group("test"))
    session.run("ruff", "check", ".")
    session.run("ruff", "format", "--check", ".")
    session.run("mypy")


@nox.session(default=True)
def tests(session: nox.Session) -> None:
    """The test suite against the installed package (doctests included)."""
    session.install(".", *_group("test"))
    session.run("pytest", *session.posargs)


@nox.session(default=True)
def docs(session: nox.Session) -> None:
    """The documentation site (docs/_build/html), warnings as errors."""
    session.install(".[epics,monitor]", *_group("docs"))  # the API pages import them
    session.run(
        "sphinx-build",
        "-W",
        "--keep-going",
        "-b",
        "html",
        "docs",
        "docs/_build/html",
        *session.posargs,
    )


@nox.session(default=False)
def bench(session: nox.Session) -> None:
    """Every benchmark script in benchmarks/."""
    session.install(".")
    for script in sorted(Path("benchmarks").glob("*.py")):
        session.run("python", str(script))


if __name__ == "__main__":
    nox.main()

"""The Examples sections of the library run as doctests, one case per module that has any.

Every module of the installed package is imported by name (``pkgutil.walk_packages`` over
``rfpmt.__path__``), never by file path: the subpackages are symlinks in a checkout, and a
module imported twice under two names would compile its numba kernels twice. Each module's
examples run as ``doctest.testmod`` runs them (``/tmp/tools/doctest_mod.py`` does the same by
hand): ELLIPSIS and NORMALIZE_WHITESPACE, numpy's current print style, in a temporary working
folder so that no example writes into the checkout.
"""

from __future__ import annotations

import doctest
import importlib
import io
import pkgutil
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

import rfpmt

FLAGS = doctest.ELLIPSIS | doctest.NORMALIZE_WHITESPACE
#: ``python -m rfpmt`` only: importing it runs nothing and it holds no examples.
SKIP = {"rfpmt.__main__"}


def _module_names() -> list[str]:
    """Every module of the package by dotted name; a module that fails to import fails here."""

    def _raise(name: str) -> None:
        msg = f"cannot import {name} while walking the package"
        raise ImportError(msg)

    walked = pkgutil.walk_packages(rfpmt.__path__, prefix="rfpmt.", onerror=_raise)
    return ["rfpmt", *sorted({info.name for info in walked} - SKIP)]


def _examples(module: ModuleType) -> list[doctest.DocTest]:
    """The module's doctests that hold at least one example, as ``doctest.testmod`` finds them."""
    return [test for test in doctest.DocTestFinder().find(module) if test.examples]


MODULES = {name: importlib.import_module(name) for name in _module_names()}
WITH_EXAMPLES = sorted(name for name, module in MODULES.items() if _examples(module))


def test_the_walk_finds_every_room() -> None:
    # the walk follows the symlinked subpackages of a checkout as well as an installed tree
    rooms = {".".join(name.split(".")[:2]) for name in MODULES}
    for room in ("core", "calib", "readout", "dsp", "firmware_models", "io", "chain"):
        assert f"rfpmt.{room}" in rooms
    assert {"rfpmt.studies", "rfpmt.slow_control", "rfpmt.commands", "rfpmt.cli"} <= rooms


def test_the_library_has_examples() -> None:
    # the parametrized test below cannot pass vacuously: some module must hold an example
    assert WITH_EXAMPLES, "no module of rfpmt has a doctest example"


@pytest.mark.parametrize("name", WITH_EXAMPLES)
def test_examples_run(name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    report = io.StringIO()
    runner = doctest.DocTestRunner(optionflags=FLAGS)
    with np.printoptions(legacy=False):
        for test in _examples(MODULES[name]):
            runner.run(test, out=report.write)
    assert runner.tries > 0
    assert runner.failures == 0, (
        f"{name}: {runner.failures} of {runner.tries} examples failed\n{report.getvalue()}"
    )

"""rfpmt.core.exports: a package's public names from their home modules on first use."""

from __future__ import annotations

import importlib
import subprocess
import sys

import pytest

from rfpmt.core.exports import lazy_exports

LAZY_PACKAGES = ["rfpmt.calib", "rfpmt.studies", "rfpmt.slow_control", "rfpmt.chain"]


@pytest.mark.parametrize("package", LAZY_PACKAGES)
def test_every_public_name_resolves_to_its_home(package: str) -> None:
    module = importlib.import_module(package)
    assert set(module.__all__) == set(module._HOMES)
    for name, home in module._HOMES.items():
        assert getattr(module, name) is getattr(importlib.import_module(f"{package}.{home}"), name)


@pytest.mark.parametrize("package", LAZY_PACKAGES)
def test_unknown_names_raise_attribute_error(package: str) -> None:
    module = importlib.import_module(package)
    with pytest.raises(AttributeError, match=f"module '{package}' has no attribute 'nothing'"):
        module.nothing  # noqa: B018


def test_a_name_imports_only_its_own_module() -> None:
    code = (
        "import sys\n"
        "from rfpmt.calib import mass\n"
        "print('rfpmt.calib.particles' in sys.modules, 'rfpmt.calib.tof' in sys.modules)\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    assert result.stdout.split() == ["True", "False"]


def test_the_name_is_bound_after_the_first_use() -> None:
    package = type(sys)("fake_package")
    sys.modules["fake_package"] = package
    try:
        getattr_ = lazy_exports("fake_package", {"dumps": "json"})
        with pytest.raises(ModuleNotFoundError):  # the home is looked up inside the package
            getattr_("dumps")
    finally:
        del sys.modules["fake_package"]
    getattr_ = lazy_exports("rfpmt.core", {"FloatArray": "typing"})
    value = getattr_("FloatArray")
    assert vars(importlib.import_module("rfpmt.core"))["FloatArray"] is value

"""Public names of a package imported from their modules on first use (PEP 562).

A package whose modules are heavy (numba kernels, canopen, h5py) lists each public name with
the module that holds it; ``from rfpmt.calib import solve_pair`` then imports ``tof`` only.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["lazy_exports"]


def lazy_exports(package: str, homes: Mapping[str, str]) -> Callable[[str], Any]:
    """A module ``__getattr__`` for ``package`` that imports each name from its home module.

    Parameters
    ----------
    package : str
        The package's ``__name__``.
    homes : mapping of str to str
        Public name -> name of its module inside ``package``.

    Returns
    -------
    callable
        ``__getattr__(name)``: the attribute ``name`` of ``package.homes[name]``, also bound in
        the package so that the next look-up is a plain one.

    Raises
    ------
    AttributeError
        From the returned function, for a name not in ``homes``.

    Examples
    --------
    >>> getattr_ = lazy_exports("rfpmt.core", {"parse_quantity": "units"})
    >>> getattr_("parse_quantity").__module__
    'rfpmt.core.units'
    >>> getattr_("nothing")
    Traceback (most recent call last):
    ...
    AttributeError: module 'rfpmt.core' has no attribute 'nothing'
    """

    def __getattr__(name: str) -> Any:
        if name not in homes:
            msg = f"module {package!r} has no attribute {name!r}"
            raise AttributeError(msg)
        # lazy: start-up time (one public name imports its own module only)
        value = getattr(importlib.import_module(f"{package}.{homes[name]}"), name)
        setattr(sys.modules[package], name, value)
        return value

    return __getattr__

"""One place that decides how numba kernels are compiled.

Every kernel in the toolkit is decorated with :func:`kernel` (``numba.njit`` with ``nogil`` and
an on-disk cache). Set ``RFPMT_NUMBA_CACHE=0`` to switch the cache off, e.g. on a read-only
install; ``NUMBA_DISABLE_JIT=1`` (numba's own switch) runs the pure-Python forms.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba

F = TypeVar("F", bound=Callable[..., Any])

CACHE: bool = os.environ.get("RFPMT_NUMBA_CACHE", "1") not in {"0", "false", "no", "off"}


def kernel(*signatures: Any, **options: Any) -> Callable[[F], F]:
    """Decorate a function as a numba kernel: ``njit(nogil=True, cache=CACHE)``.

    Parameters
    ----------
    *signatures
        Optional explicit numba signatures (eager compilation).
    **options
        Extra ``numba.njit`` options (``fastmath``, ``parallel``, ...); they override the
        defaults.

    Returns
    -------
    callable
        A decorator. The compiled function keeps its Python form as ``.py_func``.
    """
    settings: dict[str, Any] = {"nogil": True, "cache": CACHE}
    settings.update(options)

    def decorate(func: F) -> F:
        if numba.config.DISABLE_JIT:  # type: ignore[attr-defined]
            # numba then hands back the plain function: give it the ``py_func`` of a
            # dispatcher, so that code and tests comparing the two forms still run
            func.py_func = func  # type: ignore[attr-defined]
            return func
        if signatures:
            return cast(F, numba.njit(list(signatures), **settings)(func))
        return cast(F, numba.njit(**settings)(func))

    return decorate

"""Sphinx configuration of the rfpmt documentation (``nox -s docs``).

Build: ``sphinx-build -W --keep-going -b html docs docs/_build/html``. Pages are Markdown
(MyST); the API reference is generated from the numpydoc docstrings of the installed (or
checked-out) package, one page per public module with its public names (``__all__``), by
``docs/_ext/api_pages.py``. No intersphinx: the build runs offline.
"""

from __future__ import annotations

import sys
import types
from pathlib import Path
from typing import Any

from numpydoc.numpydoc import mangle_signature  # type: ignore[import-untyped]
from sphinx.application import Sphinx

import rfpmt

sys.path.insert(0, str(Path(__file__).parent / "_ext"))

project = "rfpmt"
author = "rfpmt developers"
copyright = "rfpmt developers"
release = rfpmt.__version__
version = release

extensions = [
    "myst_parser",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.viewcode",
    "numpydoc",
    "api_pages",  # docs/_ext/api_pages.py: a page per public module, from its __all__
]

source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
exclude_patterns = ["_build"]

myst_enable_extensions = ["colon_fence", "deflist"]
myst_heading_anchors = 3

autosummary_generate = False  # the pages are written by api_pages; autosummary makes tables
autodoc_default_options: dict[str, Any] = {}
autodoc_member_order = "bysource"
autodoc_typehints = "none"  # numpydoc's Parameters sections state the types

# Every reference must resolve (a nitpicky build, as with -n), except those into other
# projects, which cannot resolve offline (no intersphinx)
nitpicky = True
_OTHER_PROJECTS = (
    "numpy|scipy|numba|llvmlite|h5py|hepunits|can|canopen|matplotlib|dask|distributed|tqdm"
    "|abc|argparse|collections|concurrent|contextlib|enum|io|logging|os|pathlib|threading|types"
    "|typing|warnings"
)
nitpick_ignore_regex = [(r"py:.*", rf"({_OTHER_PROJECTS})(\..*)?")]

numpydoc_show_class_members = False
numpydoc_class_members_toctree = False

html_theme = "furo"
html_title = f"rfpmt {release}"


def _signature(
    app: Sphinx, what: str, name: str, obj: Any, options: Any, sig: str, retann: str
) -> tuple[str, str] | None:
    """numpydoc's signature from the docstring, except for type aliases (``tuple[...]``).

    Python takes ``tuple[int]`` for a class, numpydoc then offers ``tuple``'s signature, and
    Sphinx 9 fails on a signature for an object that has none ("list assignment index out of
    range", sphinx-doc/sphinx#14576): an alias keeps no signature.
    """
    if isinstance(obj, types.GenericAlias):
        return None
    result: tuple[str, str] | None = mangle_signature(app, what, name, obj, options, sig, retann)
    return result


def setup(app: Sphinx) -> None:
    """Put :func:`_signature` in the place of numpydoc's own signature handler."""
    for listener in list(app.events.listeners["autodoc-process-signature"]):
        if listener.handler is mangle_signature:
            app.disconnect(listener.id)
    app.connect("autodoc-process-signature", _signature)

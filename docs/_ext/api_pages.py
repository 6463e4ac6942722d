"""The API reference, one page per public module, written from the package at every build.

A module's public names are its ``__all__``; a module without one offers the names its own
source binds at top level (functions, classes, assignments) that do not start with ``_``. A
module or package whose dotted name has a part that starts with ``_`` is private and gets no
page. A name that a package re-exports is documented once, in the module that defines it; the
package's table links there. A name defined in a private module and exported by a public one
is documented where it is exported.

The rooms are the subpackages of :mod:`rfpmt` by layer, read from the table of
``docs/architecture.md``; a room missing there stops the build. References to a re-exported
or imported name (``rfpmt.dsp.find_pulses``, ``:class:`DataFileError``` inside a module that
imports it) resolve to where the name is documented (:func:`resolve_alias`).
"""

from __future__ import annotations

import ast
import importlib
import importlib.util
import inspect
import logging
import pkgutil
import re
import typing
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from types import ModuleType
from typing import Any

from docutils import nodes
from sphinx.addnodes import pending_xref
from sphinx.application import Sphinx
from sphinx.environment import BuildEnvironment
from sphinx.errors import ExtensionError, PycodeError
from sphinx.pycode import ModuleAnalyzer

import rfpmt

#: The page whose table of rooms and layers the pages follow (tests/test_layers.py reads it too).
ARCHITECTURE = Path(__file__).parents[1] / "architecture.md"
_ROW = re.compile(r"^\| (\d+ [^|]+?) \| \{mod\}`(rfpmt\.\w+)` \|", re.MULTILINE)
#: Modules with no page: ``python -m rfpmt`` holds nothing to document.
NO_PAGE = {"rfpmt.__main__"}
#: Where the pages go, relative to the documentation's source folder (ignored by git).
OUT = Path("api") / "generated"
#: The rooms by layer, included by ``docs/api/index.md`` (not a page of its own).
ROOMS_INCLUDE = "rooms.rst.inc"
#: Kinds of names, in the order of a page's tables: (heading, autodoc directive).
KINDS = {
    "module": ("Modules", ""),
    "class": ("Classes", "autoclass"),
    "exception": ("Exceptions", "autoexception"),
    "function": ("Functions", "autofunction"),
    "data": ("Constants and type aliases", "autodata"),
}


@dataclass
class Entry:
    """One public name of a module page: where it is documented, and as what."""

    name: str
    kind: str
    home: str  # dotted name of the module that documents it (the page's own, or another)


@dataclass
class Page:
    """One module's page: its public names and its public submodules."""

    module: str
    entries: list[Entry] = field(default_factory=list)
    submodules: list[str] = field(default_factory=list)


def rooms_by_layer() -> dict[str, str]:
    """Layer (``"0 ground"``, ...) of each room, from the table of ``docs/architecture.md``."""
    found = {room: layer for layer, room in _ROW.findall(ARCHITECTURE.read_text("utf-8"))}
    if not found:
        msg = f"{ARCHITECTURE} has no table of rooms (| 0 ground | {{mod}}`rfpmt.core` | ...)"
        raise ExtensionError(msg)
    return found


def _private(name: str) -> bool:
    return any(part.startswith("_") for part in name.split("."))


def public_modules() -> list[str]:
    """Dotted names of every public module of the package, imported by name."""
    walked = pkgutil.walk_packages(rfpmt.__path__, prefix="rfpmt.")
    names = sorted({info.name for info in walked} - NO_PAGE)
    return [name for name in names if not _private(name)]


@cache
def bound_names(module: str) -> tuple[str, ...]:
    """Names that the module's own source binds at top level (no imports), in source order."""
    spec = importlib.util.find_spec(module)
    if spec is None or spec.origin is None or not spec.origin.endswith(".py"):
        return ()
    tree = ast.parse(Path(spec.origin).read_text(encoding="utf-8"))
    found: list[str] = []

    def visit(statements: list[ast.stmt]) -> None:
        for node in statements:
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef):
                found.append(node.name)
            elif isinstance(node, ast.Assign):
                found.extend(t.id for t in node.targets if isinstance(t, ast.Name))
            elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
                found.append(node.target.id)
            elif isinstance(node, ast.If | ast.Try):
                visit(node.body)
                visit(node.orelse)

    visit(tree.body)
    return tuple(dict.fromkeys(found))


def exported(module: ModuleType) -> list[str]:
    """The module's public names: ``__all__``, or what its source binds, less the private."""
    names = getattr(module, "__all__", None)
    if names is not None:
        return [name for name in names if name != "__version__"]
    result = []
    for name in bound_names(module.__name__):
        value = getattr(module, name, None)
        if name.startswith("_") or isinstance(value, logging.Logger | typing.TypeVar):
            continue
        result.append(name)
    return result


def kind_of(value: Any) -> str:
    """The autodoc kind of a value: module, class, exception, function or data."""
    if inspect.ismodule(value):
        return "module"
    if inspect.isclass(value):
        return "exception" if issubclass(value, BaseException) else "class"
    if inspect.isroutine(value) or inspect.isroutine(inspect.unwrap(value)):
        return "function"  # a numba dispatcher wraps its Python function
    return "data"


def home_of(module: str, name: str, documented: set[str]) -> str:
    """The public module that documents ``module.name``: where it is defined, or ``module``."""
    value = getattr(importlib.import_module(module), name)
    if inspect.ismodule(value):
        return value.__name__
    if name in bound_names(module):
        return module
    owner = getattr(value, "__module__", None)
    candidates = [owner] if isinstance(owner, str) else []
    candidates += sorted(documented)  # constants carry no __module__: search the pages
    for candidate in candidates:
        if candidate in documented and name in bound_names(candidate):
            found = getattr(importlib.import_module(candidate), name, None)
            if found is value and name in exported(importlib.import_module(candidate)):
                return candidate
    return module


def collect() -> dict[str, Page]:
    """Every public module's page; every room must be in the table of architecture.md."""
    modules = public_modules()
    found = {".".join(name.split(".")[:2]) for name in modules}
    if unknown := sorted(found - rooms_by_layer().keys()):
        msg = f"rooms missing from the table of {ARCHITECTURE.name}: {unknown}"
        raise ExtensionError(msg)
    documented = set(modules)
    pages = {name: Page(name) for name in modules}
    for name in modules:
        module = importlib.import_module(name)
        for public in exported(module):
            if f"{name}.{public}" in documented:
                continue  # a package lists all its public submodules as modules
            kind = kind_of(getattr(module, public))
            if kind == "module":
                continue
            pages[name].entries.append(Entry(public, kind, home_of(name, public, documented)))
        parent = name.rpartition(".")[0]
        if parent in pages:
            pages[parent].submodules.append(name)
    return pages


def _table(module: str, heading: str, targets: list[str]) -> list[str]:
    """An autosummary table; names under ``module`` relative to it (autosummary wants that)."""
    lines = [f".. rubric:: {heading}", "", ".. autosummary::", "   :nosignatures:", ""]
    for target in targets:
        lines.append(f"   ~{target.removeprefix(module + '.')}")
    return [*lines, ""]


def render(page: Page) -> str:
    """The reStructuredText of one module's page."""
    title = page.module
    lines = [title, "=" * len(title), "", f".. automodule:: {page.module}", ""]
    if page.submodules:
        lines += _table(page.module, KINDS["module"][0], page.submodules)
        lines += [".. toctree::", "   :hidden:", "", *(f"   {m}" for m in page.submodules), ""]
    for kind, (heading, _) in KINDS.items():
        targets = [f"{e.home}.{e.name}" for e in page.entries if e.kind == kind]
        if targets:
            lines += _table(page.module, heading, targets)
    own = [entry for entry in page.entries if entry.home == page.module]
    if own:
        lines += ["----", ""]
    for entry in own:
        directive = KINDS[entry.kind][1]
        lines.append(f".. {directive}:: {entry.name}")
        if entry.kind == "class":
            lines.append("   :members:")
        if entry.kind in {"class", "exception"}:
            lines.append("   :show-inheritance:")
        lines.append("")
    return "\n".join(lines)


def render_rooms() -> str:
    """The rooms by layer, for the API index (``.. include::`` of ``docs/api/index.md``)."""
    layers: dict[str, list[str]] = {}
    for room, layer in rooms_by_layer().items():
        layers.setdefault(layer, []).append(room)
    lines = []
    for layer, names in layers.items():
        lines += [f".. rubric:: {layer}", "", ".. autosummary::", ""]
        lines += [*(f"   {name}" for name in names), ""]
    lines += [".. toctree::", "   :hidden:", ""]
    lines += [f"   {OUT.name}/{room}" for room in rooms_by_layer()]
    return "\n".join([*lines, ""])


def write_pages(app: Sphinx) -> None:
    """Write every page into ``docs/api/generated``; remove the pages of modules now gone."""
    out = Path(app.srcdir) / OUT
    out.mkdir(parents=True, exist_ok=True)
    pages = collect()
    wanted = {f"{name}.rst": render(page) for name, page in pages.items()}
    wanted[ROOMS_INCLUDE] = render_rooms()
    for stale in out.glob("*.rst"):
        if stale.name not in wanted:
            stale.unlink()
    for file_name, text in wanted.items():
        path = out / file_name
        if not path.exists() or path.read_text(encoding="utf-8") != text:
            path.write_text(text, encoding="utf-8")


def _split(target: str) -> tuple[str, list[str]] | None:
    """The longest importable module prefix of a dotted name and the names after it."""
    parts = target.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        return ".".join(parts[:cut]), parts[cut:]
    return None


def resolve_alias(
    app: Sphinx, env: BuildEnvironment, node: pending_xref, contnode: nodes.TextElement
) -> nodes.reference | None:
    """Resolve a Python reference to a name that is documented in another module.

    ``rfpmt.dsp.find_pulses`` (a re-export) and ``DataFileError`` inside a module that
    imports it are documented where they are defined; the reference goes there.
    """
    if node.get("refdomain") != "py":
        return None
    target, context = node["reftarget"], node.get("py:module") or ""
    candidates = [target] if target.startswith("rfpmt.") else []
    if context.startswith("rfpmt."):
        candidates.append(f"{context}.{target}")
    domain = env.get_domain("py")
    for candidate in candidates:
        split = _split(candidate)
        if split is None or not split[1]:
            continue
        module, (name, *rest) = split
        if not hasattr(importlib.import_module(module), name):
            continue
        home = home_of(module, name, set(domain.modules))
        found = ".".join([home, name, *rest])
        if found != candidate and found in domain.objects:
            return domain.resolve_xref(
                env, node["refdoc"], app.builder, node["reftype"], found, node, contnode
            )
    return None


def drop_borrowed_docstring(
    app: Sphinx, what: str, name: str, obj: Any, options: Any, lines: list[str]
) -> None:
    """A constant without a docstring of its own (``#:`` comment) shows none, not its type's.

    autodoc falls back to ``type(value).__doc__``: numpy's ndarray page for an array constant.
    """
    del app, obj, options
    if what != "data":
        return
    module, _, attr = name.rpartition(".")
    try:
        documented = ModuleAnalyzer.for_module(module).find_attr_docs()
    except PycodeError:
        return
    if ("", attr) not in documented:
        lines.clear()


def public_bases(app: Sphinx, name: str, obj: Any, options: Any, bases: list[Any]) -> None:
    """A class's private bases (no page of their own) are shown as their own bases."""
    del app, name, obj, options
    shown: list[Any] = []
    pending = list(bases)
    while pending:
        base = pending.pop(0)
        if getattr(base, "__name__", "").startswith("_"):
            pending[:0] = [b for b in getattr(base, "__bases__", ()) if b is not object]
        elif base not in shown:
            shown.append(base)
    bases[:] = shown


def setup(app: Sphinx) -> dict[str, Any]:
    """Write the pages before Sphinx reads the sources; resolve re-exported names."""
    app.connect("builder-inited", write_pages)
    app.connect("missing-reference", resolve_alias)
    app.connect("autodoc-process-docstring", drop_borrowed_docstring, priority=100)
    app.connect("autodoc-process-bases", public_bases)
    return {"parallel_read_safe": True, "parallel_write_safe": True}

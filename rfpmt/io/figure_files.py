"""Figures as files: the figure factory and the PNG writer of every figure of the toolkit.

Figures are made without pyplot (:func:`new_figure`), so nothing selects a backend or keeps a
reference to them; :func:`save_png` renders with the Agg canvas whatever the session's backend.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from rfpmt.core.errors import ConfigError
from rfpmt.io.hdf5 import atomic_output

__all__ = ["LEGEND", "new_figure", "save_figures", "save_png"]

LEGEND: dict[str, Any] = {"fontsize": 9, "framealpha": 0.85}
"""Legend style of every figure: readable at the saved size, over the data when it must be."""


def new_figure(width: float, height: float) -> Figure:
    """A figure of ``width`` x ``height`` inches with constrained layout, not known to pyplot."""
    return Figure(figsize=(width, height), layout="constrained")


def save_png(figure: Figure, path: Path, dpi: int = 100) -> Path:
    """Render a figure with the Agg canvas and write it as PNG atomically.

    The PNG goes to a temporary name in the folder of ``path`` and is renamed over ``path``
    only when complete (:func:`rfpmt.io.hdf5.atomic_output`), so a failure leaves no partial file.

    Parameters
    ----------
    figure : matplotlib.figure.Figure
        The figure; its canvas becomes an Agg canvas.
    path : pathlib.Path
        The PNG file; missing parent folders are made.
    dpi : int
        Resolution, dots per inch (1 to 1000).

    Returns
    -------
    pathlib.Path
        ``path``.

    Raises
    ------
    ConfigError
        If ``dpi`` is outside 1 to 1000.
    """
    if not 1 <= dpi <= 1000:
        msg = f"dpi={dpi!r} is out of range: allowed 1 to 1000 dots per inch"
        raise ConfigError(msg)
    canvas = FigureCanvasAgg(figure)
    with atomic_output(path) as temporary:
        canvas.print_figure(temporary, format="png", dpi=dpi)
    return path


def save_figures(figures: Mapping[str, Figure], folder: Path, dpi: int = 100) -> list[Path]:
    """Write each figure as ``folder / f"{name}.png"`` with :func:`save_png`; returns the paths."""
    return [save_png(figure, folder / f"{name}.png", dpi) for name, figure in figures.items()]

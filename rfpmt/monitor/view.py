"""The page of one browser session: Bokeh plots fed from a :class:`RunModel` snapshot."""

from __future__ import annotations

import html
import itertools
from pathlib import Path
from typing import Any

import numpy as np
from bokeh.document import Document
from bokeh.layouts import column, row
from bokeh.models import ColumnDataSource, FactorRange, Image, LinearColorMapper
from bokeh.models.annotations import Legend
from bokeh.models.widgets.markups import Div
from bokeh.palettes import Category10_10, Viridis256
from bokeh.plotting import figure
from hepunits import ms

from rfpmt.dsp.flags import NAMES as FLAG_NAMES
from rfpmt.monitor.crate import CrateReader, crate_html
from rfpmt.monitor.model import RunModel, following_text

__all__ = ["RunView", "add_run_view", "estimate_html", "status_html"]


class RunView:
    """The plots of one session and their update from the shared model.

    Parameters
    ----------
    model : RunModel
        The run's state, shared by every session (polled by whichever session updates).
    crate : CrateReader or None
        The slow-control readbacks to show beside the run, if a crate is read.
    """

    def __init__(self, model: RunModel, crate: CrateReader | None = None) -> None:
        self.model = model
        self.crate = crate
        self.shown = -1  # the model's revision drawn
        self._colors = itertools.cycle(Category10_10)
        edges = np.asarray(model.hitmap.axes[0].edges)
        low, width = float(edges[0]), float(edges[-1] - edges[0])
        self.hitmap = ColumnDataSource(
            {
                "image": [model.hitmap.values().T],
                "x": [low],
                "y": [low],
                "dw": [width],
                "dh": [width],
            }
        )
        hitmap = figure(
            title="hit map on the scanning circle",
            x_axis_label="x [mm]",
            y_axis_label="y [mm]",
            match_aspect=True,
            width=420,
            height=420,
            name="hitmap",
            css_classes=["rfpmt-hitmap"],
        )
        mapper = LinearColorMapper(palette=Viridis256, low=0)
        glyph = Image(image="image", x="x", y="y", dw="dw", dh="dh", color_mapper=mapper)
        hitmap.add_glyph(self.hitmap, glyph)
        self.phases = ColumnDataSource({"phase": np.zeros(0)})
        self.phase_figure = figure(
            title="RF phase per species",
            x_axis_label="phase [turns]",
            y_axis_label="particles per bin",
            width=660,
            height=420,
            name="phases",
            css_classes=["rfpmt-phases"],
        )
        # beside the plot, not over the peaks; a click hides a species (the view only)
        self.phase_figure.add_layout(Legend(click_policy="hide"), "right")
        self.species: list[str] = []
        self.flags = ColumnDataSource({"flag": list(FLAG_NAMES), "hits": [0] * len(FLAG_NAMES)})
        flags = figure(
            title="flagged hits",
            x_range=FactorRange(factors=list(FLAG_NAMES)),
            y_axis_label="hits",
            width=560,
            height=300,
            name="flags",
            css_classes=["rfpmt-flags"],
        )
        flags.vbar(x="flag", top="hits", width=0.8, source=self.flags)
        flags.xaxis.major_label_orientation = 0.8
        self.arrivals = ColumnDataSource({"t": [], "hits": []})
        arrivals = figure(
            title="hits read",
            x_axis_label="wall clock since start [s]",
            y_axis_label="hits (cumulative)",
            width=420,
            height=300,
            name="arrivals",
            css_classes=["rfpmt-arrivals"],
        )
        arrivals.step(x="t", y="hits", source=self.arrivals, mode="after")
        self.status = Div(text="", name="status", width=980)
        self.crate_text = Div(text="", name="crate", width=980, visible=crate is not None)
        self.layout = column(
            self.status,
            self.crate_text,
            row(hitmap, self.phase_figure),
            row(arrivals, flags),
            name="monitor",
        )

    def update(self) -> None:
        """Read the files that appeared and redraw if the model changed since the last
        redraw (its ``revision``: a file read, a file skipped or its reason changed, another
        folder followed, a new run)."""
        self.model.poll()
        if self.crate is not None:
            self.crate_text.text = crate_html(self.crate)
        if self.model.revision == self.shown:
            return
        self.shown = self.model.revision
        snapshot = self.model.snapshot()
        self.hitmap.data = {**self.hitmap.data, "image": [np.asarray(snapshot["hitmap"]["counts"])]}
        edges = np.asarray(snapshot["phases"]["edges"])
        species = snapshot["phases"]["species"]
        empty = [0] * (edges.size - 1)  # a species of a run replaced by a new one (a rerun)
        self.phases.data = {
            "phase": 0.5 * (edges[1:] + edges[:-1]),
            **dict.fromkeys(self.species, empty),
            **species,
        }
        for name in species:
            if name not in self.species:
                self.species.append(name)
                self.phase_figure.step(
                    x="phase",
                    y=name,
                    source=self.phases,
                    mode="center",
                    color=next(self._colors),
                    legend_label=name,
                )
        self.flags.data = {
            "flag": list(snapshot["flags"]),
            "hits": list(snapshot["flags"].values()),
        }
        times = [t for t, _ in snapshot["arrivals"]]
        self.arrivals.data = {"t": times, "hits": np.cumsum([n for _, n in snapshot["arrivals"]])}
        self.status.text = status_html(snapshot)


def estimate_html(snapshot: dict[str, Any]) -> list[str]:
    """The page's lines of the current estimate: per stage the time differences (ps) with
    their RF cycles and the triplet's path or the pair's momentum, or why there is none."""
    if snapshot["estimate_status"]:
        return [html.escape(snapshot["estimate_status"])]
    lines = []
    for stage, estimate in snapshot["estimate"].items():
        if "status" in estimate:
            lines.append(f"{stage} estimate: {html.escape(estimate['status'])}")
            continue
        parts = [
            f"&Delta;T {html.escape(name)} = {dt['value_ps']:.2f} &plusmn; {dt['error_ps']:.2f} ps"
            for name, dt in estimate["dt"].items()
        ]
        parts.append("RF cycles " + ", ".join(map(str, estimate["cycles"])))
        if stage == "triplet":
            parts.append(
                f"L = {estimate['length_mm']:.2f} &plusmn; {estimate['length_error_mm']:.2f} mm"
            )
        else:
            parts.append(
                f"p = {estimate['p_MeV']:.4f} &plusmn; {estimate['p_error_MeV']:.4f} MeV/c"
            )
        lines.append(f"<b>{stage} estimate</b>: " + "; ".join(parts))
    return lines


def status_html(snapshot: dict[str, Any]) -> str:
    """The page's text: the folders followed, files read and skipped, hits, flags and their
    rates, the current estimate and the phase differences modulo the RF period."""
    lines = [
        html.escape(following_text(Path(source), None if folder is None else Path(folder)))
        for source, folder in snapshot["following"].items()
    ]
    lines += [
        f"<b>files read: {len(snapshot['files'])}</b>",
        f"hits: {snapshot['hits']} ({snapshot['hit_rate_per_s']:.4g} per s of run time)",
    ]
    rates = snapshot["flag_rates_per_s"]
    flagged = [
        f"{html.escape(name)} {count} ({rates[name]:.4g}/s)"
        for name, count in snapshot["flags"].items()
        if count
    ]
    if flagged:
        lines.append("flagged: " + ", ".join(flagged))
    lines += [
        f"<b>skipped {html.escape(name)}</b>: {html.escape(reason)}"
        for name, reason in snapshot["skipped"].items()
    ]
    frequency = snapshot["rf_frequency_MHz"]
    lines.append(f"RF: {frequency:.6g} MHz" if frequency else "RF: unknown yet")
    lines += estimate_html(snapshot)
    for name, delta in snapshot["delta_t_ps"].items():
        lines.append(
            f"&Delta;T {html.escape(name)} (phase difference mod RF period): "
            f"{delta['value']:.2f} &plusmn; {delta['error']:.2f} ps"
        )
    return "<br>".join(lines)


def add_run_view(
    document: Document, model: RunModel, interval: float, crate: CrateReader | None = None
) -> None:
    """Put a :class:`RunView` of ``model`` (and ``crate``) in a session's document, updated
    every ``interval`` (time)."""
    view = RunView(model, crate)
    view.update()
    document.title = "rfpmt run monitor"
    document.add_root(view.layout)
    document.add_periodic_callback(view.update, max(int(interval / ms), 50))

"""Every figure of the toolkit: built without pyplot or a backend switch, every axis labelled,
one legend entry per series, every species visible, written to PNG atomically."""

from __future__ import annotations

import ast
import functools
import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest
from hepunits import MeV, MHz, kHz, ps

import rfpmt
from rfpmt.calib.montecarlo import simulate_run
from rfpmt.chain.config import STAGES, RunConfig
from rfpmt.chain.estimate import estimate_stage
from rfpmt.chain.figures import RUN_FIGURES, run_figures
from rfpmt.chain.photons import STAGE_RADIATORS
from rfpmt.chain.records import SpeciesRun, StageResult
from rfpmt.core.errors import ConfigError
from rfpmt.firmware_models.cfd_word_width import WidthResult
from rfpmt.io.figure_files import save_png
from rfpmt.readout.radiator import radiator_delay
from rfpmt.studies.cherenkov import SpeciesStudy, study_species
from rfpmt.studies.figures import cfd_width_figure, cherenkov_figure, rates_figure
from rfpmt.studies.rates import RateStudy, rate_study

if TYPE_CHECKING:
    from matplotlib.artist import Artist
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
EVENTS = 300
"""Particles per species of the synthetic run: enough for every histogram to have a shape."""


@functools.cache
def run_inputs() -> tuple[dict[str, SpeciesRun], StageResult, StageResult, RunConfig]:
    """A synthetic run: phases of the SpekC setting from :func:`simulate_run` (radiator delays
    included, 20 ps timing), both stages estimated as the pipeline does, without waveforms."""
    config = RunConfig()
    period = 1.0 / config.setup.rf_frequency
    runs = {}
    for seed, name in enumerate(STAGES, start=1):
        stage = config.stage(name)
        radiator = STAGE_RADIATORS[name]
        delays = {s: float(radiator_delay(s, stage.momentum, radiator)) for s in stage.species}
        simulated = simulate_run(
            stage.species,
            stage.momentum,
            config.setup.length,
            sigma_p=config.setup.sigma_p,
            sigma_length=config.setup.sigma_length,
            sigma_t=20 * ps,
            period=period,
            events=EVENTS,
            time_offsets=delays,
            rng=seed,
        )
        for species, sample in simulated.samples.items():
            truth = np.mod((sample.true_time + sample.time_offset) / period, 1.0)
            no_file = Path()
            runs[f"{name}/{species}"] = SpeciesRun(
                name,
                species,
                no_file,
                no_file,
                no_file,
                sample.phase,
                truth,
                None,
                0.0,
                EVENTS,
                np.zeros(EVENTS, dtype=np.int64),
            )

    def phases(stage: str) -> dict[str, np.ndarray]:
        return {run.species: run.phase for run in runs.values() if run.stage == stage}

    triplet = estimate_stage("triplet", phases("triplet"), None, config)
    pair = estimate_stage(
        "pair", phases("pair"), None, config, length=triplet.value, length_error=triplet.error
    )
    return runs, triplet, pair, config


@functools.cache
def rates(readout: str, event_builder: bool) -> RateStudy:
    """A four-rate study of ``readout`` (the delay line has no analytic merged curve)."""
    from rfpmt.firmware_models.event_builder import EventBuilderConfig

    grid = np.geomspace(1 * kHz, 100 * MHz, 4)
    builder = EventBuilderConfig() if event_builder else None
    return rate_study(readout, grid, n_hits=500, seed=1, event_builder=builder)


@functools.cache
def cherenkov() -> SpeciesStudy:
    """The paper's pion study (133 MeV/c, 2 mm PbF2, 20 photoelectrons), 500 events."""
    return study_species("pi", 133 * MeV, n_events=500, rng=1)


WIDTHS = [
    WidthResult(bits, 300, resolution, 29.3 * ps, extra, bias, 4 * extra)
    for bits, resolution, extra, bias in (
        (8, 33.2 * ps, 13.0 * ps, 2.4 * ps),
        (10, 29.0 * ps, 3.5 * ps, -1.5 * ps),
        (12, 29.3 * ps, 0.9 * ps, 1.8 * ps),
    )
]
"""A word-width study as ``rfpmt fw cfd`` measured it (8, 10, 12 bits, 300 pulses)."""


def _run_figure(name: str) -> Figure:
    return run_figures(*run_inputs())[name]


FIGURES: dict[str, Callable[[], Figure]] = {
    **{name: functools.partial(_run_figure, name) for name in RUN_FIGURES},
    "rates-resistive": lambda: rates_figure(rates("resistive", event_builder=False)),
    "rates-delay-line": lambda: rates_figure(rates("delay-line", event_builder=True)),
    "cherenkov": lambda: cherenkov_figure(cherenkov()),
    "fw_cfd": lambda: cfd_width_figure(WIDTHS, max_extra=1 * ps),
}
"""Every figure the toolkit makes, each built afresh from small inputs."""


def _axis_label(axes: Axes, which: str) -> str:
    """The visible label of an axis, or that of an axes sharing it (the bottom of a column)."""
    group = axes.get_shared_x_axes() if which == "x" else axes.get_shared_y_axes()
    for other in group.get_siblings(axes):
        label = other.xaxis.label if which == "x" else other.yaxis.label
        if label.get_text() and label.get_visible():
            return str(label.get_text())
    return ""


@pytest.mark.parametrize("name", FIGURES)
def test_every_axis_is_labelled(name: str) -> None:
    figure = FIGURES[name]()
    assert figure.axes
    for axes in figure.axes:
        assert _axis_label(axes, "x"), f"{name}: axes {axes.get_title()!r} has no x label"
        assert _axis_label(axes, "y"), f"{name}: axes {axes.get_title()!r} has no y label"


@pytest.mark.parametrize("name", FIGURES)
def test_one_legend_entry_per_series(name: str) -> None:
    """Each labelled series is in exactly one legend of the figure, once; twin axes share one
    legend (two boxes in one panel repeat the legend)."""
    figure = FIGURES[name]()
    series = {label for axes in figure.axes for label in axes.get_legend_handles_labels()[1]}
    legends = [legend for axes in figure.axes if (legend := axes.get_legend()) is not None]
    entries = [text.get_text() for legend in [*legends, *figure.legends] for text in legend.texts]
    assert sorted(entries) == sorted(series)
    panels = [legend.axes.get_position().bounds for legend in legends]
    assert len(panels) == len(set(panels)), f"{name}: a panel has two legends"


def _pixels(figure: Figure) -> np.ndarray:
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(figure)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba()).copy()


def _show(series: list[Artist], shown: list[Artist]) -> None:
    for artist in series:
        artist.set_visible(any(artist is s for s in shown))


@pytest.mark.parametrize("name", ["hitmap", "phases", "residuals"])
def test_every_species_is_visible(name: str) -> None:
    """At least 80 % of the pixels a species draws alone still change when it is hidden from
    the whole figure: none hides under another (the e+ inside the deuterons kept 47 % of its
    pixels in the old hit map, filled dots drawn in the order of the run)."""
    figure = FIGURES[name]()
    for legend in [*figure.legends, *(axes.get_legend() for axes in figure.axes)]:
        if legend is not None:
            legend.set_visible(False)  # a legend placed around the data would move
    figure.set_dpi(100)  # that of the saved PNG
    _pixels(figure)
    figure.set_layout_engine("none")  # freeze the layout: only the data change from here
    series = [handle for axes in figure.axes for handle in axes.get_legend_handles_labels()[0]]
    assert len(series) == 5  # e+, p, d, e, pi
    _show(series, [])
    empty = _pixels(figure)
    _show(series, series)
    full = _pixels(figure)
    for artist in series:
        _show(series, [artist])
        own = np.any(_pixels(figure) != empty, axis=-1).sum()
        _show(series, [other for other in series if other is not artist])
        shown = np.any(_pixels(figure) != full, axis=-1).sum()
        assert own > 0
        assert shown >= 0.8 * own, f"{artist.get_label()}: {shown} of {own} pixels visible"


@pytest.mark.parametrize("name", FIGURES)
def test_saved_as_png(name: str, tmp_path: Path) -> None:
    figure = FIGURES[name]()
    path = save_png(figure, tmp_path / "sub" / f"{name}.png", dpi=50)
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    width, height = (int.from_bytes(data[i : i + 4], "big") for i in (16, 20))  # IHDR
    assert (width, height) == tuple(round(50 * size) for size in figure.get_size_inches())
    assert [p.name for p in path.parent.iterdir()] == [path.name]


def test_a_failed_render_leaves_no_file(tmp_path: Path) -> None:
    from rfpmt.io.figure_files import new_figure

    figure = new_figure(2.0, 2.0)
    figure.suptitle(r"$\notacommand$")  # mathtext fails only when drawn
    with pytest.raises(ValueError, match="notacommand"):
        save_png(figure, tmp_path / "broken.png")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("dpi", [0, -5, 1001])
def test_bad_dpi(dpi: int, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=rf"dpi={dpi} .*1 to 1000") as info:
        save_png(FIGURES["fw_cfd"](), tmp_path / "x.png", dpi=dpi)
    assert isinstance(info.value, ValueError)
    assert list(tmp_path.iterdir()) == []


def _matplotlib_calls(tree: ast.AST) -> list[str]:
    """``matplotlib.use``/``mpl.use`` calls and imports of pyplot in a module."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [a.name for a in node.names if a.name.startswith("matplotlib.pyplot")]
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("matplotlib"):
            names = {a.name for a in node.names}
            if node.module == "matplotlib.pyplot" or names & {"pyplot", "use"}:
                found.append(f"from {node.module} import {', '.join(sorted(names))}")
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute)
            and node.func.attr in {"use", "switch_backend"}
            and isinstance(node.func.value, ast.Name)
            and node.func.value.id in {"matplotlib", "mpl", "plt"}
        ):
            found.append(f"{node.func.value.id}.{node.func.attr}(...) at line {node.lineno}")
    return found


def test_no_backend_switch_or_pyplot_in_the_package() -> None:
    package = Path(rfpmt.__file__).parent
    offenders = {
        str(path.relative_to(package)): calls
        for path in sorted(package.rglob("*.py"))
        if (calls := _matplotlib_calls(ast.parse(path.read_text(encoding="utf-8"))))
    }
    assert offenders == {}
    # the check itself finds what it is for
    assert _matplotlib_calls(ast.parse("import matplotlib as mpl\nmpl.use('Agg')")) != []
    assert _matplotlib_calls(ast.parse("from matplotlib import pyplot as plt")) != []


_IN_A_FRESH_PROCESS = """
import sys
import matplotlib

before = matplotlib.get_backend()
import test_figures
from pathlib import Path
from rfpmt.io.figure_files import save_png

for name in sys.argv[2:]:
    save_png(test_figures.FIGURES[name](), Path(sys.argv[1]) / f"{name}.png", dpi=30)
print(before, matplotlib.get_backend(), "matplotlib.pyplot" in sys.modules)
"""


def test_building_and_saving_leaves_the_backend_alone(tmp_path: Path) -> None:
    """In a process whose backend is SVG, building and saving figures neither switches it
    nor imports pyplot (which would register figures and may start a GUI event loop)."""
    names = ["tof", "fw_cfd"]  # one of each module; the package holds no switch (test above)
    tests = str(Path(__file__).parent)
    root = str(Path(rfpmt.__file__).parents[1])
    path = os.pathsep.join([tests, root, os.environ.get("PYTHONPATH", "")])
    env = {**os.environ, "MPLBACKEND": "svg", "PYTHONPATH": path}
    result = subprocess.run(
        [sys.executable, "-c", _IN_A_FRESH_PROCESS, str(tmp_path), *names],
        env=env,
        capture_output=True,
        text=True,
        check=False,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.split() == ["svg", "svg", "False"]
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(f"{n}.png" for n in names)

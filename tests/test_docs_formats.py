"""The file-format pages cannot drift from the code: their key and column tables list what the
readers accept and the writers write, no more and no less."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

from rfpmt.chain.config import RunConfig
from rfpmt.io.waveform_files import WAVEFORM_COLUMNS

FORMATS = Path(__file__).resolve().parents[1] / "docs" / "formats"


def _rows(page: str) -> list[list[str]]:
    """The cells of every table row of a format page (header and rule rows left out)."""
    rows = []
    for line in (FORMATS / page).read_text(encoding="utf-8").splitlines():
        cells = [cell.strip() for cell in line.strip().strip("|").split("|")]
        rule = all(cell and set(cell) <= {"-", ":"} for cell in cells)
        if line.startswith("|") and not rule:
            rows.append(cells)
    return rows


def _names(cell: str) -> list[str]:
    return re.findall(r"`\[?([\w-]+)\]?`", cell)


def test_run_toml_page_lists_every_key_of_the_configuration() -> None:
    documented: set[tuple[str, str]] = set()
    section = ""
    for cells in _rows("run-toml.md")[1:]:  # after the header
        section = (_names(cells[0]) or [section])[0]
        documented.update((section, key) for key in _names(cells[1]))
    schema: set[tuple[str, str]] = set()
    for item in dataclasses.fields(RunConfig):
        value = getattr(RunConfig(), item.name)
        if dataclasses.is_dataclass(value):
            schema.update((item.name, sub.name) for sub in dataclasses.fields(value))
        else:
            schema.add(("run", item.name))
    assert documented == schema


def test_waveform_page_lists_every_column_written() -> None:
    table = _rows("waveforms.md")
    start = next(i for i, cells in enumerate(table) if cells[0] == "column")
    columns = []
    for cells in table[start + 1 :]:
        if cells[0] in {"attribute", "column"}:
            break
        columns += _names(cells[0])
    assert columns == list(WAVEFORM_COLUMNS)

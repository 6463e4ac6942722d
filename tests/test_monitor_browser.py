"""The monitor in a real browser: the system's headless Chromium, driven by Playwright, sees
the plots render and follow a run that grows, and keeps a screenshot
(``build/test-artifacts/monitor.png``, or under ``$RFPMT_TEST_ARTIFACTS``)."""

from __future__ import annotations

import contextlib
import json
import os
import re
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest
from monitor_run import RUN, write_species
from playwright import sync_api

if TYPE_CHECKING:
    from playwright.sync_api import Browser, Locator, Page, Playwright

CHROMIUM = Path("/usr/bin/chromium")
ARTIFACTS = Path(
    os.environ.get("RFPMT_TEST_ARTIFACTS", Path(__file__).parents[1] / "build" / "test-artifacts")
)
if not CHROMIUM.is_file():
    pytest.skip(
        f"{CHROMIUM} is missing: apt-get install -y chromium (.ci/run does)",
        allow_module_level=True,
    )


@contextlib.contextmanager
def rfpmt(*arguments: str) -> Iterator[subprocess.Popen[str]]:
    """An rfpmt command in the background, ended by SIGTERM (exit 143, as every command)."""
    command = [sys.executable, "-m", "rfpmt", *arguments]
    with subprocess.Popen(command, stdout=subprocess.PIPE, text=True) as process:
        try:
            yield process
        except BaseException:  # the test's own failure is the one to see
            process.terminate()
            process.wait(timeout=20)
            raise
        process.terminate()
        assert process.wait(timeout=20) == 143


IDLE = (
    "() => window.Bokeh !== undefined && Bokeh.documents.length > 0 && Bokeh.documents[0].is_idle"
)
"""Bokeh's own signal that every plot of the page has been drawn with its current data."""


def redrawn(page: Page, plots: list[Locator], before: list[bytes]) -> bool:
    """Whether each plot's pixels differ from ``before``, looking for up to 10 s."""
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        page.wait_for_function(IDLE, timeout=10_000)
        if all(plot.screenshot() != old for plot, old in zip(plots, before, strict=True)):
            return True
        page.wait_for_timeout(100)
    return False


def launch(playwright: Playwright) -> Browser:
    args = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"]
    return playwright.chromium.launch(executable_path=str(CHROMIUM), args=args)


@pytest.fixture
def monitor(tmp_path: Path) -> Iterator[tuple[str, Path]]:
    """``rfpmt monitor`` on an empty run folder, on a free port (``--port 0``: the page's
    address it prints names the port); yields the address and the folder."""
    arguments = ["monitor", str(tmp_path), "--json", "--port", "0"]
    with rfpmt(*arguments, "--interval", "0.2 s") as process:
        assert process.stdout is not None
        yield json.loads(process.stdout.readline())["url"], tmp_path


def test_page_renders_and_follows_a_growing_run(monitor: tuple[str, Path]) -> None:
    url, folder = monitor
    assert re.fullmatch(r"http://127\.0\.0\.1:[1-9]\d*/", url), url
    write_species(folder, 0)
    with sync_api.sync_playwright() as playwright:
        browser = launch(playwright)
        page = browser.new_page(viewport={"width": 1100, "height": 1000})
        errors: list[str] = []
        page.on("pageerror", lambda error: errors.append(str(error)))
        page.goto(url)
        page.get_by_text("files read: 2").wait_for(timeout=30_000)
        plots = [page.locator(f".rfpmt-{name}") for name in ("hitmap", "phases", "flags")]
        page.wait_for_function(IDLE, timeout=10_000)  # drawn with the first species
        first = [plot.screenshot() for plot in plots]
        for index in range(1, len(RUN)):
            write_species(folder, index)
            page.get_by_text(f"files read: {2 * (index + 1)}").wait_for(timeout=30_000)
        page.get_by_text("ΔT pair/pi-e").wait_for(timeout=10_000)
        # the current estimate: the triplet solved from the three species, its path shown
        estimate = re.compile(r"triplet estimate.*L = \d+\.\d\d ± \d+\.\d\d mm")
        page.get_by_text(estimate).first.wait_for(timeout=10_000)
        assert redrawn(page, plots, first)  # every plot was redrawn with the new data
        for name in ("triplet/eplus", "triplet/p", "triplet/d", "pair/e", "pair/pi"):
            assert page.get_by_text(name, exact=True).count() == 1  # one legend entry each
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        shot = ARTIFACTS / "monitor.png"
        page.screenshot(path=str(shot), full_page=True)
        browser.close()
    assert errors == []
    assert shot.stat().st_size > 10_000


def test_page_shows_the_crate_readbacks_read_only(tmp_path: Path) -> None:
    with rfpmt("sc", "simulate", "--port", "0", "--heartbeat", "20 ms") as crate:
        assert crate.stdout is not None
        listening = crate.stdout.readline()
        assert listening.startswith("socketcand broker listening on 127.0.0.1:")
        broker = int(listening.rsplit(":", 1)[1])
        assert crate.stdout.readline().startswith("crate running")
        arguments = ["monitor", str(tmp_path), "--json", "--port", "0"]
        arguments += ["--interval", "0.2 s", "--crate", "--crate-port", str(broker)]
        arguments += ["--crate-timeout", "5 s"]
        with rfpmt(*arguments) as monitor, sync_api.sync_playwright() as playwright:
            assert monitor.stdout is not None
            url = json.loads(monitor.stdout.readline())["url"]
            browser = launch(playwright)
            page = browser.new_page()
            page.goto(url)
            page.get_by_text("interlock: closed").wait_for(timeout=30_000)
            assert page.get_by_text("MHz, ").count() == 1  # the RF readback line
            assert page.get_by_text("locked").count() >= 1
            browser.close()

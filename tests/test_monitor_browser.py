"""The monitor in a real browser: the system's headless Chromium, driven by Playwright, sees
the plots render and follow a run that grows, and keeps a screenshot
(``build/test-artifacts/monitor.png``, or under ``$RFPMT_TEST_ARTIFACTS``)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from monitor_run import RUN, write_species

CHROMIUM = Path("/usr/bin/chromium")
ARTIFACTS = Path(
    os.environ.get("RFPMT_TEST_ARTIFACTS", Path(__file__).parents[1] / "build" / "test-artifacts")
)
if not CHROMIUM.is_file():
    pytest.skip(
        f"{CHROMIUM} is missing: apt-get install -y chromium (.ci/run does)",
        allow_module_level=True,
    )
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is in the test group")


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


@pytest.fixture
def monitor(tmp_path: Path) -> Iterator[tuple[str, Path]]:
    """``rfpmt monitor`` on an empty run folder; yields the page's address and the folder."""
    command = [sys.executable, "-m", "rfpmt", "monitor", str(tmp_path), "--json"]
    command += ["--port", str(free_port()), "--interval", "0.2 s"]
    with subprocess.Popen(command, stdout=subprocess.PIPE, text=True) as process:
        try:
            assert process.stdout is not None
            url = json.loads(process.stdout.readline())["url"]
            yield url, tmp_path
        finally:
            process.terminate()
            assert process.wait(timeout=20) == 143  # SIGTERM ends it as every rfpmt command


def test_page_renders_and_follows_a_growing_run(monitor: tuple[str, Path]) -> None:
    url, folder = monitor
    assert url.startswith("http://127.0.0.1:")
    write_species(folder, 0)
    args = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking"]
    with sync_api.sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=str(CHROMIUM), args=args)
        page = browser.new_page(viewport={"width": 1100, "height": 1000})
        errors: list[str] = []
        page.on("pageerror", lambda error: errors.append(str(error)))
        page.goto(url)
        page.get_by_text("files read: 2").wait_for(timeout=30_000)
        plots = [page.locator(f".rfpmt-{name}") for name in ("hitmap", "phases", "flags")]
        page.wait_for_timeout(500)  # the canvases are drawn after the data arrive
        first = [plot.screenshot() for plot in plots]
        for index in range(1, len(RUN)):
            write_species(folder, index)
            page.get_by_text(f"files read: {2 * (index + 1)}").wait_for(timeout=30_000)
        page.get_by_text("ΔT pair/pi-e").wait_for(timeout=10_000)
        page.wait_for_timeout(500)
        # every plot was redrawn with the new data: its pixels changed
        assert all(plot.screenshot() != before for plot, before in zip(plots, first, strict=True))
        for name in ("triplet/eplus", "triplet/p", "triplet/d", "pair/e", "pair/pi"):
            assert page.get_by_text(name, exact=True).count() == 1  # one legend entry each
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        shot = ARTIFACTS / "monitor.png"
        page.screenshot(path=str(shot), full_page=True)
        browser.close()
    assert errors == []
    assert shot.stat().st_size > 10_000

"""The documentation cannot drift from the CLI: every command line shown parses, and the README's
slow-control walkthrough runs as written.

Command lines are taken from the README and every page under ``docs/``: the lines of fenced
``bash`` blocks, and inline code spans that start with ``rfpmt``. Placeholder notation of the
tables is read the way a person reads it: ``[--out DIR]`` is an optional part (checked as if
given) and ``a|b|c`` are alternatives (each checked).
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import os
import re
import shlex
import subprocess
import sys
import time
import tomllib
from collections.abc import Iterator
from pathlib import Path

import pytest

from rfpmt.cli import build_parser

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", *sorted((REPO / "docs").rglob("*.md"))]

_FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.MULTILINE | re.DOTALL)
_SPAN = re.compile(r"`(rfpmt [^`]+)`")


def _bash_blocks(text: str) -> list[list[str]]:
    """The non-empty lines of each fenced ``bash``/``sh``/``console`` block."""
    blocks = []
    for language, body in _FENCE.findall(text):
        if language in {"bash", "sh", "shell", "console"}:
            blocks.append([line for line in body.splitlines() if line.strip()])
    return blocks


def _rfpmt_commands(line: str) -> list[list[str]]:
    """The ``rfpmt`` invocations of one shell line (after ``&&``, ``;``, pipes), as argv lists."""
    words = shlex.split(line, comments=True)
    commands: list[list[str]] = []
    current: list[str] | None = None
    for word in words:
        if word in {"&&", ";", "|", "||", "&"}:
            current = None
        elif current is None:
            if word == "rfpmt":
                current = []
                commands.append(current)
        else:
            current.append(word)
    return commands


def _expand(span: str) -> list[list[str]]:
    """Argv lists of a table's code span: brackets dropped, ``a|b`` alternatives expanded."""
    text = span.replace("\\|", "|").replace("[", " ").replace("]", " ")
    words = shlex.split(text)[1:]  # drop "rfpmt"
    choices = [word.split("|") if "|" in word else [word] for word in words]
    return [list(argv) for argv in itertools.product(*choices)]


def _shown_commands() -> list[tuple[str, list[str], bool]]:
    """(where, argv, complete) of every command line shown; ``complete`` for shell lines."""
    shown = []
    for page in PAGES:
        text = page.read_text(encoding="utf-8")
        name = page.relative_to(REPO).as_posix()
        for block in _bash_blocks(text):
            for line in block:
                shown.extend((name, argv, True) for argv in _rfpmt_commands(line))
        prose = _FENCE.sub("", text)
        for span in _SPAN.findall(prose):
            shown.extend((name, argv, False) for argv in _expand(span))
    return shown


def _subcommand(
    parser: argparse.ArgumentParser, argv: list[str]
) -> tuple[argparse.ArgumentParser, list[str], list[str]]:
    """Follow the subcommand words of ``argv``: the leaf parser, its words, the rest."""
    words: list[str] = []
    rest = list(argv)
    while rest:
        actions = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not actions or rest[0] not in actions[0].choices:
            break
        parser = actions[0].choices[rest[0]]
        words.append(rest.pop(0))
    return parser, words, rest


def _leaves(
    parser: argparse.ArgumentParser, words: tuple[str, ...] = ()
) -> Iterator[tuple[str, ...]]:
    actions = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not actions:
        yield words
        return
    for name, sub in actions[0].choices.items():
        yield from _leaves(sub, (*words, name))


SHOWN = _shown_commands()


def test_the_pages_show_commands() -> None:
    # the extraction itself must find the README's walkthrough and table
    assert len({tuple(argv[:2]) for _, argv, _ in SHOWN}) >= 15


@pytest.mark.parametrize(
    ("where", "argv", "complete"), SHOWN, ids=[f"{w}:{' '.join(a)}" for w, a, _ in SHOWN]
)
def test_shown_command_parses(
    where: str, argv: list[str], complete: bool, capsys: pytest.CaptureFixture[str]
) -> None:
    parser = build_parser()
    leaf, words, rest = _subcommand(parser, argv)
    if argv and argv[0].startswith("-"):  # rfpmt --help, rfpmt --version
        assert argv[0] in parser._option_string_actions, f"{where}: rfpmt {argv[0]}"
        return
    assert words, f"{where}: 'rfpmt {' '.join(argv)}' names no subcommand"
    with pytest.raises(SystemExit) as done:
        leaf.parse_args(["--help"])
    assert done.value.code == 0
    assert "usage:" in capsys.readouterr().out
    for word in rest:
        option = word.split("=", 1)[0]
        if option.startswith("-") and not re.fullmatch(r"-[\d.]+(e-?\d+)?", option):
            assert option in leaf._option_string_actions, (
                f"{where}: 'rfpmt {' '.join(argv)}': {' '.join(words)} has no option {option}"
            )
    if complete:  # a shell line is meant to be typed as it stands: it must parse whole
        args = parser.parse_args(argv)
        assert callable(args._run)


def _quick_start() -> list[str]:
    """The README's two Quick start commands: the main job and the test suite."""
    text = (REPO / "README.md").read_text(encoding="utf-8")
    quick = text.split("\n## Quick start\n", 1)[1].split("\n## ", 1)[0]
    return [line for block in _bash_blocks(quick) for line in block]


def test_the_quick_start_installs_the_test_group() -> None:
    # development tools live in dependency groups only; the test command installs the group
    # (.ci/run runs both commands verbatim, in a new venv whose pip predates --group)
    pyproject = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
    groups = pyproject["dependency-groups"]
    extras = pyproject["project"].get("optional-dependencies", {})
    assert set(extras) <= {"root", "epics", "monitor"}, (
        f"extras are for users' features, not dev tools: {extras}"
    )
    for tool in ("pytest", "hypothesis", "ruff", "mypy", "nox"):
        assert not any(tool in " ".join(needs) for needs in extras.values()), tool
    main, tests = _quick_start()
    assert main.startswith("python3 -m pip install . && "), main
    assert main.endswith(" && rfpmt demo"), main
    words = shlex.split(tests)
    assert words[-3:] == ["python3", "-m", "pytest"]
    assert "--group" in words, tests
    assert words[words.index("--group") + 1] == "test"
    assert tests.startswith("python3 -m pip install --upgrade pip && "), "pip < 25.1: no --group"
    requirements = " ".join(groups["test"])
    for tool in ("pytest", "hypothesis", "ruff", "mypy"):
        assert tool in requirements
    ci = (REPO / ".ci" / "run").read_text(encoding="utf-8")
    for name in re.findall(r"--group (\w+)", ci + tests):
        assert name in groups, f"--group {name}: pyproject.toml has no such dependency group"


@pytest.mark.parametrize("words", list(_leaves(build_parser())), ids=" ".join)
def test_every_subcommand_has_help(
    words: tuple[str, ...], capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as done:
        build_parser().parse_args([*words, "--help"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: rfpmt " + " ".join(words))


def _walkthroughs() -> list[list[str]]:
    """README blocks that start something in the background: they are run as a walkthrough."""
    text = (REPO / "README.md").read_text(encoding="utf-8")
    return [block for block in _bash_blocks(text) if any(_background(line) for line in block)]


def _background(line: str) -> bool:
    return shlex.split(line, comments=True)[-1:] == ["&"]


def _argv(line: str) -> list[str]:
    (argv,) = _rfpmt_commands(line)
    return [sys.executable, "-m", "rfpmt", *argv]


@contextlib.contextmanager
def _started(line: str, cwd: Path) -> Iterator[subprocess.Popen[str]]:
    """A background command, until it has said that it runs; stopped at the end."""
    with subprocess.Popen(
        _argv(line), cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    ) as process:
        try:
            assert process.stdout is not None
            deadline = time.monotonic() + 60.0
            seen = []
            while time.monotonic() < deadline:
                said = process.stdout.readline()
                seen.append(said)
                if "running" in said or not said:
                    break
            assert process.poll() is None, f"'{line}' stopped: {''.join(seen)}"
            yield process
        finally:
            process.terminate()
            try:
                process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


def test_readme_has_a_walkthrough() -> None:
    assert _walkthroughs(), "the README's slow-control walkthrough (a block with '&') is gone"


@pytest.mark.slow
@pytest.mark.parametrize("block", _walkthroughs(), ids=lambda _: "slow-control")
def test_walkthrough_runs_as_written(block: list[str], tmp_path: Path) -> None:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    with contextlib.ExitStack() as background:
        for line in block:
            if _background(line):
                background.enter_context(_started(line, tmp_path))
                continue
            done = subprocess.run(
                _argv(line),
                cwd=tmp_path,
                env=env,
                capture_output=True,
                text=True,
                timeout=120,
                check=False,
            )
            assert done.returncode == 0, f"'{line}' exited {done.returncode}:\n{done.stderr}"
    for name in re.findall(r"--(?:output|traffic) (\S+)", " ".join(block)):
        assert (tmp_path / name).stat().st_size > 0, f"the walkthrough wrote no {name}"
